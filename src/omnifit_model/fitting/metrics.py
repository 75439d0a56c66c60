"""Error metrics between corresponding bodies: per-vertex error, V2V, MPJPE (metres in, metres out).

``omnifit_eval.metrics`` builds region splits and alignment variants on top of these.
"""

from __future__ import annotations

import torch

__all__ = ["per_vertex_error", "v2v", "mpjpe"]


def per_vertex_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BxN Euclidean distances between corresponding BxNx3 points."""
    if pred.shape != target.shape or pred.shape[-1] != 3:
        raise ValueError(f"pred and target must both be BxNx3, got {list(pred.shape)} and {list(target.shape)}")
    return (pred - target).norm(dim=-1)


def v2v(pred_vertices: torch.Tensor, target_vertices: torch.Tensor) -> torch.Tensor:
    """B mean per-vertex errors (no alignment), metres."""
    return per_vertex_error(pred_vertices, target_vertices).mean(-1)


def mpjpe(pred_joints: torch.Tensor, target_joints: torch.Tensor) -> torch.Tensor:
    """B mean per-joint position errors (no alignment), metres."""
    return per_vertex_error(pred_joints, target_joints).mean(-1)
