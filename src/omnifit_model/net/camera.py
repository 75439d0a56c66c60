"""Cameras of the image adapter: checks, and per-patch rays in the network's normalised frame.

Two camera models, each a small JSON dict (the synthesis writes the orthographic one, see
:mod:`omnifit_data.synth.render`):

* ``orthographic`` (the default when ``model`` is absent): ``center`` [3] (metres, the world point
  at the image centre), ``half_extent`` (metres, half the image's height in the world),
  ``direction`` [3] (unit, from the subject towards the camera; it looks along ``-direction``),
  ``up`` [3], ``resolution`` [H, W] (pixels).
* ``pinhole``: ``model: "pinhole"``, ``position`` [3] (metres, the optical centre), ``direction``
  and ``up`` as above, ``focal`` [fx, fy] and ``principal`` [cx, cy] (pixels), ``resolution``.

The adapter sees each image patch as a ray: :func:`patch_rays` gives its origin and unit direction
for the patch centres of an ``h x w`` grid, in the frame of the normalised cloud
(``X_norm = (R X - c) / S``: the cloud's rotation R, centre c and scale S), so the camera embedding
carries the view direction and the orthographic half-extent or the pinhole intrinsics relative to
the cloud. :func:`view_vector` is the per-view summary (direction, up, model, extent or intrinsics).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["ORTHO_KEYS", "PINHOLE_KEYS", "check_camera", "cropped_camera", "scaled_camera", "patch_rays", "view_vector", "VIEW_VECTOR_DIM"]

ORTHO_KEYS = ("center", "half_extent", "direction", "up", "resolution")
PINHOLE_KEYS = ("position", "direction", "up", "focal", "principal", "resolution")
VIEW_VECTOR_DIM = 12


def _vec(cam: Mapping[str, Any], key: str, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(cam[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field '{key}' must be {n} numbers, got {cam[key]!r}") from None
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"{where}: field '{key}' must be {n} finite numbers, got {cam[key]!r}")
    return a


def check_camera(cam: Any, where: str = "camera") -> dict[str, Any]:
    """A checked copy of a camera dict (float arrays, unit ``direction``); a one-line error naming
    ``where`` and the field for a missing or bad one."""
    if not isinstance(cam, Mapping):
        raise ValueError(f"{where}: a camera must be a JSON object, got {type(cam).__name__}")
    model = cam.get("model", "orthographic")
    if model not in ("orthographic", "pinhole"):
        raise ValueError(f"{where}: field 'model' must be 'orthographic' or 'pinhole', got {model!r}")
    keys = ORTHO_KEYS if model == "orthographic" else PINHOLE_KEYS
    lack = [k for k in keys if k not in cam]
    if lack:
        raise ValueError(f"{where}: field(s) {lack} missing (a {model} camera needs {list(keys)})")
    out: dict[str, Any] = {"model": model}
    res = _vec(cam, "resolution", 2, where)
    if not (res >= 1).all() or (res != np.round(res)).any():
        raise ValueError(f"{where}: field 'resolution' must be two positive integers [H, W], got {cam['resolution']!r}")
    out["resolution"] = (int(res[0]), int(res[1]))
    for k in ("direction", "up"):
        v = _vec(cam, k, 3, where)
        if not np.linalg.norm(v) > 1e-9:
            raise ValueError(f"{where}: field '{k}' must be a non-zero vector")
        out[k] = v / np.linalg.norm(v)
    if abs(float(out["direction"] @ out["up"])) > 0.999:
        raise ValueError(f"{where}: fields 'direction' and 'up' are parallel")
    if model == "orthographic":
        out["center"] = _vec(cam, "center", 3, where)
        h = cam["half_extent"]
        if isinstance(h, bool) or not isinstance(h, int | float) or not math.isfinite(h) or h <= 0:
            raise ValueError(f"{where}: field 'half_extent' must be a positive number (metres), got {h!r}")
        out["half_extent"] = float(h)
    else:
        out["position"] = _vec(cam, "position", 3, where)
        f = _vec(cam, "focal", 2, where)
        if not (f > 0).all():
            raise ValueError(f"{where}: field 'focal' must be positive [fx, fy] (pixels), got {cam['focal']!r}")
        out["focal"] = f
        out["principal"] = _vec(cam, "principal", 2, where)
    return out


def scaled_camera(cam: Mapping[str, Any], factor: float) -> dict[str, Any]:
    """A checked camera of a world scaled by ``factor`` about the origin (centre / position and the
    orthographic half-extent scale; directions and pixel intrinsics do not)."""
    out = dict(cam)
    if cam["model"] == "orthographic":
        out["center"], out["half_extent"] = cam["center"] * factor, cam["half_extent"] * factor
    else:
        out["position"] = cam["position"] * factor
    return out


def cropped_camera(cam: Mapping[str, Any], top: int, left: int, side: int, size: int) -> dict[str, Any]:
    """The camera of a checked camera's image cropped to the square ``[top, top + side) x [left, left + side)`` (pixels)
    and resized to ``size x size``: orthographic ``center`` moves to the crop's centre and ``half_extent`` follows the
    crop's height; pinhole ``principal`` shifts by the crop's corner; both scale their pixel quantities by
    ``size / side``."""
    H, W = cam["resolution"]
    out = dict(cam)
    f = size / side
    if cam["model"] == "orthographic":
        half = cam["half_extent"]
        B = _basis(cam)
        rc, cc = top + side / 2.0, left + side / 2.0
        x = (cc / W * 2.0 - 1.0) * half * W / H
        y = (1.0 - rc / H * 2.0) * half
        out["center"] = cam["center"] + x * B[0] + y * B[1]
        out["half_extent"] = half * side / H
    else:
        out["principal"] = (np.asarray(cam["principal"], np.float64) - [left, top]) * f
        out["focal"] = np.asarray(cam["focal"], np.float64) * f
    out["resolution"] = (size, size)
    return out


def _basis(cam: Mapping[str, Any]) -> np.ndarray:
    """3x3 rows (right, up, back) in world coordinates."""
    back = cam["direction"]
    right = np.cross(cam["up"], back)
    right = right / np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back])


def patch_rays(cam: Mapping[str, Any], grid: tuple[int, int], centre: np.ndarray, scale: float,
               rotation: np.ndarray | None = None) -> np.ndarray:
    """[h*w, 6] float32 (origin, unit direction) of the rays through the patch centres of an ``h x w``
    grid over the image, row-major from the top-left, in the normalised cloud frame.

    Args:
        cam: a :func:`check_camera` dict (world frame, metres).
        grid: (h, w) patches.
        centre, scale: the cloud's normalisation (c [3] and S, in the rotated frame).
        rotation: [3,3] R applied to the world before normalising (the training rotation); None = identity.
    Orthographic rays start on the image plane through ``center``; pinhole rays at ``position``.
    """
    h, w = grid
    H, W = cam["resolution"]
    B = _basis(cam)
    col = (np.arange(w) + 0.5) / w * W  # pixel coordinates of the patch centres
    row = (np.arange(h) + 0.5) / h * H
    cc, rr = np.meshgrid(col, row)
    cc, rr = cc.reshape(-1), rr.reshape(-1)
    if cam["model"] == "orthographic":
        half = cam["half_extent"]
        x = (cc / W * 2.0 - 1.0) * half * W / H
        y = (1.0 - rr / H * 2.0) * half
        origin = cam["center"][None] + x[:, None] * B[0] + y[:, None] * B[1]
        dirs = np.broadcast_to(-B[2], origin.shape)
    else:
        (fx, fy), (px, py) = cam["focal"], cam["principal"]
        d = (cc - px)[:, None] / fx * B[0] - (rr - py)[:, None] / fy * B[1] - B[2]
        dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        origin = np.broadcast_to(cam["position"], dirs.shape)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    o = (origin @ R.T - np.asarray(centre, dtype=np.float64)) / float(scale)
    return np.concatenate([o, dirs @ R.T], axis=1).astype(np.float32)


def view_vector(cam: Mapping[str, Any], scale: float, rotation: np.ndarray | None = None) -> np.ndarray:
    """[12] float32 per-view summary: direction (3), up (3), pinhole flag, orthographic half-extent / S,
    fx / W, fy / H, cx / W, cy / H (the unused model's entries are 0); directions rotated by ``rotation``."""
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    H, W = cam["resolution"]
    v = np.zeros(VIEW_VECTOR_DIM)
    v[0:3], v[3:6] = R @ cam["direction"], R @ cam["up"]
    if cam["model"] == "orthographic":
        v[7] = cam["half_extent"] / float(scale)
    else:
        v[6] = 1.0
        v[8:12] = cam["focal"][0] / W, cam["focal"][1] / H, cam["principal"][0] / W, cam["principal"][1] / H
    return v.astype(np.float32)
