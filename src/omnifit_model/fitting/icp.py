"""Classical optimisation baseline: fit SMPL-X straight to a (clothed) point cloud by closest points.

This is ``omnifit fit scan --method icp`` and the evaluation method ``scan-icp``; it stands for the
optimisation-based family in the benchmark tables.

1. **Initialisation** from the cloud's centroid and principal axes: the body's up
   axis is the major axis (or ``up`` when the caller knows it), and because a
   point cloud does not tell front from back or head from feet, every candidate
   (2 signs of up x ``yaw_candidates`` facings) is aligned with a short rigid +
   scale-shape fit; the candidate with the lowest Chamfer distance wins.
2. **Coarse to fine** bidirectional Chamfer with a robust kernel (``ScanOptions.robust``,
   by default the landmark fitter's Geman-McClure, :mod:`omnifit_model.fitting.robust`: stray
   points, a bag or a table edge, pull little) with Adam on a fixed vertex subset: (a) root,
   translation and the first betas; (b) + body pose; (c) + hands, all betas, finer vertex subset.
3. **Priors**: pose L2 on non-root joints, shape L2, a joint-angle hinge.

Clothing makes the points lie outside the body; the symmetric Chamfer then fits
the body slightly large. A one-sided inward bias (``inside_margin``) shifts the
point-to-body term by the expected clothing thickness.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams
from omnifit_model.fitting import robust as rk
from omnifit_model.fitting.result import FitResult
from omnifit_model.fitting.so3 import matrix_to_axis_angle

__all__ = ["ScanOptions", "fit_to_points", "check_points", "mean_body_at_centroid"]

MIN_POINTS = 16


@dataclasses.dataclass(frozen=True)
class ScanOptions:
    """Settings of :func:`fit_to_points` (distances in metres, steps are Adam steps).

    ``robust`` / ``robust_scale``: the Chamfer terms' kernel (one of
    :data:`omnifit_model.fitting.robust.KERNELS`) and its scale."""

    body_vertices: int = 800
    fine_vertices: int = 2500
    cloud_points: int = 2500
    yaw_candidates: int = 4
    steps: tuple[int, int, int, int] = (30, 50, 60, 40)  # candidates, (a), (b), (c)
    lr: float = 0.03
    robust_scale: float = 0.05
    robust: str = "geman_mcclure"
    inside_margin: float = 0.015
    pose_prior: float = 1e-4
    shape_prior: float = 1e-5
    limit_prior: float = 1e-2
    max_angle: float = 2.0

    def __post_init__(self) -> None:
        rk.check_kernel(self.robust, self.robust_scale, owner="ScanOptions")


def check_points(points) -> torch.Tensor:
    """Validate a cloud: BxNx3 (or Nx3) finite numbers with at least ``MIN_POINTS`` points."""
    pts = torch.as_tensor(np.asarray(points) if not isinstance(points, torch.Tensor) else points)
    if pts.ndim == 2:
        pts = pts.unsqueeze(0)
    if pts.ndim != 3 or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape [B, N, 3] (or [N, 3]), got {list(pts.shape)}")
    if pts.shape[1] < MIN_POINTS:
        raise ValueError(f"points: need at least {MIN_POINTS} points per cloud to fit a body, got {pts.shape[1]}")
    pts = pts.to(torch.float64)
    if not bool(torch.isfinite(pts).all()):
        raise ValueError("points contain NaN or infinite values")
    extent = (pts.amax(1) - pts.amin(1)).amax(-1)
    if bool((extent < 1e-6).any()):
        raise ValueError("points: every cloud must have a non-zero extent (all points coincide)")
    return pts


def _subsample(n: int, k: int, generator: torch.Generator) -> torch.Tensor:
    if n <= k:
        return torch.arange(n)
    return torch.randperm(n, generator=generator)[:k].sort().values


def mean_body_at_centroid(model: BodyModel, points: torch.Tensor) -> BodyParams:
    """The trivial baseline: mean shape, rest pose, no rotation, vertex centroid at the cloud's centroid."""
    pts = check_points(points)
    B = pts.shape[0]
    p = model.zero_params(B)
    with torch.no_grad():
        v0 = model(p).vertices.double().mean(1)
    p.transl = (pts.mean(1) - v0).to(model.dtype)
    return p


def _chamfer(verts: torch.Tensor, pts: torch.Tensor, scale: float, margin: float, kernel: str = "geman_mcclure") -> torch.Tensor:
    """B robust bidirectional Chamfer costs between BxVx3 body vertices and BxNx3 points
    (mean kernel costs in units of ``scale^2``)."""
    with torch.no_grad():  # correspondences (ICP style): nearest neighbours, no gradient through the search
        d = torch.cdist(verts.detach(), pts)  # BxVxN
        nn_v = d.argmin(2)  # BxV
        nn_p = d.argmin(1)  # BxN
    body_to_pts = (verts - torch.gather(pts, 1, nn_v.unsqueeze(-1).expand(-1, -1, 3))).square().sum(-1)
    pts_to_body = (pts - torch.gather(verts, 1, nn_p.unsqueeze(-1).expand(-1, -1, 3))).norm(dim=-1)
    pts_to_body = (pts_to_body - margin).clamp_min(0.0).square()  # points may lie `margin` outside the body
    s2 = scale * scale
    return (rk.rho(kernel, body_to_pts, scale).mean(1) + rk.rho(kernel, pts_to_body, scale).mean(1)) / s2


def _candidate_rotations(pts: torch.Tensor, yaw_candidates: int, up: torch.Tensor | None) -> torch.Tensor:
    """BxCx3x3 root rotations: model +Y onto the up guess, +Z onto several facings."""
    B = pts.shape[0]
    c = pts - pts.mean(1, keepdim=True)
    cov = c.transpose(1, 2) @ c / pts.shape[1]
    _, vecs = torch.linalg.eigh(cov)  # ascending
    major, minor = vecs[..., 2], vecs[..., 1]
    if up is not None:
        ups = [up.to(pts.dtype).expand(B, 3)]
    else:
        ups = [major, -major]
    out = []
    for u in ups:
        u = u / u.norm(dim=-1, keepdim=True)
        f0 = minor - (minor * u).sum(-1, keepdim=True) * u
        f0 = f0 / f0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        for k in range(yaw_candidates):
            a = 2 * math.pi * k / yaw_candidates
            side = torch.linalg.cross(u, f0, dim=-1)
            f = math.cos(a) * f0 + math.sin(a) * side
            x = torch.linalg.cross(u, f, dim=-1)
            out.append(torch.stack([x, u, f], dim=-1))  # columns: model X, Y, Z in world
    return torch.stack(out, dim=1)


def fit_to_points(
    body_model: BodyModel,
    points,
    options: ScanOptions | None = None,
    up=None,
    generator: torch.Generator | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit SMPL-X parameters to point clouds.

    Every body is fitted on its own (its orientation search, its candidates' costs, its four stages), with the
    vertex and point subsets drawn once from ``generator`` for the whole batch: a body's result is the same,
    bit for bit, whichever bodies share its batch, and the same as fitting it alone with the same generator
    state. (Batched tensors made it depend on its batch-mates by rounding, by up to 2-3 cm per vertex after
    the 180 steps; one body at a time is also faster on a CPU.)

    Args:
        body_model: any SMPL-X-layout model.
        points: BxNx3 (or Nx3) points on the (clothed) surface, metres.
        options: see :class:`ScanOptions`.
        up: optional world up direction (3,) when known (e.g. ``(0, 1, 0)``).
        generator: torch.Generator for the vertex / point subsets (default: seed 0); the same subsets
            (vertex ids, point positions) serve every body of the batch.
        on_stage: called with a short description as each of the four stages starts (progress; with
            ``B > 1``, prefixed by ``body b/B:``).
    Returns:
        FitResult; ``residuals`` are BxN point-to-body (nearest vertex) distances, metres.
    """
    pts = check_points(points)
    t0 = time.perf_counter()
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    up_t = None if up is None else torch.as_tensor(np.asarray(up, dtype=np.float64))
    if up_t is not None and (up_t.shape != (3,) or not bool(torch.isfinite(up_t).all()) or float(up_t.norm()) == 0):
        raise ValueError(f"up must be a finite non-zero 3-vector, got {up}")
    m = body_model
    B, N = pts.shape[:2]
    o = options if options is not None else ScanOptions()
    vid = _subsample(m.num_vertices, o.body_vertices, g)
    vid_fine = _subsample(m.num_vertices, o.fine_vertices, g)
    cloud_idx = _subsample(N, o.cloud_points, g)
    search_idx = _subsample(len(cloud_idx), 1000, g)  # the orientation search's points
    stage = on_stage if on_stage is not None else (lambda text: None)
    fits = []
    for b in range(B):
        say = stage if B == 1 else (lambda text, b=b: stage(f"body {b + 1}/{B}: {text}"))
        fits.append(_fit_one(m, pts[b : b + 1], cloud_idx, search_idx, vid, vid_fine, o, up_t, say))
    params = BodyParams.cat([f[0] for f in fits])
    verts = torch.cat([f[1] for f in fits])
    joints = torch.cat([f[2] for f in fits])
    res = torch.cat([f[3] for f in fits])
    steps = o.steps[0] + o.steps[1] + o.steps[2] + o.steps[3]
    return FitResult(params, verts, joints, res, steps, time.perf_counter() - t0, "scan", torch.ones(B, dtype=torch.bool))


def _fit_one(m: BodyModel, pts: torch.Tensor, cloud_idx: torch.Tensor, search_idx: torch.Tensor, vid: torch.Tensor,
             vid_fine: torch.Tensor, o: ScanOptions, up_t: torch.Tensor | None, stage: Callable[[str], None]):
    """One body (``pts`` 1xNx3): (params, vertices 1xVx3, joints 1x55x3, residuals 1xN)."""
    dt = m.dtype
    cloud = pts[:, cloud_idx].to(dt)
    centroid = pts.mean(1).to(dt)
    # -- 1. candidates: root rotation + translation + stature-like betas ----------------------------
    stage(f"1/4 orientation: {2 * o.yaw_candidates if up_t is None else o.yaw_candidates} candidates, {o.steps[0]} steps")
    R = _candidate_rotations(pts, o.yaw_candidates, up_t).to(dt)  # 1xCx3x3
    C = R.shape[1]
    rest_c = m(m.zero_params(1)).vertices[0].mean(0)
    go = matrix_to_axis_angle(R.reshape(C, 3, 3))
    p = m.zero_params(C)
    J0 = m.rest_joints(torch.zeros(1, m.num_betas + m.num_expression, dtype=dt))[0, 0]
    # place the rest-body centroid at the cloud centroid: R (c - J0) + J0 + transl = centroid
    transl = centroid.repeat_interleave(C, 0) - (R.reshape(C, 3, 3) @ (rest_c - J0)) - J0
    cl = cloud[:, search_idx].repeat_interleave(C, 0)
    state = {
        "global_orient": go.reshape(C, 1, 3).clone(),
        "transl": transl.clone(),
        "betas": p.betas.clone(),
    }
    full = _optimise(m, p, state, ["global_orient", "transl", "betas2"], cl, vid, o, o.steps[0])
    best = full["cost"].argmin().reshape(1)
    p = m.zero_params(1)
    state = {k: v[best].detach().clone() for k, v in full["state"].items()}
    # -- 2. coarse to fine ---------------------------------------------------------------------
    for name in ("body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "expression"):
        state.setdefault(name, getattr(p, name).clone())
    stage(f"2/4 body pose, coarse: {o.steps[1]} steps")
    stage_b = _optimise(m, p, state, ["global_orient", "transl", "betas", "body_pose"], cloud, vid, o, o.steps[1])
    state = stage_b["state"]
    stage(f"3/4 body pose, fine: {o.steps[2]} steps")
    stage_c = _optimise(m, p, state, ["global_orient", "transl", "betas", "body_pose"], cloud, vid_fine, o, o.steps[2])
    state = stage_c["state"]
    everything = ["global_orient", "transl", "betas", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose"]
    stage(f"4/4 hands, jaw and all betas: {o.steps[3]} steps")
    stage_d = _optimise(m, p, state, everything, cloud, vid_fine, o, o.steps[3], lr=o.lr * 0.3)
    params = _params(p, stage_d["state"])
    with torch.no_grad():
        out = m(params)
        res = torch.cdist(pts.to(dt), out.vertices).min(2).values
    return params, out.vertices, out.joints, res


def _params(base: BodyParams, state: dict) -> BodyParams:
    fields = {name: getattr(base, name) for name in ("betas", "global_orient", "body_pose", "left_hand_pose",
                                                      "right_hand_pose", "jaw_pose", "leye_pose", "reye_pose",
                                                      "expression", "transl")}
    for k, v in state.items():
        fields[k] = v
    return BodyParams(**fields)


def _optimise(m: BodyModel, base: BodyParams, state: dict, free: list[str], cloud, vid, o: ScanOptions, steps: int, lr=None):
    """Adam on the free entries of ``state``; returns the new state and the final per-body cost."""
    st = {k: v.detach().clone() for k, v in state.items()}
    beta_mask = None
    opt_tensors = []
    for name in free:
        key = "betas" if name == "betas2" else name
        st[key] = st[key].detach().clone().requires_grad_(True)
        opt_tensors.append(st[key])
        if name == "betas2":
            beta_mask = torch.zeros_like(st[key])
            beta_mask[:, :2] = 1
    opt = torch.optim.Adam(opt_tensors, lr=lr or o.lr)
    B = cloud.shape[0]
    cost = torch.zeros(B)
    with torch.enable_grad():
        for _ in range(max(1, steps)):
            opt.zero_grad(set_to_none=True)
            p = _params(base, st)
            verts = m.forward_subset(p, vid).vertices
            data = _chamfer(verts, cloud, o.robust_scale, o.inside_margin, o.robust)
            pose = p.body_pose
            hands = torch.cat([p.left_hand_pose, p.right_hand_pose, p.jaw_pose], 1)
            ang = torch.cat([pose, hands], 1).norm(dim=-1)
            prior = (o.pose_prior * (pose * pose).sum((1, 2)) + 0.1 * o.pose_prior * (hands * hands).sum((1, 2))
                     + o.shape_prior * (p.betas * p.betas).sum(1)
                     + o.limit_prior * ((ang - o.max_angle).clamp_min(0) ** 2).sum(1))
            loss = data + prior
            loss.sum().backward()
            if beta_mask is not None:
                st["betas"].grad.mul_(beta_mask)
            opt.step()
            cost = data.detach()
    return {"state": {k: v.detach() for k, v in st.items()}, "cost": cost}
