"""Accuracy of a landmark checkpoint on the pinned held-out synthetic splits, against the scan baseline.

Targets of the landmark network, measured here in one run:
- after fitting, V2V median <= 3.0 cm (synth-cape-v1) and <= 4.0 cm (synth-4ddress-v1) on full clouds;
  MPJPE and All / Hands / Head / Body beside it; partial clouds within 1.5x of full;
  with the pipeline's default yaw retries, and the same clouds without them;
- >= 2x better than ``fit_to_points`` on the same samples; no sample worse than 15 cm;
- predicted spread against actual error, per region; confidence-weighted against uniform fitting (both landmark
  fits, before the cloud refinement);
- end to end at batch 1 (``--timing-only``): one 5,000-point cloud per call through the default pipeline, in a
  default process (no thread variables set).

The table is the default pipeline (yaw retries and the cloud refinement included); the landmark fit alone is
the column beside it.

    python benchmarks/bench_landmark_accuracy.py [--checkpoint PATH] [--samples N] [--icp-samples K]
    python benchmarks/bench_landmark_accuracy.py --timing-only [--timing-samples N]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from common import machine, machine_line, paired_gain, read_result, rerender, write_result
from omnifit_data.body import load_body_model
from omnifit_data.body.regions import REGION_NAMES
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.metrics import score_batch
from omnifit_model.fitting import fit_to_landmarks, fit_to_points
from omnifit_model.infer import LOW_CONFIDENCE_SPREAD_M, OmniFitPipeline

SPLITS = [("synth-cape-v1", 3.0), ("synth-4ddress-v1", 4.0)]


def run_split(pipe, model, name: str, n: int, batch: int = 16) -> dict:
    split = load_split(name)
    n = min(n, len(split))
    rows = {"v2v": [], "v2v_landmark_fit": [], "v2v_uniform": [], "v2v_no_retry": [], "retried": [], "mpjpe": [], "regions": {r: [] for r in REGION_NAMES}, "spread": [], "lmerr": [],
            "ids": [], "secs": 0.0}
    region = np.asarray(pipe.landmarks.region)
    for s in range(0, n, batch):
        samples = [split[i] for i in range(s, min(n, s + batch))]
        t0 = time.perf_counter()
        res = pipe([x.points for x in samples])  # the default: yaw retries for the low-confidence clouds
        rows["secs"] += time.perf_counter() - t0
        gv = np.stack([x.vertices for x in samples])
        gj = np.stack([x.joints for x in samples])
        sc = score_batch(res.vertices.numpy(), gv, res.joints.numpy(), gj, model.regions)
        rows["retried"] += [bool(b) for b in res.retried]
        if bool(res.retried.any()):  # the same clouds without retries (the same batch: the same point subsets)
            off = pipe([x.points for x in samples], yaw_retry="off")
            rows["v2v_no_retry"] += list(score_batch(off.vertices.numpy(), gv, off.joints.numpy(), gj, model.regions)["v2v_all_cm"])
        else:
            rows["v2v_no_retry"] += list(sc["v2v_all_cm"])
        lf = res.landmark_fit if res.landmark_fit is not None else res.fit  # before the cloud refinement
        rows["v2v_landmark_fit"] += list(score_batch(lf.vertices.numpy(), gv, lf.joints.numpy(), gj, model.regions)["v2v_all_cm"])
        uni = fit_to_landmarks(model, res.landmarks, pipe.ids)
        scu = score_batch(uni.vertices.numpy(), gv, uni.joints.numpy(), gj, model.regions)
        rows["v2v"] += list(sc["v2v_all_cm"])
        rows["v2v_uniform"] += list(scu["v2v_all_cm"])
        rows["mpjpe"] += list(sc["mpjpe_all_cm"])
        for r in REGION_NAMES:
            rows["regions"][r] += list(sc[f"v2v_{r}_cm"])
        gl = np.stack([x.vertices[pipe.landmarks.indices] for x in samples])
        pl = res.landmarks.numpy()
        rows["lmerr"].append(np.linalg.norm(pl - gl, axis=-1) * 100)
        # front/back diagnosis: the prediction turned 180 degrees about the vertical axis through its centre
        c = pl.mean(1, keepdims=True)
        flipped = (pl - c) * np.array([-1.0, 1.0, -1.0]) + c
        rows.setdefault("flip_better", []).extend(
            list(np.linalg.norm(flipped - gl, axis=-1).mean(1) < np.linalg.norm(pl - gl, axis=-1).mean(1)))
        rows["spread"].append(res.spread.numpy() * 100)
        rows["ids"] += [x.id for x in samples]
    le, sp = np.concatenate(rows["lmerr"]), np.concatenate(rows["spread"])
    corr = {r: float(np.corrcoef(sp[:, region == c].ravel(), le[:, region == c].ravel())[0, 1])
            for c, r in enumerate(REGION_NAMES)}
    corr["all"] = float(np.corrcoef(sp.ravel(), le.ravel())[0, 1])
    v, v0, rt = np.asarray(rows["v2v"]), np.asarray(rows["v2v_no_retry"]), np.asarray(rows["retried"])
    vl = np.asarray(rows["v2v_landmark_fit"])
    return {"n": n, "v2v_median": float(np.median(v)), "v2v_mean": float(v.mean()), "v2v_max": float(v.max()),
            "no_retry": {"v2v_median": float(np.median(v0)), "v2v_mean": float(v0.mean()), "v2v_max": float(v0.max()),
                         "retried": int(rt.sum()), "retried_better": int((v[rt] < v0[rt] - 1e-6).sum()),
                         "retried_worse": int((v[rt] > v0[rt] + 1e-6).sum()), "per_sample_v2v": [float(x) for x in v0]},
            "worst_id": rows["ids"][int(v.argmax())], "v2v_uniform_median": float(np.median(rows["v2v_uniform"])),
            "v2v_landmark_fit_median": float(np.median(vl)), "v2v_landmark_fit_max": float(vl.max()),
            "confidence_vs_uniform": paired_gain(np.asarray(rows["v2v_uniform"]), vl),
            "mpjpe_median": float(np.median(rows["mpjpe"])),
            "regions_median": {r: float(np.median(x)) for r, x in rows["regions"].items()},
            "landmark_error_mean": float(le.mean()), "share_better_turned_180": float(np.mean(rows["flip_better"])), "spread_error_corr": corr, "ms_per_scan": 1e3 * rows["secs"] / n,
            "per_sample_v2v": [float(x) for x in v]}


def icp_split(model, name: str, k: int) -> dict:
    split = load_split(name)
    v2v = []
    for i in range(min(k, len(split))):
        x = split[i]
        fit = fit_to_points(model, x.points)
        v2v.append(float(np.linalg.norm(fit.vertices[0].numpy() - x.vertices, axis=-1).mean() * 100))
    return {"n": len(v2v), "v2v_median": float(np.median(v2v)), "per_sample_v2v": v2v}


def timing(pipe, n: int, points: int = 5000) -> dict:
    """Milliseconds per cloud at batch 1: the first ``n`` clouds of every pinned split, ``points`` of each (seeded),
    one call of the default pipeline each, after one warm-up call."""
    import torch

    rng = np.random.default_rng(0)
    clouds = []
    for base, _ in SPLITS:
        for variant in ("", "-partial"):
            prepare_split(base + variant, progress=False)
            split = load_split(base + variant)
            for i in range(min(n, len(split))):
                p = split[i].points
                clouds.append(p[rng.choice(len(p), points, replace=len(p) < points)])
    pipe(clouds[0])
    load0 = os.getloadavg()
    ms, stages = [], {}
    for c in clouds:
        t0 = time.perf_counter()
        res = pipe(c)
        ms.append(1e3 * (time.perf_counter() - t0))
        for k, v in res.timings.items():
            stages.setdefault(k, []).append(1e3 * v)
    ms = np.asarray(ms)
    return {"clouds": len(ms), "per_split": n, "points": points, "ms_median": float(np.median(ms)), "ms_mean": float(ms.mean()),
            "ms_p90": float(np.percentile(ms, 90)), "ms_max": float(ms.max()),
            "stages_ms_median": {k: float(np.median(v)) for k, v in stages.items()},
            "load_avg_before": load0, "load_avg_after": os.getloadavg(), "torch_threads": torch.get_num_threads(),
            "refine": pipe.refine, "yaw_retry": pipe.yaw_retry, "machine": machine()}


def render(data: dict) -> str:
    """The Markdown section (``--render`` rebuilds it from the recorded JSON)."""
    lines, retry_lines = [], []
    for name, r in data["splits"].items():
        reg = r["regions_median"]
        lf = f"{r['v2v_landmark_fit_median']:.2f}" if "v2v_landmark_fit_median" in r else "-"
        lines.append(f"| {name} | {r['n']} | **{r['v2v_median']:.2f}** | {r['v2v_mean']:.2f} | {r['v2v_max']:.1f} | "
                     f"{r['mpjpe_median']:.2f} | {reg['body']:.2f} | {reg['head']:.2f} | {reg['hands']:.2f} | {lf} | "
                     f"{r['v2v_uniform_median']:.2f} | {r['landmark_error_mean']:.2f} | "
                     f"{r['spread_error_corr']['all']:.2f} | {r['ms_per_scan']:.0f} |")
        nr = r["no_retry"]
        retry_lines.append(f"| {name} | {nr['retried']} | {nr['retried_better']} / {nr['retried_worse']} | {nr['v2v_median']:.2f} | "
                           f"{r['v2v_median']:.2f} | {nr['v2v_mean']:.2f} | {r['v2v_mean']:.2f} | {nr['v2v_max']:.1f} | "
                           f"**{r['v2v_max']:.1f}** | {int((np.asarray(nr['per_sample_v2v']) > 15).sum())} | "
                           f"{int((np.asarray(r['per_sample_v2v']) > 15).sum())} |")
    m, load0 = data["machine"], data["load_avg_start"]
    load1 = data.get("load_avg_end", load0)
    meta = data.get("meta", {})
    refine = data.get("refine", "off")
    md = ["## Landmark model accuracy (`bench_landmark_accuracy.py`)", "",
          f"Machine: {machine_line(m)}; load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end"
          f"{' (other jobs shared the 2 cores: read ms per scan with care)' if max(load0[0], load1[0]) > 2.5 else ''}. "
          f"Checkpoint `{data['checkpoint']}` (step {meta.get('step')}, trained on data manifest "
          f"sha256 {str(meta.get('data_manifest_sha256'))[:12]}...). Held-out pinned splits (seeds disjoint from training), "
          "alignment none, V2V and MPJPE in cm, medians over samples unless named. The default pipeline in batches of 16 "
          f"(yaw retries `auto`, cloud refinement `{refine}`); *landmark fit*: the same clouds' fit before the refinement.", "",
          "| split | samples | V2V median [cm] | V2V mean [cm] | V2V max [cm] | MPJPE [cm] | body [cm] | head [cm] | hands [cm] | "
          "landmark fit V2V [cm] | V2V uniform weights [cm] | landmark error mean [cm] | corr(spread, error) | ms per scan |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *lines, ""]
    if "timing" in data:
        t = data["timing"]
        st = ", ".join(f"{k} {v:.0f}" for k, v in t["stages_ms_median"].items() if v >= 0.5)
        md += [f"End to end at batch 1 (`--timing-only`): a {t['points']:,}-point cloud per call of the default pipeline "
               f"(refinement `{t['refine']}`, yaw retries `{t['yaw_retry']}`), the first {t['per_split']} clouds of each "
               f"split ({t['clouds']} calls): median **{t['ms_median']:.0f} ms**, mean {t['ms_mean']:.0f} ms, 90th percentile "
               f"{t['ms_p90']:.0f} ms, max {t['ms_max']:.0f} ms, in a default process ({t['torch_threads']} torch threads). "
               f"Stage medians [ms]: {st}. Machine: {machine_line(t['machine'])}; load average {t['load_avg_before'][0]:.1f} "
               f"before, {t['load_avg_after'][0]:.1f} after.", ""]
    md += [f"Yaw retries (the default `yaw_retry=\"auto\"`: a cloud whose median predicted spread exceeds "
           f"{LOW_CONFIDENCE_SPREAD_M * 100:.0f} cm is predicted and fitted again at {data.get('retry_yaws', 8) - 1} further yaw turns, "
           "and the fit closest to the cloud is kept; `omnifit_model.yaw_retry`), against the same clouds without them "
           "(`yaw_retry=\"off\"`, the same batches and point subsets). The table above is with them; its ms per scan include them.", "",
           "| split | clouds retried | better / worse | V2V median, off [cm] | on [cm] | V2V mean, off [cm] | on [cm] | "
           "V2V max, off [cm] | on [cm] | clouds > 15 cm, off | on |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *retry_lines, ""]
    for base, target in SPLITS:
        s = data["splits"][base]
        md.append(f"- {base}: target V2V median <= {target} cm: **{'pass' if s['v2v_median'] <= target else 'fail'}** "
                  f"({s['v2v_median']:.2f}); partial / full = {data['splits'][base + '-partial']['v2v_median'] / s['v2v_median']:.2f} "
                  f"(target <= 1.5); against `fit_to_points` on its first {s['icp']['n']} samples: "
                  f"{s['icp']['v2v_median']:.2f} cm vs {s['icp']['omnifit_v2v_median_same_samples']:.2f} cm "
                  f"(ratio {s['icp']['v2v_median'] / s['icp']['omnifit_v2v_median_same_samples']:.2f}, target >= 2); "
                  f"worst sample {s['v2v_max']:.1f} cm (target <= 15).")
    md += ["", "Confidence-weighted against uniform fitting, paired on the same clouds and landmarks (both landmark fits, "
           "before any refinement): the mean gain is the per-sample V2V with uniform weights minus with the confidences "
           "(positive: the confidences help), with a 95 % bootstrap interval over samples (4,000 resamples, seed 0); medians "
           "of two close distributions can order either way, so the verdict reads the paired interval: full clouds pass when "
           "the interval reaches 0 or above (no worse), partial clouds when it lies above 0 (better).", "",
           "| split | V2V mean, uniform [cm] | confidences [cm] | mean gain [cm] | 95 % interval [cm] | clouds improved | verdict |",
           "|---|---:|---:|---:|---:|---:|---|"]
    for name, r in data["splits"].items():
        c = r["confidence_vs_uniform"]
        lo, hi = c["gain_ci95"]
        ok = lo > 0 if name.endswith("-partial") else hi >= 0
        md.append(f"| {name} | {c['mean_base']:.3f} | {c['mean_new']:.3f} | {c['gain_mean']:+.3f} | [{lo:+.3f}, {hi:+.3f}] | "
                  f"{100 * c['share_better']:.0f} % | {'pass' if ok else 'fail'} ({'better' if name.endswith('-partial') else 'no worse'}) |")
    md.append("")
    md.append("Front/back check: share of samples whose predicted landmarks fit the ground truth better after a 180-degree "
              "turn about the vertical axis: " + ", ".join(f"{n} {r['share_better_turned_180']:.2f}" for n, r in data["splits"].items()))
    md.append("")
    md.append("Spread-error correlation per region (Pearson, landmark level): " + "; ".join(
        f"{n}: " + ", ".join(f"{r} {v:.2f}" for r, v in data['splits'][n]['spread_error_corr'].items()) for n in data["splits"]))
    return "\n".join(md)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--icp-samples", type=int, default=16, help="fit_to_points costs ~10 s a sample: the first K samples")
    ap.add_argument("--timing-only", action="store_true", help="only the batch-1 timing (the recorded accuracy is kept)")
    ap.add_argument("--timing-samples", type=int, default=25, help="clouds per split for the batch-1 timing")
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    args = ap.parse_args()
    if args.render:
        rerender("bench_landmark_accuracy", render)
        return
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model)
    if args.timing_only:
        data = read_result("bench_landmark_accuracy")
        data["timing"] = timing(pipe, args.timing_samples)
        write_result("bench_landmark_accuracy", data, render(data))
        return
    data = {"machine": machine(), "load_avg_start": os.getloadavg(), "checkpoint": args.checkpoint, "refine": pipe.refine,
            "retry_yaws": pipe.retry_yaws, "meta": {k: v for k, v in pipe.meta.items() if k != "landmarks"}, "splits": {}}
    for base, target in SPLITS:
        for variant in ("", "-partial"):
            name = base + variant
            t0 = time.perf_counter()
            prepare_split(name, progress=False)
            r = run_split(pipe, model, name, args.samples)
            print(f"{name}: {r['n']} samples, V2V median {r['v2v_median']:.2f} cm ({time.perf_counter() - t0:.0f} s)", flush=True)
            data["splits"][name] = r
        t0 = time.perf_counter()
        icp = icp_split(model, base, args.icp_samples)
        print(f"{base}: fit_to_points on {icp['n']} samples, V2V median {icp['v2v_median']:.2f} cm ({time.perf_counter() - t0:.0f} s)", flush=True)
        net_same = float(np.median(data["splits"][base]["per_sample_v2v"][: icp["n"]]))
        data["splits"][base]["icp"] = {**icp, "omnifit_v2v_median_same_samples": net_same}
        data["splits"][base]["target_v2v_median"] = target
    data["load_avg_end"] = os.getloadavg()
    write_result("bench_landmark_accuracy", data, render(data))


if __name__ == "__main__":
    main()
