"""``omnifit train landmarks`` / ``scale`` / ``adapter``: train or resume the landmark network, the scale
predictor or the image adapter (also under ``torchrun -m omnifit train ...``); ``export`` and ``curve`` for any of them."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    _train_parser(sub, "landmarks", "the landmark network", "configs/model/compact.yaml", "per-region validation",
                  "src/omnifit_model/checkpoints/compact-v2.safetensors").set_defaults(func=_landmarks)
    _train_parser(sub, "scale", "the scale predictor", "configs/model/scale.yaml", "validation in %% scale error",
                  "src/omnifit_model/checkpoints/scale-v1.safetensors").set_defaults(func=_scale)
    a = _train_parser(sub, "adapter", "the image adapter on a frozen landmark network", "configs/model/adapter.yaml",
                      "validation with and without images", "src/omnifit_model/checkpoints/adapter-v1.safetensors")
    a.add_argument("--base", default=None, metavar="CKPT",
                   help="the frozen base landmark network (.safetensors; default: the config's 'base', the shipped "
                        "compact-v2); the adapter records its checksum and refuses any other base")
    a.set_defaults(func=_adapter)
    e = sub.add_parser("export", help="write a run's weights as one .safetensors file (fp16, with provenance)",
                       description="Export the weights of a training run (its last or best state) as a self-contained "
                                   ".safetensors file that OmniFitPipeline.from_checkpoint and `fit scan --checkpoint` read.")
    e.add_argument("run", help="run folder (holds ckpt-last.pt)")
    e.add_argument("--out", required=True, help="output .safetensors file")
    e.add_argument("--fp32", action="store_true", help="keep float32 weights (default: fp16, half the size)")
    e.set_defaults(func=_export)
    c = sub.add_parser("curve", help="plot validation landmark error per region against samples seen (PNG)",
                       description="Plot the learning curves (val.csv) of one or more runs into one PNG.")
    c.add_argument("runs", nargs="+", help="run folders, optionally LABEL=FOLDER")
    c.add_argument("--out", required=True, help="output .png")
    c.set_defaults(func=_curve)


def _train_parser(sub: argparse._SubParsersAction, name: str, what: str, config: str, val_what: str, init_example: str):
    p = sub.add_parser(name, help=f"train (or resume) {what} on shards",
                       description=f"Train {what} on HDF5 shards. Rerunning the same command with the same "
                                   "--out resumes exactly from its last checkpoint. Runs under torchrun for DDP "
                                   f"(`torchrun --nproc_per_node N -m omnifit train {name} ...`).")
    p.add_argument("--config", default=config, help=f"model/training YAML (default: {config})")
    p.add_argument("--data", required=True, action="append", metavar="FOLDER",
                   help="training shard folder (from `omnifit data generate`); repeat it to train on several folders "
                        "as one set (a resumed run may add folders after its own, with --allow-incomplete)")
    p.add_argument("--val", default=None, help=f"validation shard folder (optional; enables {val_what} and best.safetensors)")
    p.add_argument("--out", required=True, help="run folder: config copy, checkpoints, log.csv, val.csv, *.safetensors")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set model.dim=192 --set optim.lr=3e-4 (repeatable)")
    p.add_argument("--init", default=None, metavar="WEIGHTS",
                   help=f"start a new run from these weights (.safetensors of the same architecture, e.g. "
                        f"{init_example}); the optimizer starts fresh")
    p.add_argument("--stop-after", type=int, default=None, metavar="STEPS",
                   help="stop with a checkpoint after this many steps of this call (resumable chunks)")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="train on the shards listed so far of a --data folder still being generated; a resumed run "
                        "then takes the shards (or --data folders) added since (a new epoch, recorded as data_changes)")
    return p


def _run(args: argparse.Namespace, cfg) -> int:
    from omnifit_model.train.loop import train

    if args.stop_after is not None and args.stop_after < 1:
        raise ValueError(f"--stop-after must be >= 1, got {args.stop_after}")
    res = train(cfg, args.data, args.out, val=args.val, stop_after=args.stop_after, init=args.init,
                allow_incomplete=args.allow_incomplete)
    if not res.interrupted:
        return 0
    return 128 + res.signal if res.signal else 130  # 130 after Ctrl-C, 143 after SIGTERM, as every command


def _landmarks(args: argparse.Namespace) -> int:
    from omnifit_model.train.config import load_config

    return _run(args, load_config(args.config, args.overrides))


def _scale(args: argparse.Namespace) -> int:
    from omnifit_model.train.config import load_scale_config

    return _run(args, load_scale_config(args.config, args.overrides))


def _adapter(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omnifit_model.train.adapter_task import load_adapter_config

    over = list(args.overrides)
    if args.base is not None:
        if not Path(args.base).is_file():
            raise FileNotFoundError(f"--base {args.base}: base checkpoint not found")
        over.append(f"base={args.base}")
    return _run(args, load_adapter_config(args.config, over))


def _export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omnifit_model.net.weights import save_weights
    from omnifit_model.train.checkpoint import load_state

    run = Path(args.run)
    st = load_state(run / "ckpt-last.pt")
    out = Path(args.out)
    if out.suffix != ".safetensors":
        raise ValueError(f"--out {out}: must end in .safetensors")
    save_weights(out, st["model"], {**st["meta"], "step": st["step"], "samples_seen": st["samples_seen"]}, half=not args.fp32,
                 format=st["format"])
    print(f"{out}: weights of {run} at step {st['step']} ({st['samples_seen']} samples seen)")
    return 0


def _curve(args: argparse.Namespace) -> int:
    from omnifit_model.train.curves import plot_curves

    runs = dict(r.split("=", 1) if "=" in r else (r.rstrip("/").split("/")[-1], r) for r in args.runs)
    print(plot_curves(runs, args.out))
    return 0
