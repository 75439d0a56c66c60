"""``omnifit fit landmarks`` and ``omnifit fit scan``.

Both run the same four stages, each announced on its own line: load the input, bring it to
metres and check that it can be one human (``--units``, bounding-box extent, counts), fit with the
chosen method, write the outputs. ``--out`` gets ``params.npz`` (flat SMPL-X keys, float32),
``body.obj`` (``body_000.obj``, ... for several bodies) and ``summary.json`` (method, input,
units, extent, residuals in centimetres, ``warnings`` and ``implausible``). A fit whose residual
is implausible (rms above :data:`~omnifit_model.fitting.plausibility.RMS_LIMIT_M`) is still
written, flagged, and the command exits with 3 so that a script notices.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_model.batch import EXIT_FAILED, write_outputs
from omnifit_model.fitting.plausibility import (
    MIN_LANDMARKS,
    MIN_SCAN_POINTS,
    RMS_LIMIT_M,
    UNIT_SCALE,
    check_count,
    check_extent,
    extent_m,
    residual_summary,
)

__all__ = ["register", "SCAN_METHODS", "EXIT_IMPLAUSIBLE", "EXIT_FAILED"]

EXIT_IMPLAUSIBLE = 3
PAPER_NOTE = ("'paper' is the reference, not a fitter to use: the paper's stated Adam schedule from a zero start, "
              "about 15 cm V2V on our benchmark (against well under 1 cm for 'fast')")


def _common(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", required=True, help="output folder (params.npz, body.obj, summary.json)")
    p.add_argument("--model", default="open", help="body model: 'open' (default), 'smplx' or a model file path")
    p.add_argument("--units", choices=tuple(UNIT_SCALE), default="m",
                   help=f"unit of the {what} coordinates (default m); converted to metres before fitting")
    p.add_argument("--skip-extent-check", action="store_true",
                   help="fit even when the input's extent is not that of one human in the given units")


def register(subparsers) -> None:
    lm = subparsers.add_parser(
        "landmarks", help="fit SMPL-X to 3D landmarks (.ply, .npy or .json)",
        description="Fit SMPL-X to 3D landmark positions. A landmark file must carry its vertex ids "
                    "(JSON field 'ids'), come with --ids, or hold exactly the default landmark set.",
        epilog=f"Method 'fast' is the fitter. {PAPER_NOTE}. Exit codes: 0 fitted, 2 bad input, "
               f"3 fitted but implausible (landmark rms > {RMS_LIMIT_M['landmarks'] * 100:.0f} cm).")
    lm.add_argument("landmarks_file", metavar="LMK",
                    help="landmark positions: .npy [M,3] or [B,M,3], .ply points, or .json "
                         "({'landmarks': [[x,y,z],...], optional 'ids', 'weights'})")
    lm.add_argument("--method", choices=("fast", "paper"), default="fast",
                    help="fast (default): Levenberg-Marquardt; paper: the paper's Adam schedule, a reference only "
                         "(about 15 cm V2V)")
    lm.add_argument("--ids", "--landmarks", dest="ids", default=None, metavar="FILE",
                    help="the landmarks' vertex ids: a landmark set JSON (omnifit body landmarks) or a .npy / .json "
                         "list of ints; default: the ids in the landmark file, else the model's default set")
    _common(lm, "landmark")
    lm.set_defaults(func=_run_landmarks)

    sc = subparsers.add_parser(
        "scan", help="fit SMPL-X to (clothed) scans or point clouds: one file, several, folders or globs",
        description="Fit SMPL-X to a scan mesh or a point cloud. With several files, a folder (walked recursively) or "
                    "a glob, every scan is fitted in batches into its own folder under --out (named after its path "
                    "relative to the folder or the glob's fixed part), with fits.csv and fits.json listing them all; a "
                    "rerun skips the scans already done under the same options.",
        epilog=f"Exit codes: 0 fitted, 2 bad input (a single scan) or bad options, 3 fitted but implausible (rms > "
               f"{RMS_LIMIT_M['scan'] * 100:.0f} cm, or not a human: a warning names the measure) for a scan, {EXIT_FAILED} some of several scans failed (their "
               "rows in fits.csv say why; the others are fitted), 130 Ctrl-C, 143 SIGTERM (rerun to resume).")
    sc.add_argument("scan_files", metavar="SCAN", nargs="+",
                    help="scan meshes or point clouds (.ply, .obj, .glb, .gltf, .off, .stl, .npz, .npy, .pkl), folders "
                         "of them or globs (quote them: 'scans/**/*.ply')")
    sc.add_argument("--batch-size", type=int, default=16, metavar="N",
                    help="clouds per network and fitter batch when fitting several scans (default 16)")
    sc.add_argument("--review", action="store_true",
                    help="with several scans: also write OUT/review.html and the contact sheet OUT/review.png, worst "
                         "fits first (as `omnifit fit review OUT`)")
    sc.add_argument("--method", choices=tuple(SCAN_METHODS), default=None,
                    help="omnifit (default): the landmark network, then the fast fit with its confidences; icp: the "
                         "optimisation baseline (Chamfer, coarse to fine)")
    sc.add_argument("--checkpoint", default="default", metavar="PATH",
                    help="landmark network for --method omnifit: a .safetensors file (omnifit train export) or a shipped "
                         "name (default: compact-v2)")
    sc.add_argument("--up", default="auto", metavar="auto|X,Y,Z",
                    help="world up axis if known, e.g. '0,1,0' or '0,0,1'; default auto: found per scan (the principal "
                         "axes propose, the network and the fit to the cloud choose; omnifit_model.upright)")
    sc.add_argument("--scale", default="metric", metavar="predict|metric|FACTOR",
                    help="size of the input: metric (default: metres after --units), predict (the shipped scale "
                         "predictor scale-v2 estimates the metric size: for clouds of unknown size or units, e.g. "
                         "normalised or generated ones) or FACTOR > 0 (input x FACTOR is metres, after --units); "
                         "the outputs are metric")
    sc.add_argument("--scale-checkpoint", default="default", metavar="PATH",
                    help="scale predictor for --scale predict: a .safetensors file or a shipped name (default: scale-v2; scale-v1 kept)")
    sc.add_argument("--image", dest="images", action="append", default=[], metavar="PNG",
                    help="an RGB view of the scan for the image adapter (repeatable: K views, e.g. --image front.png "
                         "--image side.png); implies --method omnifit")
    sc.add_argument("--camera", dest="cameras", action="append", default=[], metavar="JSON",
                    help="the camera of each --image, in order (orthographic or pinhole JSON, scan frame and units); "
                         "without any: one image taken as the front orthographic render (camera on +Z framing the scan, Y up)")
    sc.add_argument("--adapter", default="default", metavar="PATH",
                    help="image adapter for --image: a .safetensors file (omnifit train adapter) or a shipped name "
                         "(default: adapter-v3, on compact-v2); it must belong to --checkpoint")
    sc.add_argument("--yaw-retry", choices=("auto", "off", "always"), default=None,
                    help="with --method omnifit: predict again at further yaw turns (omnifit_model.yaw_retry) and keep the "
                         "fit closest to the cloud, for a cloud the network is unsure of (auto, the default), always, or never (off)")
    sc.add_argument("--refine", choices=("off", "cloud"), default=None,
                    help="with --method omnifit: refine the landmark fit against the cloud itself, landmarks and surface "
                         "together, with a gate for loose clothing seen from one side (omnifit_model.fitting.refine; about 40 ms per "
                         "scan); default cloud (off: the landmark fit alone)")
    sc.add_argument("--points", type=int, default=20000,
                    help="points sampled from a mesh surface (area-uniform, seed 0) or kept of a cloud (default 20000)")
    _common(sc, "scan")
    sc.set_defaults(func=_run_scan)

    rv = subparsers.add_parser(
        "review", help="the review page of a folder of fits (review.html and a contact sheet), worst first",
        description="Write OUT/review.html (self-contained, opens offline) and OUT/review.png for the fits that "
                    "`omnifit fit scan FOLDER --out OUT` wrote: each scan's cloud over its fitted body from the front "
                    "and the side, coloured by its distance to the body, with its summary row; failed scans first, "
                    "then the fits by their mean rank over residual, far-point share and landmark spread.",
        epilog="Exit codes: 0 written, 2 not a folder of fits.")
    rv.add_argument("out", metavar="OUT", help="the --out folder of a `fit scan` run over several scans (holds fits.json)")
    rv.add_argument("--limit", type=int, default=None, metavar="N",
                    help="draw views for the worst N fits only (every scan keeps its row); default: all")
    rv.add_argument("--sheet", type=int, default=24, metavar="N", help="fits on the contact sheet (default 24)")
    rv.set_defaults(func=_run_review)


# ----------------------------------------------------------------------------- writing


def _say(text: str) -> None:
    print(text, flush=True)


def _warn(text: str) -> None:
    print(f"omnifit: warning: {text}", file=sys.stderr, flush=True)


def _finish(args, kind: str, res, model, summary: dict[str, Any], weights=None, stage: str = "4/4") -> int:
    """Residual check, outputs and summary.json; returns the exit code."""
    from omnifit_data.body.fileio import write_json

    residuals, warning = residual_summary(res, kind, weights)
    warnings = list(summary.pop("warnings", [])) + ([warning] if warning else [])
    _say(f"[{stage}] writing {args.out}")
    written = write_outputs(args.out, res, model.faces)
    summary.update({
        "method": args.method,
        "bodies": res.batch_size,
        "iterations": res.iterations,
        "seconds": round(res.wall_time, 3),
        **residuals,
        "warnings": warnings,
        "outputs": [p.name for p in written] + ["summary.json"],
    })
    written.append(write_json(Path(args.out) / "summary.json", summary))
    _say(f"fit {kind} ({args.method}): {res.batch_size} body(ies), {res.iterations} iterations, {res.wall_time:.2f} s")
    rc = residuals["residual_cm"]
    _say(f"  residual [cm]: rms {rc['rms']:.4f}  mean {rc['mean']:.4f}  median {rc['median']:.4f}  max {rc['max']:.4f}")
    for w in warnings:
        _warn(w)
    _say("wrote " + ", ".join(str(p) for p in written))
    return EXIT_IMPLAUSIBLE if residuals["implausible"] else 0


# ----------------------------------------------------------------------------- landmarks


def _run_landmarks(args: argparse.Namespace) -> int:
    from omnifit_data.paths import output_folder
    from omnifit_model.landmarkfiles import read_ids, read_landmarks

    output_folder(args.out)
    src = str(args.landmarks_file)
    _say(f"[1/4] loading {src}")
    lm, weights, file_ids = read_landmarks(args.landmarks_file)
    lm = lm * UNIT_SCALE[args.units]
    B, M = lm.shape[:2]
    check_count(M, MIN_LANDMARKS, src, "landmarks")
    diag = extent_m(lm) if args.skip_extent_check else check_extent(lm, src, args.units, "landmarks")

    import torch

    from omnifit_data.body.registry import load_model
    from omnifit_model.fitting.api import fit_to_landmarks

    model = load_model(args.model)
    if args.ids:
        ids, ids_from = read_ids(args.ids, model), f"--ids {args.ids}"
    elif file_ids is not None:
        ids, ids_from = file_ids, f"{src} field 'ids'"
    else:
        ids, ids_from = None, "the default landmark set"
        default = model.landmarks()
        if default.count != M:
            raise ValueError(f"{src}: {M} landmarks, but the default landmark set has {default.count}; a file of another "
                             f"count must carry its vertex ids (JSON field 'ids') or come with --ids FILE "
                             f"(e.g. from `omnifit body landmarks --count {M}`)")
        ids = np.asarray(default.indices, dtype=np.int64)
    if len(ids) != M:
        raise ValueError(f"{src}: {M} landmarks, but {ids_from} has {len(ids)} ids; the counts must match")
    _say(f"[2/4] {B} body(ies) x {M} landmarks, extent {diag:.3f} m ({args.units} -> m), ids from {ids_from}")
    warnings = []
    if args.method == "paper":
        warnings.append(PAPER_NOTE)
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1]
        warnings.append(f"{ids_from}: {len(dup)} vertex id(s) appear more than once ({', '.join(map(str, dup[:5]))}"
                        f"{', ...' if len(dup) > 5 else ''}): those landmarks count several times in the fit")
        _warn(warnings[-1])
    _say(f"[3/4] fitting ({args.method})")
    with torch.no_grad():
        res = fit_to_landmarks(model, lm, ids, weights=weights, method=args.method)
    summary = {"input": src, "kind": "landmarks", "units": args.units, "extent_m": round(diag, 4),
               "landmarks": M, "ids_from": ids_from, "model": args.model, "warnings": warnings}
    return _finish(args, "landmarks", res, model, summary, weights)


# ----------------------------------------------------------------------------- scan


#: scan fitting methods: the landmark network and the optimisation baseline (omnifit_model.fitting.icp)
SCAN_METHODS = ("omnifit", "icp")


#: The default of ``fit scan``: the shipped landmark network, which beats the optimisation baseline on both
#: pinned synthetic splits (docs/model_card.md); ``--method icp`` selects the baseline.
DEFAULT_SCAN_METHOD = "omnifit"


def default_scan_method() -> str:
    """The method ``fit scan`` uses without ``--method`` or ``--checkpoint``."""
    return DEFAULT_SCAN_METHOD


def _parse_up(text: str | None) -> list[float] | str:
    if not text or text == "auto":
        return "auto"
    try:
        up = [float(v) for v in text.split(",")]
    except ValueError as e:
        raise ValueError(f"--up must be three comma-separated numbers, got {text!r}") from e
    if len(up) != 3 or not np.all(np.isfinite(up)) or not any(up):
        raise ValueError(f"--up must be three comma-separated numbers, not all zero, got {text!r}")
    return up


def _run_scan(args: argparse.Namespace) -> int:
    """One scan as before (``--out`` gets its files); several, a folder or a glob: the batch (:func:`_run_batch`)."""
    from omnifit_data.paths import output_folder
    from omnifit_model.batch import find_scans
    from omnifit_model.infer import parse_scale

    output_folder(args.out)
    parse_scale(args.scale, "--scale")  # a bad value fails before anything is read
    if args.method is None:
        args.method = "omnifit" if args.checkpoint != "default" or args.images else default_scan_method()
    if args.images and args.method != "omnifit":
        raise ValueError(f"--image needs --method omnifit (the image adapter), not --method {args.method}")
    if args.yaw_retry is not None and args.method != "omnifit":
        raise ValueError(f"--yaw-retry needs --method omnifit (the landmark network), not --method {args.method}")
    if args.refine is not None and args.method != "omnifit":
        raise ValueError(f"--refine needs --method omnifit (the landmark network), not --method {args.method}")
    up = _parse_up(args.up)
    if args.points < MIN_SCAN_POINTS:
        raise ValueError(f"--points must be >= {MIN_SCAN_POINTS}, got {args.points}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    single = len(args.scan_files) == 1 and not Path(args.scan_files[0]).is_dir() and not (set("*?[") & set(args.scan_files[0]))
    if args.cameras and not args.images:
        raise ValueError(f"--camera given {len(args.cameras)} time(s) without --image")
    if args.review and single:
        raise ValueError("--review goes with several scans (files, a folder or a glob): it pages through fits.json")
    if args.images and not single:
        raise ValueError("--image goes with a single scan file (its views), not with several scans")
    inputs = find_scans(args.scan_files)
    options = _batch_options(args, up)
    if args.images:
        return _run_scan_views(args, inputs[0], options)
    if single:
        return _run_single(args, inputs[0], options)
    return _run_batch(args, inputs, options)


def _batch_options(args, up):
    from omnifit_model.batch import BatchOptions

    return BatchOptions(method=args.method, checkpoint=args.checkpoint, model=args.model, units=args.units,
                        up=up if isinstance(up, str) else tuple(up), scale=args.scale, scale_checkpoint=args.scale_checkpoint,
                        yaw_retry=args.yaw_retry or "auto", points=args.points, skip_extent_check=args.skip_extent_check,
                        refine=args.refine or ("cloud" if args.method == "omnifit" else "off"))


def _stage_logger(t0: float) -> Callable[[str], None]:
    def on_stage(text: str) -> None:
        _say(f"  {text} ({time.perf_counter() - t0:.1f} s)")

    return on_stage


def _run_single(args, inp, options) -> int:
    """``fit scan FILE``: the batch's steps on one file, its outputs in ``--out`` itself."""
    from omnifit_model.batch import fit_files, prepare, write_scan

    t0 = time.perf_counter()
    _say(f"[1/4] loading {inp.path}")
    scan = prepare(inp, options)
    how = f"{options.units} -> m" + ("" if options.scale == "metric" else f", --scale {args.scale}")
    _say(f"[2/4] {len(scan.points)} points ({'sampled from the cleaned mesh' if scan.points_from == 'mesh' else 'of the cloud'}), "
         f"extent {scan.extent_m:.3f} m ({how})")
    _say(f"[3/4] fitting ({options.method})")
    log = _stage_logger(t0)
    pipe, model = _fit_engine(options, log)
    if pipe is not None and pipe.bridge is not None:
        q = pipe.bridge.summary()
        log(f"body model {pipe.body_model.source}: the network's landmarks carried over the bridge from the open model "
            f"({'cached' if pipe.bridge.cached else 'computed once, now cached'}; registration: surface p95 "
            f"{q['surface_p95_cm']:.2f} cm, joints rms {q['joint_rms_cm']:.2f} cm)")
    item = next(fit_files([dataclasses.replace(scan, input=dataclasses.replace(inp, name=""))], options, pipeline=pipe,
                          model=model, batch_size=1))
    if item.error:
        raise ValueError(item.error)
    s = item.summary
    if s.get("yaw_retry", {}).get("retried"):
        log(f"yaw retries: kept the {s['yaw_retry']['kept_yaw_deg']:.0f} degree turn (the fitted body "
            f"{s['yaw_retry']['cloud_distance_cm']:.1f} cm from the cloud on average)")
    if options.refine != "off":
        log(f"refined against the cloud ({s['refine']['seconds']:.1f} s)")
    _say(f"[4/4] writing {args.out}")
    written = write_scan(args.out, item, (pipe.body_model if pipe is not None else model).faces, options.digest())
    return _report_scan(s, item.fit, [Path(args.out) / n for n in s["outputs"]] or [written])


def _report_scan(summary: dict, fit, written: list[Path]) -> int:
    res = summary["residual_cm"]
    _say(f"fit scan ({summary['method']}): {fit.batch_size} body(ies), {fit.iterations} iterations, {fit.wall_time:.2f} s")
    _say(f"  residual [cm]: rms {res['rms']:.4f}  mean {res['mean']:.4f}  median {res['median']:.4f}  max {res['max']:.4f}")
    for w in summary["warnings"]:
        _warn(w)
    _say("wrote " + ", ".join(str(p) for p in written))
    return EXIT_IMPLAUSIBLE if summary["implausible"] else 0


def _fit_engine(options, log):
    """(the pipeline or None, the body model or None) that :func:`omnifit_model.batch.fit_files` runs with."""
    if options.method == "icp":
        from omnifit_data.body.registry import load_model

        return None, load_model(options.model)
    from omnifit_data.body.registry import load_model
    from omnifit_model.infer import OmniFitPipeline

    log(f"landmark network: {options.checkpoint}")
    return OmniFitPipeline.from_options(options, load_model(options.model), log=log), None


def _run_batch(args, inputs, options) -> int:
    """Several scans: batched, resumable, one folder each under ``--out``, ``fits.csv`` / ``fits.json`` beside them."""
    from omnifit_data.progress import progress
    from omnifit_model.batch import (
        completed_row,
        fit_files,
        remove_temporaries,
        row_of,
        write_scan,
        write_tables,
    )

    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out)
    digest = options.digest()
    header = {"schema": 1, "command": "omnifit fit scan", "options": dataclasses.asdict(options), "options_hash": digest}
    rows: dict[int, dict] = {}
    for k, inp in enumerate(inputs):
        r = completed_row(out, inp, digest)
        if r is not None:
            rows[k] = r
    index = {inp: k for k, inp in enumerate(inputs)}
    _say(f"fit scan: {len(inputs)} scans -> {out}" + (f" ({len(rows)} already fitted under the same options: reused)"
                                                       if rows else ""))
    log = _stage_logger(t0)
    timings: dict[str, float] = {}
    todo = [inp for k, inp in enumerate(inputs) if k not in rows]
    pipe = model = None
    if todo:
        pipe, model = _fit_engine(options, log)
    faces = (pipe.body_model if pipe is not None else model).faces if todo else None

    def table() -> None:
        write_tables(out, [rows[k] for k in sorted(rows)], header)

    written = 0
    try:
        fits = fit_files(todo, options, pipeline=pipe, model=model, batch_size=args.batch_size, log=log, timings=timings)
        with progress(len(inputs), completed=len(rows), label=f"fit scan -> {out}", unit="scans") as advance, \
                contextlib.closing(fits):
            for item in fits:
                k = index[item.input]
                if item.error:
                    rows[k] = row_of(item.input, {"options_hash": digest}, None, item.error, item.seconds)
                    _warn(item.error)
                else:
                    write_scan(out / item.input.name, item, faces, digest)
                    rows[k] = row_of(item.input, item.summary, item.review, "", item.seconds)
                written += 1
                advance(1)
                if written % args.batch_size == 0:
                    table()
    except KeyboardInterrupt:
        table()
        print(f"omnifit: stopped after {len(rows)} of {len(inputs)} scans (every written file is complete); run the "
              "same command again to fit the rest", file=sys.stderr, flush=True)
        raise
    table()
    failed = [r for r in rows.values() if r["status"] == "failed"]
    implausible = [r for r in rows.values() if r["implausible"]]
    reused = sum(bool(r["reused"]) for r in rows.values())
    wall = time.perf_counter() - t0
    _say(f"fitted {len(rows) - len(failed)} of {len(inputs)} scans ({reused} reused), {len(failed)} failed, "
         f"{len(implausible)} implausible, {wall:.1f} s; stages [s]: " +
         ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    _say(f"wrote {out / 'fits.csv'}, {out / 'fits.json'}")
    if args.review:
        _review(out, None, 24)
    if failed:
        return EXIT_FAILED
    return EXIT_IMPLAUSIBLE if implausible else 0


def _review(out: Path, limit: int | None, sheet: int) -> None:
    from omnifit_model.review import build_review

    res = build_review(out, sheet_count=sheet, limit=limit, log=_say)
    _say(f"wrote {res['html']} and {res['png']} (contact sheet: the worst {len(res['sheet'])} fits; "
         f"{res['seconds']:.1f} s)")


def _run_review(args: argparse.Namespace) -> int:
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit must be >= 1, got {args.limit}")
    if args.sheet < 1:
        raise ValueError(f"--sheet must be >= 1, got {args.sheet}")
    _review(Path(args.out), args.limit, args.sheet)
    return 0


def _run_scan_views(args: argparse.Namespace, inp, options) -> int:
    """``fit scan FILE --image ...``: one scan with its views, through the image adapter."""
    from omnifit_data.body.registry import load_model
    from omnifit_model.batch import pipeline_fit, prepare, write_scan
    from omnifit_model.infer import OmniFitPipeline
    from omnifit_model.viewfiles import fit_view

    t0 = time.perf_counter()
    _say(f"[1/4] loading {inp.path}")
    scan = prepare(inp, options)
    _say(f"[2/4] {len(scan.points)} points ({'sampled from the cleaned mesh' if scan.points_from == 'mesh' else 'of the cloud'}), "
         f"extent {scan.extent_m:.3f} m ({options.units} -> m)")
    from omnifit_model.viewfiles import scan_views

    images, cameras = scan_views(args.images, args.cameras or [], scan.points, options.up, UNIT_SCALE[options.units])
    _say(f"[3/4] fitting ({options.method})")
    log = _stage_logger(t0)
    log(f"landmark network: {options.checkpoint}, image adapter: {args.adapter} ({len(images)} view(s))")
    pipe = OmniFitPipeline.from_checkpoint(options.checkpoint, load_model(options.model), adapter=args.adapter,
                                           scale=options.scale, scale_checkpoint=options.scale_checkpoint,
                                           yaw_retry=options.yaw_retry, refine=options.refine, log=log)
    size = pipe.adapter.config.image_size  # images of another size: cropped to a square and resized, the camera following
    fitted = [fit_view(img, cam, size) for img, cam in zip(images, cameras)]
    images, cameras = [f[0] for f in fitted], [f[1] for f in fitted]
    notes = [f"image {k}: {f[2]}" for k, f in enumerate(fitted) if f[2]]
    for n in notes:
        log(n)
    t1 = time.perf_counter()
    res = pipe(scan.points, up=options.up, images=images, cameras=cameras)
    report: dict[str, Any] = {"images": {"files": list(args.images), "cameras": list(args.cameras) or ["default front camera"],
                                         "adapter": args.adapter}}
    if notes:
        report["images_resized"] = notes
    item = pipeline_fit(dataclasses.replace(scan, input=dataclasses.replace(inp, name="")), res, 0, options, pipe,
                        time.perf_counter() - t1, report)
    _say(f"[4/4] writing {args.out}")
    write_scan(args.out, item, pipe.body_model.faces, options.digest())
    return _report_scan(item.summary, item.fit, [Path(args.out) / n for n in item.summary["outputs"]])
