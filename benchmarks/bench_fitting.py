"""SMPL-X fitting benchmark (issue 5): accuracy, robustness, speed and memory of the
landmark fitters, and the scan-fitting baseline.

    .venv/bin/python benchmarks/bench_fitting.py [--bodies 200] [--threads 1] [--scan-bodies 8]

Writes results/bench_fitting.{json,md}. Every figure comes from this one run on this machine.
Test bodies: betas ~ N(0, I), expression ~ N(0, I), every joint a uniform random axis with an
angle uniform in [0, 45 deg] (the synthesis pose prior is not used yet), eyes at rest (no
landmark lies on an eyeball, so eye rotations are unobservable), random yaw, random translation.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import time

# the thread count holds for every BLAS in the process, not only torch's: fast also calls LAPACK
# through numpy / scipy (OpenBLAS), whose pools are sized when they load
_THREADS = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv[:-1] else "1"
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS

import numpy as np  # noqa: E402
import torch  # noqa: E402

from common import machine, machine_line, write_result  # noqa: E402
from omnifit_data.body import load_body_model  # noqa: E402
from omnifit_data.body.geometry import vertex_normals  # noqa: E402
from omnifit_model.fitting import fit_to_landmarks, fit_to_points, mean_body_at_centroid, mpjpe, v2v  # noqa: E402
from omnifit_model.fitting.testbodies import offset_surface_points, random_bodies  # noqa: E402

CM = 100.0


def stats(x: torch.Tensor) -> dict:
    x = x.double().reshape(-1) * CM
    return {
        "median_cm": float(x.median()),
        "mean_cm": float(x.mean()),
        "p99_cm": float(torch.quantile(x, 0.99)),
        "max_cm": float(x.max()),
    }


def errors(res, gt_out) -> dict:
    return {
        "v2v": stats(v2v(res.vertices.double(), gt_out.vertices.double())),
        "mpjpe": stats(mpjpe(res.joints.double(), gt_out.joints.double())),
    }


def fit_batched(model, lm, ids, batch, weights=None, **kw):
    """Fit in chunks of ``batch``; returns (vertices, joints, residuals, per-chunk wall and cpu times, iterations)."""
    out_v, out_j, out_r, walls, cpus, iters = [], [], [], [], [], []
    for s in range(0, lm.shape[0], batch):
        t, c = time.perf_counter(), time.process_time()
        with torch.no_grad():
            w = None if weights is None else weights[s : s + batch]
            r = fit_to_landmarks(model, lm[s : s + batch], ids, weights=w, **kw)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        out_v.append(r.vertices)
        out_j.append(r.joints)
        out_r.append(r.residuals)
        iters.append(r.iterations)
    return _Run(torch.cat(out_v), torch.cat(out_j), torch.cat(out_r), walls, cpus, iters)


class _Run:
    """Fits of a sequence of chunks: concatenated outputs and per-chunk wall / cpu times and iterations."""

    def __init__(self, vertices, joints, residuals, walls, cpus, iterations):
        self.vertices, self.joints, self.residuals = vertices, joints, residuals
        self.walls, self.cpus, self.iterations = walls, cpus, iterations

    @staticmethod
    def cat(runs: list[_Run]) -> _Run:
        return _Run(torch.cat([r.vertices for r in runs]), torch.cat([r.joints for r in runs]),
                    torch.cat([r.residuals for r in runs]), sum((r.walls for r in runs), []),
                    sum((r.cpus for r in runs), []), sum((r.iterations for r in runs), []))


def peak_memory_subprocess(batch: int, threads: int) -> dict:
    """Peak RSS of a fresh process that fits ``batch`` bodies with ``fast`` (and of one that only loads)."""
    code = f"""
import resource, torch, sys
torch.set_num_threads({threads})
sys.path.insert(0, 'src')
from omnifit_data.body import load_body_model
from omnifit_model.fitting import fit_to_landmarks
from omnifit_model.fitting.testbodies import random_bodies
m = load_body_model('open'); ids = m.landmarks(600).indices
p = random_bodies(m, {batch}, torch.Generator().manual_seed(5), eye_max_angle=0.0)
with torch.no_grad():
    lm = m(p).vertices[:, ids]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if sys.argv[1] == 'fit':
    with torch.no_grad():
        fit_to_landmarks(m, lm, ids)
print(base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""
    res = {}
    for mode in ("load", "fit"):
        out = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, check=True)
        base, peak = (int(v) for v in out.stdout.split())
        res[mode] = {"before_fit_mb": base / 1024, "peak_mb": peak / 1024}
    res["fit_peak_gb"] = res["fit"]["peak_mb"] / 1024
    res["fit_increase_mb"] = res["fit"]["peak_mb"] - res["load"]["peak_mb"]
    return res


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bodies", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scan-bodies", type=int, default=8)
    ap.add_argument("--paper-b1", type=int, default=12, help="bodies timed one by one with both methods (batch-1 pairs)")
    ap.add_argument("--reps", type=int, default=3, help="paper runs per batch-1 body (fast runs 2 + 2 per paper run; medians taken)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    mach = machine()
    model = load_body_model("open")
    ids = model.landmarks(600).indices
    g = torch.Generator().manual_seed(0)
    n = args.bodies
    params = random_bodies(model, n, g, max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        gt = model(params)
    lm = gt.vertices[:, ids].double()
    data: dict = {"machine": mach, "bodies": n, "landmarks": int(len(ids)), "threads": args.threads, "model": "open", "model_checksum": model.checksum}

    # -- accuracy on exact landmarks: fast and paper, batches of 64, the two methods alternating batch by
    # batch (each full batch is also a paired batch-64 speed sample: this VM's speed drifts by 20-50 %
    # within minutes, so the two methods are only compared on neighbouring runs); one untimed warm-up body
    # per method first, so that one-time set-up (the solver's per-model caches, about 0.05 s, paid once per
    # model and landmark set) is not charged to the timings
    fit_batched(model, lm[:1], ids, 1, method="fast")
    fit_batched(model, lm[:1], ids, 1, method="paper")
    print("fast and paper, exact landmarks ...", flush=True)
    fast_parts, paper_parts, fast_after = [], [], []
    for s in range(0, n, 64):
        fast_parts.append(fit_batched(model, lm[s : s + 64], ids, 64, method="fast"))
        paper_parts.append(fit_batched(model, lm[s : s + 64], ids, 64, method="paper"))
        # fast takes well under a second, paper tens of seconds: fast is timed again right after paper,
        # so that its pair time (median of before / after / after) brackets the paper run
        fast_after.append([fit_batched(model, lm[s : s + 64], ids, 64, method="fast") for _ in range(2)])
    fast, paper = _Run.cat(fast_parts), _Run.cat(paper_parts)
    full = [i for i, s in enumerate(range(0, n, 64)) if min(64, n - s) == 64] or [0]
    data["oracle"] = {"fast": errors(fast, gt), "paper": errors(paper, gt),
                      "fast_residual": stats(fast.residuals), "paper_residual": stats(paper.residuals),
                      "fast_iterations_max_per_batch": fast.iterations}

    # -- robustness: noise and one-sided visibility
    print("fast, noisy landmarks ...", flush=True)
    gn = torch.Generator().manual_seed(1)
    noisy = lm + 0.01 * torch.randn(lm.shape, generator=gn, dtype=torch.float64)
    fast_noisy = fit_batched(model, noisy, ids, 64, method="fast")
    data["noise_sigma_1cm"] = errors(fast_noisy, gt)
    view = np.array([0.0, 0.0, 1.0])
    vis = np.stack([vertex_normals(v, model.faces)[ids] @ view > 0.0 for v in gt.vertices.double().numpy()])
    w = torch.as_tensor(vis, dtype=torch.float64)
    print("fast, one-sided landmarks ...", flush=True)
    one = fit_batched(model, lm, ids, 64, method="fast", weights=w)
    one_err = errors(one, gt)
    one_err["visible_fraction"] = float(w.mean())
    one_err["visible_residual"] = stats(one.residuals[w > 0])
    data["one_side_visible"] = one_err

    # -- speed: batch 1 and batch 64, same bodies for both methods, paired. Batch 1: per body, fast twice,
    # then each paper run followed by fast twice (f f p f f p f f ...), so that fast's runs bracket every
    # paper run (this VM's speed drifts within seconds); the body's pair is (median of its fast runs,
    # median of its paper runs), the headline the median of the paired ratios
    print("speed ...", flush=True)
    k1 = max(1, min(args.paper_b1, n))
    f1_runs, p1_runs, pair1 = [], [], []
    for b in range(k1):
        fr = [fit_batched(model, lm[b : b + 1], ids, 1, method="fast") for _ in range(2)]
        pr = []
        for _ in range(args.reps):
            pr.append(fit_batched(model, lm[b : b + 1], ids, 1, method="paper"))
            fr += [fit_batched(model, lm[b : b + 1], ids, 1, method="fast") for _ in range(2)]
        f1_runs.append(fr[0])
        p1_runs.append(pr[0])
        fw, pw = float(np.median([r.walls[0] for r in fr])), float(np.median([r.walls[0] for r in pr]))
        fc, pc = float(np.median([r.cpus[0] for r in fr])), float(np.median([r.cpus[0] for r in pr]))
        pair1.append((fw, pw, fc, pc))
    f1, p1 = _Run.cat(f1_runs), _Run.cat(p1_runs)
    def bracketed(i, key):  # fast's time for batch i: median of the run before paper and the two after it
        return float(np.median([getattr(fast, key)[i]] + [getattr(r, key)[0] for r in fast_after[i]]))

    nb = min(64, n)
    pair64 = [(bracketed(i, "walls") / nb, paper.walls[i] / nb, bracketed(i, "cpus") / nb, paper.cpus[i] / nb) for i in full]

    def summary(pairs, key):
        med = lambda j: float(np.median([p[j] for p in pairs]))  # noqa: E731
        return {
            f"fast_wall_s{key}": med(0), f"paper_wall_s{key}": med(1), f"fast_cpu_s{key}": med(2), f"paper_cpu_s{key}": med(3),
            "speedup_wall": float(np.median([p[1] / p[0] for p in pairs])),
            "speedup_cpu": float(np.median([p[3] / p[2] for p in pairs])),
            "speedup_wall_pairs": [round(p[1] / p[0], 1) for p in pairs],
        }

    speed = {
        "batch1": {
            **summary(pair1, ""), "bodies": k1, "repetitions": args.reps,
            "fast_mean_residual_cm": float(f1.residuals.mean() * CM),
            "paper_mean_residual_cm": float(p1.residuals.mean() * CM),
        },
        "batch64": {
            **summary(pair64, "_per_body"), "batches": len(pair64),
            "fast_mean_residual_cm": float(fast.residuals[: 64 * len(full)].mean() * CM),
            "paper_mean_residual_cm": float(paper.residuals[: 64 * len(full)].mean() * CM),
        },
    }
    data["speed"] = speed
    print("memory ...", flush=True)
    data["memory_batch64"] = peak_memory_subprocess(64, args.threads)
    data["memory_batch64"]["ru_maxrss_self_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # -- scan baseline on offset ("clothed") bodies
    print("scan baseline ...", flush=True)
    ns = args.scan_bodies
    gs = torch.Generator().manual_seed(2)
    sp = random_bodies(model, ns, gs, max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        sgt = model(sp)
    pts = offset_surface_points(model, sp, 20000, gs)
    t = time.perf_counter()
    scan = fit_to_points(model, pts, up=(0.0, 1.0, 0.0))
    scan_t = (time.perf_counter() - t) / ns
    scan_auto = fit_to_points(model, pts)
    with torch.no_grad():
        base = model(mean_body_at_centroid(model, pts))
    data["scan"] = {
        "bodies": ns, "points": 20000, "offset_cm": [1, 3], "wall_s_per_body": scan_t,
        "fit_to_points": stats(v2v(scan.vertices.double(), sgt.vertices.double())),
        "fit_to_points_auto_up": stats(v2v(scan_auto.vertices.double(), sgt.vertices.double())),
        "mean_body_at_centroid": stats(v2v(base.vertices.double(), sgt.vertices.double())),
        "fit_to_points_mpjpe": stats(mpjpe(scan.joints.double(), sgt.joints.double())),
    }

    o, sp_, sc = data["oracle"], data["speed"], data["scan"]

    def row(name, e):
        return (f"| {name} | {e['v2v']['median_cm']:.4f} | {e['v2v']['mean_cm']:.4f} | {e['v2v']['p99_cm']:.4f} | "
                f"{e['mpjpe']['median_cm']:.4f} | {e['mpjpe']['mean_cm']:.4f} | {e['mpjpe']['p99_cm']:.4f} |")

    mem = data["memory_batch64"]
    md = f"""## SMPL-X fitting (issue 5)

Machine: {machine_line(mach)}; threads for both methods: {args.threads} (torch, and numpy / scipy BLAS).
Model: open SMPL-X-layout model, 600 landmarks (`model.landmarks(600)`). {n} test bodies: betas ~ N(0, I),
expression ~ N(0, I), every joint a random axis with angle uniform in [0, 45 deg], eyes at rest (no landmark on an eyeball),
random yaw and translation. Errors are per body (mean over vertices / joints, no alignment), then median / mean / p99 over bodies.

### Oracle accuracy (exact landmarks)

| method | V2V median [cm] | V2V mean [cm] | V2V p99 [cm] | MPJPE median [cm] | MPJPE mean [cm] | MPJPE p99 [cm] |
|---|---|---|---|---|---|---|
{row("fast (LM)", o["fast"])}
{row("paper (Adam schedule)", o["paper"])}
{row("fast, sigma = 1 cm noise", data["noise_sigma_1cm"])}
{row(f"fast, one side visible ({100 * one_err['visible_fraction']:.0f}% of landmarks)", one_err)}

Landmark residual, mean [cm]: fast {o['fast_residual']['mean_cm']:.5f}, paper {o['paper_residual']['mean_cm']:.3f};
one-sided fit, residual on the visible landmarks: mean {one_err['visible_residual']['mean_cm']:.5f} cm.

### Speed (same bodies, same run; wall time per body, CPU time in brackets)

Paired timings: batch 1 = {sp_['batch1']['bodies']} bodies, each fitted {sp_['batch1']['repetitions']} times with paper and
{2 + 2 * sp_['batch1']['repetitions']} times with fast, fast twice before and twice after every paper run (median per body and method);
batch 64 = the {sp_['batch64']['batches']} full accuracy batches, each fitted with fast, then paper,
then fast twice more (fast's time: the median of its three runs, which bracket the paper run).
Times are medians over the pairs; the speed-up is the median of the paired ratios
(batch 1: {sp_['batch1']['speedup_wall_pairs']}; batch 64: {sp_['batch64']['speedup_wall_pairs']}).

| batch | fast [s/body] | paper [s/body] | speed-up wall (cpu) | mean residual fast / paper [cm] |
|---|---|---|---|---|
| 1 | {sp_['batch1']['fast_wall_s']:.4f} ({sp_['batch1']['fast_cpu_s']:.4f}) | {sp_['batch1']['paper_wall_s']:.3f} ({sp_['batch1']['paper_cpu_s']:.3f}) | {sp_['batch1']['speedup_wall']:.1f}x ({sp_['batch1']['speedup_cpu']:.1f}x) | {sp_['batch1']['fast_mean_residual_cm']:.5f} / {sp_['batch1']['paper_mean_residual_cm']:.3f} |
| 64 | {sp_['batch64']['fast_wall_s_per_body']:.4f} ({sp_['batch64']['fast_cpu_s_per_body']:.4f}) | {sp_['batch64']['paper_wall_s_per_body']:.3f} ({sp_['batch64']['paper_cpu_s_per_body']:.3f}) | {sp_['batch64']['speedup_wall']:.1f}x ({sp_['batch64']['speedup_cpu']:.1f}x) | {sp_['batch64']['fast_mean_residual_cm']:.5f} / {sp_['batch64']['paper_mean_residual_cm']:.3f} |

Peak memory, `fast` at batch 64 (fresh process, `ru_maxrss`): {mem['fit']['peak_mb']:.0f} MB in all,
{mem['fit_increase_mb']:.0f} MB above a process that only loads the model and makes the inputs.

### Scan baseline (`fit_to_points`, {sc['bodies']} bodies, 20,000 points on the body pushed out 1-3 cm along its normals)

| method | V2V median [cm] | V2V mean [cm] | V2V max [cm] |
|---|---|---|---|
| fit_to_points, up axis given (+Y) | {sc['fit_to_points']['median_cm']:.2f} | {sc['fit_to_points']['mean_cm']:.2f} | {sc['fit_to_points']['max_cm']:.2f} |
| fit_to_points, up axis guessed from the principal axes | {sc['fit_to_points_auto_up']['median_cm']:.2f} | {sc['fit_to_points_auto_up']['mean_cm']:.2f} | {sc['fit_to_points_auto_up']['max_cm']:.2f} |
| mean body at the centroid | {sc['mean_body_at_centroid']['median_cm']:.2f} | {sc['mean_body_at_centroid']['mean_cm']:.2f} | {sc['mean_body_at_centroid']['max_cm']:.2f} |

fit_to_points: {sc['wall_s_per_body']:.1f} s per body. The up-given row is the baseline figure (synthetic data and SMPL-X are Y-up;
`omnifit fit scan --up 0,1,0`); guessing up from the cloud alone sometimes keeps an upside-down candidate.
The mean body is placed at the centroid without rotation, so it is also wrong in facing (random yaw).
"""
    data["summary"] = {
        "fast_v2v_median_cm": o["fast"]["v2v"]["median_cm"], "fast_v2v_mean_cm": o["fast"]["v2v"]["mean_cm"],
        "fast_v2v_p99_cm": o["fast"]["v2v"]["p99_cm"], "fast_mpjpe_median_cm": o["fast"]["mpjpe"]["median_cm"],
        "fast_mpjpe_mean_cm": o["fast"]["mpjpe"]["mean_cm"], "fast_mpjpe_p99_cm": o["fast"]["mpjpe"]["p99_cm"],
        "paper_v2v_mean_cm": o["paper"]["v2v"]["mean_cm"],
        "noise_v2v_mean_cm": data["noise_sigma_1cm"]["v2v"]["mean_cm"],
        "one_side_v2v_mean_cm": one_err["v2v"]["mean_cm"],
        "speedup_batch1_wall": sp_["batch1"]["speedup_wall"], "speedup_batch64_wall": sp_["batch64"]["speedup_wall"],
        "peak_memory_batch64_gb": mem["fit_peak_gb"],
        "scan_v2v_mean_cm": sc["fit_to_points"]["mean_cm"], "scan_auto_up_v2v_mean_cm": sc["fit_to_points_auto_up"]["mean_cm"],
        "centroid_baseline_v2v_mean_cm": sc["mean_body_at_centroid"]["mean_cm"],
    }
    write_result("bench_fitting", data, md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
