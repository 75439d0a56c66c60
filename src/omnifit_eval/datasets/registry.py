"""Every known split by name, where its files live, and the pinned sha256s.

Names:

* synthetic: ``synth-{cape|4ddress}-v1[-mini][-VARIANT]`` with VARIANT one of ``partial``, ``depth``,
  ``scaled``, ``pts5k``, ``pts10k``, ``pts20k`` (see :mod:`~omnifit_eval.datasets.synthetic`);
* 4D-DRESS (ETCH's test takes): ``4ddress-test-ratio10`` (1,943 frames: every 10th frame of each
  of the 128 test takes) and ``4ddress-test`` (every frame of the test takes);
* CAPE (ETCH's test subjects 00122, 00159, 00215): ``cape-test`` (every 5th frame of each test
  sequence) and ``cape-test-all``.

A real split's name carries its protocol (:mod:`~omnifit_eval.datasets.protocols`): the names above
are protocol ``paper`` (SMPL-X ground truth, the OmniFit paper's tables); ``-etch`` appended
(``4ddress-test-ratio10-etch``, ``cape-test-etch``, ...) is protocol ``etch`` (SMPL ground truth,
ETCH's sampling and zero-translation, ETCH's tables). :func:`with_protocol` joins a name and a
``--protocol``.

Default roots: synthetic splits under ``$OMNIFIT_DATA/eval`` (else ``./data/eval``); the real
datasets at ``$OMNIFIT_DATA/4d-dress`` and ``$OMNIFIT_DATA/cape`` (else ``./data/4d-dress``,
``./data/cape``), or wherever ``root`` points.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from omnifit_eval.datasets.synthetic import FAMILIES, VARIANTS

__all__ = ["SplitSpec", "SPLITS", "PINNED_PATH", "pinned", "default_root", "get_spec", "with_protocol"]

PINNED_PATH = Path(__file__).with_name("pinned.json")


@dataclasses.dataclass(frozen=True)
class SplitSpec:
    """A split's name and how it is made.

    Attributes:
        name: the split name.
        source: ``"synthetic"``, ``"cape"`` or ``"4ddress"``.
        family: the stored family a synthetic split reads (its pin key), or the real split's pin key.
        variant: the synthetic variant suffix (``""`` for the base), or the real split's selection.
        num_samples: the number of samples, where fixed (None: depends on the dataset found).
        description: one line for listings and reports.
        protocol: ``"paper"`` or ``"etch"`` (real splits), ``""`` (synthetic).
    """

    name: str
    source: str
    family: str
    variant: str
    num_samples: int | None
    description: str
    protocol: str = ""


def _specs() -> dict[str, SplitSpec]:
    out: dict[str, SplitSpec] = {}
    for fam in FAMILIES.values():
        for suffix, var in VARIANTS.items():
            name = fam.name + (f"-{suffix}" if suffix else "")
            what = "CAPE-like tight clothing, daily poses" if fam.preset == "cape_like" else "4D-DRESS-like loose clothing, diverse poses"
            out[name] = SplitSpec(name, "synthetic", fam.name, suffix, fam.num_samples,
                                  f"{fam.num_samples} synthetic samples ({what}); input: {var.description}")
    real = (
        ("4ddress-test-ratio10", "4ddress", "ratio10", 1943, "4D-DRESS test takes (ETCH), every 10th frame: 1,943 frames"),
        ("4ddress-test", "4ddress", "all", None, "4D-DRESS test takes (ETCH), every frame"),
        ("cape-test", "cape", "step5", None, "CAPE test subjects 00122/00159/00215 (ETCH), every 5th frame"),
        ("cape-test-all", "cape", "all", None, "CAPE test subjects 00122/00159/00215 (ETCH), every frame"),
    )
    what = {"paper": "protocol paper: SMPL-X ground truth (OmniFit paper's tables)",
            "etch": "protocol etch: SMPL ground truth, ETCH's sampling (ETCH's tables)"}
    for name, source, variant, n, text in real:
        for protocol, suffix in (("paper", ""), ("etch", "-etch")):
            out[name + suffix] = SplitSpec(name + suffix, source, name, variant, n, f"{text}; {what[protocol]}", protocol)
    return out


SPLITS: dict[str, SplitSpec] = _specs()


def get_spec(name: str) -> SplitSpec:
    spec = SPLITS.get(name)
    if spec is None:
        import difflib

        close = difflib.get_close_matches(name, list(SPLITS), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"unknown split '{name}'{hint}; known splits: `omnifit eval prepare --list` or omnifit_eval.datasets.SPLITS")
    return spec


def with_protocol(name: str, protocol: str | None) -> str:
    """The split name of ``name`` under ``protocol`` (None: ``name`` as it is): ``4ddress-test-ratio10`` + etch ->
    ``4ddress-test-ratio10-etch``; a name that already names another protocol is an error."""
    if protocol is None:
        return name
    spec = get_spec(name)
    if not spec.protocol:
        raise ValueError(f"split {name}: synthetic splits have no protocol (--protocol is for 4D-DRESS and CAPE)")
    if protocol not in ("paper", "etch"):
        raise ValueError(f"protocol must be 'paper' or 'etch', got {protocol!r}")
    if spec.protocol == protocol:
        return name
    if spec.protocol == "etch":
        raise ValueError(f"split {name} is protocol etch, but --protocol {protocol} was given (use {spec.family})")
    return name + "-etch"


def pinned(key: str) -> str | None:
    """The pinned sha256 of a family / real-split key, or None when it is not pinned."""
    if not PINNED_PATH.is_file():
        return None
    data = json.loads(PINNED_PATH.read_text())
    entry = data.get("splits", {}).get(key)
    return entry["sha256"] if isinstance(entry, dict) else entry


def default_root(source: str) -> Path:
    """Where a source's files are when no root is given (see the module doc)."""
    base = os.environ.get("OMNIFIT_DATA")
    base_path = Path(base) if base else Path("data")
    return base_path / {"synthetic": "eval", "cape": "cape", "4ddress": "4d-dress"}[source]
