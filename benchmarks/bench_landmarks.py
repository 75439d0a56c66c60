"""Landmark network speed: per-stage times (the paper's Table 10 layout), end to end, training throughput, model sizes.

Target: end to end at 5k points <= 300 ms per scan on this CPU;
a per-stage table (encoder, decoder, fitting) at 5k / 10k / 20k points, batch 1 and 16;
training samples/s for the compact and the paper configs; step time of at least 3 model sizes.
Measured in a default process (no thread variables set): what a user runs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from common import machine, machine_line, time_it, write_result
from omnifit_data.body import load_body_model
from omnifit_model.fitting import fit_to_landmarks
from omnifit_model.net.build import build_landmark_net
from omnifit_model.net.normalize import normalize_cloud
from omnifit_model.train import losses
from omnifit_model.train.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def body_clouds(model, B: int, n: int, seed: int = 0) -> torch.Tensor:
    """B posed open-model bodies (random shape and mild pose), n surface points each (vertices with replacement)."""
    g = torch.Generator().manual_seed(seed)
    p = model.zero_params(B)
    p.betas = torch.randn(B, model.num_betas, generator=g)
    p.body_pose = 0.2 * torch.randn(B, 21, 3, generator=g)
    with torch.no_grad():
        v = model(p).vertices
    idx = torch.randint(0, v.shape[1], (B, n), generator=g)
    return torch.gather(v, 1, idx[..., None].expand(-1, -1, 3))


def stage_times(net, model, ids, B: int, n: int) -> dict:
    x = normalize_cloud(body_clouds(model, B, n))[0]
    with torch.no_grad():
        enc = time_it(lambda: net.encode(x), repeats=3)
        tokens, centres = net.encode(x)
        dec = time_it(lambda: net.decode(tokens, centres), repeats=3)
        lm = net.decode(tokens, centres).landmarks
        fit = time_it(lambda: fit_to_landmarks(model, lm.double() * 0.95, ids), repeats=3)
    return {"encoder_ms": 1e3 * enc["median_s"] / B, "decoder_ms": 1e3 * dec["median_s"] / B, "fit_ms": 1e3 * fit["median_s"] / B}


def train_step_time(cfg, model, steps: int = 3) -> tuple[float, int]:
    torch.manual_seed(0)
    lset = model.landmarks(cfg.landmarks.count)
    net = build_landmark_net(cfg.model, model, lset)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    B = cfg.optim.batch_size
    n = cfg.data.num_points if isinstance(cfg.data.num_points, int) else int(np.mean(cfg.data.num_points))
    x, c, s = normalize_cloud(body_clouds(model, B, n))
    y = (body_clouds(model, B, cfg.landmarks.count, seed=1) - c[:, None]) / s[:, None, None]

    def step():
        out = net(x)
        loss = losses.landmark_l1(out.landmarks, y)
        if out.votes is not None:
            loss = loss + losses.vote_loss(out.votes, y, losses.heat_target(out.centres, y, 0.05))
        opt.zero_grad()
        loss.backward()
        opt.step()

    t = time_it(step, repeats=steps, warmup=1)
    return t["median_s"], net.num_parameters()


def main() -> None:
    m = machine()
    model = load_body_model("open")
    cfg = load_config(ROOT / "configs/model/compact.yaml")
    lset = model.landmarks(600)
    ids = torch.as_tensor(lset.indices)
    torch.manual_seed(0)
    net = build_landmark_net(cfg.model, model, lset).eval()
    rows, data = [], {"machine": m, "stages": {}, "train": {}, "sizes": {}}
    for n in (5000, 10000, 20000):
        for B in (1, 16):
            st = stage_times(net, model, ids, B, n)
            data["stages"][f"{n}x{B}"] = st
            rows.append(f"| {n:,} | {B} | {st['encoder_ms']:.1f} | {st['decoder_ms']:.1f} | {st['fit_ms']:.1f} | "
                        f"{sum(st.values()):.1f} |")
    # end to end, one scan of 5k points, through the pipeline (prepare + network + fit) with the shipped weights: an
    # untrained network's spreads would flag every cloud for the yaw retries, which the shipped one does not on bodies
    from omnifit_model.infer import OmniFitPipeline

    pipe = OmniFitPipeline.from_checkpoint("default", model)
    pts = body_clouds(model, 1, 5000)[0].numpy()
    e2e = time_it(lambda: pipe(pts), repeats=5)
    data["end_to_end_5k_ms"] = 1e3 * e2e["median_s"]
    sizes = [("small", ["model.dim=96", "model.encoder_depth=2", "model.decoder_depth=1", "model.num_tokens=96"]),
             ("compact", []), ("medium", ["model.dim=192", "model.encoder_depth=6", "model.decoder_depth=3", "model.heads=6"]),
             ("paper", None)]
    size_rows = []
    for name, over in sizes:
        c = load_config(ROOT / "configs/model/paper.yaml") if over is None else load_config(ROOT / "configs/model/compact.yaml", over)
        bs = 4 if name == "paper" else 16  # the paper's 40 blocks at 384-d: one batch of 16 takes minutes here
        c = load_config(None, [f"{k}={v}" for k, v in _flat({"model": c.model.to_dict(), "data": {"num_points": 5000},
                                                              "optim": {"batch_size": bs}}).items()])
        t, params = train_step_time(c, model, steps=2 if name == "paper" else 3)
        data["sizes"][name] = {"step_s": t, "batch": bs, "params": params, "samples_per_s": bs / t, "model": c.model.to_dict()}
        size_rows.append(f"| {name} | {params / 1e6:.2f} M | {c.model.num_tokens} | {c.model.dim} | {c.model.encoder_depth} + "
                         f"{c.model.decoder_depth} | {bs} | {t:.2f} | {bs / t:.2f} |")
    md = [
        "## Landmark network (`bench_landmarks.py`)", "",
        f"Machine: {machine_line(m)}. A default process (no thread variables set). The compact config "
        f"({net.num_parameters() / 1e6:.2f} M parameters); clouds of posed open-model bodies.", "",
        f"- **End to end** (5,000 points, batch 1: subsample + normalise + network + fast fit; the shipped `default` weights, "
        f"no yaw retry needed on these bodies): **{data['end_to_end_5k_ms']:.0f} ms** per scan (target <= 300 ms).",
        "", "Per stage, ms per scan (the paper's Table 10 layout):", "",
        "| points | batch | encoder [ms] | decoder [ms] | fitting [ms] | total [ms] |", "|---:|---:|---:|---:|---:|---:|", *rows, "",
        "Training step (forward, backward, AdamW; 5,000 points) by model size:", "",
        "| model | parameters | tokens | width | blocks (enc + dec) | batch | step [s] | samples/s |",
        "|---|---:|---:|---:|---|---:|---:|---:|", *size_rows,
    ]
    write_result("bench_landmarks", data, "\n".join(md))


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


if __name__ == "__main__":
    t0 = time.time()
    main()
    print(f"bench_landmarks: {time.time() - t0:.0f} s", file=sys.stderr)
