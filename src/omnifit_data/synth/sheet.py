"""Contact sheets: small PNG overviews of samples.

One row per sample: the clothed mesh from four sides (front, left, back, right of the
body), the partial cloud seen from 90° beside its viewer (so the missing far side
shows), the sample's front render, and the naked ground-truth body. Panels are
rendered with the same orthographic renderer as the samples; composition uses PIL.
"""

from __future__ import annotations

import io
import math
import os

import numpy as np

from omnifit_data.synth import render as rd

__all__ = ["sample_panels", "splat_points", "compose_sheet", "write_sheet", "preset_sheet", "PANEL_TITLES"]

PANEL_TITLES = ("front", "left", "back", "right", "partial", "render", "body")


def _rotate_y(d: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * d[0] + s * d[2], d[1], -s * d[0] + c * d[2]])


def splat_points(points: np.ndarray, camera: dict, radius: int = 1) -> np.ndarray:
    """HxWx3 uint8 image of points drawn as small squares, nearer points on top, shaded by depth."""
    H, W = camera["resolution"]
    uv, depth = rd.project(points, camera, return_depth=True)
    order = np.argsort(depth, kind="stable")  # far first: near points overwrite
    uv, depth = uv[order], depth[order]
    span = max(float(depth.max() - depth.min()), 1e-9)
    t = (depth - depth.min()) / span  # 0 far .. 1 near
    col = np.stack([40 + 120 * t, 90 + 110 * t, 160 + 95 * t], axis=1).astype(np.uint8)
    img = np.full((H, W, 3), 255, np.uint8)
    c = np.floor(uv).astype(int)
    for dy in range(-radius + 1, radius + 1):
        for dx in range(-radius + 1, radius + 1):
            x, y = c[:, 0] + dx, c[:, 1] + dy
            ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
            img[y[ok], x[ok]] = col[ok]
    return img


def _white(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = img.copy()
    out[~mask] = 255
    return out


def sample_panels(sample, clothed_vertices: np.ndarray, clothed_faces: np.ndarray, clothed_colors: np.ndarray,
                  body_faces: np.ndarray, size: int = 128) -> list[np.ndarray]:
    """The seven panels (see :data:`PANEL_TITLES`) of one sample, each size x size x 3 uint8.

    ``clothed_*`` is the sample's clothed mesh (``Sample.clothed_mesh`` or the ClothedMesh).
    """
    front = np.asarray(sample.camera["direction"], dtype=np.float64)
    panels = []
    for k in range(4):  # front, left (body's left side faces the camera), back, right
        d = _rotate_y(front, k * math.pi / 2)
        cam = rd.front_camera(clothed_vertices, d, size)
        img, mask = rd.render_mesh(clothed_vertices, clothed_faces, clothed_colors, cam)
        panels.append(_white(img, mask))
    side = _rotate_y(np.asarray(sample.view_dir, dtype=np.float64), math.pi / 2)
    side[1] = 0.0
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else front
    panels.append(splat_points(sample.points_partial, rd.front_camera(sample.points_partial, side, size)))
    from PIL import Image

    render = Image.fromarray(_white(sample.image, sample.mask)).resize((size, size), Image.BILINEAR)
    panels.append(np.asarray(render))
    cam = rd.front_camera(sample.vertices, front, size)
    img, mask = rd.render_mesh(sample.vertices, body_faces, None, cam)
    panels.append(_white(img, mask))
    return panels


def compose_sheet(rows: list[list[np.ndarray]], labels: list[str] | None = None, title: str | None = None,
                  titles: tuple[str, ...] = PANEL_TITLES) -> bytes:
    """PNG bytes of a grid: one row of panels per sample, a label above each row."""
    from PIL import Image, ImageDraw

    size = rows[0][0].shape[0]
    ncol = max(len(r) for r in rows)
    label_h, head_h = 14, (16 if title else 0) + 14
    W = ncol * size
    H = head_h + len(rows) * (size + label_h)
    sheet = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    y = 2
    if title:
        draw.text((4, y), title, fill=(0, 0, 0))
        y += 16
    for j, t in enumerate(titles[:ncol]):
        draw.text((j * size + 4, y), t, fill=(90, 90, 90))
    y = head_h
    for i, row in enumerate(rows):
        if labels:
            draw.text((4, y + 1), labels[i], fill=(0, 0, 0))
        for j, panel in enumerate(row):
            sheet.paste(Image.fromarray(panel), (j * size, y + label_h))
        y += size + label_h
    buf = io.BytesIO()
    sheet.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def write_sheet(path: str | os.PathLike, png: bytes) -> None:
    """Write PNG bytes atomically."""
    from omnifit_data.body.fileio import write_bytes

    write_bytes(path, png)


def preset_sheet(body_model, preset: str, seeds, size: int = 112, config: dict | None = None) -> bytes:
    """PNG bytes of a contact sheet of one preset: one row per seed (``make_sample`` with the
    preset and ``config`` overrides), labelled with id, garments, pose family and stature."""
    from omnifit_data.synth.sample import SynthConfig, make_sample

    cfg = SynthConfig.from_dict({**(config or {}), "preset": preset, "return_mesh": True})
    rows, labels = [], []
    for seed in seeds:
        s = make_sample(int(seed), cfg, body_model)
        v, f, c = s.clothed_mesh
        rows.append(sample_panels(s, v, f, c, body_model.faces, size=size))
        labels.append(f"seed {seed}: {', '.join(s.meta['garments'])} | {s.meta['pose_family']} | "
                      f"{s.meta['stature']:.2f} m")
    return compose_sheet(rows, labels=labels, title=f"OmniFit synthetic clothed humans, preset {preset}")
