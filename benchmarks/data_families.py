"""What a shard folder holds: samples per mix component, pose family, garment and rest-stature band.

Reads every sample's stored ``meta`` (pose family and key poses, garments, stature, the ``shape`` mode)
and the mix component of each index (``omnifit_data.seeds.component_of``), so the counts are of the
data itself, not of the config's weights. A folder still being generated is counted as far as its
manifest lists shards.

    python benchmarks/data_families.py data/train_v3 [data/train_compact ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

TAIL_FAMILIES = ("overhead", "forward_bend", "floor_sit", "kneel_deep", "crossed_legs")
#: key poses of the base library that belong to the tail kinds (counted with the tail families)
TAIL_BASE_KEYS = {
    "overhead": ("stretch_overhead", "dance_arms_up", "reach_up", "jump_star"),
    "forward_bend": ("bend_forward", "bend_touch_toes", "pick_up"),
    "floor_sit": ("sit_cross_legged", "sit_floor_legs_out"),
    "kneel_deep": ("kneel_both", "kneel_one", "kneel_sit_heels"),
}
LONG_GARMENTS = ("dress", "coat", "skirt")
STATURE_BANDS = (0.0, 1.3, 1.45, 1.6, 1.75, 1.9, 2.05, 2.2, 9.9)


def count_folder(root: Path) -> dict:
    from omnifit_data.seeds import component_of
    from omnifit_data.shards.reader import ShardDataset

    ds = ShardDataset(root, fields=("meta",), num_points=16, partial_ratio=0.0, rotate=None, allow_incomplete=True)
    man = ds.manifest
    mix = man["config"].get("mix") or []
    weights = [c["weight"] for c in mix]
    comp, fam, kind, garm, shape = (collections.Counter() for _ in range(5))
    long_tail = crossed_long = 0
    statures = []
    for i in range(len(ds)):
        item = ds[i]
        m, idx = item["meta"], int(item["index"])
        if mix:
            comp[mix[component_of(man["root_seed"], idx, weights)]["name"]] += 1
        f = m["pose_family"]
        fam[f] += 1
        k = f if f in TAIL_FAMILIES else next((t for t, keys in TAIL_BASE_KEYS.items() if set(m["pose_keys"]) & set(keys)), None)
        kind[k or "other"] += 1
        g = m["garments"]
        for name in g:
            garm[name] += 1
        long = any(x in g for x in LONG_GARMENTS)
        long_tail += bool(long and k is not None)
        crossed_long += bool(long and f == "crossed_legs")
        shape[m.get("shape", "adult")] += 1
        statures.append(float(m["stature"]))
    s = np.asarray(statures)
    bands = {f"{a:.2f}-{b:.2f}": int(((s >= a) & (s < b)).sum()) for a, b in zip(STATURE_BANDS[:-1], STATURE_BANDS[1:])}
    return {"folder": str(root), "samples": len(ds), "complete": bool(man.get("complete", False)),
            "manifest_samples": man["num_samples"], "components": dict(comp), "pose_families": dict(fam.most_common()),
            "tail_kinds": dict(kind.most_common()), "tail_share": round(1 - kind["other"] / max(1, len(ds)), 4),
            "long_garment_in_tail_pose": long_tail, "long_garment_crossed_legs": crossed_long,
            "garments": dict(garm.most_common()), "shape_modes": dict(shape),
            "stature_m": {"min": round(float(s.min()), 3), "median": round(float(np.median(s)), 3),
                          "max": round(float(s.max()), 3), "bands": bands}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = [count_folder(Path(f)) for f in args.folders]
    for r in out:
        print(json.dumps(r, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
