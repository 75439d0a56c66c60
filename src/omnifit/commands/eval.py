"""``omnifit eval prepare|run|submit|report`` and ``omnifit leaderboard show``.

Heavy libraries (torch, trimesh, ...) are imported inside the handlers only. Settings come from an eval
config (``configs/eval/default.yaml`` unless ``--config``, read by :mod:`omnifit_eval.config`); command-line
flags override it. The real splits' reader options come from the config's ``splits:`` block (keyed by
source, ``4ddress`` / ``cape``, or by split name, the more specific winning) and from the flags
``--root``, ``--body-models``, ``--smpl-model``, ``--smplx-fits``, ``--sampling``, ``--num-points``,
``--protocol`` and ``--split-option KEY=VALUE``; left out, ``$OMNIFIT_DATA/4d-dress`` (``/cape``) and
``$OMNIFIT_BODY_MODELS`` are the defaults.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from omnifit_eval.config import ALIGNMENTS, DEFAULT_CONFIG, load_eval_config, split_settings

__all__ = ["register", "register_leaderboard"]


def _option(text: str) -> tuple[str, object]:
    import yaml

    key, sep, val = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--option must be KEY=VALUE, got {text!r}")
    return key, yaml.safe_load(val)


def _real_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("real splits (4D-DRESS, CAPE)")
    g.add_argument("--protocol", choices=("paper", "etch"), default=None,
                   help="paper (SMPL-X ground truth, the OmniFit paper's tables) or etch (SMPL ground truth, ETCH's tables); "
                        "the same as the split name's -etch suffix")
    g.add_argument("--body-models", default=None, help="folder of your body-model files: smplx/SMPLX_{MALE,FEMALE,NEUTRAL}.npz, "
                                                      "smpl/... (default: $OMNIFIT_BODY_MODELS)")
    g.add_argument("--smpl-model", default=None, help="SMPL model file or folder (CAPE joints, the etch protocol's template; "
                                                     "default: the body-model folder's smpl/)")
    g.add_argument("--smplx-fits", default=None, help="CAPE: folder of your SMPL-X fits, {subject}/{seq}/{seq}.{i:06d}.npz")
    g.add_argument("--sampling", default=None, help="paper: poisson (default) | area on the cleaned scan; etch: etch")
    g.add_argument("--num-points", type=int, default=None, help="input points per frame (default 5000)")
    g.add_argument("--split-option", type=_option, action="append", default=[], metavar="KEY=VALUE",
                   help="any other reader option, e.g. --split-option takes=[00122_Inner_Take5] or scan_units=mm")


def _common(p: argparse.ArgumentParser, workers: bool = True) -> None:
    p.add_argument("--config", default=None, help=f"eval config YAML (default: {DEFAULT_CONFIG} when present)")
    p.add_argument("--db", default=None, help="leaderboard SQLite file (default: the config's, runs/eval/leaderboard.sqlite)")
    p.add_argument("--root", default=None, help="where the split's files are (default: $OMNIFIT_DATA/eval, "
                                                "$OMNIFIT_DATA/4d-dress or $OMNIFIT_DATA/cape)")
    _real_options(p)
    if workers:
        p.add_argument("--work", default=None, help="prediction cache folder for resume (default: runs/eval/work)")
        p.add_argument("--workers", type=int, default=None, help="local processes, or Ray CPUs (default: the config's, 1)")
        p.add_argument("--executor", choices=("local", "ray"), default=None, help="local pool (default) or a Ray cluster")
        p.add_argument("--address", default=None, help="Ray cluster address (auto or HOST:PORT); none: a local Ray instance")


def register(subparsers) -> None:
    pr = subparsers.add_parser("prepare", help="regenerate (synthetic) or check (real) a split and verify it against its pin")
    pr.add_argument("split", metavar="SPLIT", help="split name, e.g. synth-cape-v1-mini (omnifit eval list shows all)")
    pr.add_argument("--root", default=None, help="output / data folder (default: $OMNIFIT_DATA/eval, $OMNIFIT_DATA/4d-dress "
                                                 "or $OMNIFIT_DATA/cape)")
    pr.add_argument("--workers", type=int, default=None, help="generation processes (default: up to 2)")
    pr.add_argument("--config", default=None, help=f"eval config YAML (its splits: block; default: {DEFAULT_CONFIG} when present)")
    _real_options(pr)
    pr.set_defaults(func=_prepare)

    ru = subparsers.add_parser("run", help="run a method on a split, score it and record it in the leaderboard")
    ru.add_argument("--method", required=True, help="oracle-landmarks, mean-body, scan-icp, omnifit-compact[+scale|+adapter|+multiview|+refine]")
    ru.add_argument("--split", required=True, help="split name")
    ru.add_argument("--alignment", choices=ALIGNMENTS, default=None, help="none (default), root, procrustes")
    ru.add_argument("--option", type=_option, action="append", default=[], metavar="KEY=VALUE",
                    help="method option over the config's (YAML value), e.g. --option steps=[10,20,20,10]")
    ru.add_argument("--limit", type=int, default=None, help="only the first N >= 1 samples (a smoke run: recorded as a "
                                                             "subset row beside the full one, never replacing it)")
    ru.add_argument("--no-plausibility", action="store_true", help="skip the outside-clothing share")
    _common(ru)
    ru.set_defaults(func=_run)

    su = subparsers.add_parser("submit", help="validate and score a folder of external predictions (<id>.npz each)")
    su.add_argument("pred_dir", metavar="PRED_DIR", help="one <sample id>.npz per sample: vertices [V,3] (+ joints) or SMPL-X params, metres")
    su.add_argument("--split", required=True, help="split name")
    su.add_argument("--name", required=True, help="the submission's name in the leaderboard (external:NAME)")
    su.add_argument("--alignment", choices=ALIGNMENTS, default=None, help="none (default), root, procrustes")
    _common(su)
    su.set_defaults(func=_submit)

    rp = subparsers.add_parser("report", help="Markdown, self-contained HTML and JSON reports of the leaderboard")
    rp.add_argument("--out", required=True, help="output folder (report.md, report.html, report.json)")
    rp.add_argument("--split", action="append", default=None, help="only these splits (repeatable; default: all)")
    rp.add_argument("--alignment", choices=ALIGNMENTS, default=None, help="which alignment's rows (default: none)")
    rp.add_argument("--work", default=None, help="prediction cache for the qualitative sheets (default: the config's)")
    rp.add_argument("--no-images", action="store_true", help="tables only (no renders, no charts)")
    _common(rp, workers=False)
    rp.set_defaults(func=_report)

    ls = subparsers.add_parser("list", help="the known split names and methods")
    ls.set_defaults(func=_list)


def register_leaderboard(subparsers) -> None:
    sh = subparsers.add_parser("show", help="the leaderboard's runs as a table")
    sh.add_argument("--split", default=None, help="only this split")
    sh.add_argument("--alignment", choices=ALIGNMENTS, default=None, help="only this alignment (default: all)")
    sh.add_argument("--db", default=None, help="leaderboard SQLite file (default: runs/eval/leaderboard.sqlite)")
    sh.add_argument("--config", default=None, help="eval config YAML (for its db)")
    sh.set_defaults(func=_show)


def _settings(args) -> dict:
    cfg = load_eval_config(getattr(args, "config", None))
    for k in ("db", "work", "workers", "executor", "address", "alignment"):
        v = getattr(args, k, None)
        if v is not None:
            cfg[k] = v
    return cfg


def _prepare(args) -> int:
    from omnifit_eval.datasets import prepare_split
    from omnifit_eval.datasets.registry import get_spec

    cfg = load_eval_config(getattr(args, "config", None))
    name, root, opts = split_settings(cfg, args.split, vars(args))
    if get_spec(name).source == "synthetic":
        folder = prepare_split(name, root, progress=True, workers=args.workers)
    else:
        folder = prepare_split(name, root, progress=True, **opts)
    print(f"split {name}: ready and verified in {folder}")
    return 0


def _run(args) -> int:
    from omnifit_eval.runner import run_eval

    cfg = _settings(args)
    options = dict(cfg["methods"].get(args.method, {}))
    options.update(dict(args.option))
    name, root, opts = split_settings(cfg, args.split, vars(args))
    res = run_eval(args.method, name, options=options, alignment=cfg["alignment"], root=root,
                   db=cfg["db"], work=cfg["work"], workers=int(cfg["workers"]), executor=cfg["executor"],
                   address=cfg.get("address"), plausibility=bool(cfg["plausibility"]) and not args.no_plausibility,
                   limit=args.limit, split_options=opts)
    if res["status"] == "done":
        print(f"recorded run {res['run_id']} in {cfg['db']}" + (" (a subset run: beside the split's full row, never "
                                                                 "replacing it)" if res.get("scope") == "subset" else ""))
    else:  # what the default configuration lacks: listed last, nothing recorded
        print(f"skipped: {res['method']} on {res['split']} ({res['note']}); nothing recorded in {cfg['db']}")
    return 0


def _submit(args) -> int:
    from omnifit_eval.runner import run_eval

    cfg = _settings(args)
    name, root, opts = split_settings(cfg, args.split, vars(args))
    res = run_eval(f"external:{args.name}", name, options={"folder": args.pred_dir, "label": args.name},
                   alignment=cfg["alignment"], root=root, db=cfg["db"], work=cfg["work"], workers=1,
                   plausibility=bool(cfg["plausibility"]), split_options=opts)
    print(f"recorded submission external:{args.name} as run {res['run_id']} in {cfg['db']}")
    return 0


def _report(args) -> int:
    from omnifit_eval.report import build_report

    cfg = _settings(args)
    splits = None if args.split is None else [_report_split(cfg, args, s) for s in args.split]
    paths = build_report(cfg["db"], args.out, splits=splits, alignment=cfg["alignment"], images=not args.no_images,
                         root=cfg.get("root"), work=cfg["work"], split_settings=lambda s: split_settings(cfg, s, vars(args))[1:])
    for p in paths.values():
        print(f"wrote {p}")
    return 0


def _report_split(cfg: dict, args, split: str) -> str:
    """The split name with its protocol; an unknown name is kept (the report says what the leaderboard holds)."""
    try:
        return split_settings(cfg, split, vars(args))[0]
    except ValueError:
        return split


def _list(args) -> int:
    from omnifit_eval.datasets import SPLITS
    from omnifit_eval.methods import METHOD_NAMES

    print("splits:")
    for name in SPLITS:
        print(f"  {name}")
    print("methods:")
    for name in METHOD_NAMES:
        print(f"  {name}")
    return 0


def _show(args) -> int:
    from omnifit_eval.leaderboard import Leaderboard
    from omnifit_eval.report import leaderboard_table

    cfg = _settings(args)
    if not Path(cfg["db"]).is_file():
        raise FileNotFoundError(f"leaderboard not found: {cfg['db']} (run `omnifit eval run` first, or pass --db)")
    runs = Leaderboard(cfg["db"], create=False).latest(split=args.split, alignment=args.alignment)
    if not runs:
        print(f"{cfg['db']}: no runs" + (f" on split {args.split}" if args.split else ""))
        return 0
    print(leaderboard_table(runs))
    return 0
