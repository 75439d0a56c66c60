"""``make demo`` / ``omnifit demo``: the toolkit's main job, end to end, as a small benchmark.

It prepares the four ``-mini`` splits (both presets, full and partial clouds; 16 samples each,
regenerated and checked against their pins), runs every available method of
``configs/eval/demo.yaml`` on each (``omnifit-compact`` is skipped with a note while its checkpoint
is absent), fills a fresh leaderboard ``runs/demo/leaderboard.sqlite`` and writes
``runs/demo/report.html``, ``report.md`` and ``report.json``; then prints where the report is and
the headline table.

Predictions are cached per sample in ``runs/demo/work``, so an interrupted demo resumes and a
second run only rescores. ``DEMO_POSES`` / :func:`demo_bodies` are a few hand-made poses of the
body model (used by docs and tests).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

__all__ = ["DEMO_POSES", "DEMO_CONFIG", "demo_bodies", "run_demo"]

DEMO_CONFIG = Path("configs/eval/demo.yaml")


def _pose(**joints: tuple[float, float, float]) -> dict[str, tuple[float, float, float]]:
    return joints


#: axis-angle (radians) per joint, relative to the T-pose rest (Y up, +Z forward, left = +X)
DEMO_POSES: dict[str, dict[str, tuple[float, float, float]]] = {
    "zero (T-pose)": _pose(),
    "A-pose": _pose(left_shoulder=(0.0, 0.0, -0.8), right_shoulder=(0.0, 0.0, 0.8)),
    "stride": _pose(left_hip=(-0.5, 0.0, 0.0), right_hip=(0.35, 0.0, 0.0), right_knee=(0.6, 0.0, 0.0), left_knee=(0.1, 0, 0),
                    left_shoulder=(0.0, 0.4, -1.2), right_shoulder=(0.0, 0.4, 1.2), left_elbow=(0.0, -0.5, 0.0), right_elbow=(0.0, 0.5, 0.0)),
    "arms raised": _pose(left_shoulder=(0.0, 0.0, 1.2), right_shoulder=(0.0, 0.0, -1.2), spine3=(-0.1, 0.0, 0.0)),
    "sitting": _pose(left_hip=(-1.5, 0.0, -0.1), right_hip=(-1.5, 0.0, 0.1), left_knee=(1.5, 0.0, 0.0), right_knee=(1.5, 0.0, 0.0),
                     left_shoulder=(0.0, 0.0, -1.2), right_shoulder=(0.0, 0.0, 1.2), left_elbow=(0.0, -1.0, 0.0), right_elbow=(0.0, 1.0, 0.0)),
}


def demo_bodies(model, seed: int = 0):
    """BodyParams for DEMO_POSES, each with a random N(0, I) shape (seeded)."""
    import torch

    from omnifit_data.body import JOINT_NAMES, BodyParams

    rng = np.random.default_rng(seed)
    p = model.zero_params(len(DEMO_POSES))
    full = p.full_pose().clone()
    for b, joints in enumerate(DEMO_POSES.values()):
        for name, aa in joints.items():
            full[b, JOINT_NAMES.index(name)] = torch.tensor(aa)
    betas = torch.as_tensor(np.clip(rng.standard_normal((len(DEMO_POSES), model.num_betas)), -2, 2), dtype=model.dtype)
    return BodyParams.from_full_pose(full, betas, p.expression, p.transl)


def _config(path: Path | None) -> dict:
    from omnifit_eval.config import load_eval_config

    p = path if path is not None else DEMO_CONFIG
    if not p.is_file():  # run from elsewhere than the repository: the copy next to the package
        alt = Path(__file__).resolve().parents[2] / "configs" / "eval" / "demo.yaml"
        p = alt if alt.is_file() else p
    return load_eval_config(p)


def run_demo(out: str | Path = "runs/demo", config: str | Path | None = None, root: str | Path | None = None,
             workers: int | None = None) -> int:
    """Run the -mini benchmark into ``out`` (see the module docstring); returns 0."""
    from rich.console import Console

    from omnifit_eval.datasets import prepare_split
    from omnifit_eval.report import build_report, headline_text
    from omnifit_eval.runner import run_eval

    console = Console()
    out = Path(out)
    t0 = time.time()
    cfg = _config(Path(config) if config is not None else None)
    workers = int(workers if workers is not None else cfg["workers"])
    splits = list(cfg.get("splits") or [])
    if not splits:
        raise ValueError(f"{cfg.get('source')}: field 'splits' is empty")
    db = out / "leaderboard.sqlite"
    work = out / "work"
    console.print(f"[bold]OmniFit demo[/]: the -mini benchmark -> {out}  ({len(splits)} splits, "
                  f"{len(cfg['methods'])} methods, {workers} workers)")
    out.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal", "-shm"):  # a fresh leaderboard (cached predictions are kept)
        Path(f"{db}{suffix}").unlink(missing_ok=True)
    prepared: set[Path] = set()
    for split in splits:
        folder = prepare_split(split, root, progress=True, workers=workers)
        if folder not in prepared:
            console.print(f"  split data ready: {folder}")
            prepared.add(folder)
    console.print(f"  splits ready ({time.time() - t0:.0f} s)")
    skipped: dict[str, str] = {}
    for split in splits:
        for method, options in cfg["methods"].items():
            if method in skipped:
                continue
            res = run_eval(method, split, options=options, alignment=cfg["alignment"], root=root, db=db, work=work,
                           workers=workers, executor=cfg["executor"], plausibility=bool(cfg["plausibility"]),
                           log=lambda s: console.print(s, highlight=False, markup=False))
            if res["status"] == "skipped":
                skipped[method] = res["note"]
    paths = build_report(db, out, splits=splits, alignment=cfg["alignment"], root=root)
    console.print(f"\n[bold]report[/]: {paths['html'].resolve()}\n        {paths['md']}  {paths['json']}")
    console.print(f"leaderboard: {db}  (omnifit leaderboard show --db {db})\n")
    console.print(headline_text(paths["json"]), highlight=False, markup=False)
    for m, why in skipped.items():
        console.print(f"[yellow]skipped[/] {m}: {why}")
    console.print(f"[green]done[/] in {time.time() - t0:.0f} s")
    return 0
