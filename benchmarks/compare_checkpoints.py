"""Two landmark checkpoints through the default pipeline on the pinned splits, paired cloud by cloud.

For deciding whether a new checkpoint (a training run's ``best.safetensors``) should replace the shipped one: the
same clouds, batches and pipeline settings (yaw retries, the cloud refinement) for both; V2V median / mean / max,
the hands' median and the landmark fit's median per split, and the paired mean gain of ``--new`` over ``--base``
with a 95 % bootstrap interval (positive: the new one is better). The pinned splits measure; checkpoint
selection stays on the validation shards.

    python benchmarks/compare_checkpoints.py --new runs/compact-v3/best.safetensors [--base default] [--samples 200]
    python benchmarks/compare_checkpoints.py --render
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from common import machine, machine_line, paired_gain, rerender, write_result
from omnifit_data.body import load_body_model
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.metrics import score_batch
from omnifit_model.infer import OmniFitPipeline

SPLITS = ["synth-cape-v1", "synth-cape-v1-partial", "synth-4ddress-v1", "synth-4ddress-v1-partial"]
BATCH = 16


def score_split(pipes: dict, model, name: str, n: int) -> dict:
    """Each pipeline's V2V (refined and landmark fit) and hands V2V per cloud of the split's first ``n``."""
    prepare_split(name, progress=False)
    split = load_split(name)
    n = min(n, len(split))
    res = {k: {"v2v": [], "hands": [], "landmark_fit": []} for k in pipes}
    for s in range(0, n, BATCH):
        xs = [split[i] for i in range(s, min(n, s + BATCH))]
        gv, gj = np.stack([x.vertices for x in xs]), np.stack([x.joints for x in xs])
        for k, p in pipes.items():
            with torch.no_grad():
                r = p([x.points for x in xs])
            sc = score_batch(r.vertices.numpy(), gv, r.joints.numpy(), gj, model.regions)
            lf = r.landmark_fit if r.landmark_fit is not None else r.fit
            sl = score_batch(lf.vertices.numpy(), gv, lf.joints.numpy(), gj, model.regions)
            res[k]["v2v"] += [float(v) for v in sc["v2v_all_cm"]]
            res[k]["hands"] += [float(v) for v in sc["v2v_hands_cm"]]
            res[k]["landmark_fit"] += [float(v) for v in sl["v2v_all_cm"]]
    out = {k: {"v2v_median": float(np.median(v["v2v"])), "v2v_mean": float(np.mean(v["v2v"])), "v2v_max": float(np.max(v["v2v"])),
               "above_15cm": int((np.asarray(v["v2v"]) > 15).sum()), "hands_median": float(np.median(v["hands"])),
               "landmark_fit_median": float(np.median(v["landmark_fit"])), "per_sample_v2v": v["v2v"]} for k, v in res.items()}
    base, new = list(pipes)
    return {"n": n, "by_checkpoint": out,
            "gain": paired_gain(np.asarray(res[base]["v2v"]), np.asarray(res[new]["v2v"]))}


def render(data: dict) -> str:
    base, new = data["base"], data["new"]
    lines = []
    for name, r in data["splits"].items():
        for k in (base, new):
            q = r["by_checkpoint"][k]
            lines.append(f"| {name} | {k} | **{q['v2v_median']:.2f}** | {q['v2v_mean']:.2f} | {q['v2v_max']:.1f} | {q['above_15cm']} | "
                         f"{q['hands_median']:.2f} | {q['landmark_fit_median']:.2f} | |")
        g = r["gain"]
        lines.append(f"| | paired gain of {new} | {g['gain_mean']:+.3f} [{g['gain_ci95'][0]:+.3f}, {g['gain_ci95'][1]:+.3f}] | | | | | | "
                     f"{g['share_better'] * 100:.0f} % of clouds better |")
    meta = data["meta"]
    return "\n".join([
        "## Two landmark checkpoints on the pinned splits (`compare_checkpoints.py`)", "",
        f"Machine: {machine_line(data['machine'])}; load average {data['load_avg'][0]:.1f} (accuracy only). `{base}` (step "
        f"{meta[base].get('step')}) against `{new}` (step {meta[new].get('step')}), each through the default pipeline (yaw "
        f"retries `auto`, the cloud refinement `{data['refine']}`) on the same clouds and batches of {BATCH}; {data['samples']} "
        "clouds per split; V2V in cm, alignment none; the paired gain is the base's mean per-cloud V2V minus the new one's, "
        "with its 95 % bootstrap interval (positive: the new checkpoint is better).", "",
        "| split | checkpoint | V2V median [cm] | V2V mean [cm] | V2V max [cm] | clouds > 15 cm | hands median [cm] | "
        "landmark fit V2V median [cm] | |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|", *lines, ""])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="default")
    ap.add_argument("--new", default="runs/compact-v3/best.safetensors")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    a = ap.parse_args()
    if a.render:
        rerender("compare_checkpoints", render)
        return
    model = load_body_model("open")
    pipes = {a.base: OmniFitPipeline.from_checkpoint(a.base, model), a.new: OmniFitPipeline.from_checkpoint(a.new, model)}
    data = {"machine": machine(), "load_avg": list(os.getloadavg()), "base": a.base, "new": a.new, "samples": a.samples,
            "refine": pipes[a.base].refine, "meta": {k: {m: v for m, v in p.meta.items() if m != "landmarks"} for k, p in pipes.items()},
            "splits": {}}
    for name in SPLITS:
        data["splits"][name] = score_split(pipes, model, name, a.samples)
        r = data["splits"][name]
        print(name, {k: round(q["v2v_median"], 2) for k, q in r["by_checkpoint"].items()}, f"gain {r['gain']['gain_mean']:+.3f}",
              flush=True)
    write_result("compare_checkpoints", data, render(data))


if __name__ == "__main__":
    main()
