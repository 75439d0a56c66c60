"""``omnifit data sample | generate | verify | inspect | stats``: one synthetic sample as files, HDF5 shards.

``omnifit data sample --preset cape_like --seed 7 --out runs/sample7/`` writes one sample as plain
files (:func:`omnifit_data.synth.files.write_sample`). ``generate`` writes resumable shards from a data
config (:mod:`omnifit_data.generation`), ``verify`` checks them (:mod:`omnifit_data.shards.verify`),
``inspect`` renders a stored sample's sheet (:mod:`omnifit_data.stored`) and ``stats`` summarises the
samples' meta (:mod:`omnifit_data.shards.stats`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["register"]

SAMPLE_DESCRIPTION = """\
Generate one synthetic clothed human and write it as plain files:

    omnifit data sample --preset cape_like --seed 7 --out runs/sample7/

writes clothed.ply (mesh with vertex colours), body.obj, points_full.ply (points, normals,
colours), points_partial.ply, landmarks.ply, front.png and mask.png, params.npz (SMPL-X keys),
sample.json (meta, camera, view, normalisation, the resolved config) and contact_sheet.png.
Every write is atomic; meshes keep their vertex order.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from omnifit_data.synth.sample import PRESETS

    p = subparsers.add_parser("sample", help="generate one synthetic clothed human and write it as files",
                              description=SAMPLE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default=None, help=f"clothing preset: {' | '.join(PRESETS)} (default: cape_like)")
    p.add_argument("--seed", type=int, default=0, help="sample seed (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", default="open", help="body model: 'open' or a path to an SMPL-X .npz/.pkl (default: open)")
    p.add_argument("--config", default=None, help="YAML synth config (SynthConfig fields)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set num_points=5000 --set partial_mode=depth")
    p.set_defaults(func=_cmd_sample)

    p = subparsers.add_parser("generate", help="generate HDF5 shards from a data config (resumable)")
    p.add_argument("--config", required=True, help="data config YAML (configs/data/*.yaml)")
    p.add_argument("--out", required=True, help="output folder (a rerun finishes an interrupted run)")
    p.add_argument("--workers", type=int, default=1,
                   help="local worker processes (0 = no pool: in this process, for debugging), "
                        "or CPUs of a local Ray instance (default 1)")
    p.add_argument("--executor", choices=("local", "ray"), default="local", help="local process pool or Ray (default local)")
    p.add_argument("--address", default=None, help="Ray cluster address: auto or HOST:PORT (default: start a local instance)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set num_samples=100 --set synth.image_size=128")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (default: a bar on a terminal, a plain line every 10 s in a log)")
    p.set_defaults(func=_generate)

    p = subparsers.add_parser("verify", help="check a shard folder: checksums, schema, NaN/inf, ranges, counts")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--no-checksum", action="store_true", help="skip the sha256 comparison (faster)")
    p.add_argument("--no-progress", action="store_true", help="no progress")
    p.set_defaults(func=_verify)

    p = subparsers.add_parser("inspect", help="render one stored sample's contact sheet")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--index", type=int, default=0, help="global sample index (default 0)")
    p.add_argument("--out", required=True, help="output image (.png)")
    p.set_defaults(func=_inspect)

    p = subparsers.add_parser("stats", help="statistics of a shard folder from the samples' meta")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--json", dest="json_out", default=None, help="also write the statistics as JSON here")
    p.add_argument("--all", action="store_true", help="every meta key, nested ones too (default: the headline keys)")
    p.set_defaults(func=_stats)


def _generate(args: argparse.Namespace) -> int:
    import shlex

    from omnifit_data.generation import generate, load_config
    from omnifit_data.shards.manifest import recorded_samples

    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 = in this process), got {args.workers}")
    cfg = load_config(args.config, args.overrides)
    t0 = time.perf_counter()
    try:
        man = generate(cfg, args.out, workers=args.workers, executor=args.executor, address=args.address,
                       progress=not args.no_progress, source=str(args.config))
    except KeyboardInterrupt as e:
        done = recorded_samples(args.out)
        again = " ".join(shlex.quote(a) for a in ["omnifit", "data", "generate", "--config", args.config, "--out", args.out,
                                                  "--workers", str(args.workers), *sum((["--set", o] for o in args.overrides), [])])
        print(f"omnifit: stopped; {done} of {cfg['num_samples']} samples are finished and recorded in "
              f"{Path(args.out) / 'manifest.json'}; resume with: {again}", file=sys.stderr)
        e.reported = True
        raise
    dt = time.perf_counter() - t0
    n = sum(s["count"] for s in man["shards"])
    size = sum(s["bytes"] for s in man["shards"])
    print(f"{args.out}: {n} samples in {len(man['shards'])} shards, {size / 1e6:.1f} MB "
          f"({size / max(n, 1) / 1e3:.1f} kB/sample), {dt:.1f} s this run, complete={man['complete']}")
    return 0 if man["complete"] else 1


def _verify(args: argparse.Namespace) -> int:
    from omnifit_data.shards.verify import verify_dir

    man, probs = verify_dir(args.dir, checksum=not args.no_checksum, progress=not args.no_progress)
    n = sum(s["count"] for s in man["shards"])
    if probs:
        for p in probs:
            print(f"FAIL {Path(args.dir) / p.file}{' field ' + repr(p.field) if p.field else ''}: {p.message}")
        print(f"{args.dir}: {len(probs)} problem(s) in {len(man['shards'])} shards")
        return 1
    print(f"{args.dir}: OK, {n} samples in {len(man['shards'])} shards (schema {man['schema_version']}, "
          f"checksums {'skipped' if args.no_checksum else 'match'})")
    return 0


# ----------------------------------------------------------------------------- sample

def _cmd_sample(args: argparse.Namespace) -> int:
    from omnifit_data.body.registry import load_model
    from omnifit_data.configio import apply_overrides
    from omnifit_data.paths import output_folder
    from omnifit_data.synth.files import write_sample
    from omnifit_data.synth.sample import SynthConfig, make_sample

    output_folder(args.out)
    d: dict[str, Any] = {}
    if args.config:
        from omnifit_data.configio import read_yaml_mapping

        d = read_yaml_mapping(args.config, "synth config")
    d = apply_overrides(d, args.set, example="num_points=5000")
    if args.preset is not None:
        d["preset"] = args.preset
    d["return_mesh"] = True
    source = " with ".join(x for x in (args.config, "--set overrides" if args.set else "") if x) or "command line"
    cfg = SynthConfig.from_dict(d, source=source)
    model = load_model(args.model)
    sample = make_sample(args.seed, cfg, model)
    files = write_sample(args.out, sample, model.faces, cfg.to_dict())
    print(f"wrote {len(files)} files to {args.out}: {', '.join(sorted(p.name for p in files))}")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from omnifit_data.stored import inspect_sheet

    inspect_sheet(args.dir, args.index, args.out)
    print(f"wrote {args.out}")
    return 0


# ----------------------------------------------------------------------------- stats

def _stats(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from omnifit_data.shards.manifest import load_manifest
    from omnifit_data.shards.stats import headline, meta_stats, read_metas

    root = Path(args.dir)
    man = load_manifest(root)
    metas = read_metas(root)
    st = meta_stats(metas, nested=args.all)
    if not args.all:
        st = headline(st)
    con = Console()
    con.print(escape(f"{root}: {len(metas)} samples, {len(man['shards'])} shards, config '{man['config'].get('name')}'"))
    num = Table("meta key", "mean", "std", "min", "max", title="numeric")
    cat = Table("meta key", "counts", title="categories")
    for k, v in st.items():
        if "mean" in v:
            num.add_row(escape(k), *(f"{v[x]:.4g}" for x in ("mean", "std", "min", "max")))
        else:
            cat.add_row(escape(k), ", ".join(f"{a}: {b}" for a, b in list(v.items())[:12]) + (" ..." if len(v) > 12 else ""))
    con.print(num)
    con.print(cat)
    if args.json_out:
        from omnifit_data.body.fileio import write_json

        write_json(args.json_out, {"num_samples": len(metas), "stats": st})
    return 0
