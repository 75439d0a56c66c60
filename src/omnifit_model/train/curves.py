"""Learning curves of a run: validation landmark error [cm] per region (landmark runs) or relative scale
error [%] median / mean / p95 (scale runs) against samples seen (PNG)."""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["read_curve", "plot_curves"]


def read_curve(run: str | Path) -> list[dict[str, float]]:
    """Rows of ``run/val.csv`` (or of ``run`` itself when it is a ``.csv`` file, such as a shipped checkpoint's
    ``<name>.val.csv``) as floats (step, samples_seen, then all, body, head, hands or median_pct, mean_pct, p95_pct)."""
    path = Path(run) if str(run).endswith(".csv") else Path(run) / "val.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no validation log (train with --val)")
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]


def plot_curves(runs: dict[str, str | Path], out: str | Path, title: str = "validation landmark error") -> Path:
    """One panel per region; one line per run (label -> folder). Written atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnifit_data.body.fileio import atomic_write

    curves = {label: read_curve(run) for label, run in runs.items()}
    scale = any("median_pct" in r for rows in curves.values() for r in rows)
    regions = ("median_pct", "mean_pct", "p95_pct") if scale else ("all", "body", "head", "hands")
    if scale and title == "validation landmark error":
        title = "validation scale error"
    fig, axes = plt.subplots(1, len(regions), figsize=(3.5 * len(regions), 3.2), sharey=False)
    for label, rows in curves.items():
        for ax, r in zip(axes, regions):
            ax.plot([x["samples_seen"] / 1000 for x in rows], [x[r] for x in rows], marker="o", ms=3, label=label)
    for ax, r in zip(axes, regions):
        ax.set_title(r)
        ax.set_xlabel("samples seen [k]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("relative scale error [%]" if scale else "landmark error [cm]")
    axes[-1].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out = Path(out)
    with atomic_write(out, "wb") as f:
        f.write(buf.getvalue())
    return out
