"""The shared config helpers: the one field check, dataclasses from mappings."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from omnifit_data.configio import check_fields, dataclass_from_dict

SRC = Path(__file__).resolve().parents[1] / "src"


@dataclasses.dataclass(frozen=True)
class _Cfg:
    size: int = 3
    widths: tuple[int, ...] = (1, 2)

    def __post_init__(self) -> None:
        if self.size < 1:
            raise ValueError(f"size must be a positive integer, got {self.size!r}")


def test_check_fields_names_the_source_and_the_valid_fields():
    assert check_fields(None, _Cfg, "x.yaml") == {}
    d = {"size": 2}
    out = check_fields(d, _Cfg, "x.yaml")
    assert out == d and out is not d
    with pytest.raises(ValueError, match=r"^x.yaml: unknown field\(s\) \['colour', 'width'\]; valid: \['size', 'widths'\]$"):
        check_fields({"width": 1, "size": 2, "colour": 0}, _Cfg, "x.yaml")
    with pytest.raises(ValueError, match=r"^x.yaml: model: must be a mapping, got list$"):
        check_fields([1, 2], _Cfg, "x.yaml: model")
    with pytest.raises(ValueError, match=r"^cfg: unknown field\(s\) \['c'\]; valid: \['a', 'b'\]$"):
        check_fields({"c": 1}, {"b": 0, "a": 0}, "cfg")  # any collection of names, e.g. a dict of defaults


def test_dataclass_from_dict_builds_converts_and_prefixes_errors():
    assert dataclass_from_dict(_Cfg, None, "x.yaml") == _Cfg()
    c = dataclass_from_dict(_Cfg, {"size": 4, "widths": [8, 16]}, "x.yaml", tuples=("widths",))
    assert c == _Cfg(size=4, widths=(8, 16)) and isinstance(c.widths, tuple)
    with pytest.raises(ValueError, match=r"^x.yaml: size must be a positive integer, got 0$"):
        dataclass_from_dict(_Cfg, {"size": 0}, "x.yaml")
    with pytest.raises(ValueError, match=r"^x.yaml: unknown field\(s\) \['sise'\]"):
        dataclass_from_dict(_Cfg, {"sise": 0}, "x.yaml")


def test_every_config_kind_uses_the_one_check():
    """The five config readers (data, synth, network, training, adapter) word the error the same way."""
    from omnifit_data.generation import resolve_config
    from omnifit_data.synth.sample import SynthConfig
    from omnifit_model.net.adapter import AdapterConfig
    from omnifit_model.net.landmark_net import LandmarkNetConfig
    from omnifit_model.train.config import TrainConfig

    pat = r"^src.yaml(: \w+)?: unknown field\(s\) \['bogus'\]; valid: \[.+\]$"
    for make in (lambda: resolve_config({"num_samples": 1, "bogus": 1}, source="src.yaml"),
                 lambda: SynthConfig.from_dict({"bogus": 1}, source="src.yaml"),
                 lambda: LandmarkNetConfig.from_dict({"bogus": 1}, "src.yaml"),
                 lambda: AdapterConfig.from_dict({"bogus": 1}, "src.yaml"),
                 lambda: TrainConfig.from_dict({"optim": {"bogus": 1}}, "src.yaml")):
        with pytest.raises(ValueError, match=pat):
            make()


def test_the_unknown_field_message_is_written_once():
    hits = [p.relative_to(SRC).as_posix() for p in SRC.rglob("*.py") if re.search(r"unknown field\(s\) \{", p.read_text())]
    assert hits == ["omnifit_data/configio.py"]
