"""Weak priors for the second-order fitters, as least-squares residual blocks.

Each prior adds ``sum r^2`` to the cost and ``J^T J`` / ``J^T r`` to the normal
equations of the packed parameter vector (layout of
:mod:`omnifit_model.fitting.jacobian`: ``[transl 3 | pose 55x3 | betas S | expression E]``).

* ``betas``: ``lambda * |betas|^2`` and ``lambda * |expression|^2`` (both unit-variance PCA);
* ``pose``: ``lambda * |theta_j|^2`` over every joint but the root orientation;
* ``joint_limit``: ``lambda * max(0, |theta_j| - limit)^2``, a hinge on each joint's
  rotation angle (radians), again excluding the root.

The data term these are weighed against is the *weighted mean* squared landmark
distance in m^2, so the weights do not depend on the landmark count.
"""

from __future__ import annotations

import dataclasses

import torch

__all__ = ["Priors", "add_priors"]

NUM_JOINTS = 55
POSE0 = 3  # first pose entry of the packed vector
COEF0 = 3 + 3 * NUM_JOINTS


@dataclasses.dataclass(frozen=True)
class Priors:
    """Prior weights (dimensionless multipliers of m^2-scale costs). All off by default:
    on exact landmarks any prior biases the answer; LM damping alone keeps unobserved
    parameters (e.g. the eyes) at their start. ``Priors(betas=1e-6, pose=1e-7)`` suits
    noisy or partial inputs.

    Attributes:
        betas: weight of the shape/expression L2 term (0 disables it).
        pose: weight of the pose L2 term on non-root joints.
        joint_limit: weight of the joint-angle hinge.
        max_angle: angle (radians) beyond which the hinge acts.
    """

    betas: float = 0.0
    pose: float = 0.0
    joint_limit: float = 0.0
    max_angle: float = 2.5

    @property
    def active(self) -> bool:
        """Whether any prior term is switched on."""
        return self.betas > 0 or self.pose > 0 or self.joint_limit > 0

    def __post_init__(self) -> None:
        for f in ("betas", "pose", "joint_limit", "max_angle"):
            v = getattr(self, f)
            if not (v >= 0 and v < float("inf")):
                raise ValueError(f"Priors.{f} must be a finite non-negative number, got {v}")


def add_priors(
    x: torch.Tensor, priors: Priors, H: torch.Tensor | None = None, g: torch.Tensor | None = None, Minv: torch.Tensor | None = None
) -> torch.Tensor:
    """Prior cost [B] at packed parameters ``x`` [B,P]; adds to ``H`` [B,P,P] and / or ``g`` [B,P] in place when given.

    ``Minv`` [B,55,3,3]: when ``H`` and ``g`` use world-frame pose increments (``dtheta_k = Minv_k delta_k``,
    :meth:`SubsetKinematics.normal_equations_slots`), the pose terms are mapped into that frame
    (``Minv^T H Minv``, ``Minv^T g`` per joint)."""
    B, P = x.shape
    cost = x.new_zeros(B)
    if priors.betas > 0:
        c = x[:, COEF0:]
        cost = cost + priors.betas * (c * c).sum(1)
        if H is not None:
            H.diagonal(dim1=1, dim2=2)[:, COEF0:] += priors.betas
        if g is not None:
            g[:, COEF0:] += priors.betas * c
    if priors.pose <= 0 and priors.joint_limit <= 0:
        return cost
    th = x[:, POSE0 + 3 : COEF0].reshape(B, NUM_JOINTS - 1, 3)
    hb = x.new_zeros(B, NUM_JOINTS - 1, 3, 3)  # d2 / dtheta_j^2 of the pose terms (block diagonal)
    gb = x.new_zeros(B, NUM_JOINTS - 1, 3)
    if priors.pose > 0:
        cost = cost + priors.pose * (th * th).sum((1, 2))
        hb.diagonal(dim1=-2, dim2=-1).add_(priors.pose)
        gb = gb + priors.pose * th
    if priors.joint_limit > 0:
        ang = th.norm(dim=-1)
        excess = (ang - priors.max_angle).clamp_min(0.0)
        lam = priors.joint_limit
        cost = cost + lam * (excess * excess).sum(1)
        n = th / ang.clamp_min(1e-12).unsqueeze(-1)  # d|theta|/dtheta
        active = (excess > 0).to(x.dtype).unsqueeze(-1)
        hb = hb + lam * active.unsqueeze(-1) * n.unsqueeze(-1) * n.unsqueeze(-2)
        gb = gb + lam * active * excess.unsqueeze(-1) * n
    if Minv is not None:
        M1 = Minv[:, 1:].to(x.dtype)
        hb = M1.transpose(-1, -2) @ hb @ M1
        gb = (M1.transpose(-1, -2) @ gb.unsqueeze(-1)).squeeze(-1)
    if H is not None:
        Hv = H[:, POSE0 + 3 : COEF0, POSE0 + 3 : COEF0].view(B, NUM_JOINTS - 1, 3, NUM_JOINTS - 1, 3)
        Hv.diagonal(dim1=1, dim2=3).add_(hb.permute(0, 2, 3, 1).to(H.dtype))
    if g is not None:
        g[:, POSE0 + 3 : COEF0] += gb.reshape(B, -1).to(g.dtype)
    return cost
