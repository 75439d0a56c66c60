"""Start-up time of the ``omnifit`` command (target: ``omnifit --help`` and ``omnifit body info`` <= 1 s).

Each command runs as a user runs it, in a fresh default process (no thread variables set), from a
warm disk cache; the table gives the median and best wall time of several runs and the CPU time of
the best run. ``body info`` is measured both from its per-file cache (every run after the first) and
cold (the first run for a model file: it loads the model, which imports torch).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from common import machine, machine_line, write_result

COMMANDS = [
    ("omnifit --help", ["--help"]),
    ("omnifit body info", ["body", "info"]),
    ("omnifit data --help", ["data", "--help"]),
    ("omnifit fit --help", ["fit", "--help"]),
]
REPEATS = 7


def run_once(argv: list[str], env: dict) -> tuple[float, float]:
    """(wall, CPU) seconds of one ``python -m omnifit.cli ARGV``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omnifit.cli", *argv], env=env, capture_output=True, check=True, timeout=600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    cache = tempfile.mkdtemp(prefix="omnifit-bench-cli-")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["OMNIFIT_CACHE_DIR"] = cache
    run_once(["--help"], env)  # warm the disk cache
    cold = run_once(["body", "info"], env)  # fills the body-info cache
    rows, data = [], {}
    for label, argv in COMMANDS:
        runs = [run_once(argv, env) for _ in range(REPEATS)]
        walls = [w for w, _ in runs]
        best = min(runs)
        data[label] = {"median_wall_s": statistics.median(walls), "min_wall_s": best[0], "cpu_s_of_best": best[1], "runs": REPEATS}
        rows.append(f"| `{label}` | {statistics.median(walls):.3f} | {best[0]:.3f} | {best[1]:.3f} |")
    data["omnifit body info (cold: first run for a model file)"] = {"wall_s": cold[0], "cpu_s": cold[1]}
    m = machine()
    load = os.getloadavg()
    summary = {k: round(v.get("median_wall_s", v.get("wall_s")), 3) for k, v in data.items()}
    md = "\n".join([
        "## Command start-up (`bench_cli.py`)",
        "",
        f"Machine: {machine_line(m)}. Fresh `python -m omnifit.cli` processes, default threads, warm disk cache, "
        f"{REPEATS} runs each; load average {load[0]:.1f} at the end. Target: `omnifit --help` and `omnifit body info` <= 1 s.",
        "",
        "| command | median wall [s] | best wall [s] | CPU of best [s] |",
        "|---|---:|---:|---:|",
        *rows,
        f"| `omnifit body info`, cold (first run for a model file: loads the model, imports torch) | {cold[0]:.3f} | | {cold[1]:.3f} |",
        "",
        "Only the group named on the command line is imported, and command modules import torch, trimesh, h5py, "
        "pyrender, ray, scipy and matplotlib inside their handlers; `body info` serves a model file's summary "
        "from a cache keyed by the file's sha256 after its first run.",
    ])
    write_result("bench_cli", {"machine": m, "results": data, "summary": summary}, md)


if __name__ == "__main__":
    main()
