"""Fitting with one unknown global scale: ``landmarks ~ s * body(params)`` (the ablation of the scale predictor).

The body's shape space holds most of a size change (a taller body is almost a larger one), so
alternating a fit with the closed-form scale of that fit (``s = <L, V> / <V, V>``) barely moves:
the fit at a wrong scale already matches the landmarks to a few millimetres, and the closed form
returns the scale it was given. What does separate the scales is the *profile* of the residual,

    J(s) = sum_m w_m |L_m - s V_m(params*(s))|^2 / sum_m w_m,   params*(s) = fit to L / s,

which is smooth with one minimum at the true scale (on exact landmarks of a body scaled by 1.1:
J = 3.6e-6 m^2 at s = 1.05 and 1.15, 5.8e-7 at 1.08 and 1.12, 1e-10 at 1.1, i.e. quadratic in
log s). :func:`fit_with_global_scale` minimises it over ``u = log s`` with batched fits: a
coarse grid around a start from the landmarks' spread (which assumes the template's T-pose: a
crouching body starts too small), moved along while a body's best point is on the grid's edge,
a parabola through the best three points, then a fine grid around that vertex and a second
parabola. Every stage is one batched call of :func:`~omnifit_model.fitting.fixed_scale.fit_fixed_scale`
(bodies x grid points), so it costs about three plain fits of a batch ``grid`` times larger.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.surface import points_at
from omnifit_model.fitting.fixed_scale import fit_fixed_scale
from omnifit_model.fitting.inputs import check_landmark_inputs
from omnifit_model.fitting.result import FitResult

__all__ = ["GlobalScaleOptions", "fit_with_global_scale", "spread_scale", "parabola_vertex"]


@dataclasses.dataclass(frozen=True)
class GlobalScaleOptions:
    """Search settings, all in ``log s``.

    Attributes:
        coarse_step: spacing of the first grid (0.1: 10 % steps).
        coarse_points: points of the first grid (odd; 5 spans about +-20 % around the start).
        fine_step: spacing of the second grid, around the first parabola's vertex.
        fine_points: points of the second grid (odd).
        max_shifts: how often the coarse grid is re-centred on a body's best point while that point is on
            the grid's edge.
    """

    coarse_step: float = 0.1
    coarse_points: int = 5
    fine_step: float = 0.02
    fine_points: int = 3
    max_shifts: int = 4

    def __post_init__(self) -> None:
        for f in ("coarse_step", "fine_step"):
            v = getattr(self, f)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"GlobalScaleOptions.{f} must be a finite number > 0, got {v!r}")
        for f in ("coarse_points", "fine_points"):
            v = getattr(self, f)
            if not (isinstance(v, int) and v >= 3 and v % 2 == 1):
                raise ValueError(f"GlobalScaleOptions.{f} must be an odd integer >= 3, got {v!r}")


def spread_scale(model: BodyModel, targets: torch.Tensor, ids: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """[B] start value of ``s``: the landmarks' weighted rms spread about their centroid over the rest
    template's (mean shape, zero pose); ``targets`` [B,M,3], ``w`` [B,M]."""
    tpl = points_at(model.v_template.detach().to(targets.dtype).cpu()[None], ids)[0]  # [M,3]

    def spread(x: torch.Tensor, ww: torch.Tensor) -> torch.Tensor:
        c = (x * ww[..., None]).sum(-2, keepdim=True) / ww.sum(-1)[..., None, None]
        return ((x - c).square().sum(-1) * ww).sum(-1).div(ww.sum(-1)).sqrt()

    return spread(targets.cpu(), w.cpu()) / spread(tpl[None], w.cpu())


def parabola_vertex(u: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Per row, the ``u`` minimising the parabola through the best grid point and its two neighbours.

    ``u``, ``j``: [B,K] grid (ascending per row) and values. Where the best point is on the grid's
    edge or the three points are not convex, the best grid point itself.
    """
    B, K = j.shape
    k = np.clip(j.argmin(1), 1, K - 2)
    r = np.arange(B)
    u0, u1, u2 = u[r, k - 1], u[r, k], u[r, k + 1]
    j0, j1, j2 = j[r, k - 1], j[r, k], j[r, k + 1]
    den = (u0 - u1) * (u0 - u2) * (u1 - u2)
    a = (u2 * (j1 - j0) + u1 * (j0 - j2) + u0 * (j2 - j1)) / np.where(den == 0, 1.0, den)
    b = (u2 * u2 * (j0 - j1) + u1 * u1 * (j2 - j0) + u0 * u0 * (j1 - j2)) / np.where(den == 0, 1.0, den)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = -b / (2 * a)
    best = u[r, j.argmin(1)]
    ok = (a > 0) & np.isfinite(vertex) & (vertex >= u0) & (vertex <= u2) & (j.argmin(1) > 0) & (j.argmin(1) < K - 1)
    return np.where(ok, vertex, best)


def _profile(model, targets, ids, w, u: np.ndarray, fit_kwargs) -> tuple[np.ndarray, FitResult]:
    """J at ``u`` [B,K] (log s per body and grid point) and the batched fit of the B*K bodies."""
    B, K = u.shape
    s = torch.from_numpy(np.exp(u)).to(targets.dtype)  # [B,K]
    tg = (targets[:, None] / s[..., None, None]).reshape(B * K, *targets.shape[1:])
    ww = w[:, None].expand(B, K, -1).reshape(B * K, -1)
    fit = fit_fixed_scale(model, tg, ids, ww, **fit_kwargs)
    r = fit.residuals.detach().cpu().to(targets.dtype).reshape(B, K, -1)  # metres, in the body's frame
    j = (r.square() * w[:, None].cpu()).sum(-1) / w.cpu().sum(-1)[:, None] * s.square()  # input units^2
    return j.numpy(), fit


def fit_with_global_scale(body_model: BodyModel, landmarks, landmark_ids, weights=None,
                          options: GlobalScaleOptions | None = None, **fit_kwargs) -> FitResult:
    """Fit SMPL-X and one global scale per body: ``landmarks ~ s * body(params)``.

    Args:
        body_model, landmarks (BxMx3 or Mx3, any units), landmark_ids, weights: as
            :func:`~omnifit_model.fitting.api.fit_to_landmarks`.
        options: the search (:class:`GlobalScaleOptions`).
        fit_kwargs: passed to every inner :func:`~omnifit_model.fitting.fixed_scale.fit_fixed_scale` call (``method``, ``priors``,
            ``options``, ``init``).
    Returns:
        The :class:`FitResult` of the fit to ``landmarks / s``: params, vertices and joints in the body's
        metric frame (``s * vertices`` lies on the landmarks), residuals [B,M] in that frame (metres),
        and ``scale`` [B] float64, the factor ``s``; ``iterations`` and ``wall_time`` cover all stages.
    """
    import time

    opt = options or GlobalScaleOptions()
    t0 = time.perf_counter()
    targets, ids, w = check_landmark_inputs(body_model, landmarks, landmark_ids, weights)
    targets, w = targets.cpu(), w.cpu()
    u_start = spread_scale(body_model, targets, ids, w).log().numpy()  # [B]
    iters = 0
    K = opt.coarse_points
    grid = opt.coarse_step * (np.arange(K) - K // 2)[None]
    u = u_start[:, None] + grid
    j, fit = _profile(body_model, targets, ids, w, u, fit_kwargs)
    iters += fit.iterations
    for _ in range(opt.max_shifts):  # a best point on the edge: the minimum may lie beyond it
        k = j.argmin(1)
        edge = np.flatnonzero((k == 0) | (k == K - 1))
        if edge.size == 0:
            break
        u_new = u[edge, k[edge]][:, None] + grid  # re-centred on that edge point
        j_new, fit = _profile(body_model, targets[edge], ids, w[edge], u_new, fit_kwargs)
        iters += fit.iterations
        u[edge], j[edge] = u_new, j_new
    centre = parabola_vertex(u, j)
    u = centre[:, None] + opt.fine_step * (np.arange(opt.fine_points) - opt.fine_points // 2)[None]
    j, fit = _profile(body_model, targets, ids, w, u, fit_kwargs)
    iters += fit.iterations
    u_hat = parabola_vertex(u, j)
    j_hat, fit = _profile(body_model, targets, ids, w, u_hat[:, None], fit_kwargs)
    iters += fit.iterations
    return dataclasses.replace(fit, iterations=iters, wall_time=time.perf_counter() - t0,
                               scale=torch.from_numpy(np.exp(u_hat)))
