"""``omnifit train landmarks``: train or resume the landmark network (also under ``torchrun``)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("landmarks", help="train (or resume) the landmark network on shards",
                       description="Train the landmark network on HDF5 shards. Rerunning the same command with the same "
                                   "--out resumes exactly from its last checkpoint. Runs under torchrun for DDP "
                                   "(`torchrun --nproc_per_node N -m omnifit_model.train landmarks ...`).")
    p.add_argument("--config", default="configs/model/compact.yaml", help="model/training YAML (default: configs/model/compact.yaml)")
    p.add_argument("--data", required=True, help="training shard folder (from `omnifit data generate`)")
    p.add_argument("--val", default=None, help="validation shard folder (optional; enables per-region validation and best.safetensors)")
    p.add_argument("--out", required=True, help="run folder: config copy, checkpoints, log.csv, val.csv, *.safetensors")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set model.dim=192 --set optim.lr=3e-4 (repeatable)")
    p.add_argument("--stop-after", type=int, default=None, metavar="STEPS",
                   help="stop with a checkpoint after this many steps of this call (resumable chunks)")
    p.set_defaults(func=_landmarks)


def _landmarks(args: argparse.Namespace) -> int:
    from omnifit_model.train.config import load_config
    from omnifit_model.train.loop import train

    if args.stop_after is not None and args.stop_after < 1:
        raise ValueError(f"--stop-after must be >= 1, got {args.stop_after}")
    cfg = load_config(args.config, args.overrides)
    res = train(cfg, args.data, args.out, val=args.val, stop_after=args.stop_after)
    return 130 if res.interrupted else 0
