"""Model-size ablation of the landmark network: accuracy against training compute on this CPU.

Three sizes of the same design, trained by the same command on the same shards (``data/train_compact``), the
same seed and the compact config's optimiser and schedule (3,200 cosine steps; the compact run's own schedule
is in its checkpoint's metadata, ``schedule_changes``, and docs/model_card.md); only the sizes differ:

    omnifit train landmarks --config configs/model/compact.yaml --data data/train_compact --val data/val_compact \\
        --out runs/ablation-small --set model.dim=96 --set model.encoder_depth=2 --set model.decoder_depth=1 \\
        --set model.num_tokens=96 --set schedule.steps=3200
    omnifit train landmarks ... --out runs/ablation-medium --set model.dim=192 --set model.encoder_depth=6 \\
        --set model.decoder_depth=3 --set model.heads=6 --set schedule.steps=3200

The compact row is the shipped run (compact-v1 at step 2,600, compact-v2 at 4,250). Reported, in one run of
this script: validation landmark error [cm] (the trainer's ``val.csv``, 128 ``val_compact`` clouds) at equal
samples seen and at equal wall time on this CPU (samples = hours x the training throughput of
``results/bench_landmarks.json``, one run for the three sizes), and V2V after fitting on the first pinned
test clouds of each family for every checkpoint present (the default pipeline, yaw retries included).

The curves are read from ``docs/ablation/<size>.val.csv`` (copies of the runs' logs, committed beside their
``.log.csv`` and ``.config.yaml``; compact's from its shipped ``compact-v2.val.csv``); the V2V rows
need the runs' ``best.safetensors`` (``runs/ablation-<size>/``, not committed: rerun the commands above).

    python benchmarks/size_ablation.py [--samples 64]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common import RESULTS, machine, machine_line, write_result
from omnifit_data.body import load_body_model
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.metrics import score_batch
from omnifit_model.infer import OmniFitPipeline
from omnifit_model.train.curves import read_curve

ROOT = Path(__file__).resolve().parents[1]
CKPTS = ROOT / "src/omnifit_model/checkpoints"
# size -> validation curve (val.csv) and the checkpoints evaluated after fitting (label -> path or name)
SIZES = {
    "small": (ROOT / "docs/ablation/small.val.csv", {"small, best": ROOT / "runs/ablation-small/best.safetensors"}),
    "compact": (CKPTS / "compact-v2.val.csv", {"compact-v1 (step 2,600)": "compact-v1", "compact-v2 (step 4,250)": "compact-v2"}),
    "medium": (ROOT / "docs/ablation/medium.val.csv", {"medium, best": ROOT / "runs/ablation-medium/best.safetensors"}),
}
AT_SAMPLES = (4000, 8000, 16000, 24000, 32000, 40000, 48000, 64000)
AT_HOURS = (0.5, 1.0, 2.0)
SPLITS = ("synth-cape-v1", "synth-4ddress-v1")


def error_at(curve: list[dict], samples: float) -> float | None:
    """Validation error (All, cm) of the last validation at or before ``samples`` seen; None if the run had not
    validated by then or never reached that far (a run stopped earlier says nothing about later)."""
    if not curve or curve[-1]["samples_seen"] < samples:
        return None
    done = [r for r in curve if r["samples_seen"] <= samples]
    return done[-1]["all"] if done else None


def fitted_v2v(ckpt, model, n: int) -> dict:
    """V2V median [cm] (and the checkpoint's step and samples seen) on the first ``n`` clouds of each split."""
    pipe = OmniFitPipeline.from_checkpoint(str(ckpt), model)
    step = pipe.meta.get("step")
    # older exports carry no samples_seen: every run here trains at batch 16
    out = {"step": step, "samples_seen": pipe.meta.get("samples_seen") or (16 * step if step else None), "splits": {}}
    for name in SPLITS:
        split = load_split(name)
        v = []
        for s in range(0, min(n, len(split)), 16):
            samples = [split[i] for i in range(s, min(n, len(split), s + 16))]
            res = pipe([x.points for x in samples])
            sc = score_batch(res.vertices.numpy(), np.stack([x.vertices for x in samples]), res.joints.numpy(),
                             np.stack([x.joints for x in samples]), model.regions)
            v += list(sc["v2v_all_cm"])
        out["splits"][name] = {"n": len(v), "v2v_median": float(np.median(v)), "v2v_mean": float(np.mean(v))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=64, help="pinned test clouds per family for the V2V rows")
    args = ap.parse_args()
    m = machine()
    sizes = json.loads((RESULTS / "bench_landmarks.json").read_text())["sizes"]
    model = load_body_model("open")
    for name in SPLITS:
        prepare_split(name, progress=False)
    data = {"machine": m, "args": vars(args), "throughput_from": "results/bench_landmarks.json", "sizes": {}}
    t0 = time.perf_counter()
    for size, (folder, ckpts) in SIZES.items():
        curve = read_curve(folder)
        thr = sizes[size]["samples_per_s"]
        row = {"params": sizes[size]["params"], "step_s": sizes[size]["step_s"], "samples_per_s": thr,
               "samples_seen": curve[-1]["samples_seen"], "best_val": min(r["all"] for r in curve),
               "at_samples": {str(s): error_at(curve, s) for s in AT_SAMPLES},
               "at_hours": {str(h): error_at(curve, h * 3600 * thr) for h in AT_HOURS}, "fits": {}}
        for label, ck in ckpts.items():
            if isinstance(ck, Path) and not ck.is_file():
                row["fits"][label] = None
                print(f"{label}: {ck} not present (rerun the training command in this script's docstring)", flush=True)
                continue
            row["fits"][label] = fitted_v2v(ck, model, args.samples)
            print(f"{label}: " + ", ".join(f"{k} {v['v2v_median']:.2f} cm" for k, v in row["fits"][label]["splits"].items()), flush=True)
        data["sizes"][size] = row
    data["wall_s"] = time.perf_counter() - t0
    write_result("size_ablation", data, render(data))


def _cell(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def render(data: dict) -> str:
    m, n = data["machine"], data["args"]["samples"]
    md = ["## Landmark network: model-size ablation (`size_ablation.py`)", "",
          f"Machine: {machine_line(m)}. Three sizes of the same design, the same shards, seed, optimiser and loss "
          "(commands in the script); only the sizes differ. Validation landmark error, All [cm], on 128 `val_compact` "
          "clouds, at equal samples seen and at equal wall time on this CPU (training throughput at batch 16 and "
          "5,000 points from `bench_landmarks.py`; '-': the run had not got that far). The runs are not converged: "
          "each stopped at the samples seen in its row.", "",
          "| model | parameters | step [s] | samples/s | samples seen | best val [cm] | "
          + " | ".join(f"at {s // 1000}k" for s in AT_SAMPLES) + " | " + " | ".join(f"at {h:g} h" for h in AT_HOURS) + " |",
          "|---|---:|---:|---:|---:|---:|" + "---:|" * (len(AT_SAMPLES) + len(AT_HOURS))]
    for size, r in data["sizes"].items():
        md.append(f"| {size} | {r['params'] / 1e6:.2f} M | {r['step_s']:.2f} | {r['samples_per_s']:.1f} | {int(r['samples_seen']):,} | "
                  f"{r['best_val']:.1f} | " + " | ".join(_cell(r["at_samples"][str(s)]) for s in AT_SAMPLES) + " | "
                  + " | ".join(_cell(r["at_hours"][str(h)]) for h in AT_HOURS) + " |")
    md += ["", f"V2V after fitting (the default pipeline, yaw retries included), median [cm] on the first {n} pinned "
           "test clouds (full) of each family:", "",
           "| checkpoint | samples seen | " + " | ".join(SPLITS) + " |", "|---|---:|" + "---:|" * len(SPLITS)]
    for r in data["sizes"].values():
        for label, f in r["fits"].items():
            if f is None:
                md.append(f"| {label} | not present | " + " | ".join("-" for _ in SPLITS) + " |")
                continue
            seen = f"{int(f['samples_seen']):,}" if f.get("samples_seen") else "?"
            md.append(f"| {label} | {seen} | " + " | ".join(f"{f['splits'][s]['v2v_median']:.2f}" for s in SPLITS) + " |")
    return "\n".join(md)


if __name__ == "__main__":
    main()
