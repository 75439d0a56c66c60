"""The published landmark-fitting schedule, as a faithful reference.

All parameters start at zero. Adam on the plain landmark L2 objective (the mean
squared landmark distance of each body) over the **full** body forward:

1. translation only, 20 steps, lr 0.5;
2. betas[:2] and every pose (root, body, hands, jaw, eyes), 30 steps, lr 0.5;
3. everything, 20 steps, lr 0.2.

Each stage starts a fresh Adam. Bodies in a batch are independent (the loss is a
sum of per-body terms and Adam works per element).
"""

from __future__ import annotations

import dataclasses

import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import POSE_JOINTS, BodyParams
from omnifit_data.body.surface import SurfacePoints, points_at

__all__ = ["PAPER_SCHEDULE", "Stage", "fit_paper"]


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: which parameters are free, how many Adam steps, the learning rate."""

    params: tuple[str, ...]
    steps: int
    lr: float


_POSES = tuple(POSE_JOINTS)
PAPER_SCHEDULE: tuple[Stage, ...] = (
    Stage(("transl",), 20, 0.5),
    Stage(("betas[:2]",) + _POSES, 30, 0.5),
    Stage(("betas", "expression", "transl") + _POSES, 20, 0.2),
)


def fit_paper(
    model: BodyModel,
    targets: torch.Tensor,
    ids: torch.Tensor | SurfacePoints,
    weights: torch.Tensor,
    schedule: tuple[Stage, ...] = PAPER_SCHEDULE,
) -> tuple[BodyParams, int]:
    """Run the schedule; returns the fitted params (detached) and the number of steps.

    Args:
        model: body model (its dtype is used).
        targets: BxMx3 landmarks, metres.
        ids: M landmark vertex ids, or surface points.
        weights: BxM per-landmark weights (the paper uses ones).
    """
    B = targets.shape[0]
    targets = targets.to(model.dtype)
    w = weights.to(model.dtype)
    wn = w / w.sum(1, keepdim=True).clamp_min(1e-12)
    p = model.zero_params(B)
    tensors = {n: getattr(p, n).clone().requires_grad_(True) for n in ("betas", "expression", "transl") + _POSES}
    steps = 0
    for stage in schedule:
        opt_params = []
        beta_mask = None
        for name in stage.params:
            if name == "betas[:2]":
                beta_mask = torch.zeros_like(tensors["betas"])
                beta_mask[:, :2] = 1
                opt_params.append(tensors["betas"])
            else:
                opt_params.append(tensors[name])
        opt = torch.optim.Adam(opt_params, lr=stage.lr)
        for _ in range(stage.steps):
            opt.zero_grad(set_to_none=True)
            verts = points_at(model(BodyParams(**tensors)).vertices, ids)
            loss = (((verts - targets) ** 2).sum(-1) * wn).sum()
            loss.backward()
            if beta_mask is not None:
                tensors["betas"].grad.mul_(beta_mask)
            opt.step()
            steps += 1
    return BodyParams(**{k: v.detach() for k, v in tensors.items()}), steps
