"""Scale handling on the scale-distorted pinned splits: the scale predictor against the global-scale fit.

The ``-scaled`` variants of the pinned held-out splits (``synth-cape-v1-scaled``, ``synth-4ddress-v1-scaled``:
200 samples each, seeds disjoint from every training config) give each cloud renormalised to
[-0.9, 0.9]; ``X_metric = X_norm * scale + center``. Measured in one run:

- relative scale error ``|f / scale - 1|`` of the predicted factor ``f`` (median, p95; target <= 3 %, <= 10 %);
- V2V after fitting with four scale treatments: the true scale, the predicted one, none (the normalised
  cloud taken as metres) and the global-scale fit (``fit_to_landmarks(solve_scale=True)``, no predictor);
  target: predicted within 1.3x of true. Twice: on the samples' ground-truth landmarks (rescaled into the
  normalised frame: isolates the scale effect) and on the landmark network's (compact-v1) predictions.
  V2V compares in the cloud's box-centred metric frame (prediction vs ground truth minus ``center``).
- ms per stage at 5k points (batch 1): prepare, scale predictor, landmark network, fit.

    python benchmarks/bench_scale.py [--samples N] [--checkpoint default] [--scale-checkpoint default]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from common import machine, machine_line, rerender, time_it, write_result
from omnifit_data.body import load_body_model
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_model.fitting import fit_to_landmarks
from omnifit_model.infer import OmniFitPipeline, confidence_from_spread

SPLITS = ("synth-cape-v1-scaled", "synth-4ddress-v1-scaled")
TREATMENTS = ("true", "predicted", "none", "global_fit")
#: the targets the acceptance line checks: scale error median and p95 [%], predicted / true V2V
TARGETS = {"median": 3.0, "p95": 10.0, "ratio": 1.3}
NOISE_CM = (1.0, 2.0)  # the global-scale fit on ground-truth landmarks plus isotropic noise of this sigma per coordinate


def _v2v_cm(verts: torch.Tensor, gt: np.ndarray) -> np.ndarray:
    return np.linalg.norm(verts.detach().cpu().double().numpy() - gt, axis=-1).mean(-1) * 100.0


def _fits(model, ids, lm_norm: torch.Tensor, true: np.ndarray, pred: np.ndarray, weights=None) -> dict[str, tuple]:
    """V2V inputs of the four treatments: {name: (vertices [B,V,3] metric centred, seconds)} for landmarks in
    the normalised frame ``lm_norm`` [B,M,3]."""
    out = {}
    for name, f in (("true", true), ("predicted", pred), ("none", np.ones_like(true))):
        t0 = time.perf_counter()
        res = fit_to_landmarks(model, lm_norm * torch.from_numpy(f)[:, None, None], ids, weights=weights)
        out[name] = (res.vertices, time.perf_counter() - t0)
    t0 = time.perf_counter()
    res = fit_to_landmarks(model, lm_norm, ids, weights=weights, solve_scale=True)
    out["global_fit"] = (res.vertices, time.perf_counter() - t0, 1.0 / res.scale.numpy())
    return out


def run_split(pipe: OmniFitPipeline, model, name: str, n: int, batch: int, n_fit: int) -> dict:
    """Scale errors on the first ``n`` samples; the fits (four treatments x two landmark sources) on the first ``n_fit``."""
    split = load_split(name)
    n = min(n, len(split))
    n_fit = min(n_fit, n)
    unfitted = []  # (id, true, predicted): the predictor alone on the samples past the fitted ones
    for s in range(n_fit, n, 64):
        more = [split[i] for i in range(s, min(n, s + 64))]
        p = pipe.predict_scale([x.points for x in more]).numpy()
        unfitted += list(zip([x.id for x in more], [float(x.scale) for x in more], map(float, p)))
    ids = pipe.ids
    rows: dict[str, list] = {"true": [], "pred": [], "global_factor": [], "global_factor_net": [], "ids": [],
                             **{f"global_factor_noise_{c:g}cm": [] for c in NOISE_CM}}
    gen = torch.Generator().manual_seed(sum(map(ord, name)))
    v2v = {src: {t: [] for t in TREATMENTS} for src in ("gt_landmarks", "net_landmarks")}
    secs = {t: 0.0 for t in TREATMENTS}
    secs["predict_scale"] = 0.0
    for s in range(0, n_fit, batch):
        samples = [split[i] for i in range(s, min(n_fit, s + batch))]
        true = np.array([x.scale for x in samples], np.float64)
        centre = np.stack([x.center for x in samples]).astype(np.float64)
        gt = np.stack([x.vertices for x in samples]).astype(np.float64) - centre[:, None]
        clouds = [x.points for x in samples]
        t0 = time.perf_counter()
        pred = pipe.predict_scale(clouds).numpy()
        secs["predict_scale"] += time.perf_counter() - t0
        rows["true"] += list(true)
        rows["pred"] += list(pred)
        rows["ids"] += [x.id for x in samples]
        # ground-truth landmarks, as they sit in the normalised cloud's frame
        gl = torch.from_numpy(np.stack([(x.landmarks.astype(np.float64) - x.center) / x.scale for x in samples]))
        # the network's landmarks and confidences (scale-invariant: it reads the normalised cloud), in that frame
        lm, spread = pipe.predict_landmarks(clouds)
        conf = confidence_from_spread(spread.double() * torch.from_numpy(true)[:, None])  # spreads in metres at the true size
        for src, L, w in (("gt_landmarks", gl, None), ("net_landmarks", lm.double(), conf)):
            fits = _fits(model, ids, L, true, pred, w)
            for t, (verts, dt, *extra) in fits.items():
                v2v[src][t] += list(_v2v_cm(verts, gt))
                secs[t] += dt
                if t == "global_fit":
                    rows["global_factor" if src == "gt_landmarks" else "global_factor_net"] += list(extra[0])
        # how accurate must landmarks be for the global-scale fit? ground truth plus isotropic noise (metric sigma)
        for c in NOISE_CM:
            noise = torch.randn(gl.shape, generator=gen, dtype=torch.float64) * (c / 100.0 / torch.from_numpy(true))[:, None, None]
            res = fit_to_landmarks(model, gl + noise, ids, solve_scale=True)
            rows[f"global_factor_noise_{c:g}cm"] += list(1.0 / res.scale.numpy())
        print(f"  {name}: {len(rows['true'])}/{n_fit} fitted", flush=True)
    gfac = np.asarray(rows["global_factor"])
    fitted_true = np.asarray(rows["true"])
    gerr = np.abs(gfac / fitted_true - 1) * 100

    def pct(f) -> dict:
        e = np.abs(np.asarray(f) / fitted_true - 1) * 100
        return {"median": float(np.median(e)), "p95": float(np.percentile(e, 95))}

    # references on the fitted samples: the global-scale fit on the network's landmarks and on noisy ground truth,
    # and the best constant factor (the geometric mean of these samples' true factors: an oracle no method has)
    refs = {"global_fit_net_landmarks": pct(rows["global_factor_net"]),
            **{f"global_fit_gt_noise_{c:g}cm": pct(rows[f"global_factor_noise_{c:g}cm"]) for c in NOISE_CM},
            "best_constant": pct(np.full_like(fitted_true, np.exp(np.log(fitted_true).mean())))}
    rows["ids"] += [e[0] for e in unfitted]
    rows["true"] += [e[1] for e in unfitted]
    rows["pred"] += [e[2] for e in unfitted]
    true, pred = np.asarray(rows["true"]), np.asarray(rows["pred"])
    err = np.abs(pred / true - 1) * 100
    med = {src: {t: float(np.median(v)) for t, v in d.items()} for src, d in v2v.items()}
    return {"n": n, "n_fit": n_fit, "scale_error_pct": {"median": float(np.median(err)), "p95": float(np.percentile(err, 95)),
                                         "mean": float(err.mean()), "max": float(err.max())},
            "global_fit_scale_error_pct": {"median": float(np.median(gerr)), "p95": float(np.percentile(gerr, 95)),
                                           "on": "ground-truth landmarks, fitted samples"},
            "scale_error_references_pct": refs,
            "scale_error_pct_fitted_samples": {"median": float(np.median(err[:n_fit])), "p95": float(np.percentile(err[:n_fit], 95))},
            "true_scale_range": [float(true.min()), float(true.max())],
            "v2v_median_cm": med, "v2v_mean_cm": {src: {t: float(np.mean(v)) for t, v in d.items()} for src, d in v2v.items()},
            "ratio_predicted_over_true": {src: med[src]["predicted"] / med[src]["true"] for src in med},
            "seconds": secs, "per_sample": {"id": rows["ids"], "true": list(map(float, true)), "pred": list(map(float, pred)),
                                            "global_factor": list(map(float, gfac)),
                                            "global_factor_net": list(map(float, rows["global_factor_net"])),
                                            **{f"v2v_{src}_{t}": list(map(float, v)) for src, d in v2v.items() for t, v in d.items()}}}


def stage_times(pipe: OmniFitPipeline, split_name: str, repeats: int) -> dict:
    """ms per stage at 5k points, batch 1 (median over ``repeats`` calls of the pipeline with scale='predict')."""
    x = load_split(split_name)[0].points
    assert len(x) >= 5000
    runs = []
    pipe(x)  # warm-up
    for _ in range(repeats):
        runs.append(pipe(x).timings)
    out = {k: 1e3 * float(np.median([r[k] for r in runs])) for k in runs[0]}
    out["total"] = sum(out.values())
    snet = pipe.scale_net
    xs = torch.from_numpy(np.asarray(x[: pipe.scale_points], np.float32))[None]
    from omnifit_model.net.normalize import normalize_cloud

    xn = normalize_cloud(xs)[0]
    with torch.no_grad():
        t = time_it(lambda: snet(xn), repeats=repeats)
    out["scale_network_only"] = 1e3 * t["median_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=200, help="samples per split (200: all)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--fit-samples", type=int, default=64, help="samples per split that are also fitted (4 treatments x 2 landmark sources)")
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--scale-checkpoint", default="default")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--render", action="store_true", help="only rewrite results/bench_scale.md from results/bench_scale.json")
    args = ap.parse_args()
    if args.render:
        return rerender("bench_scale", render)
    torch.set_num_threads(1)
    m = machine()
    load0 = os.getloadavg()
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model, scale="predict", scale_checkpoint=args.scale_checkpoint)
    data = {"machine": m, "load_avg_start": load0, "checkpoint": args.checkpoint, "scale_checkpoint": args.scale_checkpoint,
            "scale_meta": pipe.meta.get("scale_predictor"), "network_step": pipe.meta.get("step"),
            "scale_points": pipe.scale_points, "splits": {}}
    t_all = time.perf_counter()
    for name in SPLITS:
        t0 = time.perf_counter()
        prepare_split(name, progress=False)
        r = run_split(pipe, model, name, args.samples, args.batch, args.fit_samples)
        e = r["scale_error_pct"]
        print(f"{name}: {r['n']} samples, scale error median {e['median']:.2f} % p95 {e['p95']:.2f} % "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        data["splits"][name] = r
    data["stages_ms"] = stage_times(pipe, SPLITS[0], args.repeats)
    data["load_avg_end"] = os.getloadavg()
    data["wall_s"] = time.perf_counter() - t_all
    data["args"] = vars(args)
    write_result("bench_scale", data, render(data))


def render(data: dict) -> str:
    """The Markdown section of a result (``--render``: again from ``results/bench_scale.json``)."""
    m, load0, args = data["machine"], data["load_avg_start"], argparse.Namespace(**data["args"])
    busy = " (other jobs shared the 2 cores)" if max(load0[0], data["load_avg_end"][0]) > 2.5 else ""
    net = f"landmark network `{args.checkpoint}`" + (f" (step {data['network_step']})" if data.get("network_step") else "")
    md = ["## Scale handling (`bench_scale.py`)", "",
          f"Machine: {machine_line(m)}; load average {load0[0]:.1f} at the start, {data['load_avg_end'][0]:.1f} at the end"
          f"{busy}. Scale predictor `" + args.scale_checkpoint + f"` (step "
          f"{(data.get('scale_meta') or {}).get('step')}), {net}. Pinned held-out "
          "`-scaled` splits (clouds renormalised to [-0.9, 0.9], 5,000 points, seeds disjoint from training); "
          "relative scale error = |predicted factor / true factor - 1|.", "",
          "| split | samples | scale error median [%] | p95 [%] | mean [%] | max [%] | global-fit scale error median [%] | p95 [%] |",
          "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in data["splits"].items():
        e, g = r["scale_error_pct"], r["global_fit_scale_error_pct"]
        md.append(f"| {name} | {r['n']} | **{e['median']:.2f}** | **{e['p95']:.2f}** | {e['mean']:.2f} | {e['max']:.1f} | "
                  f"{g['median']:.2f} | {g['p95']:.2f} |")
    md += ["", "The global-scale fit's scale error is measured on the ground-truth landmarks of the fitted samples (below).", "",
           "V2V median [cm] after fitting (alignment none, in the cloud's box-centred metric frame), by scale treatment, on the "
           "first fitted samples of each split (the predictor's scale error on those samples beside it):", "",
           "| split | fitted samples | landmarks | true scale | predicted scale | no scale handling | global-scale fit | "
           "predicted / true | scale error median on them [%] |",
           "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in data["splits"].items():
        for src, label in (("gt_landmarks", "ground truth (rescaled)"), ("net_landmarks", "the landmark network")):
            v = r["v2v_median_cm"][src]
            ratio = f"{r['ratio_predicted_over_true'][src]:.2f}" if v["true"] >= 0.05 else "n/a (exact fit)"
            md.append(f"| {name} | {r['n_fit']} | {label} | {v['true']:.2f} | **{v['predicted']:.2f}** | {v['none']:.2f} | "
                      f"{v['global_fit']:.2f} | {ratio} | "
                      f"{r['scale_error_pct_fitted_samples']['median']:.2f} |")
    if all("scale_error_references_pct" in r for r in data["splits"].values()):
        md += ["", "What the scale can be read from, on the same fitted samples: scale error [%] (median / p95) of the "
               "predictor, of the global-scale fit on the network's landmarks, on the ground-truth landmarks plus isotropic "
               "Gaussian noise (sigma per coordinate, metric), and of the best constant factor (the geometric mean of these "
               "samples' true factors: an oracle, not a method).", "",
               "| split | predictor | global fit, network landmarks | " + " | ".join(f"global fit, ground truth + {c:g} cm noise" for c in NOISE_CM)
               + " | best constant |", "|---|" + "---:|" * (3 + len(NOISE_CM))]
        for name, r in data["splits"].items():
            ref, own = r["scale_error_references_pct"], r["scale_error_pct_fitted_samples"]
            cells = [own, ref["global_fit_net_landmarks"], *(ref[f"global_fit_gt_noise_{c:g}cm"] for c in NOISE_CM), ref["best_constant"]]
            md.append(f"| {name} | " + " | ".join(f"{c['median']:.2f} / {c['p95']:.1f}" for c in cells) + " |")
    st = data["stages_ms"]
    md += ["", f"ms per stage at 5k points, batch 1 (median of {args.repeats}, `scale='predict'`): prepare {st['prepare']:.1f}, "
           f"scale predictor {st['scale']:.1f} (network alone {st['scale_network_only']:.1f} on {data.get('scale_points', 2048)} points), "
           f"landmark network {st['network']:.1f}, fit {st['fit']:.1f}, total {st['total']:.1f}.", "",
           f"Acceptance: median <= {TARGETS['median']:g} %: " + ", ".join(
               f"{n} {'pass' if r['scale_error_pct']['median'] <= TARGETS['median'] else 'fail'}" for n, r in data["splits"].items())
           + f"; p95 <= {TARGETS['p95']:g} %: " + ", ".join(
               f"{n} {'pass' if r['scale_error_pct']['p95'] <= TARGETS['p95'] else 'fail'}" for n, r in data["splits"].items())
           + f"; V2V predicted within {TARGETS['ratio']:g}x of true (network landmarks): " + ", ".join(
               f"{n} {'pass' if r['ratio_predicted_over_true']['net_landmarks'] <= TARGETS['ratio'] else 'fail'}"
               for n, r in data["splits"].items()) + "."]
    return "\n".join(md)


if __name__ == "__main__":
    main()
