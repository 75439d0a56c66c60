"""Evaluation settings: an eval config (YAML) over the built-in defaults, and the reader settings of a split.

:func:`load_eval_config` reads ``configs/eval/default.yaml`` (or the file given) over :data:`BUILTIN`:
``name``, ``db`` (the leaderboard), ``work`` (the prediction cache), ``alignment``, ``workers``,
``executor``, ``address``, ``plausibility``, ``root``, ``methods`` (per method, its options) and
``splits``: the real splits' reader options, keyed by source (``4ddress``, ``cape``), family or split
name, the more specific winning. :func:`split_settings` resolves one split's name (with its protocol),
root and reader options from that block and the command line's values, which win.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omnifit_eval.metrics import ALIGNMENTS

__all__ = ["DEFAULT_CONFIG", "BUILTIN", "ALIGNMENTS", "SPLIT_FLAGS", "load_eval_config", "split_settings"]

#: the eval config read when none is named (relative to the working directory), if present
DEFAULT_CONFIG = Path("configs/eval/default.yaml")

#: the settings without any config file
BUILTIN: dict[str, Any] = {"name": "builtin", "db": "runs/eval/leaderboard.sqlite", "work": "runs/eval/work",
                           "alignment": "none", "workers": 1, "executor": "local", "plausibility": True,
                           "methods": {"scan-icp": {"up": [0, 1, 0]}}}

#: the reader options a command line may set directly (``--body-models`` ...), each a reader option of that name
SPLIT_FLAGS = ("body_models", "smpl_model", "smplx_fits", "sampling", "num_points")

_FIELDS = ("name", "db", "work", "alignment", "workers", "executor", "plausibility", "methods", "splits", "root", "address")


def load_eval_config(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """An eval config (YAML) over :data:`BUILTIN`; ``None``: :data:`DEFAULT_CONFIG` when present, else the built-in
    settings. Errors are one line naming the file and the field; ``source`` records the file read."""
    import yaml

    cfg = {**BUILTIN, "methods": dict(BUILTIN["methods"])}
    p = Path(path) if path is not None else DEFAULT_CONFIG
    if path is not None and not p.is_file():
        raise FileNotFoundError(f"eval config not found: {p}")
    if p.is_file():
        raw = yaml.safe_load(p.read_text()) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"{p}: an eval config must be a mapping, got {type(raw).__name__}")
        from omnifit_data.configio import check_fields

        check_fields(raw, _FIELDS, str(p))
        splits = raw.get("splits") or {}
        if not isinstance(splits, dict) or not all(isinstance(v, dict | type(None)) for v in splits.values()):
            raise ValueError(f"{p}: field 'splits' must map a source (4ddress, cape) or split name to reader options")
        raw["splits"] = {str(k): {kk: vv for kk, vv in (v or {}).items() if vv is not None} for k, v in splits.items()}
        methods = raw.pop("methods", None) or {}
        if not isinstance(methods, dict):
            raise ValueError(f"{p}: field 'methods' must map method names to option mappings")
        cfg.update(raw)
        cfg["methods"] = {k: dict(v or {}) for k, v in methods.items()}
        cfg["source"] = str(p)
    if cfg["alignment"] not in ALIGNMENTS:
        raise ValueError(f"{p}: field 'alignment' must be one of {list(ALIGNMENTS)}, got {cfg['alignment']!r}")
    return cfg


def split_settings(cfg: Mapping[str, Any], split: str, given: Mapping[str, Any] | None = None
                   ) -> tuple[str, str | None, dict[str, Any]]:
    """(split name with its protocol, root, reader options) of ``split``.

    ``cfg``: an eval config (:func:`load_eval_config`); ``given``: what the command line set, None where not given:
    ``root``, ``protocol``, the :data:`SPLIT_FLAGS` and ``split_option`` (``[(key, value)]``, any reader option).
    The options are the config's ``splits:`` block (by source, family, then split name), then ``given``. Synthetic
    splits get the given or the config's ``root`` and take no reader options.
    """
    from omnifit_eval.datasets.registry import SPLITS, get_spec, with_protocol
    from omnifit_eval.toy import is_toy

    given = dict(given or {})
    if is_toy(split):
        return split, given.get("root") or cfg.get("root"), {}
    name = with_protocol(split, given.get("protocol"))
    spec = get_spec(name)
    if spec.source == "synthetic":
        extra = [k for k in (*SPLIT_FLAGS, "split_option") if given.get(k)]
        if extra:
            raise ValueError(f"split {name}: synthetic splits take no reader options (got --{extra[0].replace('_', '-')})")
        return name, given.get("root") or cfg.get("root"), {}
    opts: dict[str, Any] = {}
    blocks = cfg.get("splits") or {}
    for key in (spec.source, spec.family, name):
        opts.update(blocks.get(key) or {})
    known = set(SPLITS) | {"4ddress", "cape"}
    bad = sorted(set(blocks) - known)
    if bad:
        raise ValueError(f"{cfg.get('source', 'eval config')}: field 'splits' has unknown key(s) {bad}; "
                         "use a source (4ddress, cape) or a split name")
    root = opts.pop("root", None)
    for flag in SPLIT_FLAGS:
        if given.get(flag) is not None:
            opts[flag] = given[flag]
    opts.update(dict(given.get("split_option") or []))
    return name, given.get("root") or root, opts
