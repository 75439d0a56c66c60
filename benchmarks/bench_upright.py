"""Any upright convention, and not-a-human: ``OmniFitPipeline(up="auto")`` and the not-a-human measures.

1. **Up axis.** 64 clouds per pinned family (every third sample: 0, 3, ..., 189), upright with the up given
   (+Y, the reference) and, without it (``up="auto"``), upright, Z-up, X-up and upside down (-Y-up): rotated
   copies, the ground truth rotated with them. V2V median / mean per variant and its delta to the reference
   (acceptance: within 0.2 cm), the share of clouds whose chosen up is the true one (within 1 degree), the
   candidates tried. Full clouds, and the partial ones where the split is there.
2. **Cost.** ms per cloud on upright clouds at batch 1 and batch 32, the up given against ``"auto"``, and the
   not-a-human measures' own time.
3. **Not a human.** The measures (:func:`omnifit_model.fitting.plausibility.not_human_measures`) on every cloud of
   the pinned splits (upright, ``up="auto"`` as ``fit scan`` runs it) and on the objects of
   :mod:`omnifit_model.testing.objects` (up given and auto): flags per split (acceptance: 0 on the 400 full
   clouds) and per object (acceptance: 4 of 4), and each measure's largest value on the people against its
   limit and the objects' values.

    python benchmarks/bench_upright.py [--samples 64] [--calibration 200] [--no-partial] [--checkpoint default]
    python benchmarks/bench_upright.py --timing-only      # the cost part alone (the recorded accuracy kept)
    python benchmarks/bench_upright.py --render
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from common import machine, machine_line, read_result, rerender, write_result
from omnifit_data.body import load_body_model
from omnifit_eval.datasets import load_split
from omnifit_model.fitting.plausibility import NOT_HUMAN_LIMITS, SINGLE_VIEW_MAX_FULL
from omnifit_model.infer import OmniFitPipeline
from omnifit_model.testing.objects import (
    OBJECTS,
    box_cloud,
    chair_cloud,
    cylinder_cloud,
    two_people_cloud,
)

FAMILIES = ("synth-cape-v1", "synth-4ddress-v1")
#: name -> rotation taking the upright (+Y) cloud into that convention (row vectors: x @ R.T)
ROTATIONS = {
    "upright": np.eye(3),
    "z-up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # +Y -> +Z
    "x-up": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # +Y -> +X
    "-y-up": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),  # upside down (a camera frame)
}
MEASURES = ("convex_share", "far_upper_share", "head_uncovered", "landmark_rms_m", "single_view_share")


def v2v_cm(res, gt: np.ndarray) -> np.ndarray:
    return np.linalg.norm(res.vertices.double().numpy() - gt, axis=-1).mean(1) * 100


def run_batches(pipe, clouds: np.ndarray, batch: int, **kw) -> list:
    return [pipe(clouds[s : s + batch], **kw) for s in range(0, len(clouds), batch)]


def cat(results, field: str) -> np.ndarray:
    return np.concatenate([getattr(r, field).double().numpy() if getattr(r, field).is_floating_point()
                           else getattr(r, field).numpy() for r in results])


def human_rows(results) -> dict[str, list[float]]:
    return {k: [float(x) for r in results for x in r.human[k]] for k in MEASURES}


def up_axis(pipe, split, ids: list[int], calib: list, batch: int) -> dict:
    """Part 1 on one split; ``calib``: the upright auto results of every sample (for the upright variant)."""
    clouds = np.stack([split[i].points for i in ids]).astype(np.float64)
    gt = np.stack([split[i].vertices for i in ids]).astype(np.float64)
    t0 = time.perf_counter()
    ref = run_batches(pipe, clouds, batch)  # the up given (+Y)
    ref_s = time.perf_counter() - t0
    ref_v = np.concatenate([v2v_cm(r, g) for r, g in zip(ref, np.split(gt, range(batch, len(gt), batch)))])
    out = {"n": len(ids), "reference": {"v2v_median": float(np.median(ref_v)), "v2v_mean": float(ref_v.mean()),
                                        "ms_per_cloud": 1e3 * ref_s / len(ids), "per_sample_v2v": ref_v.tolist()},
           "variants": {}}
    for name, R in ROTATIONS.items():
        t0 = time.perf_counter()
        if name == "upright":
            res = [calib[i] for i in ids]  # single-cloud results of the calibration pass (same clouds, same call)
            secs = float("nan")
        else:
            res = run_batches(pipe, clouds @ R.T, batch, up="auto")
            secs = time.perf_counter() - t0
        if name == "upright":
            v = np.array([float(v2v_cm(r, g[None])[0]) for r, g in zip(res, gt)])
            up = np.stack([r.up[0].numpy() for r in res])
            tried = np.array([int(r.up_tried[0]) for r in res])
        else:
            v = np.concatenate([v2v_cm(r, g @ R.T) for r, g in zip(res, np.split(gt, range(batch, len(gt), batch)))])
            up, tried = cat(res, "up"), cat(res, "up_tried")
        true_up = R @ np.array([0.0, 1.0, 0.0])
        ang = np.degrees(np.arccos(np.clip(up @ true_up, -1.0, 1.0)))
        out["variants"][name] = {
            "v2v_median": float(np.median(v)), "v2v_mean": float(v.mean()),
            "delta_median": float(np.median(v) - np.median(ref_v)), "delta_mean": float(v.mean() - ref_v.mean()),
            "up_exact": int((ang < 1.0).sum()), "up_within_30deg": int((ang < 30.0).sum()), "up_angle_max": float(ang.max()),
            "tried_mean": float(tried.mean()), "tried_1": int((tried == 1).sum()), "ms_per_cloud": 1e3 * secs / len(ids),
            "worse_by_1cm": int((v > ref_v + 1.0).sum()), "per_sample_v2v": v.tolist(),
            "wrong_up_ids": [int(ids[k]) for k in np.nonzero(ang >= 1.0)[0]]}
        print(f"  {name}: V2V median {np.median(v):.2f} (ref {np.median(ref_v):.2f}), mean {v.mean():.2f} "
              f"(ref {ref_v.mean():.2f}), up exact {(ang < 1.0).sum()}/{len(ids)}, tried {tried.mean():.2f}", flush=True)
    return out


def calibration_pass(pipe, split, batch: int, n: int) -> list:
    """The first ``n`` clouds of the split, upright, ``up="auto"``, one result per cloud (batched calls)."""
    out = []
    n = min(n, len(split))
    for s in range(0, n, batch):
        xs = [split[i].points for i in range(s, min(n, s + batch))]
        r = pipe(xs, up="auto")
        out += [_row(r, b) for b in range(len(xs))]
    return out


def _row(r, b: int):
    """Cloud ``b`` of a batched result as a 1-cloud result view (the fields this bench reads)."""
    import types

    return types.SimpleNamespace(vertices=r.vertices[b : b + 1], up=r.up[b : b + 1], up_tried=r.up_tried[b : b + 1],
                                 human={k: v[b : b + 1] for k, v in r.human.items()}, not_human=r.not_human[b : b + 1],
                                 reasons=r.not_human_reasons(b))


def timing(pipe, clouds: list[np.ndarray]) -> dict:
    """ms per cloud at batch 1 (8 clouds one at a time) and batch 32, the up given against auto."""
    out = {}
    for mode in (None, "auto"):
        pipe(clouds[:1], up=mode)  # warm
        t0 = time.perf_counter()
        human1 = 0.0
        for c in clouds[:8]:
            r = pipe(c, up=mode)
            human1 += r.timings["human"]
        b1 = (time.perf_counter() - t0) / 8
        t0 = time.perf_counter()
        r = pipe(clouds[:32], up=mode)
        b32 = (time.perf_counter() - t0) / 32
        out[str(mode)] = {"batch1_ms": 1e3 * b1, "batch32_ms": 1e3 * b32, "human_ms_batch1": 1e3 * human1 / 8,
                          "human_ms_batch32": 1e3 * r.timings["human"] / 32,
                          "tried_batch32": float(r.up_tried.double().mean()) if mode else 0.0}
    out["added_ms"] = {"batch1": out["auto"]["batch1_ms"] - out["None"]["batch1_ms"],
                       "batch32": out["auto"]["batch32_ms"] - out["None"]["batch32_ms"]}
    out["machine"], out["load_avg"] = machine(), list(os.getloadavg())
    out["refine"] = pipe.refine
    return out


def objects(pipe, model) -> dict:
    """The not-a-human measures on the test objects (the four of the acceptance, and variants)."""
    rng = np.random.default_rng(0)
    clouds = {k: f(np.random.default_rng(0), model) for k, f in OBJECTS.items()}
    for r in (0.08, 0.1, 0.12, 0.2, 0.25, 0.3):
        clouds[f"cylinder r={r} m"] = cylinder_cloud(rng, radius=r)
    for size in ((0.5, 1.8, 0.3), (0.4, 1.7, 0.25), (0.8, 0.8, 0.8), (0.45, 1.0, 0.35)):
        clouds[f"box {size[0]}x{size[1]}x{size[2]} m"] = box_cloud(rng, size=size)
    clouds["chair, back to 1.1 m"] = chair_cloud(rng, back=1.1)
    clouds["stool-like chair, back to 0.5 m"] = chair_cloud(rng, back=0.5)
    for a in (0.5, 0.8, 1.0):
        clouds[f"two people {a} m apart"] = two_people_cloud(rng, model, apart=a)
    out = {}
    for name, c in clouds.items():
        for up in (None, "auto"):
            r = pipe(c, up=up)
            out[f"{name} | up {'given' if up is None else 'auto'}"] = {
                "object": name, "up": "given" if up is None else "auto", "acceptance": name in OBJECTS,
                "not_human": bool(r.not_human[0]), "reasons": r.not_human_reasons(0),
                **{k: float(r.human[k][0]) for k in MEASURES}}
        print(f"  {name}: " + ", ".join(f"{u}: {'flagged' if out[f'{name} | up {u}']['not_human'] else 'NOT flagged'}"
                                        for u in ("given", "auto")), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--calibration", type=int, default=200, help="clouds per split for the not-a-human calibration")
    ap.add_argument("--no-partial", action="store_true")
    ap.add_argument("--checkpoint", default="default", help="the landmark network (a shipped name or a .safetensors file)")
    ap.add_argument("--timing-only", action="store_true", help="only the cost part (the recorded accuracy is kept)")
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    args = ap.parse_args()
    if args.render:
        rerender("bench_upright", render)
        return
    if args.timing_only:
        data = read_result("bench_upright")
        pipe = OmniFitPipeline.from_checkpoint(data.get("checkpoint", "default"), load_body_model("open"))
        s = load_split(FAMILIES[0], verify="manifest")
        data["timing"] = timing(pipe, [s[i].points for i in range(32)])
        write_result("bench_upright", data, render(data))
        return
    m = machine()
    load0 = os.getloadavg()
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model)
    data = {"machine": m, "load_avg_start": list(load0), "checkpoint": args.checkpoint,
            "network_step": int(pipe.meta.get("step", -1)), "limits": NOT_HUMAN_LIMITS, "single_view_max_full": SINGLE_VIEW_MAX_FULL,
            "splits": {}, "calibration": {}}
    ids = list(range(0, 3 * args.samples, 3))
    names = [f + v for f in FAMILIES for v in ("", "" if args.no_partial else "-partial") if not (args.no_partial and v)]
    names = list(dict.fromkeys(names))
    for name in names:
        try:
            split = load_split(name, verify="manifest")
        except Exception as e:  # a split that is not prepared here
            print(f"{name}: skipped ({e})", flush=True)
            data["splits"][name] = {"skipped": str(e)}
            continue
        t0 = time.perf_counter()
        calib = calibration_pass(pipe, split, args.batch, max(args.calibration, ids[-1] + 1))
        rows = {k: [float(r.human[k][0]) for r in calib] for k in MEASURES}
        data["calibration"][name] = {"n": len(calib), "flagged": int(sum(bool(r.not_human[0]) for r in calib)),
                                     "flagged_ids": [i for i, r in enumerate(calib) if bool(r.not_human[0])],
                                     "flag_reasons": {i: r.reasons for i, r in enumerate(calib) if r.reasons},
                                     "max": {k: float(np.nanmax(v)) if np.isfinite(v).any() else None for k, v in rows.items()},
                                     "full_scans": int(sum(v < SINGLE_VIEW_MAX_FULL for v in rows["single_view_share"])),
                                     "per_sample": rows}
        print(f"{name}: not-a-human flags {data['calibration'][name]['flagged']}/{len(calib)} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        data["splits"][name] = up_axis(pipe, split, ids, calib, args.batch)
    print("timing", flush=True)
    s = load_split(FAMILIES[0], verify="manifest")
    data["timing"] = timing(pipe, [s[i].points for i in range(32)])
    print("objects", flush=True)
    data["objects"] = objects(pipe, model)
    data["load_avg_end"] = list(os.getloadavg())
    write_result("bench_upright", data, render(data))


def _f(x, d=2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"


def render(data: dict) -> str:
    m = data["machine"]
    md = ["## Any upright convention and not-a-human (`bench_upright.py`)", "",
          f"Machine: {machine_line(m)}; load average {data['load_avg_start'][0]:.1f} at the start, "
          f"{data['load_avg_end'][0]:.1f} at the end (other jobs shared the cores: read the ms with care). "
          f"Checkpoint `{data.get('checkpoint', 'default')}`"
          + (f" (step {data['network_step']})" if data.get("network_step", -1) >= 0 else "")
          + ", yaw retries `auto` (the default). V2V in cm, alignment none.", "",
          "### Up axis without `up` (`up=\"auto\"`)", "",
          "Reference: the upright clouds with the up given (+Y). The other rows: rotated copies of the same clouds, "
          "without the up; the ground truth rotated with them. *up exact*: the chosen up within 1 degree of the true one; "
          "*tried*: up candidates predicted and fitted per cloud (1: the first kept by the gate).", "",
          "| split | variant | V2V median | delta | V2V mean | delta | up exact | tried (mean) | kept first | clouds > 1 cm worse |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in data["splits"].items():
        if "skipped" in s:
            md.append(f"| {name} | skipped: {s['skipped'][:80]} | | | | | | | | |")
            continue
        r = s["reference"]
        md.append(f"| {name} | upright, up given | {r['v2v_median']:.2f} | | {r['v2v_mean']:.2f} | | | | | |")
        for v, x in s["variants"].items():
            md.append(f"| {name} | {v}, auto | {x['v2v_median']:.2f} | {x['delta_median']:+.2f} | {x['v2v_mean']:.2f} | "
                      f"{x['delta_mean']:+.2f} | {x['up_exact']}/{s['n']} | {x['tried_mean']:.2f} | {x['tried_1']}/{s['n']} | "
                      f"{x['worse_by_1cm']} |")
    t = data["timing"]
    own = (f" (timed on its own: {machine_line(t['machine'])}; load average {t['load_avg'][0]:.1f}; the cloud refinement "
           f"`{t.get('refine', 'off')}`)") if "machine" in t else ""
    md += ["", f"Cost on upright clouds (ms per cloud, the first 32 of synth-cape-v1){own}: "
           f"batch 1: {t['None']['batch1_ms']:.0f} with the up given, {t['auto']['batch1_ms']:.0f} with `auto` "
           f"(+{t['added_ms']['batch1']:.0f}); batch 32: {t['None']['batch32_ms']:.0f} and {t['auto']['batch32_ms']:.0f} "
           f"(+{t['added_ms']['batch32']:.0f}; {t['auto']['tried_batch32']:.2f} candidates per cloud). The not-a-human "
           f"measures: {t['None']['human_ms_batch1']:.0f} ms per cloud at batch 1, {t['None']['human_ms_batch32']:.0f} at batch 32 "
           "(included above).", "",
           "### Not a human", "",
           "Limits: " + ", ".join(f"`{k}` > {v:g}" for k, v in data["limits"].items())
           + f"; `head_uncovered` only on full scans (`single_view_share` < {data['single_view_max_full']:g}). "
           "Pinned clouds upright, `up=\"auto\"` (as `fit scan` runs them).", "",
           "| clouds | flagged | full scans | max convex_share | max far_upper_share | max head_uncovered | max landmark_rms_m | max single_view_share |",
           "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, c in data["calibration"].items():
        mx = c["max"]
        md.append(f"| {name} ({c['n']}) | **{c['flagged']}** | {c['full_scans']} | {_f(mx['convex_share'])} | "
                  f"{_f(mx['far_upper_share'], 3)} | {_f(mx['head_uncovered'], 3)} | {_f(mx['landmark_rms_m'], 3)} | "
                  f"{_f(mx['single_view_share'])} |")
    md += ["", "| object | up | flagged | convex_share | far_upper_share | head_uncovered | landmark_rms_m | single_view_share |",
           "|---|---|---|---:|---:|---:|---:|---:|"]
    for o in data["objects"].values():
        md.append(f"| {o['object']}{' (acceptance)' if o['acceptance'] else ''} | {o['up']} | "
                  f"{'**yes**' if o['not_human'] else 'no'} | {_f(o['convex_share'])} | {_f(o['far_upper_share'], 3)} | "
                  f"{_f(o['head_uncovered'], 3)} | {_f(o['landmark_rms_m'], 3)} | {_f(o['single_view_share'])} |")
    full = [c for n, c in data["calibration"].items() if not n.endswith("-partial")]
    if full:
        md += ["", "Margins (the largest value on the full pinned clouds, the limit, and the smallest value among the "
               "acceptance objects that the measure flags):"]
        for k, lim in data["limits"].items():
            hmax = max((c["max"][k] for c in full if c["max"][k] is not None), default=None)
            caught = [o[k] for o in data["objects"].values() if o["acceptance"] and o[k] == o[k] and o[k] > lim]
            md.append(f"- `{k}`: people at most {_f(hmax, 3)}, limit {lim:g}, objects flagged by it from "
                      f"{_f(min(caught), 3) if caught else '-'}")
    return "\n".join(md)


if __name__ == "__main__":
    main()
