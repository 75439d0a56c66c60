"""Bodies at the extremes: children, very short and very tall adults against typical adults.

Held-out bodies made by the generator (tight clothing, daily poses, full clouds of 5,000 points, metric scale) in
five groups: typical adults (``shape: adult``), short adults (``shape: wide`` with a rest stature under 1.45 m), tall
adults (``wide``, over 2.05 m), children (``shape: child``, anny's children of ages 4-17 projected on the open
model) and typical adults with no garments (a bare body: no shoes, no hair). Seeds: ``2**63 + (16 + group) * 2**32 + i``, above every training seed (``< 2**63``) and apart from the
pinned splits' (slots 0 and 1, ``omnifit_eval.datasets.synthetic``); the two ``wide`` groups take the first seeds
whose drawn stature falls in their range.

Per group, through the default pipeline of each checkpoint: V2V (all, hands) [cm], its ratio to typical adults', and
the stature error: the fitted body's rest stature minus the true one [cm] (mean = bias, median of the absolute
error, p90 of the absolute error).

    python benchmarks/bench_extremes.py [--checkpoint default --checkpoint runs/compact-v3/best.safetensors] [--per-group 48]
    python benchmarks/bench_extremes.py --render
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from common import machine, machine_line, rerender, write_result
from omnifit_data.body import load_body_model
from omnifit_data.synth.sample import SynthConfig, make_sample, stage_rng
from omnifit_data.synth.shapes import sample_betas, statures
from omnifit_eval.datasets.synthetic import EVAL_SEED_BASE
from omnifit_eval.metrics import score_batch
from omnifit_model.infer import OmniFitPipeline

#: group -> (shape mode, rest-stature range in metres or None, garments: None for the preset's outfits, () bare)
GROUPS = {"typical adults": ("adult", None, None), "short adults (< 1.45 m)": ("wide", (0.0, 1.45), None),
          "tall adults (> 2.05 m)": ("wide", (2.05, 9.0), None), "children (4-17 y)": ("child", None, None),
          "typical adults, bare": ("adult", None, ())}
SLOT0 = 16
POINTS = 5000
BATCH = 16


def group_seeds(model, g: int, mode: str, stature_range, n: int) -> list[int]:
    """The group's first ``n`` seeds (module doc); a stature range keeps the seeds whose drawn shape is in it."""
    base = EVAL_SEED_BASE + (SLOT0 + g) * 2 ** 32
    if stature_range is None:
        return [base + i for i in range(n)]
    out, i = [], 0
    lo, hi = stature_range
    while len(out) < n:
        b = sample_betas(stage_rng(base + i, "shape"), model, mode=mode)
        if lo <= float(statures(model, b)[0]) < hi:
            out.append(base + i)
        i += 1
    return out


def make_group(model, g: int, name: str, n: int) -> list:
    mode, rng, garments = GROUPS[name]
    cfg = SynthConfig(preset="cape_like", shape=mode, garments=garments, num_points=POINTS, num_partial=500, render=False,
                      num_landmarks=600)
    return [make_sample(s, cfg, model) for s in group_seeds(model, g, mode, rng, n)]


def score_group(pipe, model, samples: list) -> dict:
    v2v, hands, dst = [], [], []
    for a in range(0, len(samples), BATCH):
        xs = samples[a:a + BATCH]
        with torch.no_grad():
            r = pipe([x.points_full for x in xs])
        sc = score_batch(r.vertices.numpy(), np.stack([x.vertices for x in xs]), r.joints.numpy(),
                         np.stack([x.joints for x in xs]), model.regions)
        v2v += [float(v) for v in sc["v2v_all_cm"]]
        hands += [float(v) for v in sc["v2v_hands_cm"]]
        fitted = statures(model, r.params.betas.detach().cpu().numpy())
        true = statures(model, np.stack([np.asarray(x.params["betas"], np.float64) for x in xs]))
        dst += [float(v) for v in 100.0 * (fitted - true)]
    d = np.asarray(dst)
    return {"v2v_median": float(np.median(v2v)), "v2v_mean": float(np.mean(v2v)), "v2v_max": float(np.max(v2v)),
            "hands_median": float(np.median(hands)), "stature_bias_cm": float(d.mean()),
            "stature_abs_median_cm": float(np.median(np.abs(d))), "stature_abs_p90_cm": float(np.percentile(np.abs(d), 90)),
            "per_sample_v2v": v2v, "per_sample_stature_error_cm": dst}


def render(data: dict) -> str:
    rows = []
    for ck, groups in data["checkpoints"].items():
        typ = groups["typical adults"]["v2v_median"]
        for name, q in groups.items():
            rows.append(f"| {ck} | {name} | {data['statures'][name][0]:.2f}-{data['statures'][name][1]:.2f} | "
                        f"**{q['v2v_median']:.2f}** | {q['v2v_median'] / typ:.2f}x | {q['v2v_max']:.1f} | {q['hands_median']:.2f} | "
                        f"{q['stature_bias_cm']:+.2f} | {q['stature_abs_median_cm']:.2f} | {q['stature_abs_p90_cm']:.2f} |")
    return "\n".join([
        "## Bodies at the extremes (`bench_extremes.py`)", "",
        f"Machine: {machine_line(data['machine'])} (accuracy only). {data['per_group']} held-out bodies per group made by the "
        "generator (tight clothing, daily poses, full clouds of 5,000 points, metric scale; seeds above every training seed), "
        "each through the default pipeline. Stature error: the fitted body's rest stature minus the true one (bias = mean; "
        "|error| median and p90). Target: V2V within 1.3x of typical adults', stature within 2 cm, typical adults' bias "
        "within 0.5 cm.", "",
        "| checkpoint | group | rest statures [m] | V2V median [cm] | / typical | V2V max [cm] | hands median [cm] | "
        "stature bias [cm] | stature abs. median [cm] | stature abs. p90 [cm] |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|", *rows, ""])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", action="append", default=None, help="landmark checkpoint (repeatable; default: default)")
    ap.add_argument("--per-group", type=int, default=48)
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    a = ap.parse_args()
    if a.render:
        rerender("bench_extremes", render)
        return
    model = load_body_model("open")
    t0 = time.time()
    groups = {name: make_group(model, g, name, a.per_group) for g, name in enumerate(GROUPS)}
    print(f"made {sum(map(len, groups.values()))} bodies in {time.time() - t0:.0f} s", flush=True)
    st = {name: statures(model, np.stack([np.asarray(x.params["betas"], np.float64) for x in xs])) for name, xs in groups.items()}
    data = {"machine": machine(), "load_avg": list(os.getloadavg()), "per_group": a.per_group,
            "statures": {k: [float(v.min()), float(v.max())] for k, v in st.items()}, "checkpoints": {}}
    for ck in a.checkpoint or ["default"]:
        pipe = OmniFitPipeline.from_checkpoint(ck, model)
        data["checkpoints"][ck] = {name: score_group(pipe, model, xs) for name, xs in groups.items()}
        print(ck, {k: (round(q["v2v_median"], 2), round(q["stature_bias_cm"], 2)) for k, q in data["checkpoints"][ck].items()},
              flush=True)
    write_result("bench_extremes", data, render(data))


if __name__ == "__main__":
    main()
