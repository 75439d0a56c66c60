"""Fitting speed with bridged landmarks (surface points) against vertex ids, and vertex ids before and after the bridge.

Target: fitting with vertex ids is as fast as before the bridge (the commit before it,
checked out in a worktree, against this tree: the same probe in a fresh default process each, alternated, no thread
variables set), and fitting the stand-in SMPL-X to its bridged landmarks (surface points) is within 1.3x of fitting
it to vertex ids (its own vertices nearest those points: the same problem size). Calls are interleaved (ids, points,
ids, ...) with many repeats, so that the drift of this shared machine's speed falls on both alike.

    python benchmarks/bench_bridge_speed.py [--before REV] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from common import machine, machine_line, write_result

ROOT = Path(__file__).resolve().parents[1]

# the vertex-id probe, run in a subprocess against one tree's src (the same script for "before" and "after")
PROBE = r"""
import json, statistics, time, torch
from omnifit_data.body import load_body_model
from omnifit_model.fitting import fit_to_landmarks
m = load_body_model("open")
ids = m.landmarks(600).indices
g = torch.Generator().manual_seed(0)
p = m.zero_params(16); p.betas[:] = torch.randn(16, m.num_betas, generator=g); p.body_pose[:] = 0.3 * torch.randn(16, 21, 3, generator=g)
lm = m(p).vertices[:, ids] + 0.01 * torch.randn(16, 600, 3, generator=g)
out = {}
for b, reps in ((1, 25), (16, 6)):
    fit_to_landmarks(m, lm[:b], ids)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter(); fit_to_landmarks(m, lm[:b], ids); ts.append(time.perf_counter() - t0)
    out[f"batch{b}"] = 1e3 * statistics.median(ts) / b
print(json.dumps(out))
"""


def probe(src: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OMNIFIT_COMPILED")}
    env["PYTHONPATH"] = str(src)
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", default="a0b4bb8", help="the commit before the bridge")
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3, help="before/after probe pairs")
    args = ap.parse_args()
    m = machine()
    load0 = os.getloadavg()
    from omnifit_data.body import BodyModel, load_body_model
    from omnifit_data.body.correspond import bridge
    from omnifit_data.body.standin import make_standin
    from omnifit_model.fitting import fit_to_landmarks

    os.environ["OMNIFIT_CACHE"] = tempfile.mkdtemp(prefix="omnifit-bench-cache-")
    open_model = load_body_model("open")
    sm = BodyModel(make_standin(open_model, 9000, seed=0).arrays, source="stand-in SMPL-X")
    lm_ids = open_model.landmarks(600).indices
    sp = bridge(open_model, sm).at(lm_ids)
    ids = sp.corners[:, 0]
    g = torch.Generator().manual_seed(0)
    p = open_model.zero_params(16)
    p.betas[:] = torch.randn(16, open_model.num_betas, generator=g)
    p.body_pose[:] = 0.3 * torch.randn(16, 21, 3, generator=g)
    lm = open_model(p).vertices[:, lm_ids] + 0.01 * torch.randn(16, 600, 3, generator=g)
    inproc = {}
    for b in (1, 16):
        reps = args.repeats if b == 1 else max(6, args.repeats // 6)
        fit_to_landmarks(sm, lm[:b], ids), fit_to_landmarks(sm, lm[:b], sp)
        ta, tb = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            ra = fit_to_landmarks(sm, lm[:b], ids)
            ta.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rb = fit_to_landmarks(sm, lm[:b], sp)
            tb.append(time.perf_counter() - t0)
        inproc[f"batch{b}"] = {"vertex_ids_ms": 1e3 * statistics.median(ta) / b, "surface_points_ms": 1e3 * statistics.median(tb) / b,
                               "ratio": statistics.median(tb) / statistics.median(ta), "iterations": [ra.iterations, rb.iterations],
                               "repeats": reps}
        print(b, inproc[f"batch{b}"], flush=True)
    rounds = []
    with tempfile.TemporaryDirectory() as wt:
        subprocess.run(["git", "worktree", "add", "--detach", wt, args.before], cwd=ROOT, check=True, capture_output=True)
        try:
            for _ in range(args.rounds):
                rounds.append({"before": probe(Path(wt) / "src"), "after": probe(ROOT / "src")})
                print(rounds[-1], flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", wt], cwd=ROOT, capture_output=True)
    ba = {k: {w: statistics.median(r[w][k] for r in rounds) for w in ("before", "after")} for k in ("batch1", "batch16")}
    data = {"machine": m, "load_avg_start": load0, "before": args.before, "in_process": inproc, "rounds": rounds,
            "before_after_median_ms": ba, "machine_end_speed_probe_ms": machine()["speed_probe_ms"]}
    i1, i16 = inproc["batch1"], inproc["batch16"]
    md = "\n".join([
        "## Fitting with bridged landmarks (`bench_bridge_speed.py`)", "",
        f"Machine: {machine_line(m)}; load average at the start {load0[0]:.1f}; speed probe at the end "
        f"{data['machine_end_speed_probe_ms']:.0f} ms. 600 landmarks, sigma 1 cm, ms per body (medians; calls interleaved).", "",
        "| fit | batch 1 | batch 16 |", "|---|---:|---:|",
        f"| vertex ids, before the bridge (git {args.before}, a fresh default process; median of {args.rounds} alternated rounds) | "
        f"{ba['batch1']['before']:.1f} | {ba['batch16']['before']:.1f} |",
        f"| vertex ids, now (the same probe) | {ba['batch1']['after']:.1f} | {ba['batch16']['after']:.1f} |",
        f"| stand-in SMPL-X, vertex ids (its vertices nearest the bridged points) | {i1['vertex_ids_ms']:.1f} | {i16['vertex_ids_ms']:.1f} |",
        f"| stand-in SMPL-X, the bridged landmarks (surface points) | {i1['surface_points_ms']:.1f} | {i16['surface_points_ms']:.1f} |",
        f"| ratio surface points / vertex ids (target <= 1.3) | **{i1['ratio']:.2f}** | **{i16['ratio']:.2f}** |",
    ])
    write_result("bench_bridge_speed", data, md)


if __name__ == "__main__":
    main()
