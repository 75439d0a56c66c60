"""Body-model forward speed: BodyModel vs the smplx package on the same file, and forward_subset.

Target: BodyModel forward at batch 32 (float32, CPU) is no slower than
smplx's on the same file; forward_subset for 600 vertices at batch 64 is >= 5x faster than
the full forward. Both measured here in one run.
"""

from __future__ import annotations

import torch

from common import machine, machine_line, time_it, write_result
from omnifit_data.body import load_body_model
from omnifit_data.body.registry import OPEN_MODEL_PATH


def random_params(model, B, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = model.zero_params(B)
    p.betas = torch.randn(B, model.num_betas, generator=g)
    p.expression = torch.randn(B, model.num_expression, generator=g)
    p.body_pose = 0.5 * torch.randn(B, 21, 3, generator=g)
    p.left_hand_pose = 0.3 * torch.randn(B, 15, 3, generator=g)
    p.right_hand_pose = 0.3 * torch.randn(B, 15, 3, generator=g)
    p.global_orient = torch.randn(B, 1, 3, generator=g)
    p.transl = torch.randn(B, 3, generator=g)
    return p


def main() -> None:
    import smplx

    torch.set_grad_enabled(False)
    torch.set_num_threads(1)  # one thread for both libraries: stable ratios on a shared 2-core machine
    model = load_body_model("open")
    rows, data = [], {}
    for B in (1, 32):
        sm = smplx.SMPLX(model_path=str(OPEN_MODEL_PATH), use_pca=False, flat_hand_mean=True, num_betas=16,
                         num_expression_coeffs=10, batch_size=B)
        p = random_params(model, B)
        kw = dict(betas=p.betas, expression=p.expression, transl=p.transl, global_orient=p.global_orient.reshape(B, 3),
                  body_pose=p.body_pose.reshape(B, 63), left_hand_pose=p.left_hand_pose.reshape(B, 45),
                  right_hand_pose=p.right_hand_pose.reshape(B, 45), jaw_pose=p.jaw_pose.reshape(B, 3),
                  leye_pose=p.leye_pose.reshape(B, 3), reye_pose=p.reye_pose.reshape(B, 3))
        ours = time_it(lambda: model(p), repeats=20, min_time=1.0)  # noqa: B023
        theirs = time_it(lambda: sm(**kw), repeats=20, min_time=1.0)  # noqa: B023
        data[f"forward_b{B}"] = {"omnifit_s": ours["median_s"], "smplx_s": theirs["median_s"], "speedup": theirs["median_s"] / ours["median_s"]}
        rows.append(f"| full forward, batch {B} | {ours['median_s'] * 1e3:.2f} ms | {theirs['median_s'] * 1e3:.2f} ms (smplx) | {theirs['median_s'] / ours['median_s']:.2f}× |")
    ids = model.landmarks(600).indices
    p = random_params(model, 64)
    full = time_it(lambda: model(p), repeats=20, min_time=1.0)
    sub = time_it(lambda: model.forward_subset(p, ids), repeats=50, min_time=1.0)
    data["subset600_b64"] = {"full_s": full["median_s"], "subset_s": sub["median_s"], "speedup": full["median_s"] / sub["median_s"]}
    rows.append(f"| forward_subset 600 vertices, batch 64 | {sub['median_s'] * 1e3:.2f} ms | {full['median_s'] * 1e3:.2f} ms (full forward) | {full['median_s'] / sub['median_s']:.1f}× |")
    m = machine()
    md = "\n".join([
        "## Body model forward (`benchmarks/bench_body.py`)",
        "",
        f"Machine: {machine_line(m)}. Open model (13,718 vertices), float32, CPU, one torch thread for both, no autograd; median of ≥ 20 runs.",
        "",
        "| what | OmniFit | reference | ratio (reference / OmniFit) |",
        "|---|---|---|---|",
        *rows,
        "",
        "Acceptance: forward at batch 32 no slower than smplx (ratio ≥ 1), forward_subset ≥ 5× the full forward.",
        "Why faster: joints come from precomputed joint blend shapes (no full-resolution regression), forward kinematics",
        "runs one batched step per tree level, the skinning is coordinate-major (every elementwise op runs along the",
        "vertices, not along an axis of size 3), and all-zero pose correctives are skipped (smplx multiplies them anyway;",
        "for a real SMPL-X file with correctives both pay that cost).",
    ])
    write_result("bench_body", {"machine": m, "summary": data}, md)


if __name__ == "__main__":
    main()
