"""A stored sample of a shard folder, back as a :class:`~omnifit_data.synth.sample.Sample`, and its contact
sheet (``omnifit data inspect``).

:func:`load_sample` reads one sample by its global index (unrotated, the stored full and partial clouds
whole, no clothed mesh: shards keep none). :func:`stored_sheet` draws it in the synthesis contact sheet's
layout (:mod:`omnifit_data.synth.sheet`); :func:`contact_sheet` is a plain matplotlib sheet for where the
renderer cannot be imported; :func:`inspect_sheet` picks between them. Coordinates are metres.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["STORED_TITLES", "load_sample", "stored_sheet", "contact_sheet", "inspect_sheet"]

#: the panels of :func:`stored_sheet`, left to right
STORED_TITLES = ("full front", "full left", "full back", "full right", "partial", "render", "body")


def load_sample(root: str | os.PathLike, index: int):
    """Sample ``index`` (global, 0-based) of shard folder ``root`` as a Sample (``clothed_mesh`` None), unrotated."""
    from omnifit_data.shards.reader import READER_FIELDS, ShardDataset
    from omnifit_data.synth.sample import Sample

    fields = [f for f in READER_FIELDS if f not in ("points", "normals", "colors", "views")]
    ds = ShardDataset(root, fields=fields, num_points=1, partial_ratio=0.0, rotate=None, allow_incomplete=True)
    if not 0 <= index < len(ds):
        raise ValueError(f"{root}: --index {index} is outside 0..{len(ds) - 1}")
    d = ds[index]
    full = ds.stored_fields(index, ("points_full", "normals_full", "colors_full", "points_partial"))
    ds.close()
    return Sample(points_full=full["points_full"], normals_full=full["normals_full"], colors_full=full["colors_full"],
                  points_partial=full["points_partial"], view_dir=d["view_dir"].numpy(), image=d["image"].numpy(),
                  mask=d["mask"].numpy(), camera=d["camera"], landmarks=d["landmarks"].numpy(), joints=d["joints"].numpy(),
                  vertices=d["vertices"].numpy(), params={k: v.numpy() for k, v in d["params"].items()},
                  norm_center=d["norm_center"].numpy(), norm_scale=np.float32(d["norm_scale"].item()), meta=d["meta"])


def contact_sheet(sample: Any, out: str | os.PathLike, title: str = "") -> Path:
    """A plain matplotlib sheet written to ``out`` (format by suffix): image, full cloud, partial cloud with the
    view direction, body with landmarks and joints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnifit_data.body.fileio import atomic_write

    fig, ax = plt.subplots(1, 4, figsize=(16, 4.6))
    ax[0].imshow(sample.image)
    ax[0].set_title(f"render {sample.image.shape[1]}x{sample.image.shape[0]}")
    pf = sample.points_full
    ax[1].scatter(pf[:, 0], pf[:, 1], s=0.3, c=sample.colors_full / 255.0)
    ax[1].set_title(f"full cloud (N={len(pf)}), front")
    pp = sample.points_partial
    ax[2].scatter(pp[:, 2], pp[:, 1], s=0.3, c="tab:blue")
    c = pp.mean(axis=0)
    v = sample.view_dir
    ax[2].annotate("", xy=(c[2] + 0.5 * v[2], c[1] + 0.5 * v[1]), xytext=(c[2], c[1]),
                   arrowprops={"arrowstyle": "->", "color": "red"})
    ax[2].set_title(f"partial (Np={len(pp)}), side; red = view_dir")
    vv = sample.vertices
    ax[3].scatter(vv[:, 0], vv[:, 1], s=0.2, c="0.75")
    ax[3].scatter(sample.landmarks[:, 0], sample.landmarks[:, 1], s=2, c="tab:green", label="landmarks")
    ax[3].scatter(sample.joints[:, 0], sample.joints[:, 1], s=8, c="tab:red", label="joints")
    ax[3].legend(loc="lower right", fontsize=7)
    ax[3].set_title("body (front): landmarks, joints")
    for a in ax[1:]:
        a.set_aspect("equal")
        a.set_xticks([])
        a.set_yticks([])
    ax[0].axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    with atomic_write(out, "wb") as f:
        fig.savefig(f, format=out.suffix.lstrip(".") or "png", dpi=110)
    plt.close(fig)
    return out


def stored_sheet(sample: Any, body_faces: np.ndarray | None, out: str | os.PathLike, title: str = "",
                 size: int = 192) -> Path:
    """The synthesis contact sheet's layout (:mod:`omnifit_data.synth.sheet`) for a *stored* sample, as PNG at ``out``.

    Shards keep no clothed mesh, so the four side views show the stored full cloud (splatted,
    shaded by depth) instead of the mesh; then the partial cloud seen from 90 degrees beside its
    viewer, the stored front render and the ground-truth body (rendered with the body model's
    faces, Fx3, when an OpenGL context is available, else splatted).
    """
    from PIL import Image

    from omnifit_data.synth import render as rd
    from omnifit_data.synth import sheet as sh

    def yaw(d: np.ndarray, a: float) -> np.ndarray:
        c, s_ = math.cos(a), math.sin(a)
        return np.array([c * d[0] + s_ * d[2], d[1], -s_ * d[0] + c * d[2]])

    front = np.asarray(sample.camera["direction"], dtype=np.float64)
    pf = sample.points_full
    panels = [sh.splat_points(pf, rd.front_camera(pf, yaw(front, k * math.pi / 2), size)) for k in range(4)]
    side = yaw(np.asarray(sample.view_dir, dtype=np.float64), math.pi / 2)
    side[1] = 0.0
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else front
    panels.append(sh.splat_points(sample.points_partial, rd.front_camera(sample.points_partial, side, size)))
    img = sample.image.copy()
    img[~sample.mask] = 255
    panels.append(np.asarray(Image.fromarray(img).resize((size, size), Image.BILINEAR)))
    cam = rd.front_camera(sample.vertices, front, size)
    body = None
    if body_faces is not None:
        try:
            im, mk = rd.render_mesh(sample.vertices, body_faces, None, cam)
            body = im.copy()
            body[~mk] = 255
        except Exception:  # no OpenGL context here: fall back to points
            body = None
    panels.append(body if body is not None else sh.splat_points(sample.vertices, cam))
    png = sh.compose_sheet([panels], labels=[title[:120]], title=None, titles=STORED_TITLES)
    sh.write_sheet(out, png)
    return Path(out)


def inspect_sheet(root: str | os.PathLike, index: int, out: str | os.PathLike) -> Path:
    """The contact sheet of sample ``index`` of shard folder ``root`` at ``out``, titled with its meta:
    :func:`stored_sheet` with the manifest's body model (its faces where the model loads), or
    :func:`contact_sheet` where the renderer cannot be imported."""
    s = load_sample(root, index)
    meta = {k: s.meta[k] for k in ("id", "preset", "garments", "pose_family", "stature") if k in s.meta}
    title = f"sample {index}: " + json.dumps(meta)
    try:
        import omnifit_data.synth.sheet  # noqa: F401
    except ImportError:
        return contact_sheet(s, out, title=title)
    from omnifit_data.shards.manifest import load_manifest

    faces = None
    try:
        from omnifit_data.body import load_body_model

        faces = load_body_model(load_manifest(root)["body_model"]["spec"]).faces
    except (FileNotFoundError, ValueError, KeyError):
        pass
    return stored_sheet(s, faces, out, title=title)
