"""The result of every fitter."""

from __future__ import annotations

import dataclasses

import torch

from omnifit_data.body.params import BodyParams

__all__ = ["FitResult"]


@dataclasses.dataclass
class FitResult:
    """A batch of fitted bodies.

    Attributes:
        params: fitted BodyParams (batch B, the body model's dtype).
        vertices: BxVx3 posed full-body vertices, metres.
        joints: Bx55x3 posed joints, metres.
        residuals: BxM per-target distances, metres: landmark-to-fit distances for
            :func:`fit_to_landmarks`; point-to-body distances for :func:`fit_to_points`
            (M = N points there).
        iterations: solver iterations (or optimiser steps) run.
        wall_time: seconds spent in the fit.
        method: which fitter produced it ("fast", "paper", "scan").
        converged: B bools (all True for fixed schedules).
        scale: B floats, the global scale ``s`` of a fit with ``solve_scale=True``
            (``landmarks ~ s * vertices``); None for the other fits (s = 1).
    """

    params: BodyParams
    vertices: torch.Tensor
    joints: torch.Tensor
    residuals: torch.Tensor
    iterations: int
    wall_time: float
    method: str = ""
    converged: torch.Tensor | None = None
    scale: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.params.batch_size

    def residual_stats(self, weights: torch.Tensor | None = None) -> dict[str, float]:
        """Mean / median / max residual in **centimetres** (``weights`` > 0 selects targets)."""
        r = self.residuals.detach().double()
        if weights is not None:
            r = r[weights > 0]
        r = r.reshape(-1) * 100.0
        if r.numel() == 0:
            return {"mean_cm": float("nan"), "median_cm": float("nan"), "max_cm": float("nan")}
        return {"mean_cm": float(r.mean()), "median_cm": float(r.median()), "max_cm": float(r.max())}
