"""Rendered views of the pinned synthetic splits, for the image adapter's benchmark.

The pinned families store no images (``render: false``) and must never change their bytes, so
their views live beside them in a companion folder ``<root>/<family>-views<R>-<size>/``: for
sample *i*, the dressed body of its own evaluation seed is rebuilt
(:func:`~omnifit_data.synth.sample.dressed_body`, the same code and seed the family used, so the
seeds stay disjoint from training) and rendered by ``R`` yaw-spaced orthographic cameras
(:func:`~omnifit_data.synth.render.view_cameras`, ``views[0]`` = the front view, as the training
shards' ``render_views``). The rebuilt clothed mesh must equal the family's stored
``surface_vertices`` (checked per sample), so the views show exactly the scored bodies.

Each sample gives ``<id>.npz`` (``images`` [R,H,W,3] u8, ``masks`` [R,H,W] bool, ``cameras`` JSON);
``views.json`` names the family, its pinned sha256 and the render settings.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["views_folder", "render_sample_views", "prepare_views", "load_views"]


def views_folder(root: str | Path, family: str, views: int, image_size: int) -> Path:
    return Path(root) / f"{family}-views{views}-{image_size}"


def render_sample_views(family, index: int, body_model, stored_surface: np.ndarray, views: int = 4,
                        image_size: int = 128) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """(images [R,H,W,3] u8, masks [R,H,W] bool, R cameras) of sample ``index`` of ``family`` (a
    :class:`~omnifit_eval.datasets.synthetic.SynthFamily`); ``stored_surface`` [Vc,3]: the family's
    stored clothed mesh, which the rebuilt one must match."""
    from omnifit_data.synth import render as rd
    from omnifit_data.synth.sample import dressed_body
    from omnifit_eval.datasets.synthetic import eval_seed

    cfg = family.synth_config()
    db = dressed_body(eval_seed(family.preset, index), cfg, body_model)
    V = np.asarray(db.clothed.vertices, dtype=np.float64)
    if V.shape != stored_surface.shape or np.abs(V.astype(np.float32) - stored_surface).max() > 1e-5:
        raise ValueError(f"{family.name} sample {index}: the rebuilt clothed mesh differs from the stored one "
                         "(the generator changed since the family was pinned); views would show another body")
    F = np.asarray(db.clothed.faces, dtype=np.int64)
    cams = rd.view_cameras(V, rd.front_direction(db.params["global_orient"]), views, image_size)
    shots = [rd.render_mesh(V, F, db.clothed.vertex_colors, c) for c in cams]
    return np.stack([i for i, _ in shots]), np.stack([m for _, m in shots]), cams


def prepare_views(family_name: str, root: str | Path | None = None, views: int = 4, image_size: int = 128,
                  count: int | None = None, progress: bool = True) -> Path:
    """Render (what is missing of) the companion folder of ``family_name``'s first ``count`` samples."""
    from omnifit_data.body import load_body_model
    from omnifit_data.body.fileio import atomic_write, write_json
    from omnifit_eval.datasets import load_split
    from omnifit_eval.datasets.registry import default_root
    from omnifit_eval.datasets.store import read_sample, sample_file
    from omnifit_eval.datasets.synthetic import FAMILIES

    if family_name not in FAMILIES:
        raise ValueError(f"{family_name}: not a synthetic family (known: {sorted(FAMILIES)})")
    fam = FAMILIES[family_name]
    root = Path(root) if root is not None else default_root("synthetic")
    split = load_split(family_name, root=root, verify="manifest")
    n = len(split) if count is None else min(int(count), len(split))
    out = views_folder(root, family_name, views, image_size)
    out.mkdir(parents=True, exist_ok=True)
    body = load_body_model("open")
    for i in range(n):
        path = out / f"{i:06d}.npz"
        if path.is_file():
            continue
        arrays, _ = read_sample(root / family_name / sample_file(i))
        imgs, masks, cams = render_sample_views(fam, i, body, arrays["surface_vertices"], views, image_size)
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, images=imgs, masks=masks, cameras=np.frombuffer(json.dumps(cams).encode(), np.uint8))
        with atomic_write(path, "wb") as f:
            f.write(buf.getvalue())
        if progress and (i + 1) % 20 == 0:
            print(f"{family_name}: views of {i + 1}/{n} samples", flush=True)
    write_json(out / "views.json", {"family": family_name, "family_sha256": split.sha256,
                                    "views": views, "image_size": image_size, "samples": n,
                                    "cameras": "orthographic, yaw j*360/R from the body's front (views[0] = front)"})
    return out


def load_views(folder: str | Path, index: int) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """(images, masks, cameras) of sample ``index`` in a companion folder."""
    path = Path(folder) / f"{index:06d}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"views of sample {index} missing: {path} (run prepare_views)")
    with np.load(path) as z:
        return z["images"], z["masks"], json.loads(z["cameras"].tobytes())


def main(argv: list[str] | None = None) -> int:
    """``python -m omnifit_eval.datasets.views synth-cape-v1 synth-4ddress-v1 [--count N] [--views R] [--size PX]``"""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m omnifit_eval.datasets.views", description=__doc__.splitlines()[0])
    ap.add_argument("families", nargs="+")
    ap.add_argument("--count", type=int, default=None, help="first N samples (default: all)")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--root", default=None)
    args = ap.parse_args(argv)
    for fam in args.families:
        print(prepare_views(fam, args.root, args.views, args.size, args.count))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
