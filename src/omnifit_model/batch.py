"""Fitting many scans: files, folders and globs in one run, in batches, resumable.

``omnifit fit scan A.ply B.obj scans/ 'more/**/*.npz' --out OUT`` and :func:`fit_files` (Python) run the same
steps as one ``fit scan`` per file, with the start-up paid once and the network and fitter run on batches:

1. **Find** the inputs (:func:`find_scans`): a file as named, a folder walked recursively for the suffixes the scan
   reader takes (:data:`omnifit_data.scanprep.SCAN_SUFFIXES`), a glob (``**`` recursive). Each scan's output folder is
   its path relative to the folder or the glob's fixed prefix, without the suffix (``scans/a/b.ply`` ->
   ``OUT/a/b/``; two inputs that would share a folder keep their suffix: ``b_ply``, ``b_obj``).
2. **Load** in a background thread, one batch ahead of the fit (:func:`prepare`): the file's sha256, then
   :func:`omnifit_data.scanprep.prepare_scan` (area-uniform points, seed 0, as the single-file command) and the
   unit, extent and count checks. A file that fails any of them becomes a row with its error; the run goes on.
3. **Fit** batches of ``batch_size`` clouds with :class:`~omnifit_model.infer.OmniFitPipeline` (or, for
   ``method="icp"``, the baseline, one cloud at a time). Every cloud's points, subset, yaw retries and fit
   depend on that cloud alone, so a scan's result is the same in any batch and any order (to the fitter's
   tolerance; tested); clouds with fewer points than the network's input are batched only with clouds of their
   own count.
4. **Write** per scan ``params.npz``, ``body.obj``, ``review.npz`` (a seeded subset of the fitted cloud and each
   point's distance to the body, for the review page) and, last, ``summary.json`` (the single-file command's,
   plus ``input_sha256`` and ``options_hash``), each atomically. ``OUT/fits.json`` and ``OUT/fits.csv`` (one row
   per scan, :data:`ROW_FIELDS`) are rewritten after every batch.

A rerun of the same command skips every scan whose ``summary.json`` records the input's sha256 and the same
:meth:`BatchOptions.digest` and whose outputs are all there (``reused`` in its row). A run stopped by Ctrl-C,
SIGTERM or SIGKILL leaves only whole files; the next run finishes the rest.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import glob
import hashlib
import io
import json
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_model.fitting.plausibility import (
    MIN_SCAN_POINTS,
    UNIT_SCALE,
    check_count,
    check_extent,
    extent_m,
    metric_size_warning,
    residual_summary,
    rms_m,
)

__all__ = ["BatchOptions", "ScanInput", "PreparedScan", "ScanFit", "ROW_FIELDS", "FAR_M", "REVIEW_POINTS",
           "find_scans", "prepare", "fit_files", "scan_summary", "row_of", "write_scan", "write_tables",
           "completed_row", "pipeline_fit", "remove_temporaries", "write_outputs", "review_arrays", "EXIT_FAILED"]

#: exit code of a batch in which some inputs failed (unreadable, wrong units, too few points): their rows say why
EXIT_FAILED = 4
#: a cloud point farther than this from the fitted body counts as unexplained (``cloud_far_share``), metres
FAR_M = 0.05
#: cloud points kept in ``review.npz``
REVIEW_POINTS = 2048
#: the columns of ``fits.csv`` and the keys of each ``fits.json`` row
ROW_FIELDS = ("input", "output", "status", "error", "units", "extent_m", "points", "points_from", "spread_median_cm",
              "residual_rms_cm", "residual_median_cm", "cloud_far_share", "cloud_distance_median_cm", "retried",
              "refined", "implausible", "not_human", "up", "warnings", "seconds", "input_sha256", "options_hash", "reused")
_OUTPUTS = ("params.npz", "body.obj", "review.npz", "summary.json")


@dataclasses.dataclass(frozen=True)
class BatchOptions:
    """What every scan of a run is fitted with (the single-file ``fit scan`` options of the same names).

    Attributes:
        method: ``"omnifit"`` (the landmark network) or ``"icp"`` (the baseline).
        checkpoint, scale_checkpoint: the landmark network and scale predictor (shipped names or paths).
        model: the body model (``"open"``, ``"smplx"`` or a file).
        units: the inputs' units (``m``, ``cm``, ``mm``).
        up: the world's up axis (3 floats), ``"auto"`` (found per scan from its principal axes and the fit,
            :mod:`omnifit_model.upright`: any upright convention) or None (+Y).
        scale: ``"metric"``, ``"predict"`` or a factor (see :func:`omnifit_model.settings.parse_scale`).
        yaw_retry, refine: the pipeline's modes.
        points: points sampled from a mesh (area-uniform, seed 0) or kept of a cloud.
        skip_extent_check: fit inputs whose extent is not one human's.
    """

    method: str = "omnifit"
    checkpoint: str = "default"
    model: str = "open"
    units: str = "m"
    up: tuple[float, float, float] | str | None = "auto"
    scale: str | float = "metric"
    scale_checkpoint: str = "default"
    yaw_retry: str = "auto"
    refine: str = "cloud"
    points: int = 20000
    skip_extent_check: bool = False

    def __post_init__(self) -> None:
        from omnifit_model.settings import parse_scale

        if self.method not in ("omnifit", "icp"):
            raise ValueError(f"method must be 'omnifit' or 'icp', got {self.method!r}")
        if self.units not in UNIT_SCALE:
            raise ValueError(f"units must be one of {list(UNIT_SCALE)}, got {self.units!r}")
        if isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < MIN_SCAN_POINTS:
            raise ValueError(f"points must be an integer >= {MIN_SCAN_POINTS}, got {self.points!r}")
        object.__setattr__(self, "scale", parse_scale(self.scale, "scale"))
        if isinstance(self.up, str):
            if self.up != "auto":
                raise ValueError(f"up must be 'auto', None or 3 numbers, got {self.up!r}")
        elif self.up is not None:
            object.__setattr__(self, "up", tuple(float(v) for v in self.up))

    def digest(self) -> str:
        """sha256 of everything that decides a scan's outputs: these options, the content of the checkpoint and
        body-model files they name, and the package version. A rerun reuses a scan's outputs only under the same."""
        from importlib.metadata import PackageNotFoundError, version

        from omnifit_data.body.fileio import sha256_file
        from omnifit_data.body.registry import resolve_model_path
        from omnifit_model.settings import checkpoint_path, scale_checkpoint_path

        d: dict[str, Any] = dataclasses.asdict(self)
        files = {}
        if self.method == "omnifit":
            files["checkpoint"] = checkpoint_path(self.checkpoint)
            if self.scale == "predict":
                files["scale_checkpoint"] = scale_checkpoint_path(self.scale_checkpoint)
        model_path = resolve_model_path(self.model)
        if model_path is not None:
            files["model"] = Path(model_path)
        d["files"] = {k: sha256_file(p) for k, p in sorted(files.items())}
        try:
            d["omnifit"] = version("omnifit")
        except PackageNotFoundError:  # pragma: no cover - an uninstalled source tree
            d["omnifit"] = "source"
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class ScanInput:
    """One input file and its output folder ``name`` (relative to the run's ``--out``; ``""``: ``--out`` itself)."""

    path: Path
    name: str


@dataclasses.dataclass
class PreparedScan:
    """A loaded, checked scan, ready to fit.

    Attributes:
        input: the file.
        points: [N,3] float64, metres (after ``units``; before a ``scale`` factor).
        points_from: ``"mesh"`` (sampled from the cleaned mesh) or ``"cloud"``.
        preparation: :attr:`omnifit_data.scanprep.ScanCloud.report`.
        extent_m: the bounding-box diagonal, metres (after a fixed scale factor).
        sha256: of the input file.
        warnings: what the checks found but let through.
        seconds: spent loading and checking.
    """

    input: ScanInput
    points: np.ndarray
    points_from: str
    preparation: dict
    extent_m: float
    sha256: str
    warnings: list[str]
    seconds: float


@dataclasses.dataclass
class ScanFit:
    """The outcome for one input: a fit, or the error that stopped it.

    Attributes:
        input: the file.
        error: one line (``""`` when fitted).
        scan: the prepared scan (None when loading failed).
        fit: this scan's :class:`~omnifit_model.fitting.FitResult` (batch of one), None when failed.
        summary: the scan's ``summary.json`` content (empty when failed).
        review: ``{"points": [K,3] float32 m, "distance": [K] float32 m}``: a seeded subset of the fitted cloud
            (the body's frame) and each point's distance to the body's surface.
        seconds: this scan's share of the batch's time plus its loading.
    """

    input: ScanInput
    error: str = ""
    scan: PreparedScan | None = None
    fit: Any = None
    summary: dict = dataclasses.field(default_factory=dict)
    review: dict | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.error


# ----------------------------------------------------------------------------- finding the inputs

_GLOB_CHARS = set("*?[")


def find_scans(specs: Iterable[str | Path]) -> list[ScanInput]:
    """The scan files that ``specs`` name (files, folders, globs), in order, each once, with output folder names.

    A file is taken as named whatever its suffix (a wrong one gives its row an error); a folder and a glob
    contribute the files with a known suffix. A spec that names nothing raises ``ValueError``."""
    from omnifit_data.scanprep import SCAN_SUFFIXES

    found: list[tuple[Path, str]] = []  # (file, relative name with suffix)
    seen: set[Path] = set()
    for spec in specs:
        s = str(spec)
        p = Path(s)
        if p.is_dir():
            root, files = p, sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in SCAN_SUFFIXES)
            if not files:
                raise ValueError(f"{p}: no scan files in this folder (looked for {', '.join(SCAN_SUFFIXES)}, recursively)")
        elif _GLOB_CHARS & set(s):
            parts = p.parts
            fixed = next((i for i, part in enumerate(parts) if _GLOB_CHARS & set(part)), len(parts))
            root = Path(*parts[:fixed]) if fixed else Path(".")
            files = sorted(Path(f) for f in glob.glob(s, recursive=True)
                           if Path(f).is_file() and Path(f).suffix.lower() in SCAN_SUFFIXES)
            if not files:
                raise ValueError(f"{s}: the pattern matches no scan files")
        else:
            root, files = p.parent, [p]
        for f in files:
            key = f.resolve() if f.exists() else f.absolute()
            if key in seen:
                continue
            seen.add(key)
            found.append((f, f.relative_to(root).as_posix() if f.is_relative_to(root) else f.name))
    stems = [rel.rsplit(".", 1)[0] if "." in Path(rel).name else rel for _, rel in found]
    clash = {s for s in stems if stems.count(s) > 1}
    names, used = [], set()
    for (_, rel), stem in zip(found, stems):
        name = rel.replace(".", "_") if stem in clash else stem
        base, k = name, 2
        while name in used:
            name, k = f"{base}-{k}", k + 1
        used.add(name)
        names.append(name)
    return [ScanInput(f, n) for (f, _), n in zip(found, names)]


# ----------------------------------------------------------------------------- loading


def prepare(inp: ScanInput, options: BatchOptions) -> PreparedScan:
    """Load and check one scan as ``fit scan`` does (raises ``ValueError``/``OSError`` naming the file and field)."""
    from omnifit_data.body.fileio import sha256_file
    from omnifit_data.scanprep import prepare_scan

    t0 = time.perf_counter()
    src = str(inp.path)
    digest = sha256_file(inp.path) if inp.path.is_file() else None
    scan = prepare_scan(inp.path, num_points=options.points, seed=0, units=options.units, sampling="area")
    pts = scan.points.astype(np.float64)
    check_count(len(pts), MIN_SCAN_POINTS, src, "points")
    warnings: list[str] = []
    mode = options.scale
    if mode == "predict" or options.skip_extent_check:
        diag = extent_m(pts if mode in ("predict", "metric") else pts * float(mode))
    else:
        factor = 1.0 if mode == "metric" else float(mode)
        diag = check_extent(pts * factor, src, options.units, "scan's points",
                            hint="; if its size is unknown, `--scale predict`")
    if mode != "predict":
        factor = 1.0 if mode == "metric" else float(mode)
        w = metric_size_warning(pts * factor, src if mode == "metric" else f"{src} (x {factor:.4g} by --scale {mode})")
        warnings += [w] if w else []
    return PreparedScan(inp, pts, "mesh" if scan.mesh is not None else "cloud", scan.report, diag, digest or "",
                        warnings, time.perf_counter() - t0)


def _prepare_or_error(inp: ScanInput, options: BatchOptions) -> PreparedScan | ScanFit:
    from omnifit_data.errors import EXPECTED, describe

    t0 = time.perf_counter()
    try:
        return prepare(inp, options)
    except EXPECTED as e:
        return ScanFit(inp, error=describe(e), seconds=time.perf_counter() - t0)
    except Exception as e:  # a reader library's own failure on a broken file: that file's row, not the whole run
        return ScanFit(inp, error=f"{inp.path}: cannot read ({type(e).__name__}: {' '.join(str(e).split())})",
                       seconds=time.perf_counter() - t0)


def _loaded(inputs: list[ScanInput | PreparedScan], options: BatchOptions, ahead: int) -> Iterator[PreparedScan | ScanFit]:
    """``_prepare_or_error`` of each input (a prepared scan as it is), in order, computed by a background thread up
    to ``ahead`` items early."""
    q: queue.Queue = queue.Queue(maxsize=max(1, ahead))
    stop = threading.Event()
    done = object()

    def work() -> None:
        try:
            for inp in inputs:
                item = inp if isinstance(inp, PreparedScan) else _prepare_or_error(inp, options)
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as e:  # pragma: no cover - handed to the consumer
            q.put(e)
        q.put(done)

    import pymeshlab  # noqa: F401  # first imported in the main thread: a first import in another thread corrupts the heap at exit

    th = threading.Thread(target=work, daemon=True, name="omnifit-scan-loader")
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):  # pragma: no cover
                raise item
            yield item
    finally:  # the thread must be gone before the interpreter exits (a native library still running aborts it)
        stop.set()
        th.join()


# ----------------------------------------------------------------------------- fitting


def fit_files(files: Iterable[str | Path | ScanInput | PreparedScan], options: BatchOptions | None = None, pipeline=None,
              model=None, batch_size: int = 16, skip: Callable[[ScanInput], bool] | None = None,
              log: Callable[[str], None] | None = None, timings: dict[str, float] | None = None) -> Iterator[ScanFit]:
    """Fit every file, yielding one :class:`ScanFit` per input as its batch completes (in input order).

    ``files``: paths, :class:`ScanInput` (a path and its output name) or :class:`PreparedScan` (already loaded by
    :func:`prepare`).

    Memory stays flat: at most two batches of clouds are held at a time. ``pipeline``: an
    :class:`~omnifit_model.infer.OmniFitPipeline` to fit with (needed for ``method="omnifit"``:
    ``OmniFitPipeline.from_options(options)``, or call its :meth:`~omnifit_model.infer.OmniFitPipeline.fit_files`); ``model``: the body
    model of ``method="icp"`` (default: ``options.model``); ``skip``: inputs for
    which it returns True are neither loaded nor yielded (a resumed run's finished scans); ``timings``: gets the
    seconds of each stage added in (``load``, ``network``, ``fit``, ``refine``, ``review``)."""
    options = options or BatchOptions()
    items = [f if isinstance(f, ScanInput | PreparedScan) else ScanInput(Path(f), Path(f).stem) for f in files]
    inputs = [f.input if isinstance(f, PreparedScan) else f for f in items]
    if skip is not None:
        keep = [not skip(i) for i in inputs]
        items, inputs = [f for f, k in zip(items, keep) if k], [i for i, k in zip(inputs, keep) if k]
    timings = {} if timings is None else timings
    for k in ("load", "network", "fit", "refine", "review"):
        timings.setdefault(k, 0.0)
    if not inputs:
        return
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    fitter = _Fitter(options, pipeline, model, log)
    pending: list[PreparedScan] = []
    failed: list[ScanFit] = []
    order = {inp: k for k, inp in enumerate(inputs)}

    def flush(group: list[PreparedScan]) -> Iterator[ScanFit]:
        outs = fitter(group, timings) if group else []
        yield from sorted([*outs, *failed], key=lambda s: order[s.input])
        failed.clear()

    with contextlib.closing(_loaded(items, options, ahead=batch_size)) as loaded:
        for item in loaded:
            timings["load"] += item.seconds
            (failed if isinstance(item, ScanFit) else pending).append(item)
            if len(pending) + len(failed) >= batch_size:
                yield from flush(pending)
                pending = []
        yield from flush(pending)


class _Fitter:
    """Fits groups of prepared scans with one pipeline (built on first use)."""

    def __init__(self, options: BatchOptions, pipeline, model, log) -> None:
        self.options, self.pipe, self.log = options, pipeline, log or (lambda s: None)
        self.model = pipeline.body_model if pipeline is not None else model

    def _setup(self) -> None:
        if self.model is not None and (self.pipe is not None or self.options.method == "icp"):
            return
        if self.options.method == "omnifit":  # the pipeline is built above this module (it imports this one)
            raise ValueError("fit_files: method 'omnifit' needs pipeline= (OmniFitPipeline.from_options(options)); "
                             "or call OmniFitPipeline(...).fit_files(files)")
        from omnifit_data.body.registry import load_body_model

        self.model = load_body_model(self.options.model)

    def __call__(self, group: list[PreparedScan], timings: dict[str, float]) -> list[ScanFit]:
        self._setup()
        if self.options.method == "icp":
            return [self._icp(s, timings) for s in group]
        n_net = self.pipe.num_points
        buckets: dict[int, list[PreparedScan]] = {}
        for s in group:  # a batch shares one point count: clouds below the network's input only with their own count
            buckets.setdefault(min(len(s.points), n_net), []).append(s)
        out = []
        for members in buckets.values():
            out += self._omnifit(members, timings)
        return out

    def _omnifit(self, group: list[PreparedScan], timings: dict[str, float]) -> list[ScanFit]:
        t0 = time.perf_counter()
        res = self.pipe([s.points for s in group], up=self.options.up)
        wall = time.perf_counter() - t0
        timings["network"] += res.timings["network"] + res.timings["scale"] + res.timings["prepare"]
        timings["fit"] += sum(v for k, v in res.timings.items() if k not in ("network", "scale", "prepare", "refine"))
        timings["refine"] += res.timings["refine"]
        out = []
        for b, s in enumerate(group):
            t1 = time.perf_counter()
            item = pipeline_fit(s, res, b, self.options, self.pipe, wall / len(group))
            timings["review"] += time.perf_counter() - t1
            item.seconds += time.perf_counter() - t1
            out.append(item)
        return out

    def _icp(self, s: PreparedScan, timings: dict[str, float]) -> ScanFit:
        from omnifit_model.fitting.icp import fit_to_points

        t0 = time.perf_counter()
        factor = 1.0 if self.options.scale in ("metric", "predict") else float(self.options.scale)
        fit = fit_to_points(self.model, s.points * factor, up=self.options.up if isinstance(self.options.up, tuple) else None)
        wall = time.perf_counter() - t0
        timings["fit"] += wall
        t1 = time.perf_counter()
        up = self.options.up if isinstance(self.options.up, tuple) else None  # the baseline finds its own up axis
        summary = scan_summary(s, fit, self.options, factor, list(s.warnings), {}, wall, up=up)
        review = review_arrays(s.points * factor, fit.vertices[0], self.model.faces)
        timings["review"] += time.perf_counter() - t1
        return ScanFit(s.input, scan=s, fit=fit, summary=summary, review=review,
                       seconds=wall + s.seconds + time.perf_counter() - t1)


def pipeline_fit(s: PreparedScan, res, b: int, options: BatchOptions, pipe, seconds: float,
                 report: dict[str, Any] | None = None) -> ScanFit:
    """The :class:`ScanFit` of cloud ``b`` of a pipeline call (``res``, a :class:`~omnifit_model.infer.PipelineResult`)
    on prepared scans: its summary (spread, yaw retry, up axis, refinement, not-a-human measures and warnings) and
    review arrays. ``seconds``: this scan's share of the call; ``report``: extra summary keys."""
    from omnifit_model.settings import LOW_CONFIDENCE_SPREAD_M

    fit = _take(res.fit, b)
    factor = float(res.scale[b])
    med = float(res.median_spread[b])
    retried = bool(res.retried[b])
    warnings = list(s.warnings)
    if options.scale == "predict":
        w = metric_size_warning(s.points * factor, f"{s.input.path} (x {factor:.4g} by --scale predict)")
        warnings += [w] if w else []
    up = [round(float(v), 6) for v in res.up[b]] if res.up is not None else [0.0, 1.0, 0.0]
    report = dict(report or {})
    report.update({
        "landmark_spread_cm": {"median": round(med * 100, 3), "low_confidence_above": LOW_CONFIDENCE_SPREAD_M * 100},
        "yaw_retry": {"mode": options.yaw_retry, "retried": retried,
                      "kept_yaw_deg": round(float(np.degrees(float(res.yaw[b]))), 1)},
        "up_axis": {"mode": "auto" if options.up == "auto" else ("given" if options.up is not None else "+Y"),
                    "used": up, "candidates_fitted": int(res.up_tried[b]) if res.up_tried is not None else 1},
        "refine": {"mode": options.refine, "seconds": round(res.timings["refine"] / len(res.scale), 3)},
    })
    judged = None
    if res.landmark_fit is not None:  # refined: the residuals judged are the landmark fit's, as for an unrefined fit
        judged = _take(res.landmark_fit, b)
        report["refine"]["refined_residual_rms_cm"] = round(rms_m(fit.residuals.detach().cpu().double().numpy()) * 100, 4)
    if retried:
        report["yaw_retry"]["cloud_distance_cm"] = round(float(res.cloud_distance[b]) * 100, 3)
    if bool(res.low_confidence[b]):
        warnings.append(
            f"low confidence: the landmarks' median predicted spread is {med * 100:.1f} cm (above "
            f"{LOW_CONFIDENCE_SPREAD_M * 100:.0f} cm, where most of the network's failures lie): check the fit "
            "(an unusual pose or a loose garment)" + (" even after the yaw retries" if retried else "")
            + "; --method icp is the optimisation baseline")
    not_human = False
    if res.human is not None:
        report["human"] = {k: round(float(v[b]), 4) for k, v in res.human.items()}
        reasons = res.not_human_reasons(b)
        not_human = bool(reasons)
        warnings += [f"not a human? {r}" for r in reasons]
    report["not_human"] = not_human
    if pipe.bridge is not None:
        report["bridge"] = pipe.bridge.summary()
    summary = scan_summary(s, fit, options, factor, warnings, report, seconds, up=up, judged=judged)
    if not_human:
        summary["implausible"] = True
    review = review_arrays(s.points * factor, fit.vertices[0], pipe.body_model.faces)
    return ScanFit(s.input, scan=s, fit=fit, summary=summary, review=review, seconds=seconds + s.seconds)


def _take(fit, b: int):
    """Body ``b`` of a batched :class:`~omnifit_model.fitting.FitResult`, as a batch of one."""
    sl = slice(b, b + 1)
    return dataclasses.replace(
        fit, params=fit.params[sl], vertices=fit.vertices[sl], joints=fit.joints[sl], residuals=fit.residuals[sl],
        converged=None if fit.converged is None else fit.converged[sl], scale=None if fit.scale is None else fit.scale[sl])


def review_arrays(points_m: np.ndarray, vertices, faces: np.ndarray, count: int = REVIEW_POINTS) -> dict[str, np.ndarray]:
    """A seeded subset of ``count`` of the cloud's points (metres) and their exact distances to the body's surface."""
    from omnifit_data.body.surface import closest_points

    p = np.asarray(points_m, dtype=np.float64)
    if len(p) > count:
        p = p[np.sort(np.random.default_rng(0).choice(len(p), count, replace=False))]
    v = vertices.detach().double().cpu().numpy() if hasattr(vertices, "detach") else np.asarray(vertices, np.float64)
    _, d = closest_points(p, v, np.asarray(faces), k=3)  # the triangles around the 3 nearest vertices: exact on a body
    return {"points": p.astype(np.float32), "distance": d.astype(np.float32)}


# ----------------------------------------------------------------------------- outputs


def write_outputs(out_dir: str | Path, result, faces: np.ndarray) -> list[Path]:
    """params.npz and body.obj (or body_000.obj, ...; float32 vertices, metres) into ``out_dir``, atomically."""
    from omnifit_data.meshfiles import write_mesh

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [result.params.save_npz(out / "params.npz")]
    verts = result.vertices.detach().cpu().double().numpy()
    for b in range(verts.shape[0]):
        name = "body.obj" if verts.shape[0] == 1 else f"body_{b:03d}.obj"
        written.append(write_mesh(out / name, verts[b].astype(np.float32), faces))
    return written



def scan_summary(s: PreparedScan, fit, options: BatchOptions, factor: float, warnings: list[str],
                 report: dict[str, Any], seconds: float, up=None, judged=None) -> dict[str, Any]:
    """The scan's ``summary.json`` (the single-file command's layout): input, preparation, scale, residuals,
    warnings, ``implausible`` and, for resuming, ``input_sha256`` and ``options_hash`` (set by the caller).
    ``judged``: the fit whose residuals are reported and judged (the landmark fit before a cloud refinement;
    None: ``fit``)."""
    residuals, warning = residual_summary(fit if judged is None else judged, "scan")
    warnings = [*warnings, warning] if warning else list(warnings)
    mode = options.scale
    return {
        "input": str(s.input.path), "kind": "scan", "units": options.units, "extent_m": round(s.extent_m, 4),
        "points": len(s.points), "points_from": s.points_from, "model": options.model,
        "up": None if up is None else [float(v) for v in up], "preparation": s.preparation,
        "scale": {"mode": mode if isinstance(mode, str) else "factor", "factor": round(factor, 6),
                  "note": "outputs are metric: input (after --units) x factor"},
        **report,
        "method": options.method,
        "bodies": fit.batch_size,
        "iterations": fit.iterations,
        "seconds": round(seconds, 3),
        **residuals,
        "warnings": warnings,
        "outputs": [*_OUTPUTS],
        "input_sha256": s.sha256,
    }


def write_scan(out_dir: str | Path, item: ScanFit, faces: np.ndarray, options_hash: str) -> Path:
    """Write a fitted scan's files into ``out_dir``, ``summary.json`` last (its presence marks the folder complete)."""
    from omnifit_data.body.fileio import atomic_write, write_json
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out)
    write_outputs(out, item.fit, faces)
    buf = io.BytesIO()
    np.savez(buf, **item.review)
    with atomic_write(out / "review.npz") as f:
        f.write(buf.getvalue())
    item.summary["options_hash"] = options_hash
    return write_json(out / "summary.json", item.summary)


def remove_temporaries(folder: str | Path) -> int:
    """Delete the temporary files that a killed run's atomic writes left in ``folder``; returns how many."""
    n = 0
    for stale in Path(folder).glob(".*.tmp"):
        if any(stale.name.startswith(f".{name}.") for name in (*_OUTPUTS, "fits.json", "fits.csv")):
            stale.unlink(missing_ok=True)
            n += 1
    return n


def completed_row(out_dir: str | Path, inp: ScanInput, options_hash: str) -> dict | None:
    """The row of a scan a previous run finished under the same options and input bytes, or None."""
    from omnifit_data.body.fileio import sha256_file

    folder = Path(out_dir) / inp.name
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("options_hash") != options_hash:
        return None
    if not all((folder / n).is_file() for n in _OUTPUTS) or not inp.path.is_file():
        return None
    if summary.get("input_sha256") != sha256_file(inp.path):
        return None
    try:
        with np.load(folder / "review.npz") as z:
            review = {k: z[k] for k in ("points", "distance")}
    except (OSError, ValueError, KeyError):
        return None
    return {**row_of(inp, summary, review, ""), "reused": True}


def row_of(inp: ScanInput, summary: dict, review: dict | None, error: str, seconds: float | None = None) -> dict:
    """A ``fits.csv`` / ``fits.json`` row (:data:`ROW_FIELDS`) of a scan's summary, or of its error."""
    row: dict[str, Any] = dict.fromkeys(ROW_FIELDS)
    row.update(input=str(inp.path), output="", status="failed" if error else "ok", error=error, warnings=[],
               options_hash=summary.get("options_hash", ""), reused=False,
               seconds=None if seconds is None else round(seconds, 3))
    if error:
        return row
    d = review["distance"].astype(np.float64) if review is not None else None
    res = summary.get("residual_cm", {})
    row.update(
        output=inp.name or ".", units=summary.get("units"), extent_m=summary.get("extent_m"), points=summary.get("points"),
        points_from=summary.get("points_from"),
        spread_median_cm=summary.get("landmark_spread_cm", {}).get("median"),
        residual_rms_cm=res.get("rms"), residual_median_cm=res.get("median"),
        cloud_far_share=None if d is None else round(float((d > FAR_M).mean()), 4),
        cloud_distance_median_cm=None if d is None else round(float(np.median(d)) * 100, 3),
        retried=summary.get("yaw_retry", {}).get("retried"),
        refined=summary.get("refine", {}).get("mode", "off") != "off" if "refine" in summary else False,
        implausible=summary.get("implausible"), not_human=summary.get("not_human"),
        up=" ".join(f"{v:g}" for v in summary["up"]) if summary.get("up") else None,
        warnings=list(summary.get("warnings", [])),
        seconds=summary.get("seconds") if seconds is None else round(seconds, 3),
        input_sha256=summary.get("input_sha256"))
    return row


def write_tables(out_dir: str | Path, rows: list[dict], header: dict[str, Any]) -> tuple[Path, Path]:
    """``fits.json`` (``header`` + ``rows``) and ``fits.csv`` (lists joined with ``" | "``), atomically."""
    from omnifit_data.body.fileio import atomic_write, write_json

    out = Path(out_dir)
    js = write_json(out / "fits.json", {**header, "rows": rows})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROW_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (" | ".join(v) if isinstance(v, list) else ("" if v is None else
                                                                    (str(v).lower() if isinstance(v, bool) else v)))
                    for k, v in r.items() if k in ROW_FIELDS})
    with atomic_write(out / "fits.csv", "w") as f:
        f.write(buf.getvalue())
    return js, out / "fits.csv"
