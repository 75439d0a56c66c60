"""The image adapter on the pinned held-out synthetic splits: with vs without images, 1 vs 2 vs 4 views, speed.

Targets of the image adapter, measured here in one run:
- V2V (All) with the front image improves over the same base model without it, and Hands and Head improve;
- the gain on partial clouds (the ``-partial`` variants: one viewer's visible surface);
- multi-view: 2 (front + back) and 4 (front, left, back, right) views improve over 1 (front);
- controls: the front camera with another sample's image, and with a blank one: the part of a gain that the
  image content causes (paired on the same clouds, with bootstrap intervals);
- ms per stage at 5k points (base encoder, image encoder, decoder with the adapter's branches vs without).

The views of the pinned samples come from :mod:`omnifit_eval.datasets.views` (each sample's own
evaluation seed re-dressed and rendered; the pinned files are not touched; seeds disjoint from
training). Fitting: the pipeline's default (fast LM with the predicted confidences).

    python benchmarks/bench_adapter.py --adapter runs/adapter-v1/best.safetensors [--samples 200] [--checkpoint default]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from common import machine, machine_line, paired_gain, time_it, write_result
from omnifit_data.body import load_body_model
from omnifit_data.body.regions import REGION_NAMES
from omnifit_eval.datasets import load_split, prepare_split
from omnifit_eval.datasets.views import load_views, prepare_views
from omnifit_eval.metrics import score_batch
from omnifit_model.infer import OmniFitPipeline

FAMILIES = ("synth-cape-v1", "synth-4ddress-v1")
#: which of the 4 rendered views each condition shows (views[0] = front, 1 = left, 2 = back, 3 = right), and whose
#: pixels: the sample's own, the next sample's (its camera kept) or none (a black image): the two controls measure
#: how much of a gain the image content causes (an adapter that reads the images loses it under both)
CONDITIONS = {"no image": None, "1 view (front)": ([0], "own"), "2 views (front+back)": ([0, 2], "own"),
              "4 views": ([0, 1, 2, 3], "own"), "control: another sample's front image": ([0], "other"),
              "control: blank front image": ([0], "blank")}
PARTIAL_CONDITIONS = ("no image", "1 view (front)", "control: another sample's front image")
#: paired comparisons (per-sample V2V, the same clouds) of the verdicts: (better, than)
PAIRS = (("1 view (front)", "no image"), ("1 view (front)", "control: another sample's front image"),
         ("2 views (front+back)", "1 view (front)"), ("4 views", "1 view (front)"))


def run(pipe, model, split, views_dir, n: int, sel: list[int] | None, batch: int) -> dict:
    """Per-sample V2V [cm] (All and per region) of the first ``n`` samples under one view selection."""
    rows = {"all": [], **{r: [] for r in REGION_NAMES}}
    secs = 0.0
    for s in range(0, n, batch):
        idx = list(range(s, min(n, s + batch)))
        samples = [split[i] for i in idx]
        images = cameras = None
        if sel is not None:
            views, source = sel
            vs = [load_views(views_dir, i) for i in idx]
            cameras = [[v[2][k] for k in views] for v in vs]
            if source == "own":
                images = [[v[0][k] for k in views] for v in vs]
            elif source == "other":  # the next sample's pixels (the split's last takes the first's)
                images = [[load_views(views_dir, (i + 1) % n)[0][k] for k in views] for i in idx]
            else:
                images = [[np.zeros_like(v[0][k]) for k in views] for v in vs]
        t0 = time.perf_counter()
        res = pipe([x.points for x in samples], images=images, cameras=cameras)
        secs += time.perf_counter() - t0
        sc = score_batch(res.vertices.numpy(), np.stack([x.vertices for x in samples]), res.joints.numpy(),
                         np.stack([x.joints for x in samples]), model.regions)
        rows["all"] += list(sc["v2v_all_cm"])
        for r in REGION_NAMES:
            rows[r] += list(sc[f"v2v_{r}_cm"])
    return {"n": n, "median": {k: float(np.median(v)) for k, v in rows.items()},
            "mean": {k: float(np.mean(v)) for k, v in rows.items()}, "ms_per_scan": 1e3 * secs / n,
            "per_sample_v2v": [float(x) for x in rows["all"]]}


def speed(pipe, repeats: int = 5) -> dict:
    """ms per stage at 5,000 points, batch 1: base encoder, image encoder (per K), decoder with / without branches."""
    import functools

    from omnifit_model.net.adapter import ViewBatch
    from omnifit_model.net.camera import check_camera

    net, ad = pipe.net, pipe.adapter
    x = torch.rand(1, 5000, 3) * 1.8 - 0.9
    S = ad.config.image_size
    cam = check_camera({"center": [0, 0, 0], "half_extent": 1.0, "direction": [0, 0, 1], "up": [0, 1, 0], "resolution": [S, S]})
    out: dict[str, float] = {}
    with torch.no_grad():
        tok, c = net.encode(x)
        out["point encoder (base)"] = 1e3 * time_it(lambda: net.encode(x), repeats)["median_s"]
        out["decoder, no image (base)"] = 1e3 * time_it(lambda: net.decode(tok, c), repeats)["median_s"]
        for k in (1, 2, 4):
            v = ViewBatch(torch.randint(0, 255, (1, k, S, S, 3), dtype=torch.uint8), [[cam] * k],
                          torch.zeros(1, 3, dtype=torch.float64), torch.ones(1, dtype=torch.float64))
            img = ad.encode_views(v)
            out[f"image encoder + camera embedding, {k} view(s)"] = 1e3 * time_it(lambda v=v: ad.encode_views(v), repeats)["median_s"]
            br = [functools.partial(b, img) for b in ad.branches]
            out[f"decoder with branches, {k} view(s)"] = 1e3 * time_it(lambda br=br: net.decode(tok, c, br), repeats)["median_s"]
    return out


def verdicts(data: dict) -> list[str]:
    """One line per acceptance check and split: the medians' verdict and the paired interval it rests on."""
    out = []

    def pair(name: str, a: str, b: str) -> str:
        p = data.get("paired", {}).get(name, {}).get(f"{a} | {b}")
        return "" if p is None else f"; paired {p['gain_mean']:+.3f} cm [{p['gain_ci95'][0]:+.3f}, {p['gain_ci95'][1]:+.3f}]"

    for name, conds in data["splits"].items():
        if "1 view (front)" not in conds:
            continue
        ref, one = conds["no image"]["median"], conds["1 view (front)"]["median"]
        ok = {r: "pass" if one[r] < ref[r] else "FAIL" for r in ("all", "head", "hands")}
        if name.endswith("-partial"):
            out.append(f"- {name}: gain on partial clouds {100 * (ref['all'] - one['all']) / ref['all']:+.1f} % (All "
                       f"{ref['all']:.2f} -> {one['all']:.2f} cm){pair(name, '1 view (front)', 'no image')}")
            continue
        out.append(f"- {name}: All improves with the front image: {ok['all']} ({ref['all']:.2f} -> {one['all']:.2f} cm"
                   f"{pair(name, '1 view (front)', 'no image')}); Head: {ok['head']} ({ref['head']:.2f} -> {one['head']:.2f}); "
                   f"Hands: {ok['hands']} ({ref['hands']:.2f} -> {one['hands']:.2f})")
        for k in ("2 views (front+back)", "4 views"):
            if k in conds:
                m = conds[k]["median"]["all"]
                out.append(f"- {name}: {k} better than 1 view: {'pass' if m < one['all'] else 'FAIL'} ({m:.2f} vs "
                           f"{one['all']:.2f} cm{pair(name, k, '1 view (front)')})")
        c = "control: another sample's front image"
        if c in conds:
            out.append(f"- {name}: the sample's own image better than another sample's: "
                       f"{'yes' if one['all'] < conds[c]['median']['all'] else 'no'} ({one['all']:.2f} vs "
                       f"{conds[c]['median']['all']:.2f} cm{pair(name, '1 view (front)', c)})")
    return out


def render(data: dict) -> str:
    """The Markdown table of a result (``--render results/bench_adapter.json`` rebuilds it)."""
    m, label = data["machine"], data.get("label")
    md = ["## Image adapter (`bench_adapter.py`)", ""]
    if label:
        md += [f"**{label}**", ""]
    md += [f"Machine: {machine_line(m)}; load average {data['load_avg_start']} at the start, {data['load_avg_end']} at the end. "
           f"Base `{data['checkpoint']}`, adapter `{data['adapter']}`, adapter step {(data.get('adapter_meta') or {}).get('step')}. "
           f"Held-out pinned splits (seeds disjoint from training), first {data.get('samples')} samples per split, views rendered "
           "from each sample's own seed; alignment none; V2V in cm, medians over samples (means in the JSON); "
           f"{data['wall_s']:.0f} s wall.", "",
           "| split | views | samples | V2V All [cm] | Body [cm] | Head [cm] | Hands [cm] | gain All vs no image |",
           "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, conds in data["splits"].items():
        ref = conds["no image"]["median"]["all"]
        for cond, r in conds.items():
            md_ = r["median"]
            gain = "" if cond == "no image" else f"{100 * (ref - md_['all']) / ref:+.1f} %"
            md.append(f"| {name} | {cond} | {r['n']} | {md_['all']:.2f} | {md_['body']:.2f} | {md_['head']:.2f} | "
                      f"{md_['hands']:.2f} | {gain} |")
    md += ["", "Paired on the same clouds (per-sample V2V All, cm): mean gain of the first condition over the second, "
           "95 % bootstrap interval (4,000 resamples, seed 0), share of clouds improved:", "",
           "| split | condition | against | mean gain [cm] | 95 % interval [cm] | clouds improved |", "|---|---|---|---:|---|---:|"]
    for name, pairs in data.get("paired", {}).items():
        for key, p in pairs.items():
            a, b = key.split(" | ")
            lo, hi = p["gain_ci95"]
            md.append(f"| {name} | {a} | {b} | {p['gain_mean']:+.3f} | [{lo:+.3f}, {hi:+.3f}] | {100 * p['share_better']:.0f} % |")
    md += ["", "Against the targets (medians, with the paired interval beside):", ""]
    md += verdicts(data)
    md += ["", "Speed at 5,000 points, batch 1 (ms, median of 5; read with the load average above):", "", "| stage | ms |",
           "|---|---:|"]
    md += [f"| {k} | {v:.1f} |" for k, v in data["speed_ms"].items()]
    return "\n".join(md)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--adapter", help="adapter .safetensors (or a shipped name)")
    ap.add_argument("--render", metavar="JSON", help="only rebuild the Markdown of a results JSON")
    ap.add_argument("--checkpoint", default="default", help="its base landmark network")
    ap.add_argument("--samples", type=int, default=200, help="per preset (>= 200 for the acceptance run)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--label", default="", help="a note for the table (e.g. 'dev adapter, 40 steps')")
    args = ap.parse_args()
    if args.render:
        import json

        data = json.loads(open(args.render).read())
        write_result("bench_adapter", data, render(data))
        return
    if not args.adapter:
        ap.error("--adapter is required")
    torch.set_num_threads(max(1, torch.get_num_threads()))
    m = machine()
    load0 = open("/proc/loadavg").read().split()[0]
    model = load_body_model("open")
    pipe = OmniFitPipeline.from_checkpoint(args.checkpoint, model, adapter=args.adapter)
    data = {"machine": m, "load_avg_start": load0, "checkpoint": args.checkpoint, "adapter": args.adapter, "label": args.label,
            "adapter_meta": pipe.meta.get("adapter"), "splits": {}}
    t_all = time.perf_counter()
    for fam in FAMILIES:
        for variant, conds in (("", CONDITIONS), ("-partial", {k: CONDITIONS[k] for k in PARTIAL_CONDITIONS})):
            name = fam + variant
            prepare_split(name, progress=False)
            split = load_split(name)
            n = min(args.samples, len(split))
            vdir = prepare_views(fam, count=n, progress=True)
            for cond, sel in conds.items():
                t0 = time.perf_counter()
                r = run(pipe, model, split, vdir, n, sel, args.batch)
                data["splits"].setdefault(name, {})[cond] = r
                print(f"{name} / {cond}: V2V median {r['median']['all']:.2f} cm ({time.perf_counter() - t0:.0f} s)", flush=True)
    data["paired"] = {name: {f"{a} | {b}": paired_gain(np.asarray(conds[b]["per_sample_v2v"]), np.asarray(conds[a]["per_sample_v2v"]))
                             for a, b in PAIRS if a in conds and b in conds} for name, conds in data["splits"].items()}
    data["speed_ms"] = speed(pipe)
    data["wall_s"] = time.perf_counter() - t_all
    data["load_avg_end"] = open("/proc/loadavg").read().split()[0]
    data["samples"] = args.samples
    write_result("bench_adapter", data, render(data))


if __name__ == "__main__":
    main()
