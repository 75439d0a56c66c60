"""Scale normalisation of a sample, and the scale-distortion mode for scale-predictor training.

**Normalisation.** Given the clothed surface (its vertices), the centre ``c`` is the
centre of its axis-aligned bounding box and ``S = longest side / (2 · 0.9)``, so that
``X_norm = (X - c) / S`` puts the surface in ``[-0.9, 0.9]`` along its longest axis (and
inside it along the others). ``S`` restores metric size: ``X = X_norm · S + c``.

**Scale distortion** (``scale_distortion=(lo, hi)``). It simulates assets delivered in
wrong units (a generated mesh, a scan in arbitrary units): a factor ``k`` is drawn
log-uniformly from ``[lo, hi]`` and the *observations* of the sample — the full and
partial clouds, the returned clothed mesh and the front camera (its ``center`` stays,
its ``half_extent`` is multiplied, so the image is unchanged) — are scaled by ``k``
about ``c``: ``X_obs = c + k (X - c)``. The ground truth stays metric and untouched
(landmarks, joints, vertices, SMPL-X parameters), and so do normals, colours, image
and mask. ``norm_center`` is ``c`` and ``norm_scale`` stays the *metric* ``S`` of the
undistorted surface; the sample also stores ``scale_distortion = k``. Hence

* the normalised input is the same with or without distortion:
  ``X_norm = (X_obs - c) / (k · S)``;
* a scale predictor that sees only ``X_norm`` must predict the metric ``S``;
  whoever normalises the observed asset by its own box gets ``k · S`` and the metric
  body is ``X = X_norm · S + c = c + (X_obs - c) / k``.

Without distortion ``k = 1`` and ``X_obs = X``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["HALF_RANGE", "DISTORTION_LIMITS", "normalization", "normalize", "denormalize", "sample_distortion", "distort"]

HALF_RANGE = 0.9
DISTORTION_LIMITS = (0.05, 20.0)  # allowed [lo, hi] of the distortion factor


def normalization(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre ``c`` [3] float64 (bounding-box centre) and metric factor ``S`` of Vx3 ``vertices``."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"normalization needs Nx3 points, got shape {list(v.shape)}")
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise ValueError("normalization: the points have zero extent")
    return 0.5 * (lo + hi), extent / (2.0 * HALF_RANGE)


def normalize(points: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """``(points - center) / scale``."""
    return (np.asarray(points, dtype=np.float64) - center) / scale


def denormalize(points_norm: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """``points_norm * scale + center`` (metres when ``scale`` is the metric S)."""
    return np.asarray(points_norm, dtype=np.float64) * scale + center


def sample_distortion(rng: np.random.Generator, limits: tuple[float, float] | None) -> float:
    """The distortion factor ``k``: log-uniform in ``limits``, or 1.0 when ``limits`` is None."""
    if limits is None:
        return 1.0
    lo, hi = float(limits[0]), float(limits[1])
    if lo == hi:
        return lo
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def distort(points: np.ndarray, center: np.ndarray, k: float) -> np.ndarray:
    """``center + k (points - center)``, float64."""
    c = np.asarray(center, dtype=np.float64)
    return c + k * (np.asarray(points, dtype=np.float64) - c)
