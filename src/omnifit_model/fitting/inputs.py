"""Checks of the landmark fit's inputs, below every fitting entry point (:mod:`~omnifit_model.fitting.api`,
:mod:`~omnifit_model.fitting.global_scale`, :mod:`~omnifit_model.fitting.fixed_scale`).

:func:`check_landmark_inputs` turns landmarks, their ids on the body (vertex ids or
:class:`~omnifit_data.body.surface.SurfacePoints`) and optional weights into float64 tensors on the
model's device, or raises a one-line ``ValueError`` naming the argument and what is wrong with it.
"""

from __future__ import annotations

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.surface import SurfacePoints

__all__ = ["check_landmark_inputs"]


def check_landmark_inputs(model: BodyModel, landmarks, landmark_ids, weights=None):
    """Validate and convert inputs; returns (targets BxMx3 float64, ids, weights BxM float64), ``ids`` a LongTensor [M]
    of vertex ids or, where ``landmark_ids`` are :class:`~omnifit_data.body.surface.SurfacePoints`, those."""
    if not isinstance(model, BodyModel):
        raise ValueError(f"body_model must be a BodyModel, got {type(model).__name__}")
    lm = _host_numpy(landmarks)  # the checks run in numpy (a fraction of torch's per-call cost)
    if lm.ndim == 2:
        lm = lm[None]
    if lm.ndim != 3 or lm.shape[-1] != 3:
        raise ValueError(f"landmarks must have shape [B, M, 3] (or [M, 3]), got {list(lm.shape)}")
    if lm.shape[0] == 0:
        raise ValueError("landmarks: the batch is empty (B = 0); give at least one body")
    if not (np.issubdtype(lm.dtype, np.floating) or lm.dtype in (np.int32, np.int64)):
        raise ValueError(f"landmarks must be numeric, got dtype {lm.dtype}")
    lm = lm.astype(np.float64)
    finite = np.isfinite(lm)
    if not finite.all():
        bad = int((~finite).any(-1).sum())
        raise ValueError(f"landmarks contain NaN or infinite values ({bad} landmark(s)); drop them or give them weight 0 with a finite placeholder")
    if isinstance(landmark_ids, SurfacePoints):
        if len(landmark_ids) != lm.shape[1]:
            raise ValueError(f"landmarks has {lm.shape[1]} points per body but the surface points are {len(landmark_ids)}; they must match")
        if len(landmark_ids) == 0:
            raise ValueError("landmark_ids is empty: need at least 3 landmarks")
        if landmark_ids.corners.min() < 0 or landmark_ids.max_index() >= model.num_vertices:
            raise ValueError(f"landmark surface points use vertices outside [0, {model.num_vertices}): they belong to another "
                             "body model (carry them over with omnifit_data.body.correspond.bridge)")
        ids = landmark_ids
    else:
        ids = np.asarray(landmark_ids.detach().cpu() if isinstance(landmark_ids, torch.Tensor) else landmark_ids)
        if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"landmark_ids must be a 1-D integer array, got shape {list(ids.shape)} dtype {ids.dtype}")
        if ids.size != lm.shape[1]:
            raise ValueError(f"landmarks has {lm.shape[1]} points per body but landmark_ids has {ids.size} ids; they must match")
        if ids.size == 0:
            raise ValueError("landmark_ids is empty: need at least 3 landmarks")
        if ids.min() < 0 or ids.max() >= model.num_vertices:
            raise ValueError(f"landmark_ids must lie in [0, {model.num_vertices}), got range [{ids.min()}, {ids.max()}]")
    B, M = lm.shape[:2]
    if weights is None:
        w = np.ones((B, M))
    else:
        w = _host_numpy(weights).astype(np.float64)
        if w.ndim == 1 and w.shape[0] == M:
            w = np.broadcast_to(w, (B, M)).copy()
        if tuple(w.shape) != (B, M):
            raise ValueError(f"weights must have shape [{B}, {M}] (or [{M}]), got {list(w.shape)}")
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError("weights must be finite and non-negative")
        if ((w > 0).sum(1) < 3).any():
            raise ValueError("weights: every body needs at least 3 landmarks with positive weight")
    dev = model.device
    if not isinstance(ids, SurfacePoints):
        ids = torch.from_numpy(ids.astype(np.int64)).to(dev)
    return torch.from_numpy(lm).to(dev), ids, torch.from_numpy(w).to(dev)


def _host_numpy(a) -> np.ndarray:
    """An array-like or tensor (any device, half precision too) as a numpy array."""
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu()
        if a.is_floating_point() and a.dtype not in (torch.float32, torch.float64):
            a = a.double()
        return a.numpy()
    return np.asarray(a)
