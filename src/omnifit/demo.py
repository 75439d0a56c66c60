"""``make demo`` / ``omnifit demo``: the main job on the embedded default (the open body model).

For now: poses a handful of bodies with random shapes, writes their meshes and a contact
sheet (regions coloured, landmarks dotted), then synthesises a few clothed samples of each
preset with all their files. Later issues grow this into the full benchmark run.
Outputs already complete are kept, so a rerun resumes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["DEMO_POSES", "demo_bodies", "run_demo"]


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
    from omnifit_data.body import JOINT_NAMES

    rng = np.random.default_rng(seed)
    p = model.zero_params(len(DEMO_POSES))
    full = p.full_pose().clone()
    for b, joints in enumerate(DEMO_POSES.values()):
        for name, aa in joints.items():
            full[b, JOINT_NAMES.index(name)] = torch.tensor(aa)
    from omnifit_data.body import BodyParams

    betas = torch.as_tensor(np.clip(rng.standard_normal((len(DEMO_POSES), model.num_betas)), -2, 2), dtype=model.dtype)
    return BodyParams.from_full_pose(full, betas, p.expression, p.transl)


def _body_sheet(model, verts: np.ndarray, names: list[str], lmk_ids: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnifit_data.body.fileio import atomic_write
    from omnifit_data.body.viz import REGION_COLORS, draw_mesh, view_rotation

    fcol = REGION_COLORS[model.regions.vertex[model.faces[:, 0]]]
    fig, axs = plt.subplots(2, len(names), figsize=(3.2 * len(names), 7.5))
    for k, name in enumerate(names):
        draw_mesh(axs[0, k], verts[k], model.faces, fcol, view_rotation(20, 5), points=verts[k][lmk_ids], point_size=1.5)
        axs[0, k].set_title(name, fontsize=10)
        draw_mesh(axs[1, k], verts[k], model.faces, fcol, view_rotation(160, 5), points=verts[k][lmk_ids], point_size=1.5)
    fig.suptitle("open body model: regions (blue body, orange head, green hands), 600 landmarks (red)", fontsize=11)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=70)
    plt.close(fig)
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def run_demo(out: str | Path = "runs/demo", samples_per_preset: int = 2) -> int:
    from rich.console import Console

    from omnifit_data.body import load_body_model
    from omnifit_data.body.cli import export_mesh
    from omnifit_data.body.fileio import write_json

    console = Console()
    out = Path(out)
    t0 = time.time()
    model = load_body_model("open")
    info = model.info()
    console.print(f"[bold]OmniFit demo[/] → {out}  (body model: open, {info['vertices']} vertices, stature {info['stature_zero_shape_m']} m)")
    bodies = out / "bodies"
    params = demo_bodies(model)
    with torch.no_grad():
        verts = model(params).vertices.numpy()
    names = list(DEMO_POSES)
    lmk = model.landmarks(600)
    lmk.save_json(bodies / "landmarks_600.json")
    for k, name in enumerate(names):
        slug = name.split(" ")[0].lower().replace("-", "")
        export_mesh(bodies / f"{k:02d}_{slug}.obj", verts[k], model.faces)
        params[k].save_npz(bodies / f"{k:02d}_{slug}.npz")
    _body_sheet(model, verts, names, lmk.indices, bodies / "contact_sheet.png")
    console.print(f"  bodies: {len(names)} meshes + contact sheet in {bodies}")
    written = {"bodies": sorted(str(p.relative_to(out)) for p in bodies.iterdir())}
    written.update(_demo_samples(model, out / "samples", samples_per_preset, console))
    write_json(out / "demo.json", {"model": info, "outputs": written, "seconds": round(time.time() - t0, 1)})
    console.print(f"[green]done[/] in {time.time() - t0:.0f} s")
    return 0


def _demo_samples(model, out: Path, per_preset: int, console) -> dict:
    """A few synthetic clothed samples of each preset (skipped with a note if synthesis is unavailable)."""
    try:
        from omnifit_data.synth.cli import write_sample
        from omnifit_data.synth.sample import load_synth_config, make_sample
    except ImportError as e:  # pragma: no cover - synthesis is part of the package
        console.print(f"  [yellow]synthesis unavailable ({e}); skipping samples[/]")
        return {}
    from rich.progress import Progress

    from omnifit_data.body.fileio import write_json

    written: dict[str, list[str]] = {}
    jobs = [(preset, seed) for preset in ("cape_like", "4ddress_like") for seed in range(per_preset)]
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("synthetic samples", total=len(jobs))
        for preset, seed in jobs:
            folder = out / f"{preset}_{seed:03d}"
            done = folder / "done.json"
            if not done.exists():
                cfg = load_synth_config({"preset": preset, "return_mesh": True})
                sample = make_sample(seed, cfg, model)
                write_sample(folder, sample, model.faces, config={"preset": preset, "seed": seed})
                write_json(done, {"seed": seed, "preset": preset})
            written.setdefault(preset, []).append(str(folder.relative_to(out.parent)))
            bar.advance(task)
    console.print(f"  samples: {sum(len(v) for v in written.values())} in {out}")
    return {"samples": written}
