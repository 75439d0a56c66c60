"""Evaluation harness: scoring throughput and report build time.

1. **Scoring** (metrics only, predictions given): :func:`omnifit_eval.metrics.score_batch` with the
   per-vertex errors (the heat map's accumulation) on batches of 64
   open-model bodies (13,718 vertices, 55 joints), for each alignment; and the runner's
   :func:`~omnifit_eval.runner.score_run`, which also reads every cached prediction and ground-truth
   sample. Target: >= 200 samples/s.
2. **Report**: ``omnifit eval report`` (a fresh process, as a user runs it: imports, renders, charts)
   for 2 splits x 5 methods (toy splits of 16 samples: oracle-landmarks, mean-body and three
   external submissions, ground truth + 1 / 2 / 4 cm noise), with every image: bar charts,
   heat maps, best/median/worst sheets. Target: <= 30 s.

Run: ``python benchmarks/bench_eval.py``. Nothing pins threads: a default process, as a user runs it.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import machine, machine_line, write_result

ROOT = Path(__file__).resolve().parents[1]


def scoring(n: int = 1024, batch: int = 64) -> dict:
    import torch

    from omnifit_data.body import load_body_model
    from omnifit_eval import metrics as M

    model = load_body_model("open")
    rng = np.random.default_rng(0)
    p = model.zero_params(batch)
    p.body_pose = torch.as_tensor(rng.normal(scale=0.2, size=(batch, 21, 3)), dtype=model.dtype)
    with torch.no_grad():
        out = model(p)
    gv, gj = out.vertices.double().numpy(), out.joints.double().numpy()
    pv, pj = gv + rng.normal(scale=0.01, size=gv.shape), gj + rng.normal(scale=0.01, size=gj.shape)
    res = {}
    for a in M.ALIGNMENTS:
        M.score_batch(pv, gv, pj, gj, model.regions, alignment=a, per_vertex=True)  # warm-up
        t0 = time.perf_counter()
        for _ in range(n // batch):
            M.score_batch(pv, gv, pj, gj, model.regions, alignment=a, per_vertex=True)
        res[a] = n / (time.perf_counter() - t0)
    return res


def score_run_rate(tmp: Path) -> float:
    """score_run over a cached 64-sample toy run (reads predictions and ground truth)."""
    from omnifit_data.body import load_body_model
    from omnifit_eval.runner import open_split, run_eval, score_run

    r = run_eval("mean-body", "toy-64", db=tmp / "s.sqlite", work=tmp / "swork", progress=False, log=lambda s: None)
    sp = open_split("toy-64")
    model = load_body_model("open")
    score_run(sp, model, r["cache"], list(range(64)))
    t0 = time.perf_counter()
    reps = 4
    for _ in range(reps):
        score_run(sp, model, r["cache"], list(range(64)))
    return reps * 64 / (time.perf_counter() - t0)


def report_fixture(tmp: Path) -> Path:
    """A leaderboard with 2 toy splits x 5 methods (see the module docstring)."""
    from omnifit_eval.runner import open_split, run_eval

    db = tmp / "lb.sqlite"
    for split in ("toy-16", "toy-15"):
        for m in ("oracle-landmarks", "mean-body"):
            run_eval(m, split, db=db, work=tmp / "work", progress=False, log=lambda s: None)
        sp = open_split(split)
        rng = np.random.default_rng(1)
        for noise in (0.01, 0.02, 0.04):
            folder = tmp / f"sub-{split}-{noise}"
            folder.mkdir()
            for i, sid in enumerate(sp.ids()):
                s = sp[i]
                np.savez(folder / f"{sid}.npz", vertices=(s.vertices + rng.normal(scale=noise / 1.6, size=s.vertices.shape)).astype(np.float32))
            name = f"gt+{int(noise * 100)}cm"
            run_eval(f"external:{name}", split, options={"folder": str(folder), "label": name}, db=db, work=tmp / "work",
                     progress=False, log=lambda s: None)
    return db


def main() -> None:
    m = machine()
    t_cpu = time.process_time()
    t_wall = time.perf_counter()
    rates = scoring()
    share = (time.process_time() - t_cpu) / max(time.perf_counter() - t_wall, 1e-9)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run_rate = score_run_rate(tmp)
        db = report_fixture(tmp)
        cmd = [sys.executable, "-c", "import sys; from omnifit.cli import main; sys.exit(main(sys.argv[1:]))",
               "eval", "report", "--db", str(db), "--out", str(tmp / "rep")]
        times, cpu = [], []
        for _ in range(2):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "PYOPENGL_PLATFORM": "osmesa"})
            times.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
        html = (tmp / "rep" / "report.html").read_text()
        n_img = html.count("<img ")
        size_mb = len(html.encode()) / 1e6
    report_s = min(times)
    summary = {f"score_{a}_samples_per_s": round(v, 1) for a, v in rates.items()}
    summary["scoring_cpu_share"] = round(share, 2)
    summary.update(score_run_samples_per_s=round(run_rate, 1), report_2x5_s=round(report_s, 2),
                   report_2x5_runs_s=[round(t, 2) for t in times],
                   report_2x5_cpu_s=[round(t, 2) for t in cpu], report_images=n_img, report_mb=round(size_mb, 2))
    md = [
        "## Evaluation harness (`benchmarks/bench_eval.py`)",
        "",
        f"Machine: {machine_line(m)}. A default process (no thread variables set). While scoring, this process got "
        f"{share:.2f} CPU-seconds per second (2 cores; below 1 the host was busy with other work).",
        "",
        "| what | result | target |",
        "|---|---|---|",
        *(f"| scoring, metrics only, alignment `{a}` (batches of 64, 13,718 vertices, + per-vertex errors) | "
          f"{v:,.0f} samples/s | >= 200 |" for a, v in rates.items()),
        f"| `score_run` (reads cached predictions + ground truth, alignment `none`) | {run_rate:,.0f} samples/s | >= 200 |",
        f"| `omnifit eval report`, 2 splits x 5 methods, {n_img} images, {size_mb:.1f} MB HTML (fresh process, best of 2) | "
        f"{report_s:.1f} s wall ({min(cpu):.1f} s CPU) | <= 30 |",
        "",
        "Scoring is numpy on float64; `procrustes` adds one 3x3 SVD per sample. The report's time is mostly its "
        "imports, the offscreen renders (2 heat-map views + 9 sheet panels per method) and matplotlib.",
    ]
    write_result("bench_eval", {"machine": m, "summary": summary}, "\n".join(md))


if __name__ == "__main__":
    main()
