"""Statistics of a shard folder from its samples' meta (``omnifit data stats``).

:func:`read_metas` reads every stored sample's meta (the JSON dicts the generator recorded),
:func:`meta_stats` summarises them key by key (numbers: n, mean, std, min, max in the key's own unit,
e.g. stature in metres; strings, booleans and string lists: counts) and :func:`headline` keeps the keys
of :data:`HEADLINE` under their display names.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["HEADLINE", "read_metas", "meta_stats", "headline"]

#: the meta keys a summary shows by default, with their display names (units in brackets)
HEADLINE = {"stature": "stature [m]", "garments": "garments", "pose_family": "pose families", "visible_share": "visible share",
            "preset": "preset", "pose_preset": "pose preset", "scale_distortion": "scale distortion",
            "view_elevation_deg": "view elevation [deg]"}


def read_metas(root: str | os.PathLike) -> list[dict[str, Any]]:
    """Every sample's meta of shard folder ``root``, in sample order (the manifest's shards, checked as opened)."""
    from omnifit_data.shards.manifest import load_manifest
    from omnifit_data.shards.verify import open_shard

    root = Path(root)
    metas: list[dict[str, Any]] = []
    for s in load_manifest(root)["shards"]:
        with open_shard(root / s["file"], s["bytes"]) as f:
            metas += [json.loads(b.decode("utf-8")) for b in f["meta"][()]]
    return metas


def meta_stats(metas: list[dict[str, Any]], nested: bool = True) -> dict[str, Any]:
    """Summaries of every meta key: numbers -> n/mean/std/min/max, strings and string lists -> counts; with ``nested``
    a dict-valued key is summarised per sub-key as ``key.sub``. Seeds, indices and per-sample ids are left out."""
    keys: list[str] = []
    for m in metas:
        keys += [k for k in m if k not in keys]
    out: dict[str, Any] = {}
    for k in keys:
        vals = [m[k] for m in metas if k in m]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            if k in ("seed", "index"):
                continue
            a = np.asarray(vals, dtype=np.float64)
            out[k] = {"n": len(a), "mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}
        elif all(isinstance(v, (str, bool)) for v in vals):
            c = Counter(str(v) for v in vals)
            if len(c) <= 50 and not (len(vals) > 1 and len(c) == len(vals)):  # skip per-sample ids
                out[k] = dict(c.most_common())
        elif all(isinstance(v, list) and all(isinstance(x, str) for x in v) for v in vals):
            out[k] = dict(Counter(x for v in vals for x in v).most_common())
        elif nested and all(isinstance(v, dict) for v in vals):
            sub = meta_stats(vals)
            for sk, sv in sub.items():
                out[f"{k}.{sk}"] = sv
    return out


def headline(stats: dict[str, Any]) -> dict[str, Any]:
    """The :data:`HEADLINE` keys of :func:`meta_stats`' output, under their display names, in that order."""
    return {HEADLINE[k]: stats[k] for k in HEADLINE if k in stats}
