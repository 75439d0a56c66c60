"""Synthesis: samples per second, time per stage, visibility vs raw Embree, clothing numbers.

1. **Throughput per core**: the default sample (20,000 full points, 10,000 partial points, 256²
   render, 600 landmarks, all targets) on the open model, both presets, generated one after the
   other in one process with one thread everywhere (torch, llvmpipe, BLAS), so the rate is per
   core; the time per stage (``make_sample(..., timings=...)``).
2. **Two processes**: the same with 2 worker processes (this machine has 2 cores), total rate.
3. **Visibility vs raw Embree**: for each sample the visibility stage (candidate sampling on
   front-facing faces, the rays, selection) is timed, and the very same rays (recorded) are cast
   again straight through embreex's ``EmbreeScene.run`` on the same scene (no trimesh wrapper,
   prepared float32 arrays). Ratio = raw time / stage time (= stage throughput / raw throughput).
   Per-mesh preparation is a separate stage (``visibility_bvh``: trimesh/embreex upload, BVH commit,
   the float32 triangles in the scene's frame), reported beside it.
4. **Clothing** (``clothing.clothing_report``): per preset the share of body vertices outside the
   clothed surface, mean / max offset per garment, body-to-cloth distance of loose vs tight presets;
   and the visible share of the clothed area of the partial views.

Run: ``python benchmarks/bench_synth.py [--quick]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import argparse  # noqa: E402
import multiprocessing as mp  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from common import machine, machine_line, write_result  # noqa: E402

PRESETS = ("cape_like", "4ddress_like")


_MODEL = []


def _setup():
    """The open model, loaded once per process, with one torch thread."""
    import torch

    torch.set_num_threads(1)
    if not _MODEL:
        from omnifit_data.body import load_body_model

        _MODEL.append(load_body_model("open"))
    return _MODEL[0]


def _run_samples(jobs: list[tuple[str, int]]) -> dict:
    """Generate the (preset, seed) samples one after the other; wall time and per-stage seconds."""
    from omnifit_data.synth import sample as smod

    m = _setup()
    for preset in sorted({p for p, _ in jobs}):  # warm-up: renderer, landmark cache, imports
        smod.make_sample(999_999, smod.SynthConfig(preset=preset), m)
    smod.CLOCK = time.process_time  # the stage breakdown in CPU seconds of this process
    from omnifit_data.synth import render as rd

    stages: dict[str, float] = {}
    vis: dict[str, list[float]] = {}
    kept = []
    t0, c0 = time.perf_counter(), time.process_time()
    for preset, seed in jobs:
        smp = smod.make_sample(seed, smod.SynthConfig(preset=preset), m, timings=stages)
        vis.setdefault(preset, []).append(smp.meta["visible_share"])
        kept.append((preset, smp.points_full, smp.camera, smp.mask))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    iou: dict[str, list[float]] = {}
    for preset, pts, cam, mask in kept:  # render check, outside the timing
        iou.setdefault(preset, []).append(rd.mask_iou(rd.point_silhouette(pts, cam), mask))
    return {"presets": sorted(vis), "n": len(jobs), "wall_s": wall, "cpu_s": cpu, "stages": stages,
            "visible_share": vis, "mask_iou": iou}


class _SceneRecorder:
    """Stands in for an embreex scene; records the exact float32 arrays of every ``run``."""

    def __init__(self, scene):
        self.scene, self.rays = scene, []

    def run(self, origins, dirs, *args, **kwargs):
        self.rays.append((origins.copy(), dirs.copy()))
        return self.scene.run(origins, dirs, *args, **kwargs)


def _visibility_vs_raw(preset: str, seeds: list[int], repeats: int = 25) -> list[dict]:
    from omnifit_data.synth import visibility as vis
    from omnifit_data.synth.sample import SynthConfig, stage_rng
    from omnifit_data.synth.surface import face_geometry

    m = _setup()
    cfg = SynthConfig(preset=preset)
    rows = []
    for seed in seeds:
        _, clothed = _dressed(m, preset, seed)
        V, F = clothed.vertices.astype(np.float64), clothed.faces
        geom = face_geometry(V, F)
        d, _, _ = vis.random_view_direction(stage_rng(seed, "view"))
        t = time.process_time()
        inter = vis.make_intersector(V, F)
        bvh = time.process_time() - t
        wrap = inter._scene
        scene = wrap.scene
        wrap.scene = rec = _SceneRecorder(scene)  # record the very arrays the stage hands to Embree
        try:
            vis.visible_points(V, F, d, cfg.num_partial, stage_rng(seed, "partial"), intersector=inter, geometry=geom)
        finally:
            wrap.scene = scene
        prepared = rec.rays
        stage_t, raw_t = [], []
        for _ in range(repeats):  # interleaved CPU times (robust to other processes on the machine)
            t = time.process_time()
            pc = vis.visible_points(V, F, d, cfg.num_partial, stage_rng(seed, "partial"), intersector=inter, geometry=geom)
            stage_t.append(time.process_time() - t)
            t = time.process_time()
            for o, dd in prepared:
                scene.run(o, dd)
            raw_t.append(time.process_time() - t)
        n_rays = sum(len(o) for o, _ in prepared)
        st, rt = min(stage_t), min(raw_t)
        rows.append({"preset": preset, "seed": seed, "faces": int(len(F)), "rays": n_rays, "bvh_s": bvh,
                     "stage_s": st, "raw_s": rt, "ratio": rt / st, "ratio_with_bvh": rt / (st + bvh),
                     "stage_mrays_s": n_rays / st / 1e6, "raw_mrays_s": n_rays / rt / 1e6,
                     "visible_share": pc.visible_share})
    return rows


def _dressed(m, preset: str, seed: int, layers: bool = False):
    """The body params and the clothed mesh (or the clothing's DressLayers) of ``make_sample(seed)``,
    rebuilt stage by stage from the same random streams."""
    from omnifit_data.synth.clothing import dress, dress_layers, sample_outfit
    from omnifit_data.synth.poses import sample_expression, sample_pose
    from omnifit_data.synth.sample import SynthConfig, _params_dict, body_forward, stage_rng
    from omnifit_data.synth.shapes import sample_betas

    cfg = SynthConfig(preset=preset)
    betas = sample_betas(stage_rng(seed, "shape"), m)
    pose = sample_pose(stage_rng(seed, "pose"), cfg.resolved_pose_preset, body_model=m)
    expr = sample_expression(stage_rng(seed, "expression"), m.num_expression)
    params = _params_dict(pose.full_pose, betas, expr, m.num_betas, m.num_expression)
    _, _, bp = body_forward(m, params)
    outfit = sample_outfit(stage_rng(seed, "outfit"), preset)
    fn = dress_layers if layers else dress
    return bp, fn(stage_rng(seed, "dress"), outfit, m, bp)


def _clothing_numbers(seeds: list[int]) -> dict:
    """``clothing_report`` per preset over the benchmark's own samples (same seeds and streams)."""
    from omnifit_data.synth.clothing import clothing_report, dressing_stats

    m = _setup()
    out = {}
    for preset in PRESETS:
        stats = [dressing_stats(_dressed(m, preset, s, layers=True)[1]) for s in seeds]
        out[preset] = clothing_report(stats)
    return out


def _fmt_stage_table(results: list[dict]) -> tuple[str, dict]:
    order = ["pose_shape", "body", "dress", "full", "visibility_bvh", "visibility", "render", "normalize"]
    lines = ["| stage | " + " | ".join(f"{r['preset']} [ms]" for r in results) + " |",
             "|---|" + "---:|" * len(results)]
    per = {}
    for st in order + sorted({k for r in results for k in r["stages"]} - set(order)):
        vals = [1000 * r["stages"].get(st, 0.0) / r["n"] for r in results]
        per[st] = vals
        lines.append(f"| {st} | " + " | ".join(f"{v:.1f}" for v in vals) + " |")
    tot = [1000 * r["cpu_s"] / r["n"] for r in results]
    lines.append("| **total per sample (CPU)** | " + " | ".join(f"**{v:.1f}**" for v in tot) + " |")
    tot = [1000 * r["wall_s"] / r["n"] for r in results]
    lines.append("| total per sample (wall, shared machine) | " + " | ".join(f"{v:.1f}" for v in tot) + " |")
    return "\n".join(lines), per


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run of the benchmark)")
    args = ap.parse_args()
    n = 3 if args.quick else 12
    mach = machine()
    mach["torch_threads"] = 1

    # 1. one process, one thread: per-core rate
    single = [_run_samples([(p, s) for s in range(n)]) for p in PRESETS]
    for r, p in zip(single, PRESETS):
        r["preset"] = p
    rate1 = sum(r["n"] for r in single) / sum(r["cpu_s"] for r in single)  # per CPU second = per core
    rate1_wall = sum(r["n"] for r in single) / sum(r["wall_s"] for r in single)
    table, per_stage = _fmt_stage_table(single)

    # 2. two worker processes, each both presets interleaved
    ctx = mp.get_context("spawn")
    jobs = [[(PRESETS[i % 2], 1000 + 100 * w + i) for i in range(n)] for w in range(2)]
    t0 = time.perf_counter()
    with ctx.Pool(2) as pool:
        par = pool.map(_run_samples, jobs)
    wall2 = time.perf_counter() - t0
    inner2 = max(r["wall_s"] for r in par)
    n2 = sum(r["n"] for r in par)
    rate2 = n2 / inner2  # both workers run at once; warm-up excluded
    rate2_cpu = sum(r["n"] / r["cpu_s"] for r in par)  # what the two cores give when nothing else runs
    per_worker = ", ".join(f"{r['n'] / r['cpu_s']:.2f}" for r in par)

    load = os.getloadavg()

    # 3. visibility stage vs raw Embree, same rays
    vrows = []
    for p in PRESETS:
        vrows += _visibility_vs_raw(p, list(range(3 if args.quick else 6)))
    ratio = statistics.median(r["ratio"] for r in vrows)
    ratio_min = min(r["ratio"] for r in vrows)
    ratio_bvh = statistics.median(r["ratio_with_bvh"] for r in vrows)

    # 4. clothing report + visible share
    cloth = _clothing_numbers(list(range(n)))
    vis_share = {r["preset"]: r["visible_share"][r["preset"]] for r in single}
    ious = {r["preset"]: r["mask_iou"][r["preset"]] for r in single}

    summary = {
        "samples_per_s_per_core": rate1,
        "samples_per_s_wall_one_process": rate1_wall,
        "target_per_core": 3.0,
        "samples_per_s_two_processes": rate2,
        "samples_per_s_two_processes_cpu": rate2_cpu,
        "visibility_vs_raw_embree": ratio,
        "visibility_vs_raw_embree_min": ratio_min,
        "visibility_vs_raw_embree_incl_bvh": ratio_bvh,
        "visible_share_mean": {k: float(np.mean(v)) for k, v in vis_share.items()},
        "mask_iou_min": {k: float(np.min(v)) for k, v in ious.items()},
    }
    md = [
        "## Synthesis (`bench_synth.py`)", "",
        f"Machine: {machine_line(mach)}. Open model, default sample (20,000 full points, 10,000 partial points "
        f"(view mode), 256² render, 600 landmarks), {n} samples per preset.", "",
        f"- **Per core** (one process, one thread, per CPU second): **{rate1:.2f} samples/s** (target ≥ 3); "
        f"wall clock of that process on the shared machine: {rate1_wall:.2f} samples/s.",
        f"- **Two processes** (2 cores): {rate2_cpu:.2f} samples/s in total by CPU time of the two workers "
        f"({per_worker} per worker); "
        f"wall clock {rate2:.2f} samples/s (pool wall time incl. start-up and warm-up: "
        f"{wall2:.1f} s for {n2} samples; generation in the slower worker {inner2:.1f} s; load average "
        f"{load[0]:.1f} / {load[1]:.1f} during the run: the machine is shared, so wall-clock rates are lower bounds).",
        f"- **Visibility vs raw Embree**, same rays: median ratio **{ratio:.2f}** (min {ratio_min:.2f}; target ≥ 0.5); "
        f"with the per-mesh preparation (upload + BVH, ~2 µs per face in embreex) counted in the stage: {ratio_bvh:.2f}.",
        "", "CPU time per sample and stage (one process, one thread; `make_sample(..., timings=...)` with "
        "`time.process_time`):", "", table, "",
        "Visibility stage vs raw Embree (`EmbreeScene.run` on the very float32 arrays the stage passed to it, recorded; CPU "
        "times, min of interleaved repeats):", "",
        "| preset | seed | faces | rays | BVH [ms] | stage [ms] | raw [ms] | stage [Mrays/s] | raw [Mrays/s] | ratio | visible share |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in vrows:
        md.append(f"| {r['preset']} | {r['seed']} | {r['faces']} | {r['rays']} | {1000 * r['bvh_s']:.1f} | "
                  f"{1000 * r['stage_s']:.2f} | {1000 * r['raw_s']:.2f} | {r['stage_mrays_s']:.2f} | "
                  f"{r['raw_mrays_s']:.2f} | {r['ratio']:.2f} | {r['visible_share']:.3f} |")
    md += ["", "Visible share of the clothed area from the partial view (mean / min / max over the samples): " + ", ".join(
        f"{k}: {np.mean(v):.3f} / {np.min(v):.3f} / {np.max(v):.3f}" for k, v in vis_share.items()), "",
        "Front render: IoU of the mask with the silhouette of the projected full cloud (closed 3x3, holes filled; "
        "mean / min, target ≥ 0.9): " + ", ".join(f"{k}: {np.mean(v):.3f} / {np.min(v):.3f}" for k, v in ious.items()), ""]
    md += _cloth_md(cloth, n)
    write_result("bench_synth", {"machine": mach, "summary": summary, "single": single, "two_processes": par,
                                 "visibility": vrows, "clothing": cloth, "per_stage_ms": per_stage}, "\n".join(md))
    return 0


def _cloth_md(cloth: dict, n: int) -> list[str]:
    lines = [f"Clothing (`clothing.clothing_report` over the same {n} samples per preset; body vertices outside "
             "the clothed surface by the Embree inside test; target ≤ 1 % cape_like, ≤ 2 % 4ddress_like):", "",
             "| preset | samples | body vertices outside [%] | worst sample [%] | mean body-to-cloth [cm] |",
             "|---|---:|---:|---:|---:|"]
    for p, r in cloth.items():
        lines.append(f"| {p} | {r['samples']} | {100 * r['outside_share']:.3f} | {100 * r['outside_share_max']:.3f} | "
                     f"{100 * r['mean_body_to_cloth_m']:.2f} |")
    lines += ["", "| garment | preset | samples | mean offset [cm] | max offset [cm] |", "|---|---|---:|---:|---:|"]
    for p, r in cloth.items():
        for g, v in r["garments"].items():
            lines.append(f"| {g} | {p} | {v['samples']} | {100 * v['mean_offset_m']:.2f} | {100 * v['max_offset_m']:.2f} |")
    return lines


def _pretty(obj, indent: int = 0) -> str:
    pad = "  " * indent
    if isinstance(obj, dict):
        lines = []
        for k, v in obj.items():
            if isinstance(v, dict | list) and v and not (isinstance(v, list) and all(isinstance(x, int | float) for x in v)):
                lines.append(f"{pad}{k}:")
                lines.append(_pretty(v, indent + 1))
            else:
                lines.append(f"{pad}{k}: {_num(v)}")
        return "\n".join(lines)
    if isinstance(obj, list):
        return "\n".join(f"{pad}- {_num(v)}" if not isinstance(v, dict) else _pretty(v, indent + 1) for v in obj)
    return pad + _num(obj)


def _num(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    return str(v)


if __name__ == "__main__":
    raise SystemExit(main())
