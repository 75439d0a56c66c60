"""SMPL-X fitting benchmark: accuracy, robustness, speed and memory of the
landmark fitters on exact and on predicted-like (noisy, outlier) landmarks, thread settings,
and the scan-fitting baseline.

    .venv/bin/python benchmarks/bench_fitting.py [--bodies 200] [--threads N] [--scan-bodies 4]

Writes results/bench_fitting.{json,md}. Every figure comes from this one run on this machine.
By default the process runs as a user's does, with no thread variables set (the fitter scopes
its own threads); ``--threads N`` pins torch and every BLAS of the main process to N threads.
The predicted-landmark and thread tables run in two worker processes started by this one: one
with the environment as given (a default process) and one pinned to a single thread
(``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1``).
"Before" is the plain solver, measured in the same run through options: least squares
(``robust="none"``), the old stopping tolerance ``tol=1e-6``, no priors, the process's threads.
Test bodies: betas ~ N(0, I), expression ~ N(0, I), every joint a uniform random axis with an
angle uniform in [0, 45 deg] (the synthesis pose prior is not used yet), eyes at rest (no
landmark lies on an eyeball, so eye rotations are unobservable), random yaw, random translation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time

# the thread count holds for every BLAS in the process, not only torch's: fast also calls LAPACK
# through numpy / scipy (OpenBLAS), whose pools are sized when they load
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
if "--threads" in sys.argv[:-1]:
    for _var in THREAD_VARS:
        os.environ[_var] = sys.argv[sys.argv.index("--threads") + 1]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from common import machine, machine_line, speed_probe, write_result  # noqa: E402
from omnifit_data.body import load_body_model  # noqa: E402
from omnifit_data.body.geometry import vertex_normals  # noqa: E402
from omnifit_model.fitting import (  # noqa: E402
    LMOptions,
    Priors,
    ScanOptions,
    fit_to_landmarks,
    fit_to_points,
    mean_body_at_centroid,
    mpjpe,
    v2v,
)
from omnifit_model.testing.bodies import offset_surface_points, perturb_landmarks, random_bodies  # noqa: E402

CM = 100.0


def stats(x: torch.Tensor) -> dict:
    x = x.double().reshape(-1) * CM
    return {
        "median_cm": float(x.median()),
        "mean_cm": float(x.mean()),
        "p99_cm": float(torch.quantile(x, 0.99)),
        "max_cm": float(x.max()),
    }


def errors(res, gt_out) -> dict:
    return {
        "v2v": stats(v2v(res.vertices.double(), gt_out.vertices.double())),
        "mpjpe": stats(mpjpe(res.joints.double(), gt_out.joints.double())),
    }


def fit_batched(model, lm, ids, batch, weights=None, **kw):
    """Fit in chunks of ``batch``; returns (vertices, joints, residuals, per-chunk wall and cpu times, iterations)."""
    out_v, out_j, out_r, walls, cpus, iters = [], [], [], [], [], []
    for s in range(0, lm.shape[0], batch):
        t, c = time.perf_counter(), time.process_time()
        with torch.no_grad():
            w = None if weights is None else weights[s : s + batch]
            r = fit_to_landmarks(model, lm[s : s + batch], ids, weights=w, **kw)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        out_v.append(r.vertices)
        out_j.append(r.joints)
        out_r.append(r.residuals)
        iters.append(r.iterations)
    return _Run(torch.cat(out_v), torch.cat(out_j), torch.cat(out_r), walls, cpus, iters)


class _Run:
    """Fits of a sequence of chunks: concatenated outputs and per-chunk wall / cpu times and iterations."""

    def __init__(self, vertices, joints, residuals, walls, cpus, iterations):
        self.vertices, self.joints, self.residuals = vertices, joints, residuals
        self.walls, self.cpus, self.iterations = walls, cpus, iterations

    @staticmethod
    def cat(runs: list[_Run]) -> _Run:
        return _Run(torch.cat([r.vertices for r in runs]), torch.cat([r.joints for r in runs]),
                    torch.cat([r.residuals for r in runs]), sum((r.walls for r in runs), []),
                    sum((r.cpus for r in runs), []), sum((r.iterations for r in runs), []))


def peak_memory_subprocess(batch: int, threads: int | None) -> dict:
    """Peak RSS of a fresh process that fits ``batch`` bodies with ``fast`` (and of one that only loads)."""
    code = f"""
import resource, torch, sys
if {threads!r} is not None:
    torch.set_num_threads({threads!r})
sys.path.insert(0, 'src')
from omnifit_data.body import load_body_model
from omnifit_model.fitting import fit_to_landmarks
from omnifit_model.testing.bodies import random_bodies
m = load_body_model('open'); ids = m.landmarks(600).indices
p = random_bodies(m, {batch}, torch.Generator().manual_seed(5), eye_max_angle=0.0)
with torch.no_grad():
    lm = m(p).vertices[:, ids]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if sys.argv[1] == 'fit':
    with torch.no_grad():
        fit_to_landmarks(m, lm, ids)
print(base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""
    res = {}
    for mode in ("load", "fit"):
        out = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, check=True)
        base, peak = (int(v) for v in out.stdout.split())
        res[mode] = {"before_fit_mb": base / 1024, "peak_mb": peak / 1024}
    res["fit_peak_gb"] = res["fit"]["peak_mb"] / 1024
    res["fit_increase_mb"] = res["fit"]["peak_mb"] - res["load"]["peak_mb"]
    return res


NO_PRIORS = Priors(noise_shape=0.0, noise_expression=0.0, noise_body=0.0, noise_face=0.0, noise_hands=0.0)
# "before": the plain solver (least squares, tol 1e-6, no priors, the process's threads); "after": the defaults
CONFIGS = {"before": {"options": LMOptions(robust="none", tol=1e-6, threads=None), "priors": NO_PRIORS}, "after": {}}
CASES = [  # name, noise sigma per coordinate [m], fraction of landmarks moved 15 cm in a random direction
    ("exact", 0.0, 0.0), ("sigma 0.5 cm", 0.005, 0.0), ("sigma 1 cm", 0.01, 0.0), ("sigma 2 cm", 0.02, 0.0),
    ("sigma 1 cm + 5% outliers", 0.01, 0.05), ("sigma 1 cm + 20% outliers", 0.01, 0.2),
]
PRED_BODIES = 32
SPEED_BATCHES = (1, 8, 64)
SWEEP_CASES = ("exact", "sigma 1 cm", "sigma 1 cm + 5% outliers", "sigma 1 cm + 20% outliers")
INPUT_BODIES = 64  # every table draws its bodies from the first of these 64
# the sweep that chose the defaults: one setting changed at a time from the defaults (first row)
SWEEP = [
    ("defaults (Geman-McClure 5 cm, noise-scaled priors above 3 mm rms, tol 3e-2)", {}, {}),
    ("robust none (least squares)", {"robust": "none"}, {}),
    ("Cauchy 5 cm", {"robust": "cauchy"}, {}),
    ("Geman-McClure 3 cm", {"robust_scale": 0.03}, {}),
    ("Geman-McClure 8 cm", {"robust_scale": 0.08}, {}),
    ("no priors", {}, {f.name: 0.0 for f in dataclasses.fields(Priors) if f.name.startswith("noise_")}),
    ("priors' noise floor 1 mm rms", {}, {"noise_floor": 1e-3}),
    ("pose precisions 1 / rad^2", {}, {"noise_body": 1.0, "noise_face": 1.0, "noise_hands": 1.0}),
    ("pose precisions 16 / rad^2", {}, {"noise_body": 16.0, "noise_face": 16.0, "noise_hands": 16.0}),
    ("tol 1e-2", {"tol": 1e-2}, {}),
    ("tol 1e-3", {"tol": 1e-3}, {}),
    ("tol 1e-4", {"tol": 1e-4}, {}),
]


def predicted_inputs(model, ids, n: int):
    """n test bodies (seed 0) and, per case of CASES, their perturbed landmarks (a fixed seed per case)."""
    params = random_bodies(model, n, torch.Generator().manual_seed(0), max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        gt = model(params)
    lm = gt.vertices[:, ids].double()
    inputs = {name: perturb_landmarks(lm, torch.Generator().manual_seed(100 + k), sig, frac, 0.15) for k, (name, sig, frac) in enumerate(CASES)}
    return gt, inputs


def worker(out_path: str, reps: int, only: str | None = None) -> int:
    """The predicted-landmark table (32 bodies, batch 32) and the batch-size table (batches 1, 8, 64),
    before and after (or only the configuration ``only``), in this process's thread environment;
    writes a JSON file."""
    model = load_body_model("open")
    ids = model.landmarks(600).indices
    gt, inputs = predicted_inputs(model, ids, INPUT_BODIES)
    pinned = os.environ.get("OMP_NUM_THREADS") == "1"
    configs = CONFIGS if only is None else {only: CONFIGS[only]}
    for cfg in configs.values():  # warm-up: the solver's per-model caches
        fit_to_landmarks(model, inputs["exact"][:1], ids, **cfg)
    out = {"env": {v: os.environ.get(v) for v in THREAD_VARS}, "torch_threads": torch.get_num_threads(), "pred": {}, "batches": {},
           "speed_probe_ms": [speed_probe()]}
    n = PRED_BODIES
    for name, *_ in CASES:
        cfgs = {c: v for c, v in (CONFIGS if pinned else {"after": CONFIGS["after"]}).items() if c in configs}  # before: in the pinned process only
        x, row, times = inputs[name][:n], {}, {c: [] for c in cfgs}
        for r in range(reps):  # before and after alternate, so that both see the same drift of the machine
            for c, cfg in cfgs.items():
                t = time.perf_counter()
                fit = fit_to_landmarks(model, x, ids, **cfg)
                times[c].append((time.perf_counter() - t) / n)
                if r == 0:
                    row[c] = {**errors(fit, _Sub(gt, n)), "iterations": fit.iterations, "converged": float(fit.converged.double().mean())}
        for c in cfgs:
            row[c]["ms_per_body"] = 1000 * float(np.median(times[c]))
        out["pred"][name] = row
        print(f"  {name}: " + ", ".join(f"{c} {row[c]['v2v']['mean_cm']:.3f} cm {row[c]['iterations']} it {row[c]['ms_per_body']:.1f} ms" for c in cfgs), flush=True)
    for b in SPEED_BATCHES:
        count = max(b, 8)
        for name in ("exact", "sigma 1 cm"):
            cfgs = {c: v for c, v in (CONFIGS if name == "exact" else {"after": CONFIGS["after"]}).items() if c in configs}  # before: exact input only
            x, times = inputs[name][:count], {c: [] for c in cfgs}
            for _ in range(reps):
                for c, cfg in cfgs.items():
                    t = time.perf_counter()
                    for s in range(0, count, b):
                        fit_to_landmarks(model, x[s : s + b], ids, **cfg)
                    times[c].append((time.perf_counter() - t) / count)
            out["batches"][f"{b}|{name}"] = {c: 1000 * float(np.median(times[c])) for c in cfgs}
    out["speed_probe_ms"].append(speed_probe())
    from omnifit_data.body.fileio import write_json

    write_json(out_path, out)
    return 0


class _Sub:
    """The first n bodies of a body-model output (vertices and joints only)."""

    def __init__(self, out, n: int):
        self.vertices, self.joints = out.vertices[:n], out.joints[:n]


def run_workers(reps: int) -> dict:
    """The worker in a default process (no thread variables) and in one pinned to one thread; before
    and after each in a process of its own, so that neither sees the other's thread pools (a BLAS pool
    that another configuration left spinning, say)."""
    base = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    res = {}
    for label, env in (("default", base), ("pinned", {**base, **dict.fromkeys(THREAD_VARS, "1")})):
        merged: dict = {}
        for only in CONFIGS:
            print(f"predicted landmarks and batch sizes, {label} process, {only} ...", flush=True)
            with tempfile.TemporaryDirectory() as d:
                path = os.path.join(d, "worker.json")
                # before: the plain solver in numpy, without the compiled kernels
                subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", path, "--reps", str(reps), "--only", only],
                               env={**env, "OMNIFIT_COMPILED": "0"} if only == "before" else env, check=True)
                with open(path) as f:
                    part = json.load(f)
            probes = {**merged.get("speed_probe_ms_by_config", {}), only: part["speed_probe_ms"]}
            if not merged:
                merged = part
                merged["speed_probe_ms_by_config"] = probes
                continue
            merged["speed_probe_ms_by_config"] = probes
            for table in ("pred", "batches"):
                for key, row in part[table].items():
                    merged[table].setdefault(key, {}).update(row)
        res[label] = merged
    return res


def run_sweep(model, ids) -> dict:
    """SWEEP on the predicted-landmark bodies (batch 32, this process)."""
    gt, inputs = predicted_inputs(model, ids, INPUT_BODIES)
    gt, inputs = _Sub(gt, PRED_BODIES), {k: v[:PRED_BODIES] for k, v in inputs.items()}
    out = {}
    for label, okw, pkw in SWEEP:
        cfg = {"options": LMOptions(**okw), "priors": Priors(**pkw)}
        row = {}
        for name in SWEEP_CASES:
            t = time.perf_counter()
            fit = fit_to_landmarks(model, inputs[name], ids, **cfg)
            e = v2v(fit.vertices.double(), gt.vertices.double()) * CM
            row[name] = {"v2v_mean_cm": float(e.mean()), "v2v_median_cm": float(e.median()), "iterations": fit.iterations,
                         "ms_per_body": 1000 * (time.perf_counter() - t) / PRED_BODIES}
        out[label] = {"options": okw, "priors": pkw, "cases": row}
        print(f"  {label}: " + ", ".join(f"{row[c]['v2v_mean_cm']:.3f}/{row[c]['iterations']}" for c in SWEEP_CASES), flush=True)
    return out


def predicted_markdown(data: dict) -> tuple[str, dict]:
    """The predicted-landmark sections (predicted-landmark table, batch sizes and threads, sweep) and the acceptance checks."""
    wd, wp = data["workers"]["default"], data["workers"]["pinned"]
    lines = ["### Predicted landmarks: the plain solver (before) against the defaults (after)", "",
             f"{PRED_BODIES} test bodies, one batch of {PRED_BODIES}, the same bodies for every row; noise: N(0, sigma^2) per coordinate; "
             "outliers: that fraction of each body's landmarks moved 15 cm in a random direction (`testing.bodies.perturb_landmarks`). "
             "*Before*: the plain solver through options (`LMOptions(robust=\"none\", tol=1e-6, threads=None)`, no priors), in numpy "
             "(`OMNIFIT_COMPILED=0`: without the compiled kernels); "
             "*after*: the defaults (Geman-McClure IRLS at 5 cm, noise-scaled priors, stop at a relative decrease of 3e-2, one thread "
             "scoped inside the call, the compiled kernels of `omnifit_model.fitting.kernels`). V2V / MPJPE: mean over bodies; iterations: the most any chunk of 16 bodies ran. "
             "Pinned: a process with `OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1`; default: a process with no thread "
             "variables (torch and OpenBLAS use every core). Times: median of the worker's repetitions; before and after each in a process of its own (neither sees the thread pools the other left).", "",
             "| input | V2V mean [cm] before | after | MPJPE mean [cm] before | after | iterations before | after | "
             "ms per body, pinned, before | after | ms per body, default process, after |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, *_ in CASES:
        b, a = wp["pred"][name]["before"], wp["pred"][name]["after"]
        ad = wd["pred"][name]["after"]
        lines.append(f"| {name} | {b['v2v']['mean_cm']:.3f} | **{a['v2v']['mean_cm']:.3f}** | {b['mpjpe']['mean_cm']:.3f} | {a['mpjpe']['mean_cm']:.3f} | "
                     f"{b['iterations']} | {a['iterations']} | {b['ms_per_body']:.1f} | {a['ms_per_body']:.1f} | **{ad['ms_per_body']:.1f}** |")
    ex = wp["pred"]["exact"]
    lines += ["", f"Exact landmarks, V2V median [cm]: before {ex['before']['v2v']['median_cm']:.4f}, after {ex['after']['v2v']['median_cm']:.4f}.", "",
              "### Batch size and thread settings", "",
              "ms per body; batch 1: 8 bodies one at a time; batch 8 and 64: one call. The first bodies of the same set "
              "(before: exact input only).", "",
              "Speed probe (ms, start / end of each worker; about 30 in this machine's fast phases, 60 in its slow ones): "
              + "; ".join(f"{lab} {c}: {p[0]:.0f} / {p[1]:.0f}" for lab, w in (("default", wd), ("pinned", wp))
                          for c, p in w.get("speed_probe_ms_by_config", {}).items()) + ".", "",
              "| batch | input | before, default process | before, pinned | after, default process | after, pinned |", "|---|---|---|---|---|---|"]
    for key in wd["batches"]:
        b, name = key.split("|")
        d, p = wd["batches"][key], wp["batches"][key]
        bf = lambda r: f"{r['before']:.1f}" if "before" in r else "-"  # noqa: E731
        lines.append(f"| {b} | {name} | {bf(d)} | {bf(p)} | **{d['after']:.1f}** | {p['after']:.1f} |")
    lines += ["", "### How the defaults were chosen", "",
              f"The sweep: one setting changed at a time from the defaults (first row), the {PRED_BODIES} bodies above, batch {PRED_BODIES}, "
              "main process. Each cell: V2V mean [cm] / iterations (exact: V2V median).", "",
              "| setting | " + " | ".join(SWEEP_CASES) + " | ms per body, sigma 1 cm |", "|---|" + "---|" * (len(SWEEP_CASES) + 1)]
    for label, r in data["sweep"].items():
        c = r["cases"]
        cells = [f"{c['exact']['v2v_median_cm']:.4f} / {c['exact']['iterations']}"] + [
            f"{c[k]['v2v_mean_cm']:.3f} / {c[k]['iterations']}" for k in SWEEP_CASES[1:]]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {c['sigma 1 cm']['ms_per_body']:.1f} |")
    pa = lambda k: wp["pred"][k]["after"]["v2v"]  # noqa: E731
    b64, b1 = wd["batches"]["64|sigma 1 cm"]["after"], wd["batches"]["1|sigma 1 cm"]["after"]
    checks = {
        "sigma 1 cm: V2V mean <= 0.62 cm": (pa("sigma 1 cm")["mean_cm"], 0.62),
        "sigma 1 cm + 5% outliers: V2V mean <= 0.75 cm": (pa("sigma 1 cm + 5% outliers")["mean_cm"], 0.75),
        "sigma 1 cm + 20% outliers: V2V mean <= 1.2 cm": (pa("sigma 1 cm + 20% outliers")["mean_cm"], 1.2),
        "exact: V2V median <= 0.02 cm": (pa("exact")["median_cm"], 0.02),
        "sigma 1 cm, default process, batch 64: <= 15 ms per body": (b64, 15.0),
        "sigma 1 cm, default process, batch 1: <= 25 ms per body": (b1, 25.0),
    }
    for b in (1, 64):
        ref = wp["batches"][f"{b}|exact"]["before"]
        checks[f"exact, default process, batch {b}: <= 1.2 x the pinned before figure ({ref:.1f} ms)"] = (wd["batches"][f"{b}|exact"]["after"], 1.2 * ref)
    accept = {k: {"value": v, "limit": lim, "pass": bool(v <= lim)} for k, (v, lim) in checks.items()}
    lines += ["", "Targets, in this run:", ""]
    lines += [f"- {k}: {a['value']:.4g} ({'pass' if a['pass'] else 'FAIL'})" for k, a in accept.items()]
    return "\n".join(lines), accept


def scan_section(model, ns: int) -> dict:
    """The scan baseline on ``ns`` offset ("clothed") bodies: clean clouds, and clouds with 5 % stray points."""
    print("scan baseline ...", flush=True)
    gs = torch.Generator().manual_seed(2)
    sp = random_bodies(model, ns, gs, max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        sgt = model(sp)
    pts = offset_surface_points(model, sp, 20000, gs)
    t = time.perf_counter()
    scan = fit_to_points(model, pts, up=(0.0, 1.0, 0.0))
    scan_t = (time.perf_counter() - t) / ns
    scan_auto = fit_to_points(model, pts)
    with torch.no_grad():
        base = model(mean_body_at_centroid(model, pts))
    # stray points: 5 % of each cloud moved 15 cm in a random direction, the robust kernel against least squares
    print("scan baseline, 5% outlier points ...", flush=True)
    pts_out = perturb_landmarks(pts, torch.Generator().manual_seed(3), 0.0, 0.05, 0.15).to(pts.dtype)
    scan_out = {k: fit_to_points(model, pts_out, options=ScanOptions(robust=k), up=(0.0, 1.0, 0.0)) for k in ("geman_mcclure", "none")}
    sv = lambda r: stats(v2v(r.vertices.double(), sgt.vertices.double()))  # noqa: E731
    return {
        "bodies": ns, "points": 20000, "offset_cm": [1, 3], "wall_s_per_body": scan_t,
        "fit_to_points": sv(scan),
        "fit_to_points_auto_up": sv(scan_auto),
        "mean_body_at_centroid": stats(v2v(base.vertices.double(), sgt.vertices.double())),
        "fit_to_points_mpjpe": stats(mpjpe(scan.joints.double(), sgt.joints.double())),
        "outliers_5pct_15cm": {k: sv(r) for k, r in scan_out.items()},
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bodies", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None, help="pin the main process to this many threads (default: as a user's process)")
    ap.add_argument("--scan-bodies", type=int, default=2, help="0 skips the scan baseline")
    ap.add_argument("--paper-bodies", type=int, default=64, help="bodies of the oracle set also fitted with paper (whole batches of 64)")
    ap.add_argument("--paper-b1", type=int, default=4, help="bodies timed one by one with both methods (batch-1 pairs)")
    ap.add_argument("--reps", type=int, default=2, help="paper runs per batch-1 body (fast runs 2 + 2 per paper run; medians taken)")
    ap.add_argument("--worker-reps", type=int, default=5, help="timed repetitions in the predicted-landmark workers (medians taken)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--only", choices=list(CONFIGS), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker, args.reps, args.only)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    t_start, load_start = time.perf_counter(), os.getloadavg()
    mach = machine()  # its speed probe is the run's first
    model = load_body_model("open")
    ids = model.landmarks(600).indices
    g = torch.Generator().manual_seed(0)
    n = args.bodies
    params = random_bodies(model, n, g, max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        gt = model(params)
    lm = gt.vertices[:, ids].double()
    data: dict = {"machine": mach, "bodies": n, "landmarks": int(len(ids)), "threads": args.threads or "default",
                  "thread_env": {v: os.environ.get(v) for v in THREAD_VARS}, "model": "open", "model_checksum": model.checksum}

    # -- predicted landmarks: before / after in a default and in a pinned process (first, while the
    # machine state is fresh), then the sweep that chose the defaults
    data["workers"] = run_workers(args.worker_reps)
    print("defaults sweep ...", flush=True)
    data["sweep"] = run_sweep(model, ids)

    # -- accuracy on exact landmarks: fast and paper, batches of 64, the two methods alternating batch by
    # batch (each full batch is also a paired batch-64 speed sample: this VM's speed drifts by 20-50 %
    # within minutes, so the two methods are only compared on neighbouring runs); one untimed warm-up body
    # per method first, so that one-time set-up (the solver's per-model caches, about 0.05 s, paid once per
    # model and landmark set) is not charged to the timings
    fit_batched(model, lm[:1], ids, 1, method="fast")
    fit_batched(model, lm[:1], ids, 1, method="paper")
    print("fast and paper, exact landmarks ...", flush=True)
    fast_parts, paper_parts, fast_after = [], [], []
    for s in range(0, n, 64):
        fast_parts.append(fit_batched(model, lm[s : s + 64], ids, 64, method="fast"))
        if s >= max(1, args.paper_bodies):
            continue
        paper_parts.append(fit_batched(model, lm[s : s + 64], ids, 64, method="paper"))
        # fast takes well under a second, paper tens of seconds: fast is timed again right after paper,
        # so that its pair time (median of before / after / after) brackets the paper run
        fast_after.append([fit_batched(model, lm[s : s + 64], ids, 64, method="fast") for _ in range(2)])
    fast, paper = _Run.cat(fast_parts), _Run.cat(paper_parts)
    n_paper = paper.vertices.shape[0]
    full = [i for i, s in enumerate(range(0, n_paper, 64)) if min(64, n_paper - s) == 64] or [0]
    data["oracle"] = {"fast": errors(fast, gt), "paper": errors(paper, _Sub(gt, n_paper)), "paper_bodies": n_paper,
                      "fast_residual": stats(fast.residuals), "paper_residual": stats(paper.residuals),
                      "fast_iterations_max_per_batch": fast.iterations}

    # -- robustness: noise and one-sided visibility
    print("fast, noisy landmarks ...", flush=True)
    gn = torch.Generator().manual_seed(1)
    noisy = lm + 0.01 * torch.randn(lm.shape, generator=gn, dtype=torch.float64)
    fast_noisy = fit_batched(model, noisy, ids, 64, method="fast")
    data["noise_sigma_1cm"] = errors(fast_noisy, gt)
    view = np.array([0.0, 0.0, 1.0])
    vis = np.stack([vertex_normals(v, model.faces)[ids] @ view > 0.0 for v in gt.vertices.double().numpy()])
    w = torch.as_tensor(vis, dtype=torch.float64)
    print("fast, one-sided landmarks ...", flush=True)
    one = fit_batched(model, lm, ids, 64, method="fast", weights=w)
    one_err = errors(one, gt)
    one_err["visible_fraction"] = float(w.mean())
    one_err["visible_residual"] = stats(one.residuals[w > 0])
    data["one_side_visible"] = one_err

    # -- speed: batch 1 and batch 64, same bodies for both methods, paired. Batch 1: per body, fast twice,
    # then each paper run followed by fast twice (f f p f f p f f ...), so that fast's runs bracket every
    # paper run (this VM's speed drifts within seconds); the body's pair is (median of its fast runs,
    # median of its paper runs), the headline the median of the paired ratios
    print("speed ...", flush=True)
    k1 = max(1, min(args.paper_b1, n))
    f1_runs, p1_runs, pair1 = [], [], []
    for b in range(k1):
        fr = [fit_batched(model, lm[b : b + 1], ids, 1, method="fast") for _ in range(2)]
        pr = []
        for _ in range(args.reps):
            pr.append(fit_batched(model, lm[b : b + 1], ids, 1, method="paper"))
            fr += [fit_batched(model, lm[b : b + 1], ids, 1, method="fast") for _ in range(2)]
        f1_runs.append(fr[0])
        p1_runs.append(pr[0])
        fw, pw = float(np.median([r.walls[0] for r in fr])), float(np.median([r.walls[0] for r in pr]))
        fc, pc = float(np.median([r.cpus[0] for r in fr])), float(np.median([r.cpus[0] for r in pr]))
        pair1.append((fw, pw, fc, pc))
    f1, p1 = _Run.cat(f1_runs), _Run.cat(p1_runs)
    def bracketed(i, key):  # fast's time for batch i: median of the run before paper and the two after it
        return float(np.median([getattr(fast, key)[i]] + [getattr(r, key)[0] for r in fast_after[i]]))

    nb = min(64, n)
    pair64 = [(bracketed(i, "walls") / nb, paper.walls[i] / nb, bracketed(i, "cpus") / nb, paper.cpus[i] / nb) for i in full]

    def summary(pairs, key):
        med = lambda j: float(np.median([p[j] for p in pairs]))  # noqa: E731
        return {
            f"fast_wall_s{key}": med(0), f"paper_wall_s{key}": med(1), f"fast_cpu_s{key}": med(2), f"paper_cpu_s{key}": med(3),
            "speedup_wall": float(np.median([p[1] / p[0] for p in pairs])),
            "speedup_cpu": float(np.median([p[3] / p[2] for p in pairs])),
            "speedup_wall_pairs": [round(p[1] / p[0], 1) for p in pairs],
        }

    speed = {
        "batch1": {
            **summary(pair1, ""), "bodies": k1, "repetitions": args.reps,
            "fast_mean_residual_cm": float(f1.residuals.mean() * CM),
            "paper_mean_residual_cm": float(p1.residuals.mean() * CM),
        },
        "batch64": {
            **summary(pair64, "_per_body"), "batches": len(pair64),
            "fast_mean_residual_cm": float(fast.residuals[: 64 * len(full)].mean() * CM),
            "paper_mean_residual_cm": float(paper.residuals[: 64 * len(full)].mean() * CM),
        },
    }
    data["speed"] = speed
    print("memory ...", flush=True)
    data["memory_batch64"] = peak_memory_subprocess(64, args.threads)
    data["memory_batch64"]["ru_maxrss_self_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # -- scan baseline on offset ("clothed") bodies
    ns = args.scan_bodies
    data["scan"] = None if ns == 0 else scan_section(model, ns)
    data["wall_s"] = time.perf_counter() - t_start
    data["loadavg_start_end"] = [load_start, os.getloadavg()]
    data["speed_probe_ms_start_end"] = [mach["speed_probe_ms"], speed_probe()]

    o, sp_, sc = data["oracle"], data["speed"], data["scan"]

    def row(name, e):
        return (f"| {name} | {e['v2v']['median_cm']:.4f} | {e['v2v']['mean_cm']:.4f} | {e['v2v']['p99_cm']:.4f} | "
                f"{e['mpjpe']['median_cm']:.4f} | {e['mpjpe']['mean_cm']:.4f} | {e['mpjpe']['p99_cm']:.4f} |")

    mem = data["memory_batch64"]
    pred_md, accept = predicted_markdown(data)
    if sc is None:
        scan_md = ("### Scan baseline\n\nNot run in this run (`--scan-bodies 0`); see the previous run's figures in the git history of "
                   "`benchmarks/results/bench_fitting.md`.\n")
    else:
        scan_md = f"""### Scan baseline (`fit_to_points`, {sc['bodies']} bodies, 20,000 points on the body pushed out 1-3 cm along its normals)

| method | V2V median [cm] | V2V mean [cm] | V2V max [cm] |
|---|---|---|---|
| fit_to_points, up axis given (+Y) | {sc['fit_to_points']['median_cm']:.2f} | {sc['fit_to_points']['mean_cm']:.2f} | {sc['fit_to_points']['max_cm']:.2f} |
| fit_to_points, up axis guessed from the principal axes | {sc['fit_to_points_auto_up']['median_cm']:.2f} | {sc['fit_to_points_auto_up']['mean_cm']:.2f} | {sc['fit_to_points_auto_up']['max_cm']:.2f} |
| 5% of the points moved 15 cm: Geman-McClure (default) | {sc['outliers_5pct_15cm']['geman_mcclure']['median_cm']:.2f} | {sc['outliers_5pct_15cm']['geman_mcclure']['mean_cm']:.2f} | {sc['outliers_5pct_15cm']['geman_mcclure']['max_cm']:.2f} |
| 5% of the points moved 15 cm: least squares (`ScanOptions(robust="none")`) | {sc['outliers_5pct_15cm']['none']['median_cm']:.2f} | {sc['outliers_5pct_15cm']['none']['mean_cm']:.2f} | {sc['outliers_5pct_15cm']['none']['max_cm']:.2f} |
| mean body at the centroid | {sc['mean_body_at_centroid']['median_cm']:.2f} | {sc['mean_body_at_centroid']['mean_cm']:.2f} | {sc['mean_body_at_centroid']['max_cm']:.2f} |

fit_to_points: {sc['wall_s_per_body']:.1f} s per body. The up-given row is the baseline figure (synthetic data and SMPL-X are Y-up;
`omnifit fit scan --up 0,1,0`); guessing up from the cloud alone sometimes keeps an upside-down candidate.
The mean body is placed at the centroid without rotation, so it is also wrong in facing (random yaw).
The scan fit's Chamfer terms use the landmark fitter's kernel (`omnifit_model.fitting.robust`, Geman-McClure at 5 cm);
the least-squares row switches it off on the same clouds.
"""
    md = f"""## SMPL-X fitting (`benchmarks/bench_fitting.py`)

Machine: {machine_line(mach)}; main process: {"pinned to " + str(args.threads) + " thread(s)" if args.threads else "a default process (no thread variables set; `fast` scopes its own threads)"};
load average at the start / end of the run: {data["loadavg_start_end"][0][0]:.1f} / {data["loadavg_start_end"][1][0]:.1f}; speed probe (`common.speed_probe`, a fixed pure-Python loop; lower is faster, this machine reads about 30 ms in its fast phases and 60 ms in its slow ones) at the start / end: {data["speed_probe_ms_start_end"][0]:.0f} / {data["speed_probe_ms_start_end"][1]:.0f} ms; the whole run took {data["wall_s"] / 60:.1f} min.

{pred_md}

### Exact landmarks: accuracy, speed, memory and the scan baseline (main process)
Model: open SMPL-X-layout model, 600 landmarks (`model.landmarks(600)`). {n} test bodies: betas ~ N(0, I),
expression ~ N(0, I), every joint a random axis with angle uniform in [0, 45 deg], eyes at rest (no landmark on an eyeball),
random yaw and translation. Errors are per body (mean over vertices / joints, no alignment), then median / mean / p99 over bodies.

### Oracle accuracy (exact landmarks)

| method | V2V median [cm] | V2V mean [cm] | V2V p99 [cm] | MPJPE median [cm] | MPJPE mean [cm] | MPJPE p99 [cm] |
|---|---|---|---|---|---|---|
{row("fast (LM)", o["fast"])}
{row("paper (Adam schedule)", o["paper"])}
{row("fast, sigma = 1 cm noise", data["noise_sigma_1cm"])}
{row(f"fast, one side visible ({100 * one_err['visible_fraction']:.0f}% of landmarks)", one_err)}

Landmark residual, mean [cm]: fast {o['fast_residual']['mean_cm']:.5f}, paper {o['paper_residual']['mean_cm']:.3f};
one-sided fit, residual on the visible landmarks: mean {one_err['visible_residual']['mean_cm']:.5f} cm.

### Speed (same bodies, same run; wall time per body, CPU time in brackets)

Paired timings: batch 1 = {sp_['batch1']['bodies']} bodies, each fitted {sp_['batch1']['repetitions']} times with paper and
{2 + 2 * sp_['batch1']['repetitions']} times with fast, fast twice before and twice after every paper run (median per body and method);
batch 64 = the {sp_['batch64']['batches']} full accuracy batches, each fitted with fast, then paper,
then fast twice more (fast's time: the median of its three runs, which bracket the paper run).
Times are medians over the pairs; the speed-up is the median of the paired ratios
(batch 1: {sp_['batch1']['speedup_wall_pairs']}; batch 64: {sp_['batch64']['speedup_wall_pairs']}).

| batch | fast [s/body] | paper [s/body] | speed-up wall (cpu) | mean residual fast / paper [cm] |
|---|---|---|---|---|
| 1 | {sp_['batch1']['fast_wall_s']:.4f} ({sp_['batch1']['fast_cpu_s']:.4f}) | {sp_['batch1']['paper_wall_s']:.3f} ({sp_['batch1']['paper_cpu_s']:.3f}) | {sp_['batch1']['speedup_wall']:.1f}x ({sp_['batch1']['speedup_cpu']:.1f}x) | {sp_['batch1']['fast_mean_residual_cm']:.5f} / {sp_['batch1']['paper_mean_residual_cm']:.3f} |
| 64 | {sp_['batch64']['fast_wall_s_per_body']:.4f} ({sp_['batch64']['fast_cpu_s_per_body']:.4f}) | {sp_['batch64']['paper_wall_s_per_body']:.3f} ({sp_['batch64']['paper_cpu_s_per_body']:.3f}) | {sp_['batch64']['speedup_wall']:.1f}x ({sp_['batch64']['speedup_cpu']:.1f}x) | {sp_['batch64']['fast_mean_residual_cm']:.5f} / {sp_['batch64']['paper_mean_residual_cm']:.3f} |

Peak memory, `fast` at batch 64 (fresh process, `ru_maxrss`): {mem['fit']['peak_mb']:.0f} MB in all,
{mem['fit_increase_mb']:.0f} MB above a process that only loads the model and makes the inputs.

{scan_md}
"""
    data["predicted_targets"] = accept
    data["summary"] = {
        "fast_v2v_median_cm": o["fast"]["v2v"]["median_cm"], "fast_v2v_mean_cm": o["fast"]["v2v"]["mean_cm"],
        "fast_v2v_p99_cm": o["fast"]["v2v"]["p99_cm"], "fast_mpjpe_median_cm": o["fast"]["mpjpe"]["median_cm"],
        "fast_mpjpe_mean_cm": o["fast"]["mpjpe"]["mean_cm"], "fast_mpjpe_p99_cm": o["fast"]["mpjpe"]["p99_cm"],
        "paper_v2v_mean_cm": o["paper"]["v2v"]["mean_cm"],
        "noise_v2v_mean_cm": data["noise_sigma_1cm"]["v2v"]["mean_cm"],
        "one_side_v2v_mean_cm": one_err["v2v"]["mean_cm"],
        "speedup_batch1_wall": sp_["batch1"]["speedup_wall"], "speedup_batch64_wall": sp_["batch64"]["speedup_wall"],
        "peak_memory_batch64_gb": mem["fit_peak_gb"],
        **({} if sc is None else {
            "scan_v2v_mean_cm": sc["fit_to_points"]["mean_cm"], "scan_auto_up_v2v_mean_cm": sc["fit_to_points_auto_up"]["mean_cm"],
            "centroid_baseline_v2v_mean_cm": sc["mean_body_at_centroid"]["mean_cm"]}),
    }
    write_result("bench_fitting", data, md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
