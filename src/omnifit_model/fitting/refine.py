"""Refine a landmark fit against the cloud it came from: landmarks and surface together.

The landmark fit (:func:`~omnifit_model.fitting.fit_to_landmarks`) sees only the 600 predicted
landmarks, so the network's few-centimetre errors pass straight into the body. The cloud itself
knows better where the surface is. :func:`refine_to_cloud` starts from the landmark fit and runs a
short Adam schedule on root, translation, body pose and shape, minimising

    sum_m w_m |v_m(p) - l_m|^2 / sum_m w_m                     the landmarks, confidence-weighted (m^2)
    + weight * mean_i rho(max(0, d_i(p) - margin)) / scale^2   the cloud: each point to its nearest vertex
    + anchor * |theta - theta_0|^2                             stay near the landmark fit's pose

with ``rho`` the Geman-McClure kernel (:mod:`~omnifit_model.fitting.robust`). The cloud term is
one-sided (points to body, not body to points): a partial cloud says nothing about the hidden side,
and a loose garment's points lie outside the body (``margin`` absorbs the usual clothing thickness;
the kernel caps a skirt's or a coat's far points). Hands and face stay as the landmark fit put them
(the cloud is too coarse for fingers).

The weight (0.03) was chosen on the validation shards (val_compact, 64 full and 64 partial clouds):
0.1 and 0.3 gained more on full clouds but lost on partial ones. Measured on the pinned splits
(BENCHMARKS.md, ``benchmarks/bench_refine.py``, 200 clouds each, V2V median, paired mean gain):
tight clothing 2.38 -> 1.96 cm full (+0.41 cm, 99 % of the clouds better) and 3.45 -> 3.06 cm partial
(+0.40 cm); loose clothing 3.78 -> 3.34 cm full (+0.42 cm); but loose-clothing *partial* clouds get worse,
5.06 -> 5.30 cm (-0.11 cm, interval [-0.20, -0.02]): there the visible points are mostly garment seen
from one side, and pulling the body towards them costs more than the landmarks' errors. Hence it is
opt-in. About 0.8 s per cloud on 2 CPU cores (batches of 16).
"""

from __future__ import annotations

import dataclasses
import math
import time

import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams
from omnifit_data.body.surface import SurfacePoints
from omnifit_model.fitting import robust as rk
from omnifit_model.fitting.result import FitResult

__all__ = ["RefineOptions", "refine_to_cloud", "matched_vertices"]

#: the parameters the refinement moves (the rest keep the landmark fit's values)
FREE = ("global_orient", "transl", "body_pose", "betas")


@dataclasses.dataclass(frozen=True)
class RefineOptions:
    """Settings of :func:`refine_to_cloud` (metres; steps are Adam steps).

    Attributes:
        weight: the cloud term's weight against the landmark term (see the module doc).
        steps, lr: the Adam schedule (the learning rate decays linearly from ``lr`` to 0).
        margin: clothing thickness the points may lie outside the body at no cost.
        scale: the robust kernel's scale.
        anchor: weight of the pull towards the landmark fit's body pose (radians^2).
        vertices: body vertices the points are matched to (a seeded subset spread evenly over the surface,
            :func:`matched_vertices`, plus the landmarks).
        points: cloud points used per body (a seeded subset).
    """

    weight: float = 0.03
    steps: int = 60
    lr: float = 0.01
    margin: float = 0.015
    scale: float = 0.05
    anchor: float = 1e-4
    vertices: int = 2000
    points: int = 1500

    def __post_init__(self) -> None:
        for name in ("weight", "lr", "scale", "margin", "anchor"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0) or (name in ("lr", "scale") and v == 0):
                raise ValueError(f"RefineOptions.{name} must be a finite number {'> 0' if name in ('lr', 'scale') else '>= 0'}, got {v!r}")
        for name in ("steps", "vertices", "points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"RefineOptions.{name} must be an integer >= 1, got {v!r}")


def _subset(n: int, k: int, generator: torch.Generator) -> torch.Tensor:
    return torch.arange(n) if n <= k else torch.randperm(n, generator=generator)[:k].sort().values


def matched_vertices(body_model: BodyModel, k: int, generator: torch.Generator) -> torch.Tensor:
    """[<=k] sorted vertex ids spread evenly over the rest body's surface: drawn without replacement with
    probability proportional to each vertex's area (a third of its faces'), so the dense face and hands do
    not take most of them."""
    if body_model.num_vertices <= k:
        return torch.arange(body_model.num_vertices)
    with torch.no_grad():
        v = body_model(body_model.zero_params(1)).vertices[0].double()
    f = torch.as_tensor(body_model.faces, dtype=torch.long)
    area = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=-1).norm(dim=-1) / 6.0
    per_vertex = torch.zeros(len(v), dtype=torch.float64).index_add_(0, f.reshape(-1), area.repeat_interleave(3))
    return torch.multinomial(per_vertex, k, replacement=False, generator=generator).sort().values


def refine_to_cloud(body_model: BodyModel, fit: FitResult, landmarks: torch.Tensor, landmark_ids, weights: torch.Tensor,
                    points: torch.Tensor, options: RefineOptions | None = None, seed: int = 0) -> FitResult:
    """The landmark fit ``fit`` refined against its clouds (see the module doc).

    Args:
        body_model: the model ``fit`` was made with.
        fit: a :func:`~omnifit_model.fitting.fit_to_landmarks` result (batch B).
        landmarks: [B,M,3] the landmarks it was fitted to (metres); ``landmark_ids`` their M vertex ids or
            :class:`~omnifit_data.body.surface.SurfacePoints` (each the exact point on its triangle's posed corners).
        weights: [B,M] their fitting weights (the confidences).
        points: [B,N,3] the clouds, metres, in the landmarks' frame.
        seed: the vertex and point subsets.
    Returns:
        FitResult (``method`` "fast+cloud"); ``residuals`` are the refined body's landmark distances [B,M].
    """
    o = options if options is not None else RefineOptions()
    t0 = time.perf_counter()
    m = body_model
    dt = m.dtype
    lm = torch.as_tensor(landmarks).to(dt)
    B, M = lm.shape[:2]
    pts = torch.as_tensor(points).to(dt)
    w = torch.as_tensor(weights).to(dt).expand(B, M)
    if pts.ndim != 3 or pts.shape[0] != B or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape [{B}, N, 3] (one cloud per fitted body), got {list(pts.shape)}")
    if fit.batch_size != B:
        raise ValueError(f"the fit has {fit.batch_size} bodies but landmarks {B}")
    g = torch.Generator().manual_seed(int(seed))
    sp = landmark_ids if isinstance(landmark_ids, SurfacePoints) else SurfacePoints.from_vertex_ids(landmark_ids)
    direct = sp.vertex_ids is not None  # vertex ids: the landmarks are rows of the subset; else 3 corners each
    lid = torch.as_tensor(sp.corners[:, 0] if direct else sp.corners.reshape(-1), dtype=torch.long)
    nl = len(lid)
    bary = torch.as_tensor(sp.bary, dtype=dt)
    vid = torch.cat([lid, matched_vertices(m, o.vertices, g)])
    cloud = pts[:, _subset(pts.shape[1], o.points, g)]
    wn = w / w.sum(1, keepdim=True).clamp_min(1e-12)
    base = {f.name: getattr(fit.params, f.name).detach() for f in dataclasses.fields(BodyParams)}
    free = {k: base[k].clone().requires_grad_(True) for k in FREE}
    pose0 = base["body_pose"]
    opt = torch.optim.Adam(list(free.values()), lr=o.lr)
    with torch.enable_grad():
        for step in range(o.steps):
            for group in opt.param_groups:  # linear decay to 0: no Adam jitter left at the end
                group["lr"] = o.lr * (1.0 - step / o.steps)
            opt.zero_grad(set_to_none=True)
            v = m.forward_subset(BodyParams(**{**base, **free}), vid).vertices
            at = v[:, :M] if direct else (v[:, :nl].view(B, M, 3, 3) * bary[None, :, :, None]).sum(2)
            lm_term = (wn * (at - lm).square().sum(-1)).sum(1)
            with torch.no_grad():  # correspondences, ICP style
                nn = torch.cdist(cloud, v.detach()).argmin(2)
            d = (cloud - torch.gather(v, 1, nn.unsqueeze(-1).expand(-1, -1, 3))).norm(dim=-1)
            d = (d - o.margin).clamp_min(0.0)
            cloud_term = rk.rho("geman_mcclure", d * d, o.scale).mean(1) / (o.scale * o.scale)
            loss = lm_term + o.weight * cloud_term + o.anchor * (free["body_pose"] - pose0).square().sum((1, 2))
            loss.sum().backward()
            opt.step()
    params = BodyParams(**{**base, **{k: t.detach() for k, t in free.items()}})
    with torch.no_grad():
        out = m(params)
    res = (sp.points(out.vertices) - lm).norm(dim=-1)
    return FitResult(params, out.vertices, out.joints, res, fit.iterations + o.steps, fit.wall_time + time.perf_counter() - t0,
                     "fast+cloud", fit.converged)
