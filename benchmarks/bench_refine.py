"""Cloud refinement of the landmark fit (``refine="cloud"``) against the landmark fit alone, on the pinned splits.

For each split: the pipeline's landmark fit (confidence weights, yaw retries, ``refine="off"``), then the same clouds
and landmarks refined (:func:`omnifit_model.fitting.refine.refine_to_cloud`, default options); V2V per region and
MPJPE, the paired per-cloud gain with a 95 % bootstrap interval, the gate's levels, and the refinement's time per
cloud in batches of 16. The timing part (``--timing-only`` runs it alone, keeping the recorded accuracy) refines the
first clouds of every split one at a time, in this process as a user's would run it (no thread variables set), and
reads the load average before and after. ``--val`` runs the search the defaults were chosen by, on the validation
shards (``data/val_compact``, full and partial clouds of each sample, split by clothing preset), never on the pinned
splits.

    python benchmarks/bench_refine.py [--samples N] [--checkpoint PATH]
    python benchmarks/bench_refine.py --timing-only [--timing-samples N]
    python benchmarks/bench_refine.py --val [--val-root data/val_compact]
    python benchmarks/bench_refine.py --render
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from common import machine, machine_line, paired_gain, read_result, write_result
from omnifit_data.body import load_body_model
from omnifit_data.body.regions import REGION_NAMES
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.metrics import score_batch
from omnifit_model.fitting import RefineOptions, refine_to_cloud
from omnifit_model.fitting.refine import GATE_LEVELS
from omnifit_model.infer import OmniFitPipeline

SPLITS = ["synth-cape-v1", "synth-cape-v1-partial", "synth-4ddress-v1", "synth-4ddress-v1-partial"]
BATCH = 16
#: the validation search: one setting changed at a time from the defaults (RefineOptions fields)
SEARCH = [{}, {"gate": False}, {"gate_scale": 0.02}, {"weight": 0.1, "anchor": 1e-4}, {"weight": 0.1}, {"anchor": 1e-4},
          {"iterations": 3}, {"iterations": 8}, {"points": 1000}, {"points": 3000}, {"scale": 0.02}, {"scale": 0.05},
          {"offset": 0.0}, {"offset": 0.01}, {"loose": 0.015}, {"loose": 0.025}, {"one_sided": 0.4},
          {"foot_offset": 0.005, "scalp_offset": 0.005}, {"foot_offset": 0.02}, {"foot_offset": 0.04}, {"scalp_offset": 0.005},
          {"scalp_offset": 0.015}]


@dataclasses.dataclass
class Case:
    """One batch of clouds with their landmark fit and ground truth (metres)."""

    fit: object  # FitResult of the pipeline, refine off
    landmarks: torch.Tensor
    confidence: torch.Tensor
    points: torch.Tensor  # [B,N,3] float64
    vertices: np.ndarray
    joints: np.ndarray


def landmark_fits(pipe, clouds: list[np.ndarray], vertices: np.ndarray, joints: np.ndarray) -> list[Case]:
    """The pipeline's landmark fits of ``clouds`` in batches (the refinement off)."""
    out = []
    for s in range(0, len(clouds), BATCH):
        batch = clouds[s : s + BATCH]
        with torch.no_grad():
            res = pipe(batch, refine="off")
        n = min(len(c) for c in batch)
        pts = torch.stack([torch.from_numpy(np.asarray(c[:n])) for c in batch]).double()
        out.append(Case(res.fit, res.landmarks, res.confidence, pts, vertices[s : s + BATCH], joints[s : s + BATCH]))
    return out


def evaluate(model, ids, cases: list[Case], options: RefineOptions, seed: int) -> dict:
    """V2V and MPJPE before and after, per region, the paired gain, the gate's levels and seconds per cloud."""
    rows = {k: {"v2v": [], "mpjpe": [], **{r: [] for r in REGION_NAMES}} for k in ("landmark fit", "refined")}
    secs, levels, n = 0.0, [], 0
    for c in cases:
        t0 = time.perf_counter()
        ref, info = refine_to_cloud(model, c.fit, c.landmarks, ids, c.confidence, c.points, options, return_info=True)
        secs += time.perf_counter() - t0
        levels.append(info.gate)
        n += c.fit.batch_size
        for key, fit in (("landmark fit", c.fit), ("refined", ref)):
            sc = score_batch(fit.vertices.numpy(), c.vertices, fit.joints.numpy(), c.joints, model.regions)
            rows[key]["v2v"] += list(sc["v2v_all_cm"])
            rows[key]["mpjpe"] += list(sc["mpjpe_all_cm"])
            for r in REGION_NAMES:
                rows[key][r] += list(sc[f"v2v_{r}_cm"])
    lev = np.bincount(np.concatenate(levels), minlength=len(GATE_LEVELS))
    out = {"n": n, "refine_ms_per_cloud_batch16": 1e3 * secs / n, "gate": dict(zip(GATE_LEVELS, lev.tolist()))}
    for key, d in rows.items():
        v = np.asarray(d["v2v"])
        out[key] = {"v2v_median": float(np.median(v)), "v2v_mean": float(v.mean()), "v2v_max": float(v.max()),
                    "mpjpe_median": float(np.median(d["mpjpe"])), "regions_median": {r: float(np.median(d[r])) for r in REGION_NAMES},
                    "clouds_above_15cm": int((v > 15).sum()), "per_sample_v2v": [float(x) for x in v]}
    out["gain"] = paired_gain(np.asarray(rows["landmark fit"]["v2v"]), np.asarray(rows["refined"]["v2v"]))
    return out


def split_cases(pipe, name: str, n: int) -> list[Case]:
    prepare_split(name, progress=False)
    split = load_split(name)
    samples = [split[i] for i in range(min(n, len(split)))]
    return landmark_fits(pipe, [s.points for s in samples], np.stack([s.vertices for s in samples]),
                         np.stack([s.joints for s in samples]))


def timing(pipe, model, ids, n: int) -> dict:
    """Milliseconds per cloud at batch 1 (the first ``n`` clouds of every split, each refined once after a warm-up)."""
    cases = []
    for name in SPLITS:
        cases += split_cases(pipe, name, n)
    singles = [(_take(c.fit, b), c.landmarks[b : b + 1], c.confidence[b : b + 1], c.points[b : b + 1])
               for c in cases for b in range(c.fit.batch_size)]
    f, lm, cf, p = singles[0]
    refine_to_cloud(model, f, lm, ids, cf, p)  # warm: kernels loaded, buffers built
    load0 = os.getloadavg()
    ms = []
    for f, lm, cf, p in singles:
        t0 = time.perf_counter()
        refine_to_cloud(model, f, lm, ids, cf, p)
        ms.append(1e3 * (time.perf_counter() - t0))
    ms = np.asarray(ms)
    return {"clouds": len(ms), "per_split": n, "ms_median": float(np.median(ms)), "ms_mean": float(ms.mean()),
            "ms_p90": float(np.percentile(ms, 90)), "ms_max": float(ms.max()), "load_avg_before": load0,
            "load_avg_after": os.getloadavg(), "torch_threads": torch.get_num_threads(), "machine": machine()}


def _take(fit, b: int):
    """Body ``b`` of a FitResult as a batch of one."""
    one = slice(b, b + 1)
    conv = None if fit.converged is None else fit.converged[one]
    return dataclasses.replace(fit, params=fit.params.map(lambda a: a[one]), vertices=fit.vertices[one], joints=fit.joints[one],
                               residuals=fit.residuals[one], converged=conv)


def val_cases(pipe, root: Path) -> dict[str, list[Case]]:
    """The validation shards' clouds by (full or partial) x (clothing preset), with their landmark fits."""
    import h5py
    import hdf5plugin  # noqa: F401  (registers the shards' compression filters)

    manifest = json.loads((root / "manifest.json").read_text())
    groups: dict[str, tuple[list, list, list]] = {}
    for sh in manifest["shards"]:
        with h5py.File(root / sh["file"], "r") as f:
            presets = [json.loads(m)["preset"] for m in f["meta"][:]]
            verts, joints = f["vertices"][:], f["joints"][:]
            for kind in ("full", "partial"):
                pts = f[f"points_{kind}"][:]
                for i, p in enumerate(presets):
                    g = groups.setdefault(f"{p} {kind}", ([], [], []))
                    g[0].append(pts[i])
                    g[1].append(verts[i])
                    g[2].append(joints[i])
    return {k: landmark_fits(pipe, c, np.stack(v), np.stack(j)) for k, (c, v, j) in sorted(groups.items())}


def render(data: dict) -> str:
    """The Markdown section of a result (``--render`` rebuilds it from the JSON)."""
    o = data["options"]
    lines = []
    for name, r in data.get("splits", {}).items():
        for key in ("landmark fit", "refined"):
            q = r[key]
            reg = q["regions_median"]
            lines.append(f"| {name} | {key} | **{q['v2v_median']:.2f}** | {q['v2v_mean']:.2f} | {q['v2v_max']:.1f} | "
                         f"{q['mpjpe_median']:.2f} | {reg['body']:.2f} | {reg['head']:.2f} | {reg['hands']:.2f} | "
                         f"{q['clouds_above_15cm']} | |")
        g = r["gain"]
        gate = ", ".join(f"{v} {k}" for k, v in r["gate"].items())
        lines.append(f"| | paired gain | {g['gain_mean']:+.3f} [{g['gain_ci95'][0]:+.3f}, {g['gain_ci95'][1]:+.3f}] | "
                     f"{g['share_better'] * 100:.0f} % better | | | | | | | gate: {gate}; {r['refine_ms_per_cloud_batch16']:.0f} ms per cloud |")
    md = ["## Cloud refinement of the landmark fit (`bench_refine.py`)", ""]
    if "splits" in data:
        m = data["machine"]
        md += [f"Machine: {machine_line(m)}; load average {data['load_avg_start'][0]:.1f} at the start, "
               f"{data['load_avg_end'][0]:.1f} at the end. Checkpoint `{data['checkpoint']}`; the pipeline's landmark fit "
               "(confidence weights, yaw retries, `refine=\"off\"`), then `refine_to_cloud` (`omnifit_model.fitting.refine`, "
               f"default options: weight {o['weight']}, {o['iterations']} Levenberg-Marquardt iterations, {o['points']} points, "
               f"gate at {o['loose'] * 100:.1f} cm loose and {o['one_sided']} one-sided) on the same clouds and landmarks, "
               f"in batches of {BATCH}. Pinned held-out splits, {data['samples']} samples each, alignment none; V2V and MPJPE "
               "in cm, medians over samples unless named; the paired gain is the mean per-cloud V2V of the landmark fit minus "
               "the refined one (positive: the refinement helps) with its 95 % bootstrap interval; the gate's levels count "
               "the clouds it found tight, loose, and loose seen from one side.", "",
               "| split | fit | V2V median [cm] | V2V mean [cm] | V2V max [cm] | MPJPE [cm] | body [cm] | head [cm] | hands [cm] | clouds > 15 cm | |",
               "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|", *lines, ""]
    if "timing" in data:
        t = data["timing"]
        md += [f"Time per cloud at batch 1 (`--timing-only`): median **{t['ms_median']:.0f} ms**, mean {t['ms_mean']:.0f} ms, "
               f"90th percentile {t['ms_p90']:.0f} ms, max {t['ms_max']:.0f} ms over {t['clouds']} clouds (the first "
               f"{t['per_split']} of each split, each refined once), in a default process ({t['torch_threads']} torch threads; "
               "the refinement runs single-threaded inside the call). Machine: "
               f"{machine_line(t['machine'])}; load average {t['load_avg_before'][0]:.1f} before, {t['load_avg_after'][0]:.1f} after.", ""]
    if "val" in data:
        v = data["val"]
        groups = list(v["runs"][0]["groups"])
        head = " | ".join(f"{g} [cm]" for g in groups)
        md += [f"The search (`--val`, on the validation shards `{v['root']}`, {v['samples']} samples, each as a full and a "
               "partial cloud, by clothing preset; never the pinned splits): each row changes one setting from the "
               "defaults; V2V median landmark fit -> refined, and the paired mean gain [cm].", "",
               f"| setting | {head} | mean gain [cm] | ms per cloud (batch {BATCH}) |", "|---|" + "---:|" * (len(groups) + 2)]
        for run in v["runs"]:
            cells = " | ".join(f"{q['before']:.2f} -> {q['after']:.2f} ({q['gain']:+.2f})" for q in run["groups"].values())
            name = ", ".join(f"{k}={val}" for k, val in run["changed"].items()) or "defaults"
            md.append(f"| {name} | {cells} | {np.mean([q['gain'] for q in run['groups'].values()]):+.3f} | {run['ms']:.0f} |")
        md.append("")
    return "\n".join(md)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--samples", type=int, default=200, help="clouds per split for the accuracy")
    ap.add_argument("--timing-samples", type=int, default=25, help="clouds per split for the batch-1 timing")
    ap.add_argument("--timing-only", action="store_true", help="only the batch-1 timing (the recorded accuracy is kept)")
    ap.add_argument("--val", action="store_true", help="only the search on the validation shards")
    ap.add_argument("--val-root", default="data/val_compact")
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    args = ap.parse_args()
    data = read_result("bench_refine")
    if args.render:
        write_result("bench_refine", data, render(data))
        return
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model)
    opts = RefineOptions()
    data["options"] = dataclasses.asdict(opts)
    if args.val:
        root = Path(args.val_root)
        cases = val_cases(pipe, root)
        runs = []
        for changed in SEARCH:
            o = dataclasses.replace(opts, **changed)
            res = {k: evaluate(model, pipe.ids, c, o, pipe.seed) for k, c in cases.items()}
            groups = {k: {"before": r["landmark fit"]["v2v_median"], "after": r["refined"]["v2v_median"],
                          "gain": r["gain"]["gain_mean"], "ci95": r["gain"]["gain_ci95"], "gate": r["gate"]} for k, r in res.items()}
            ms = float(np.mean([r["refine_ms_per_cloud_batch16"] for r in res.values()]))
            runs.append({"changed": changed, "groups": groups, "ms": ms})
            print(changed or "defaults", {k: round(q["gain"], 3) for k, q in groups.items()}, flush=True)
        data["val"] = {"root": str(root), "samples": sum(c.fit.batch_size for c in next(iter(cases.values()))) * 2,
                       "machine": machine(), "runs": runs}
    elif args.timing_only:
        data["timing"] = timing(pipe, model, pipe.ids, args.timing_samples)
    else:
        data.update({"machine": machine(), "load_avg_start": os.getloadavg(), "checkpoint": args.checkpoint,
                     "samples": args.samples, "splits": {}})
        for name in SPLITS:
            t0 = time.perf_counter()
            r = evaluate(model, pipe.ids, split_cases(pipe, name, args.samples), opts, pipe.seed)
            data["splits"][name] = r
            print(f"{name}: {r['n']} samples, V2V median {r['landmark fit']['v2v_median']:.2f} -> {r['refined']['v2v_median']:.2f} cm "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        data["load_avg_end"] = os.getloadavg()
        data["timing"] = timing(pipe, model, pipe.ids, args.timing_samples)
    write_result("bench_refine", data, render(data))


if __name__ == "__main__":
    main()
