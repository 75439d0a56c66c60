"""The network's input frame: a cloud normalised to [-0.9, 0.9] by its own bounding box.

The same definition as :func:`omnifit_data.synth.normalize.normalization` (centre of the
axis-aligned box, ``S = longest side / (2 * 0.9)``), batched in torch and computed from the
observed cloud itself, full or partial: ``X_norm = (X - c) / S`` and ``X = X_norm * S + c``.
"""

from __future__ import annotations

import torch

from omnifit_data.synth.normalize import HALF_RANGE

__all__ = ["normalize_cloud", "denormalize"]


def normalize_cloud(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``points`` [B,N,3] -> (normalised [B,N,3], centre c [B,3], scale S [B]), in the points' units."""
    lo, hi = points.amin(1), points.amax(1)
    centre = 0.5 * (lo + hi)
    scale = (hi - lo).amax(-1) / (2.0 * HALF_RANGE)
    if not bool((scale > 0).all()):
        raise ValueError("normalize_cloud: a cloud has zero extent (all points coincide)")
    return (points - centre[:, None]) / scale[:, None, None], centre, scale


def denormalize(x: torch.Tensor, centre: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``x`` [B,M,3] in the normalised frame -> ``x * S + c`` [B,M,3]."""
    return x * scale[:, None, None] + centre[:, None]
