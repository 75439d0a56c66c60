"""The body-model bridge (omnifit_data.body.correspond) on a stand-in SMPL-X with exact ground truth.

The stand-in (omnifit_data.body.standin) shares nothing with the open model that the bridge may use: another
topology (a quadric decimation to about 9,000 vertices, new faces), a mean shape 6 cm off where it moves most, a
randomly rotated shape basis; the bridge is computed from the two templates alone. The truth: the stand-in at
coefficients Q (beta - beta0) equals the open body at beta on its (kept) vertices.

Targets of the body-model bridge, measured here in one run:
- bridged landmarks: median <= 3 mm, p95 <= 1 cm from their true counterparts;
- oracle: the stand-in fitted to the true landmarks carried over the bridge: V2V <= 0.5 cm;
- the network through the bridge on the pinned splits (200 each): the stand-in's V2V median within 0.3 cm of the
  open model's on the same clouds; parameters in the stand-in's basis, its vertex count;
- cost: computed in <= 60 s, loaded from cache in <= 0.2 s (the fitting speed: ``bench_bridge_speed.py``);
- SMPL topology: an SMPL-like stand-in (6,890 vertices, SMPL's pickle layout): the transfer's error against exact
  ground truth, on the pinned splits' bodies and on the network's fits.

    python benchmarks/bench_bridge.py [--samples N] [--render]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from common import machine, machine_line, rerender, time_it, write_result
from omnifit_data.body import BodyModel, load_body_model
from omnifit_data.body.correspond import Template, bridge
from omnifit_data.body.standin import bump_field, make_standin, smpl_arrays, write_smpl_pkl
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_model.fitting import fit_to_landmarks
from omnifit_model.infer import OmniFitPipeline

SPLITS = ("synth-cape-v1", "synth-cape-v1-partial", "synth-4ddress-v1", "synth-4ddress-v1-partial")
ROOT = Path(__file__).resolve().parents[1]

def portable(quality: dict) -> dict:
    """A bridge's quality record with the model files named relative to the repository (no machine's paths)."""
    return {k: (str(v).replace(f"{ROOT}/", "") if k in ("source", "target") else v) for k, v in quality.items()}


def standin_params(st, params: dict, model: BodyModel):
    """The stand-in's parameters of an open-model sample's flat SMPL-X parameters."""
    q = model.zero_params(1)
    q.betas[0] = torch.as_tensor(st.standin_betas(np.asarray(params["betas"], np.float64)[: st.num_betas]), dtype=torch.float32)
    for k in ("global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose", "reye_pose", "transl"):
        getattr(q, k)[0] = torch.as_tensor(np.asarray(params[k], np.float32)).reshape(getattr(q, k).shape[1:])
    q.expression[0] = torch.as_tensor(np.asarray(params["expression"], np.float32)[: model.num_expression])
    return q


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--render", action="store_true", help="only rewrite the section from results/bench_bridge.json")
    args = ap.parse_args()
    if args.render:
        return rerender("bench_bridge", render)
    m = machine()
    load0 = os.getloadavg()
    open_model = load_body_model("open")
    lm_ids = open_model.landmarks(600).indices
    data: dict = {"machine": m, "load_avg_start": load0}

    # -- the stand-in and the bridge ------------------------------------------------------------------------------
    t0 = time.perf_counter()
    st = make_standin(open_model, 9000, seed=0)
    sm = BodyModel(st.arrays, source="stand-in SMPL-X")
    shift = np.linalg.norm(st.arrays["v_template"] - open_model.v_template.numpy()[st.kept], axis=1)
    data["standin"] = {"vertices": sm.num_vertices, "faces": int(len(sm.faces)), "mean_shift_median_cm": 100 * float(np.median(shift)),
                       "mean_shift_max_cm": 100 * float(shift.max()), "build_s": time.perf_counter() - t0}
    os.environ["OMNIFIT_CACHE"] = tempfile.mkdtemp(prefix="omnifit-bench-cache-")  # a fresh cache: the first bridge is computed
    t0 = time.perf_counter()
    br = bridge(open_model, sm, log=print)
    compute_s = time.perf_counter() - t0
    load = time_it(lambda: bridge(open_model, sm), repeats=7)
    truth = (open_model.v_template.double().numpy() + open_model.dirs.double().numpy()[..., : open_model.num_betas] @ st.beta0)
    rest = sm.v_template.double().numpy()
    d_lm = 1000 * np.linalg.norm(br.at(lm_ids).points(rest) - truth[lm_ids], axis=1)
    d_all = 1000 * np.linalg.norm(br.carry(rest) - truth, axis=1)
    data["bridge"] = {"compute_s": compute_s, "cache_load_s": load["median_s"], "quality": portable(br.quality),
                      "landmarks_mm": {"median": float(np.median(d_lm)), "p95": float(np.percentile(d_lm, 95)), "max": float(d_lm.max())},
                      "all_vertices_mm": {"median": float(np.median(d_all)), "p95": float(np.percentile(d_all, 95))}}
    print(f"bridge: {compute_s:.1f} s, cache {1e3 * load['median_s']:.1f} ms, landmarks median {np.median(d_lm):.2f} mm, "
          f"p95 {np.percentile(d_lm, 95):.2f} mm", flush=True)

    # -- off the shape space: the stand-in's mean shape plus smooth 1.5 cm bumps that no betas reproduce ------------
    st_b = make_standin(open_model, 9000, seed=0, bumps=0.015)
    sm_b = BodyModel(st_b.arrays, source="stand-in SMPL-X with bumps")
    t0 = time.perf_counter()
    br_b = bridge(open_model, sm_b)
    t_b = time.perf_counter() - t0
    truth_b = truth + bump_field(truth, 0, 0.015)
    d_b = 1000 * np.linalg.norm(br_b.at(lm_ids).points(sm_b.v_template.double().numpy()) - truth_b[lm_ids], axis=1)
    data["bridge_bumps"] = {"compute_s": t_b, "quality": portable(br_b.quality), "landmarks_mm": {
        "median": float(np.median(d_b)), "p95": float(np.percentile(d_b, 95)), "max": float(d_b.max())}}
    print(f"bridge with bumps: landmarks median {np.median(d_b):.2f} mm, p95 {np.percentile(d_b, 95):.2f} mm", flush=True)

    # -- SMPL-like stand-in --------------------------------------------------------------------------------------
    smpl_st = make_standin(open_model, 6890, seed=5)
    with tempfile.TemporaryDirectory() as tmp:
        tpl = Template.from_smpl_file(write_smpl_pkl(Path(tmp) / "basicmodel_m_lbs_10_207_0_v1.0.0.pkl", smpl_arrays(smpl_st, open_model)))
        t0 = time.perf_counter()
        smpl_br = bridge(tpl, open_model, cache=Path(tmp) / "cache")
        data["smpl"] = {"vertices": len(tpl.vertices), "compute_s": time.perf_counter() - t0, "quality": portable(smpl_br.quality)}

    # -- per split: oracle, network, SMPL transfer -------------------------------------------------------------
    pipe_open = OmniFitPipeline.from_checkpoint("default", body_model=open_model)
    pipe_st = OmniFitPipeline.from_checkpoint("default", body_model=sm)  # the bridge from the cache
    data["splits"] = {}
    sp_st = br.at(lm_ids)
    for name in SPLITS:
        prepare_split(name, progress=False)
        split = load_split(name)
        n = min(args.samples, len(split))
        rows = {k: [] for k in ("open", "standin", "oracle", "oracle_open", "smpl_transfer_gt_mm", "smpl_v2v_cm", "open_v2v_same_cm")}
        betas_ok, secs = True, {"open": 0.0, "standin": 0.0}
        for s in range(0, n, 16):
            samples = [split[i] for i in range(s, min(n, s + 16))]
            clouds = [x.points for x in samples]
            gt_open = torch.as_tensor(np.stack([x.vertices for x in samples]))
            gt_st = torch.cat([sm(standin_params(st, x.params, sm)).vertices for x in samples])
            t0 = time.perf_counter()
            ro = pipe_open(clouds)
            secs["open"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            rs = pipe_st(clouds)
            secs["standin"] += time.perf_counter() - t0
            betas_ok &= rs.params.betas.shape[-1] == sm.num_betas and rs.vertices.shape[1] == sm.num_vertices
            rows["open"] += ((ro.vertices - gt_open).norm(dim=-1).mean(1) * 100).tolist()
            rows["standin"] += ((rs.vertices - gt_st).norm(dim=-1).mean(1) * 100).tolist()
            # oracle: the true open landmarks carried over the bridge
            targets = gt_open[:, lm_ids]
            fo = fit_to_landmarks(sm, targets, sp_st)
            rows["oracle"] += ((fo.vertices - gt_st).norm(dim=-1).mean(1) * 100).tolist()
            fo0 = fit_to_landmarks(open_model, targets, lm_ids)
            rows["oracle_open"] += ((fo0.vertices - gt_open).norm(dim=-1).mean(1) * 100).tolist()
            # SMPL topology: exact open bodies carried to the SMPL-like topology, against its exact vertices; and the
            # network's open-model fits carried the same way, scored against the SMPL-topology truth
            kept = smpl_st.kept
            rows["smpl_transfer_gt_mm"] += (np.linalg.norm(smpl_br.carry(gt_open.double().numpy()) - gt_open.double().numpy()[:, kept], axis=-1).mean(1) * 1000).tolist()
            rows["smpl_v2v_cm"] += (np.linalg.norm(smpl_br.carry(ro.vertices.double().numpy()) - gt_open.double().numpy()[:, kept], axis=-1).mean(1) * 100).tolist()
            rows["open_v2v_same_cm"] += ((ro.vertices - gt_open)[:, kept].norm(dim=-1).mean(1) * 100).tolist()
        r = {k: np.asarray(v) for k, v in rows.items()}
        data["splits"][name] = {
            "n": n, "open_median": float(np.median(r["open"])), "standin_median": float(np.median(r["standin"])),
            "delta_median": float(np.median(r["standin"]) - np.median(r["open"])),
            "paired_mean_delta": float((r["standin"] - r["open"]).mean()),
            "oracle_median": float(np.median(r["oracle"])), "oracle_max": float(r["oracle"].max()),
            "oracle_open_median": float(np.median(r["oracle_open"])),
            "smpl_transfer_gt_mm_median": float(np.median(r["smpl_transfer_gt_mm"])), "smpl_transfer_gt_mm_max": float(r["smpl_transfer_gt_mm"].max()),
            "smpl_v2v_median": float(np.median(r["smpl_v2v_cm"])), "open_v2v_same_vertices_median": float(np.median(r["open_v2v_same_cm"])),
            "params_in_standin_basis": bool(betas_ok), "ms_per_scan": {k: 1e3 * v / n for k, v in secs.items()},
        }
        print(name, json.dumps({k: v for k, v in data["splits"][name].items() if not isinstance(v, dict)}), flush=True)

    data["machine_end_speed_probe_ms"] = machine()["speed_probe_ms"]
    write_result("bench_bridge", data, render(data))


def render(data: dict) -> str:
    """The BENCHMARKS.md section of a run's data (``--render`` rewrites it from ``results/bench_bridge.json``)."""
    m, load0 = data["machine"], data["load_avg_start"]
    b, q = data["bridge"], data["bridge"]["quality"]
    s = data["standin"]
    lines = [
        "## Body-model bridge (`bench_bridge.py`)", "",
        f"Machine: {machine_line(m)}; load average at the start {load0[0]:.1f}.", "",
        f"The stand-in SMPL-X: {s['vertices']:,} vertices, {s['faces']:,} faces (a quadric decimation of the open template "
        f"with new faces), its mean shape {s['mean_shift_median_cm']:.1f} cm (median) to {s['mean_shift_max_cm']:.1f} cm off the "
        "open model's, its shape basis rotated by a random orthogonal matrix; the bridge is computed from the two templates "
        "alone. Truth: the stand-in at `Q (beta - beta0)` is the open body at `beta` on its vertices.", "",
        "| bridge | value | target |", "|---|---:|---:|",
        f"| landmarks: median / p95 / max distance to their true counterparts [mm] | **{b['landmarks_mm']['median']:.2f}** / "
        f"**{b['landmarks_mm']['p95']:.2f}** / {b['landmarks_mm']['max']:.2f} | <= 3 / <= 10 |",
        f"| all 13,718 open vertices: median / p95 [mm] | {b['all_vertices_mm']['median']:.2f} / {b['all_vertices_mm']['p95']:.2f} | |",
        f"| registration: joint rms / surface p95 [cm], normals disagreeing | {100 * q['joint_rms_m']:.3f} / "
        f"{100 * q['surface_p95_m']:.3f}, {100 * q['normal_disagree_share']:.1f} % | |",
        f"| computed in [s] | **{b['compute_s']:.1f}** | <= 60 |",
        f"| off the shape space (1.5 cm smooth bumps on the stand-in's mean): landmarks median / p95 / max [mm] | "
        f"{data['bridge_bumps']['landmarks_mm']['median']:.2f} / {data['bridge_bumps']['landmarks_mm']['p95']:.2f} / "
        f"{data['bridge_bumps']['landmarks_mm']['max']:.2f} | |",
        f"| loaded from the cache in [ms] | **{1e3 * b['cache_load_s']:.1f}** | <= 200 |", "",
        "Per pinned split (first N samples; V2V [cm] medians over samples; the stand-in scored against its exact ground truth):", "",
        "| split | N | open model | stand-in through the bridge | difference | paired mean difference | oracle stand-in (open) | "
        "SMPL transfer of the true body [mm] median / max | network fit in SMPL topology | same fit, open topology, same vertices |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in data["splits"].items():
        lines.append(f"| {name} | {r['n']} | {r['open_median']:.2f} | {r['standin_median']:.2f} | **{r['delta_median']:+.2f}** | "
                     f"{r['paired_mean_delta']:+.2f} | **{r['oracle_median']:.3f}** ({r['oracle_open_median']:.3f}) | "
                     f"{r['smpl_transfer_gt_mm_median']:.2f} / {r['smpl_transfer_gt_mm_max']:.2f} | {r['smpl_v2v_median']:.2f} | "
                     f"{r['open_v2v_same_vertices_median']:.2f} |")
    lines += ["", "Targets: difference within 0.3 cm; oracle <= 0.5 cm. Parameters come back in the stand-in's basis with its vertex "
              f"count on every split: {all(r['params_in_standin_basis'] for r in data['splits'].values())}.", "",
              f"SMPL topology: an SMPL-like stand-in ({data['smpl']['vertices']:,} vertices, written in SMPL v1.0.0's pickle layout, "
              f"read by the restricted unpickler; bridge computed in {data['smpl']['compute_s']:.1f} s). Any SMPL-X-layout fit is carried "
              "to SMPL's topology by `Bridge.carry`; the transfer's own error is the column above, measured on the exact bodies.", "",
              "Fitting speed with surface points against vertex ids: `bench_bridge_speed.py` (its own section).", "",
              f"Speed probe at the end: {data['machine_end_speed_probe_ms']:.0f} ms."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
