"""Landmark error of checkpoints on validation clouds with the scan defects of the trainer's augmentations.

Each defect (``omnifit_model.train.augment``) is applied alone to every cloud, with fixed per-batch seeds,
so every checkpoint sees the same defective clouds: clean, tilted by up to 12 degrees, a hand or a foot (or
both) missing, 1-3 holes of 3-10 cm, sensor noise of 1-6 mm. The error is the trainer's validation metric
(mean landmark error [cm], All and per region, the first ``--samples`` clouds at 5,000 points, the
manifest's partial ratio).

    python benchmarks/bench_augment_robustness.py --val data/val_compact \\
        src/omnifit_model/checkpoints/compact-v2.safetensors runs/compact-v3/best.safetensors
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

DEFECTS = {
    "clean": {},
    "tilt": {"tilt_prob": 1.0, "tilt_deg": 12.0},
    "missing_extremity": {"drop_prob": 1.0, "drop_radius": 0.04},
    "holes": {"hole_prob": 1.0, "holes": (1, 3), "hole_radius": (0.03, 0.10)},
    "noise": {"noise_prob": 1.0, "noise_sigma": (0.001, 0.006)},
}


@torch.no_grad()
def evaluate(ckpt: str, val: str, samples: int, points: int = 5000) -> dict[str, dict[str, float]]:
    from omnifit_data.body import load_body_model
    from omnifit_data.body.regions import REGION_NAMES
    from omnifit_data.shards.reader import ShardDataset, collate
    from omnifit_model.net.build import load_landmark_net
    from omnifit_model.net.normalize import normalize_cloud
    from omnifit_model.train.augment import (
        LandmarkAugmentConfig,
        augment_batch,
        extremity_landmarks,
    )

    body = load_body_model("open")
    net, _, meta = load_landmark_net(ckpt, body)
    net = net.float().eval()
    ids = np.asarray(meta["landmarks"]["indices"])
    region = np.asarray(body.landmarks(len(ids)).region)
    ext = extremity_landmarks(body, ids)
    ds = ShardDataset(val, fields=("points", "landmarks"), num_points=points, partial_ratio=None, rotate="yaw", seed=12345)
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(ds, range(min(samples, len(ds)))), batch_size=16,
                                         shuffle=False, collate_fn=collate)
    out = {}
    for name, kw in DEFECTS.items():
        cfg = LandmarkAugmentConfig(**kw)
        errs = []
        for b, batch in enumerate(loader):
            pts, y = batch["points"].float(), batch["landmarks"].float()
            pts, y = augment_batch(pts, y, cfg, torch.Generator().manual_seed(1000 + b), ext)
            x, c, s = normalize_cloud(pts)
            pred = net(x).landmarks
            errs.append(((pred - (y - c[:, None]) / s[:, None, None]).norm(dim=-1) * s[:, None]).numpy())
        e = np.concatenate(errs) * 100.0
        out[name] = {"all": round(float(e.mean()), 3),
                     **{r: round(float(e[:, region == k].mean()), 3) for k, r in enumerate(REGION_NAMES)}}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--val", default="data/val_compact")
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    res = {c: evaluate(c, args.val, args.samples) for c in args.checkpoints}
    print(f"val {args.val}, {args.samples} clouds, mean landmark error [cm] All (hands)")
    print("| checkpoint | " + " | ".join(DEFECTS) + " |")
    print("|---|" + "---:|" * len(DEFECTS))
    for c, r in res.items():
        print(f"| {Path(c).name} | " + " | ".join(f"{r[d]['all']:.2f} ({r[d]['hands']:.2f})" for d in DEFECTS) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps({"val": args.val, "samples": args.samples, "results": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
