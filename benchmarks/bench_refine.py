"""Cloud refinement of the landmark fit (``refine="cloud"``) against the landmark fit alone, on the pinned splits.

For each split: the pipeline's default (confidence weights, yaw retries), then the same clouds and landmarks
refined (:func:`omnifit_model.fitting.refine.refine_to_cloud`, default options); V2V per region and MPJPE,
the paired per-cloud gain with a 95 % bootstrap interval, and the refinement's seconds per cloud.

    python benchmarks/bench_refine.py [--samples N] [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np
import torch

from common import machine, machine_line, paired_gain, write_result
from omnifit_data.body import load_body_model
from omnifit_data.body.regions import REGION_NAMES
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.metrics import score_batch
from omnifit_model.fitting import RefineOptions, refine_to_cloud
from omnifit_model.infer import OmniFitPipeline

SPLITS = ["synth-cape-v1", "synth-cape-v1-partial", "synth-4ddress-v1", "synth-4ddress-v1-partial"]


def run_split(pipe, model, name: str, n: int, batch: int = 16) -> dict:
    split = load_split(name)
    n = min(n, len(split))
    rows = {k: {"v2v": [], "mpjpe": [], **{r: [] for r in REGION_NAMES}} for k in ("landmark fit", "refined")}
    secs = 0.0
    for s in range(0, n, batch):
        samples = [split[i] for i in range(s, min(n, s + batch))]
        with torch.no_grad():
            res = pipe([x.points for x in samples])
        pts = torch.stack([torch.from_numpy(x.points) for x in samples]).double()
        t0 = time.perf_counter()
        ref = refine_to_cloud(model, res.fit, res.landmarks, pipe.ids, res.confidence, pts, seed=pipe.seed)
        secs += time.perf_counter() - t0
        gv = np.stack([x.vertices for x in samples])
        gj = np.stack([x.joints for x in samples])
        for key, fit in (("landmark fit", res.fit), ("refined", ref)):
            sc = score_batch(fit.vertices.numpy(), gv, fit.joints.numpy(), gj, model.regions)
            rows[key]["v2v"] += list(sc["v2v_all_cm"])
            rows[key]["mpjpe"] += list(sc["mpjpe_all_cm"])
            for r in REGION_NAMES:
                rows[key][r] += list(sc[f"v2v_{r}_cm"])
    out = {"n": n, "refine_s_per_cloud": secs / n}
    for key, d in rows.items():
        v = np.asarray(d["v2v"])
        out[key] = {"v2v_median": float(np.median(v)), "v2v_mean": float(v.mean()), "v2v_max": float(v.max()),
                    "mpjpe_median": float(np.median(d["mpjpe"])), "regions_median": {r: float(np.median(d[r])) for r in REGION_NAMES},
                    "clouds_above_15cm": int((v > 15).sum()), "per_sample_v2v": [float(x) for x in v]}
    out["gain"] = paired_gain(np.asarray(rows["landmark fit"]["v2v"]), np.asarray(rows["refined"]["v2v"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--samples", type=int, default=200)
    args = ap.parse_args()
    m = machine()
    load0 = os.getloadavg()
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model)
    opts = RefineOptions()
    data = {"machine": m, "load_avg_start": load0, "checkpoint": args.checkpoint, "options": dataclasses.asdict(opts),
            "splits": {}}
    lines = []
    for name in SPLITS:
        t0 = time.perf_counter()
        prepare_split(name, progress=False)
        r = run_split(pipe, model, name, args.samples)
        data["splits"][name] = r
        print(f"{name}: {r['n']} samples, V2V median {r['landmark fit']['v2v_median']:.2f} -> {r['refined']['v2v_median']:.2f} cm "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        for key in ("landmark fit", "refined"):
            q = r[key]
            reg = q["regions_median"]
            lines.append(f"| {name} | {key} | **{q['v2v_median']:.2f}** | {q['v2v_mean']:.2f} | {q['v2v_max']:.1f} | "
                         f"{q['mpjpe_median']:.2f} | {reg['body']:.2f} | {reg['head']:.2f} | {reg['hands']:.2f} | "
                         f"{q['clouds_above_15cm']} |")
        g = r["gain"]
        lines.append(f"| | paired gain | {g['gain_mean']:+.3f} [{g['gain_ci95'][0]:+.3f}, {g['gain_ci95'][1]:+.3f}] | "
                     f"{g['share_better'] * 100:.0f} % better | | | | | | {r['refine_s_per_cloud']:.2f} s per cloud |")
    md = ["## Cloud refinement of the landmark fit (`bench_refine.py`)", "",
          f"Machine: {machine_line(m)}; load average {load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end. "
          f"Checkpoint `{args.checkpoint}`; the pipeline's defaults (confidence weights, yaw retries), then "
          f"`refine=\"cloud\"` (`omnifit_model.fitting.refine`, default options: weight {opts.weight}, {opts.steps} Adam steps) "
          "on the same clouds and landmarks. Pinned held-out splits, 200 samples each, alignment none; V2V and MPJPE in cm, "
          "medians over samples unless named; the paired gain is the mean per-cloud V2V of the landmark fit minus the "
          "refined one (positive: the refinement helps) with its 95 % bootstrap interval.", "",
          "| split | fit | V2V median [cm] | V2V mean [cm] | V2V max [cm] | MPJPE [cm] | body [cm] | head [cm] | hands [cm] | clouds > 15 cm |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|", *lines]
    write_result("bench_refine", data, "\n".join(md))


if __name__ == "__main__":
    main()
