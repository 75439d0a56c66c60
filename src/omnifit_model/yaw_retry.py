"""Yaw retries: a second look at the clouds the landmark network is unsure of.

The network is trained on upright bodies under every yaw, so a turned cloud should give turned
landmarks. On most clouds it does, to within a few millimetres; on a rare pose in loose clothing
(an overhead stretch in a skirt, a floor sit in a coat) one yaw can put the hands a metre off
while another gets them right. Those clouds are also the ones whose predicted spread is large
(:data:`omnifit_model.infer.LOW_CONFIDENCE_SPREAD_M`). For them the pipeline predicts again at
``K - 1`` further yaw turns of the cloud (about the vertical axis), fits every candidate, and keeps
the fit whose body best explains the cloud: the smallest :func:`cloud_to_body_distance`, the
truncated mean distance from the cloud's points to the fitted body's vertices. That needs no ground
truth, and it favours the body that covers every observed point: a limb put where the cloud has
none leaves the cloud's own limb far from the body.

The predicted spread itself is a poor judge between candidates (a wrong pose can be confidently
wrong); the fit to the cloud is the measured choice (``benchmarks/bench_landmark_accuracy.py``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = ["MODES", "DEFAULT_YAWS", "cloud_to_body_distance", "yaw_angles", "yaw_matrices"]

#: ``"auto"``: retry the low-confidence clouds only; ``"always"``: every cloud; ``"off"``: never.
MODES = ("auto", "off", "always")
#: yaw turns per retried cloud, the unturned one included (every 45 degrees)
DEFAULT_YAWS = 8
#: distances beyond this (metres) count as this much in :func:`cloud_to_body_distance`
DISTANCE_CAP_M = 0.10


def check_mode(mode: str, yaws: int) -> tuple[str, int]:
    """Validated (mode, yaws) for the pipeline's options."""
    if mode not in MODES:
        raise ValueError(f"yaw_retry must be one of {list(MODES)}, got {mode!r}")
    if isinstance(yaws, bool) or not isinstance(yaws, int | np.integer) or yaws < 2:
        raise ValueError(f"retry_yaws must be an integer >= 2 (the unturned cloud and at least one turn), got {yaws!r}")
    return mode, int(yaws)


def yaw_angles(yaws: int) -> torch.Tensor:
    """[yaws - 1] float64 turns (radians) besides the unturned one: ``2 pi k / yaws``, k = 1 .. yaws - 1."""
    return torch.arange(1, yaws, dtype=torch.float64) * (2.0 * math.pi / yaws)


def yaw_matrices(angles: torch.Tensor) -> torch.Tensor:
    """[K,3,3] float64 rotations about +Y by ``angles`` [K] (radians); ``x @ R.T`` turns row vectors."""
    a = torch.as_tensor(angles, dtype=torch.float64)
    c, s, z, o = a.cos(), a.sin(), torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(-1, 3, 3)


def cloud_to_body_distance(points: torch.Tensor, vertices: torch.Tensor, max_points: int = 2000,
                           cap: float = DISTANCE_CAP_M, seed: int = 0) -> np.ndarray:
    """[B] float64: per cloud, the mean distance (metres) from its points to the nearest vertex of its
    fitted body, each distance capped at ``cap`` (a stray point or a flowing garment counts at most that).

    Args:
        points: [B,N,3] clouds, metres (the frame of the vertices); at most ``max_points`` of them are
            used (the same seeded subset for every cloud of one call).
        vertices: [B,V,3] fitted bodies.
    """
    p = torch.as_tensor(points).detach().double().cpu().numpy()
    v = torch.as_tensor(vertices).detach().double().cpu().numpy()
    if p.shape[0] != v.shape[0]:
        raise ValueError(f"cloud_to_body_distance: {p.shape[0]} clouds but {v.shape[0]} bodies")
    if p.shape[1] > max_points:
        p = p[:, np.random.default_rng(seed).choice(p.shape[1], max_points, replace=False)]
    return np.array([np.minimum(cKDTree(vb).query(pb)[0], cap).mean() for pb, vb in zip(p, v)])
