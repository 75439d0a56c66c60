"""Shared helpers for benchmarks: machine description, timing, result files."""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def machine() -> dict:
    """What this machine is: CPU model, cores, memory, Python and torch versions."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem_gb = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    import torch

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": mem_gb,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "date": time.strftime("%Y-%m-%d"),
        "git": _git_rev(),
        "speed_probe_ms": round(speed_probe(), 1),
    }


def speed_probe(n: int = 5) -> float:
    """Milliseconds of a fixed pure-Python loop (median of ``n``): a reading of how fast this machine's
    core runs at the moment. On shared virtual machines it changes by up to 2x over minutes, and
    every timing taken at that moment with it; benches record it beside their times."""
    def once() -> float:
        t, acc = time.perf_counter(), 0
        for i in range(300_000):
            acc += i * i
        return 1000.0 * (time.perf_counter() - t)

    return float(statistics.median(once() for _ in range(n)))


def _git_rev() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return "unknown"


def time_it(fn: Callable[[], object], repeats: int = 5, warmup: int = 1, min_time: float = 0.0) -> dict:
    """Median / min wall time of ``fn`` in seconds over ``repeats`` runs (after ``warmup``)."""
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start) < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "runs": len(times)}


def machine_line(m: dict) -> str:
    probe = f", speed probe {m['speed_probe_ms']:.0f} ms (`common.speed_probe`; lower is faster)" if "speed_probe_ms" in m else ""
    return (f"{m['cpu']}, {m['cores']} cores, {m['memory_gb']} GB, Python {m['python']}, torch {m['torch']} "
            f"({m['torch_threads']} threads), {m['date']}, git {m['git']}{probe}")


def write_result(name: str, data: dict, markdown: str) -> None:
    """Write ``results/<name>.json`` and ``results/<name>.md`` atomically."""
    from omnifit_data.body.fileio import atomic_write, write_json

    RESULTS.mkdir(parents=True, exist_ok=True)
    write_json(RESULTS / f"{name}.json", data)
    with atomic_write(RESULTS / f"{name}.md", "w") as f:
        f.write(markdown.rstrip() + "\n")
    print(markdown)
    print(json.dumps(data.get("summary", {}), indent=2))


def read_result(name: str) -> dict:
    """The recorded ``results/<name>.json`` ({} when there is none): what a bench's partial rerun
    (``--timing-only``, ``--memory-only``) adds to."""
    p = RESULTS / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else {}


def rerender(name: str, render: Callable[[dict], str]) -> None:
    """Rewrite ``results/<name>.md`` from ``results/<name>.json`` with ``render`` (a bench's ``--render``: the
    section's text changes, its numbers stay those of the run that measured them)."""
    write_result(name, read_result(name), render(read_result(name)))


def paired_gain(base: np.ndarray, new: np.ndarray, resamples: int = 4000, seed: int = 0) -> dict:
    """Paired comparison of per-sample errors ``base`` against ``new`` (same samples, cm): the mean gain
    ``base - new`` (positive: ``new`` is better) with a 95 % bootstrap interval over samples (seeded), both
    means, and the share of samples ``new`` improves."""
    d = base - new
    boot = d[np.random.default_rng(seed).integers(0, d.size, (resamples, d.size))].mean(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"mean_base": float(base.mean()), "mean_new": float(new.mean()), "gain_mean": float(d.mean()),
            "gain_ci95": [float(lo), float(hi)], "share_better": float((d > 0).mean())}
