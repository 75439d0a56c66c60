"""One synthetic sample as plain files (``omnifit data sample``), every write atomic.

:func:`write_sample` writes into a folder: ``clothed.ply`` (the clothed mesh with vertex colours),
``body.obj`` (the naked body), ``points_full.ply`` (points, normals, colours), ``points_partial.ply``,
``landmarks.ply``, ``front.png`` and ``mask.png`` (the front render and its mask), ``params.npz`` (SMPL-X
keys), ``sample.json`` (meta, camera, view direction, normalisation, the resolved config) and
``contact_sheet.png`` (:mod:`omnifit_data.synth.sheet`). Meshes keep their vertex order; coordinates are
metres.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

__all__ = ["write_sample"]


def _png(img: np.ndarray) -> bytes:
    """PNG bytes of an HxW or HxWx3 uint8 image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def write_sample(out: str | os.PathLike, sample, body_faces: np.ndarray, config: dict | None = None,
                 sheet: bool = True) -> list[Path]:
    """Write one :class:`~omnifit_data.synth.sample.Sample` (made with ``return_mesh=True``, so that
    ``sample.clothed_mesh`` is set) into folder ``out``; ``body_faces``: Fx3 faces of the body model,
    ``config``: the resolved synthesis config recorded in ``sample.json``. Returns the paths written."""
    from omnifit_data.body import BodyParams
    from omnifit_data.body.fileio import write_bytes, write_json
    from omnifit_data.meshfiles import write_mesh, write_point_ply

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if sample.clothed_mesh is None:
        raise ValueError("write_sample needs the clothed mesh: generate with return_mesh=True")
    cv, cf, cc = sample.clothed_mesh
    files = [
        write_mesh(out / "clothed.ply", cv, cf, vertex_colors=cc),
        write_mesh(out / "body.obj", sample.vertices, body_faces),
        write_point_ply(out / "points_full.ply", sample.points_full, sample.normals_full, sample.colors_full),
        write_point_ply(out / "points_partial.ply", sample.points_partial),
        write_point_ply(out / "landmarks.ply", sample.landmarks),
        write_bytes(out / "front.png", _png(sample.image)),
        write_bytes(out / "mask.png", _png(sample.mask.astype(np.uint8) * 255)),
        BodyParams.from_numpy(sample.params).save_npz(out / "params.npz"),
    ]
    info = {"meta": sample.meta, "camera": sample.camera, "view_dir": sample.view_dir.tolist(),
            "norm_center": sample.norm_center.tolist(), "norm_scale": float(sample.norm_scale),
            "config": config}
    files.append(write_json(out / "sample.json", info))
    if sheet:
        from omnifit_data.synth.sheet import compose_sheet, sample_panels

        panels = sample_panels(sample, cv, cf, cc, body_faces, size=160)
        label = f"{sample.meta.get('id', '')}  {', '.join(sample.meta.get('garments', []))}"
        files.append(write_bytes(out / "contact_sheet.png", compose_sheet([panels], labels=[label])))
    return files
