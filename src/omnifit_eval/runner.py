"""Run a method on a split: predictions (resumable, local pool or Ray), scores, one leaderboard row.

A run is (method + its options, split, alignment). Its predictions do not depend on the
alignment, so they are cached per (method config, split) under ``work/<split>/<method>-<hash>/``:
one ``<index>.npz`` per sample (vertices, joints, params, seconds, and the plausibility share),
written atomically by whoever computed it. An interrupted run keeps every finished file; the rerun
computes only what is missing, scores everything and writes the leaderboard in one transaction
(so an interruption never leaves half a run in the leaderboard).

Samples are planned in fixed chunks of the method's ``batch_size`` (chunk *k* = samples
``k*bs .. (k+1)*bs - 1``), and every worker runs single-threaded (torch and BLAS), so one process,
``--workers N`` and a Ray cluster give the same per-sample results.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval import metrics as M

__all__ = ["RunTask", "duplicate_ids", "open_split", "run_eval", "run_chunk", "cache_folder", "load_cached", "score_run", "config_hash"]

PLAUSIBILITY_VERTICES = 2000  # evenly spread body vertices tested by the outside-clothing share


@dataclasses.dataclass(frozen=True)
class RunTask:
    """Everything a worker needs to predict a chunk (picklable)."""

    method: str
    options: dict[str, Any]
    split: str
    root: str | None
    cache: str
    plausibility: bool = True
    split_options: tuple = ()  # (key, value) pairs of the real split's reader options


def config_hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def cache_folder(work: str | os.PathLike, split, method_config: dict) -> Path:
    """``work/<split>/<method>-<hash of method config + split sha256 (+ a real split's reader options)>``."""
    key = {"method": method_config, "split": split.name, "split_sha256": split.sha256}
    if getattr(split, "options", None):
        key["split_options"] = split.options
    h = config_hash(key)[:12]
    safe = method_config["name"].replace("/", "_").replace(":", "_")
    return Path(work) / split.name / f"{safe}-{h}"


def _cache_file(cache: str | os.PathLike, index: int) -> Path:
    return Path(cache) / f"{index:06d}.npz"


def open_split(name: str, root=None, verify: str = "full", split_options: dict[str, Any] | None = None):
    """A split by name: ``toy-<N>`` (:mod:`omnifit_eval.toy`) or a pinned / real one (:func:`omnifit_eval.datasets.load_split`).

    ``split_options``: a real split's reader options (``body_models``, ``smpl_model``, ``smplx_fits``, ``sampling``, ...)."""
    from omnifit_eval.toy import is_toy, toy_split

    if is_toy(name):
        return toy_split(name)
    from omnifit_eval.datasets import load_split

    return load_split(name, root, verify=verify, **dict(split_options or {}))


# -- worker side --------------------------------------------------------------------------------
_CONTEXT: dict[tuple, tuple] = {}


def _context(task: RunTask):
    """(split, body model, method) of a task, built once per process."""
    key = (task.method, json.dumps(task.options, sort_keys=True, default=str), task.split, task.root,
           json.dumps(task.split_options, default=str))
    ctx = _CONTEXT.get(key)
    if ctx is None:
        from omnifit_data.body import load_body_model
        from omnifit_eval.methods import create_method

        split = open_split(task.split, task.root, verify="manifest", split_options=dict(task.split_options))
        model = load_body_model(split.body_model)
        method = create_method(task.method, model, **task.options)
        _CONTEXT.clear()
        ctx = _CONTEXT[key] = (split, model, method)
    return ctx




def _plausibility_ids(num_vertices: int) -> np.ndarray:
    return np.linspace(0, num_vertices - 1, min(PLAUSIBILITY_VERTICES, num_vertices)).round().astype(np.int64)


def run_chunk(task: RunTask, indices: list[int]) -> list[int]:
    """Predict the samples ``indices`` not cached yet and write their files; returns ``indices``."""
    from omnifit_data.body.fileio import atomic_write

    todo = [i for i in indices if not _cache_file(task.cache, i).is_file()]
    if not todo:
        return list(indices)
    from omnifit_model.fitting.threads import scoped_threads

    with scoped_threads(1):  # one thread, like the pool workers (same floating-point order)
        split, model, method = _context(task)
        samples = [split[i] for i in todo]
        preds = method.predict(samples, split)
        for i, s, p in zip(todo, samples, preds):
            arrays: dict[str, Any] = {"id": np.array(s.id), "seconds": np.float64(p.seconds)}
            if p.vertices is not None:
                arrays["vertices"] = np.asarray(p.vertices, np.float32)
            if p.joints is not None:
                arrays["joints"] = np.asarray(p.joints, np.float32)
            for k, v in (p.params or {}).items():
                arrays[f"param_{k}"] = np.asarray(v, np.float32)
            if task.plausibility and s.surface is not None and p.vertices is not None:
                arrays["outside_share"] = np.float64(M.outside_share(
                    p.vertices, s.surface[0], s.surface[1], vertex_ids=_plausibility_ids(len(p.vertices))))
            Path(task.cache).mkdir(parents=True, exist_ok=True)
            with atomic_write(_cache_file(task.cache, i)) as f:
                np.savez(f, **arrays)
    return list(indices)


def load_cached(cache: str | os.PathLike, index: int) -> dict[str, np.ndarray]:
    """One cached prediction as a dict of arrays."""
    with np.load(_cache_file(cache, index), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


# -- executors ---------------------------------------------------------------------------------
def _run_local(task: RunTask, chunks: list[list[int]], advance: Callable[[int], None]) -> None:
    for c in chunks:
        run_chunk(task, c)
        advance(len(c))


def _run_pool(task: RunTask, chunks: list[list[int]], workers: int, advance: Callable[[int], None]) -> None:
    """The chunks on ``workers`` local processes of :func:`omnifit_data.workers.run_pool` (single-threaded).

    Ctrl-C / SIGTERM stop the workers (finished sample files stay); a worker never outlives the driver."""
    from omnifit_data.workers import SINGLE_THREAD_ENV, run_pool

    run_pool(run_chunk, [(task, c) for c in chunks], workers, lambda i, _res: advance(len(chunks[i])),
             preload=["omnifit_eval.runner"], env=SINGLE_THREAD_ENV)


def _run_ray(task: RunTask, chunks: list[list[int]], workers: int, address: str | None,
             advance: Callable[[int], None]) -> None:
    """The chunks as one Ray task each (:func:`omnifit_data.workers.run_ray`), single-threaded."""
    from omnifit_data.workers import SINGLE_THREAD_ENV, run_ray

    run_ray(run_chunk, [(task, c) for c in chunks], workers, lambda i, _res: advance(len(chunks[i])),
            address=address, env=SINGLE_THREAD_ENV)


# -- scoring -------------------------------------------------------------------------------------
def score_run(split, model, cache: str | os.PathLike, indices: list[int], alignment: str = "none",
              chunk: int = 64) -> tuple[list[dict[str, Any]], np.ndarray | None]:
    """Per-sample rows (metrics in cm, seconds) of cached predictions, and the mean per-vertex error [V] (metres).

    The ground truth comes from ``split.ground_truth`` (no input cloud is sampled again). Where the split's
    ground truth has another topology (protocol ``etch``: SMPL), the predicted vertices are carried to it
    first (``split.to_gt_topology``, the body-model bridge) and its own regions are used."""
    regions = getattr(split, "gt_regions", None) or model.regions
    carry = getattr(split, "carries_to_gt", False)
    rows: list[dict[str, Any]] = []
    verr_sum, verr_n = None, 0
    for s in range(0, len(indices), chunk):
        part = indices[s : s + chunk]
        preds = [load_cached(cache, i) for i in part]
        gts = [split.ground_truth(i) if hasattr(split, "ground_truth") else split[i] for i in part]
        kinds = {g.joints_kind for g in gts}
        if len(kinds) != 1:
            raise ValueError(f"split {split.name}: mixed joints_kind {sorted(kinds)}")

        def stack(items, key):
            vals = [it.get(key) if isinstance(it, dict) else getattr(it, key) for it in items]
            return None if any(v is None for v in vals) else np.stack(vals).astype(np.float64)

        pv, pj = stack(preds, "vertices"), stack(preds, "joints")
        gv, gj = stack(gts, "vertices"), stack(gts, "joints")
        if pv is not None and carry:
            pv = split.to_gt_topology(pv, model)
        if pv is not None and not carry and getattr(split, "protocol", "") == "etch":
            pv = None  # no SMPL template / bridge: MPJPE-22 only (the split's notes say why)
        if pv is not None and gv is not None and pv.shape[1] != gv.shape[1]:
            raise ValueError(f"split {split.name}: predictions have {pv.shape[1]} vertices, its ground truth {gv.shape[1]}: "
                             f"the methods fit {split.body_model}, which is not the ground truth's topology (pass the "
                             "body-model folder holding smplx/SMPLX_NEUTRAL, --body-models)")
        res, e = M.score_batch(pv, gv, pj, gj, regions, alignment=alignment, joints_kind=kinds.pop(), per_vertex=True)
        if e is not None:
            verr_sum = e.sum(0) if verr_sum is None else verr_sum + e.sum(0)
            verr_n += len(e)
        for b, (p, g) in enumerate(zip(preds, gts)):
            row = {"sample_id": g.id, **{k: float(v[b]) for k, v in res.items()},
                   "outside_share": float(p["outside_share"]) if "outside_share" in p else float("nan"),
                   "seconds": float(p["seconds"])}
            rows.append(row)
    return rows, (None if verr_sum is None else (verr_sum / verr_n).astype(np.float32))


# -- the whole run -----------------------------------------------------------------------------
def run_eval(method: str, split: str, options: dict[str, Any] | None = None, alignment: str = "none",
             root: str | os.PathLike | None = None, db: str | os.PathLike = "runs/eval/leaderboard.sqlite",
             work: str | os.PathLike = "runs/eval/work", workers: int = 1, executor: str = "local",
             address: str | None = None, progress: bool = True, plausibility: bool = True,
             limit: int | None = None, log: Callable[[str], None] = print,
             split_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run ``method`` on ``split``, score it under ``alignment`` and record it in the leaderboard ``db``.

    Args:
        options: the method's options (a config's ``methods.<name>`` block).
        workers: local processes (1: this process, single-threaded) or Ray CPUs (``executor="ray"``
            without ``address``: a local Ray instance).
        executor: ``"local"`` or ``"ray"``.
        limit: score only the first ``limit`` (>= 1) samples (smoke runs): recorded as a *subset* row beside the
            split's full row, never replacing it (as is any run that scores fewer samples than the split has).
        log: where one-line notes go.
        split_options: a real split's reader options (``body_models``, ``smpl_model``, ``smplx_fits``,
            ``sampling``, ``takes``, ...; see :mod:`omnifit_eval.datasets.dress4d` / ``cape``).
    Returns:
        {"status": "done" | "skipped", "run_id", "method", "split", "summary", "seconds_per_sample", "note",
        "scope"}. A method is skipped (with the reason in "note") only when what its default configuration
        needs is missing; one that cannot run with what the options name (a checkpoint, an adapter) is a
        ValueError.
    """
    from omnifit_data.body import load_body_model
    from omnifit_eval.leaderboard import Leaderboard, git_commit
    from omnifit_eval.methods import create_method

    if alignment not in M.ALIGNMENTS:
        raise ValueError(f"alignment must be one of {list(M.ALIGNMENTS)}, got {alignment!r}")
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor '{executor}'; valid: local, ray")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if limit is not None and (isinstance(limit, bool) or int(limit) != limit or int(limit) < 1):
        raise ValueError(f"--limit must be a whole number >= 1, got {limit}")
    if Path(db).exists():  # a damaged or foreign file is refused before any work (and never written)
        Leaderboard(db)
    options = dict(options or {})
    split_options = dict(split_options or {})
    sp = open_split(split, root, split_options=split_options)
    model = load_body_model(sp.body_model)
    if sp.body_model_checksum and model.checksum != sp.body_model_checksum:
        raise ValueError(f"split {sp.name}: field 'body_model_checksum' is {sp.body_model_checksum[:12]}..., "
                         f"but body model {sp.body_model!r} has {model.checksum[:12]}...")
    m = create_method(method, model, **options)
    dup = duplicate_ids(sp.landmark_ids, f"split {sp.name}: field 'landmark_ids'")
    if dup:
        log(f"  warning: {dup}")
    why = m.unavailable(sp)
    if why and m.named_options():
        named = ", ".join(f"{k}={v}" for k, v in m.named_options().items())
        raise ValueError(f"{m.name}: cannot run with {named}: {why}")
    if why:
        log(f"  {m.name} on {sp.name}: skipped ({why})")
        return {"status": "skipped", "method": m.name, "split": sp.name, "note": why}
    if hasattr(m, "validate"):
        m.validate(sp)
    mcfg = m.config()
    cache = cache_folder(work, sp, mcfg)
    n = len(sp) if limit is None else min(int(limit), len(sp))
    indices = list(range(n))
    bs = max(1, int(m.batch_size))
    chunks = [indices[s : s + bs] for s in range(0, n, bs)]
    todo = [c for c in chunks if not all(_cache_file(cache, i).is_file() for i in c)]
    cached = n - sum(len(c) for c in todo)
    task = RunTask(method, options, sp.name, None if root is None else str(root), str(cache), plausibility,
                   tuple(sorted((k, v if not isinstance(v, os.PathLike) else str(v)) for k, v in split_options.items())))
    if not (cache / "config.json").is_file():  # the resolved method config beside its predictions
        from omnifit_data.body.fileio import write_json

        write_json(cache / "config.json", {"method": mcfg, "split": sp.name, "split_sha256": sp.sha256})
    t0 = time.time()
    from omnifit_data.progress import progress as progress_bar

    with progress_bar(n, cached, f"{m.name} on {sp.name}", unit="samples", enabled=progress) as advance:
        if todo:
            if executor == "ray":
                _run_ray(task, todo, workers, address, advance)
            elif workers == 1 or len(todo) == 1:
                _run_local(task, todo, advance)
            else:
                _run_pool(task, todo, workers, advance)
    rows, verr = score_run(sp, model, cache, indices, alignment)
    summary = {k: M.summarize([r[k] for r in rows]) for k in (*M.METRICS, "seconds")}
    sps = summary["seconds"]["mean"]
    notes = list(sp.notes) + ([f"warning: {dup}"] if dup else [])
    scope = "subset" if len(rows) < len(sp) else "full"
    if scope == "subset":
        notes.append(f"subset: first {len(rows)} of {len(sp)} samples" if limit is not None
                     else f"subset: {len(rows)} of {len(sp)} samples")
    lb = Leaderboard(db)
    run_id = lb.record_run({"method": m.name, "method_version": m.version, "split": sp.name, "split_sha256": sp.sha256,
                            "source": sp.source, "alignment": alignment, "num_samples": len(rows), "scope": scope,
                            "split_samples": len(sp), "seconds_per_sample": sps,
                            "git_commit": git_commit(Path(__file__).parent), "config_hash": config_hash(mcfg)[:16],
                            "notes": "; ".join(notes), "cache": str(cache)}, rows, summary, verr)
    log(f"  {m.name} on {sp.name} [{alignment}{'' if scope == 'full' else f', subset {len(rows)}/{len(sp)}'}]: V2V {_fmt(summary['v2v_all_cm']['mean'])} cm, "
        f"MPJPE {_fmt(summary['mpjpe_all_cm']['mean'])} cm, {_fmt(sps, 2)} s/sample "
        f"({len(todo) and sum(len(c) for c in todo)} computed, {cached} cached, {time.time() - t0:.0f} s)")
    return {"status": "done", "run_id": run_id, "method": m.name, "split": sp.name, "summary": summary,
            "seconds_per_sample": sps, "cache": str(cache), "note": "", "scope": scope}


def duplicate_ids(ids, what: str) -> str | None:
    """A one-line warning when the id list ``ids`` names some id more than once (None: no duplicates, or no list)."""
    if ids is None:
        return None
    ids = np.asarray(ids).reshape(-1)
    uniq, counts = np.unique(ids, return_counts=True)
    if len(uniq) == len(ids):
        return None
    rep = uniq[counts > 1]
    return (f"{what} names {len(ids) - len(uniq)} id(s) more than once ({len(uniq)} distinct of {len(ids)}; "
            f"first repeated: {rep[:5].tolist()}): those points count twice in the fit")


def _fmt(x, nd: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"
