"""Run every benchmark and assemble BENCHMARKS.md from their sections."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
ORDER = ["bench_body", "bench_fitting", "bench_synth", "bench_shards"]


def assemble() -> None:
    sys.path.insert(0, str(HERE))
    from common import RESULTS
    from omnifit_data.body.fileio import atomic_write

    parts = ["# Benchmarks\n", "Ratios are measured in one run on one machine; each section names its machine. "
             "Regenerate with `make bench` (or one script: `python benchmarks/bench_body.py`).\n"]
    names = [n for n in ORDER if (RESULTS / f"{n}.md").exists()]
    names += sorted(p.stem for p in RESULTS.glob("*.md") if p.stem not in ORDER)
    for n in names:
        parts.append((RESULTS / f"{n}.md").read_text())
    with atomic_write(HERE.parent / "BENCHMARKS.md", "w") as f:
        f.write("\n".join(parts))


def main() -> int:
    only = sys.argv[1:]
    scripts = sorted(HERE.glob("bench_*.py"))
    rc = 0
    for s in scripts:
        if only and s.stem not in only:
            continue
        print(f"== {s.name}", flush=True)
        rc |= subprocess.call([sys.executable, str(s)])
    assemble()
    return rc


if __name__ == "__main__":
    sys.exit(main())
