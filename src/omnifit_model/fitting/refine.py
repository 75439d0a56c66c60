"""Refine a landmark fit against the cloud it came from: landmarks and surface together, with a gate.

The landmark fit (:func:`~omnifit_model.fitting.fit_to_landmarks`) sees only the 600 predicted
landmarks, so the network's few-centimetre errors pass straight into the body. The cloud itself
knows better where the surface is. :func:`refine_to_cloud` starts from the landmark fit and runs a few
damped Gauss-Newton (Levenberg-Marquardt) iterations on root, translation, body pose and shape, minimising

    sum_m w_m |v_m(p) - l_m|^2 / sum_m w_m                       the landmarks, confidence-weighted (m^2)
    + weight * mean_j rho_j((n_j . (p_j - v_j(p)) - offset)^2) / scale^2
                                                                 the cloud: point to plane, over all vertices
    + anchor * |theta - theta_0|^2                               stay near the landmark fit's pose

Each cloud point ``p_j`` (a seeded subset of ``points``) is matched to its nearest vertex ``v_j`` of the whole
posed body (13,718 on the open model), exactly, at the landmark fit and after every step (a grid search,
:func:`~omnifit_model.fitting.cloudterm.match`), and costs its distance along that vertex's normal ``n_j``, less
the clothing ``offset`` a point is expected to lie outside the body. The term is point to plane, so a
point between vertices costs no spurious distance and the surface may slide under the points, and
each iteration's normal equations take it exactly (one analytic row per matched vertex,
:func:`~omnifit_model.fitting.cloudterm.plane_rows`). ``rho_j`` is the Geman-McClure kernel
(:mod:`~omnifit_model.fitting.robust`): at ``scale`` for points inside the body and for points outside it
on tight clouds; a loose garment's points, far outside, count little. A partial cloud says nothing about the
hidden side: the term runs from the points to the body only. Hands and face stay as the landmark fit put
them (the cloud is too coarse for fingers).

**The gate.** Two cues that need no ground truth, measured on the landmark fit (:func:`cloud_cues`): how
one-sided the cloud is (the length of the mean normal of the matched vertices: about 0.05 for a full
cloud, 0.5 for one seen by one viewer) and how loose (the median signed offset of the points from the
body: about 1 cm in tight clothing, 3 cm and more in dresses and coats). On a loose cloud the points
outside the body get a narrower kernel (``loose_scale``); on a loose cloud seen from one side, where the
visible garment would pull the body towards the viewer, a narrower one still (``gate_scale``): the
refinement leans on the points inside the body and the landmarks there.

**Tuning.** Chosen on the validation shards only (``data/val_compact``: 256 bodies, each as its full and its partial
cloud, 131 in tight clothing and 125 loose; ``bench_refine.py --val`` reruns a search like it), one setting at a
time, V2V median landmark fit -> refined and the paired mean gain [cm], tight full / loose full / tight partial /
loose partial: the defaults give 2.41 -> 1.33 (+1.11), 3.65 -> 2.68 (+0.93), 3.18 -> 1.75 (+1.34) and 5.88 -> 4.96
(+0.95). Without the gate the loose clouds gain less (+0.75 full, +0.73 partial; tight ones the same within
0.03); the one-sided level's narrower kernel adds +0.02 on loose partial clouds and costs 0.02 on the tight
partial ones it takes for loose. The first setting (weight 0.1, anchor 1e-4) gained +0.93 on average against +1.08;
there, 3 iterations lost 0.07 on average and 8 gained 0.01 at 1.3x the time, 1,000 points lost 0.06 and 3,000
gained 0.03, a kernel scale of 5 cm lost 0.17.

**Shoes and hair.** With one expected offset everywhere (5 mm), the soles of the shoes pull the feet down and the
hair pulls the scalp up: the refined bodies came out tall, by +1.9 / +3.2 cm of rest stature on the tight / loose
full clouds of the validation shards (the landmark fit: -0.2 cm on typical adults). A point matched to a sole (a
foot's downward-facing vertex) or to the top of the head costs nothing from ``offset`` out to its own offset
(``foot_offset``, ``scalp_offset``), and pulls beyond it. Chosen on the same shards: the V2V mean over the four
groups [cm], and for the first two the rest-stature bias tight full / loose full / tight partial / loose partial:
5 mm everywhere 3.195 (+1.93 / +3.22 / +1.52 / -0.01); sole 3 cm and scalp 1 cm (the defaults) 3.104 (+0.23 / +1.80 /
+0.04 / -1.03); sole 1.5 / 2 / 4 / 5 cm with scalp 1 cm 3.133 / 3.114 / 3.115 / 3.126; scalp 0.5 / 1.5 cm with sole
2 cm 3.117 / 3.120; sole 3 cm with scalp 1.5 cm 3.111, sole 4 cm with scalp 1.5 / 2 cm 3.125 / 3.133.

**Measured** on the pinned held-out splits (200 clouds each, ``benchmarks/bench_refine.py``, BENCHMARKS.md), V2V median
landmark fit -> refined [cm] and the paired mean gain with its 95 % bootstrap interval: synth-cape-v1 2.38 -> 1.17
(+1.23 [+1.17, +1.30]), its partial clouds 3.44 -> 1.73 (+1.44 [+1.37, +1.52]), synth-4ddress-v1 3.78 -> 2.63
(+0.94 [+0.85, +1.03]), its partial clouds 5.06 -> 4.07 (+0.90 [+0.81, +0.99]); 94-100 % of the clouds gain. At batch 1
a cloud takes 31 ms (median; 90th percentile 44 ms) on 2 CPU cores.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams
from omnifit_data.body.surface import SurfacePoints
from omnifit_model.fitting import cloudterm
from omnifit_model.fitting.fixed_scale import _finish, _kinematics, _skin_compiled
from omnifit_model.fitting.jacobian import NUM_JOINTS, SubsetKinematics, pack_params, unpack_params
from omnifit_model.fitting.result import FitResult
from omnifit_model.fitting.threads import scoped_threads

__all__ = ["GATE_LEVELS", "REACH", "RefineInfo", "RefineOptions", "cloud_cues", "refine_to_cloud"]

#: the parameters the refinement moves (the rest keep the landmark fit's values)
FREE = ("global_orient", "transl", "body_pose", "betas")
#: pose joints that move: the root and the 21 body joints (SMPL-X order)
FREE_JOINTS = 22
#: gate levels (RefineInfo.gate): tight clouds, loose ones, loose ones seen from one side
GATE_LEVELS = ("tight", "loose", "loose one-sided")
#: points farther than this from every vertex are not matched (metres; the kernel gives them no weight anyway)
REACH = 0.25


@dataclasses.dataclass(frozen=True)
class RefineOptions:
    """Settings of :func:`refine_to_cloud` (metres).

    Attributes:
        weight: the cloud term's weight against the landmark term (see the module doc).
        iterations: Gauss-Newton iterations (each one re-matches the points).
        offset: how far outside the body a cloud point is expected to lie (the clothing); it costs nothing there.
        foot_offset: the same for points matched to a sole (the soles of shoes; :func:`offset_classes`).
        scalp_offset: the same for points matched to the top of the head (hair).
        scale: the robust kernel's scale (points inside the body; outside it on tight clouds).
        gate: apply the gate (False: every cloud refined as a tight one).
        loose: median offset of the points above which a cloud counts as loose (the gate).
        one_sided: length of the mean matched normal above which a cloud counts as seen from one side.
        loose_scale: the kernel's scale for points outside the body on a loose cloud.
        gate_scale: the same on a loose cloud seen from one side.
        anchor: weight of the pull towards the landmark fit's body pose (radians^2).
        tangent: points farther than this from their vertex's normal line are left out (mismatches: a skirt's hem
            beside the legs, a point across a gap).
        points: cloud points used per body (a seeded subset).
        damping: the Levenberg-Marquardt damping at the start (relative to the diagonal).
        threads: threads of torch and the BLAS pools during the call (restored after it; None: unchanged).
    """

    weight: float = 0.3
    iterations: int = 5
    offset: float = 0.005
    foot_offset: float = 0.03
    scalp_offset: float = 0.01
    scale: float = 0.03
    gate: bool = True
    loose: float = 0.02
    one_sided: float = 0.3
    loose_scale: float = 0.02
    gate_scale: float = 0.012
    anchor: float = 1e-3
    tangent: float = 0.03
    points: int = 2000
    damping: float = 1e-3
    threads: int | None = 1

    def __post_init__(self) -> None:
        positive = ("scale", "loose_scale", "gate_scale", "tangent")
        for name in ("weight", "offset", "foot_offset", "scalp_offset", "loose", "one_sided", "anchor", "damping", *positive):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0) or (name in positive and v == 0):
                raise ValueError(f"RefineOptions.{name} must be a finite number {'> 0' if name in positive else '>= 0'}, got {v!r}")
        for name in ("iterations", "points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"RefineOptions.{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.gate, bool):
            raise ValueError(f"RefineOptions.gate must be True or False, got {self.gate!r}")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1):
            raise ValueError(f"RefineOptions.threads must be None or an integer >= 1, got {self.threads!r}")


@dataclasses.dataclass
class RefineInfo:
    """What the gate saw and did, per cloud (B each).

    Attributes:
        one_sided: length of the mean normal of the matched vertices on the landmark fit (0: points all round, 1: all
            from one side).
        loose: median signed offset of the points from the landmark fit's surface (metres, positive outside).
        gate: 0, 1 or 2: :data:`GATE_LEVELS` (tight, loose, loose one-sided).
        outside_scale: the kernel's scale for points outside the body (metres).
        cost_start, cost_end: the refinement's cost at the landmark fit and at the end (m^2).
    """

    one_sided: np.ndarray
    loose: np.ndarray
    gate: np.ndarray
    outside_scale: np.ndarray
    cost_start: np.ndarray
    cost_end: np.ndarray


@dataclasses.dataclass
class _Model:
    """Per-model buffers (cached on the model): the mesh's faces per vertex, the rows layout, and each vertex's
    clothing class for the expected offset (0 the body, 1 a foot, 2 the scalp; :func:`offset_classes`)."""

    graph: cloudterm.MeshGraph
    rows: cloudterm.RowsLayout
    offset_class: np.ndarray


def _buffers(model: BodyModel) -> _Model:
    """The model's :class:`_Model` (built on the first call: tens of milliseconds)."""
    buf = model.__dict__.get("_omnifit_refine")
    if buf is None:
        buf = model._omnifit_refine = _Model(cloudterm.mesh_graph(np.asarray(model.faces), model.num_vertices),
                                             cloudterm.rows_layout(model), offset_classes(model))
    return buf


#: joints whose vertices are a foot's (shoes), by the largest skinning weight
FOOT_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")


def offset_classes(model: BodyModel, sole_normal: float = -0.5, scalp_normal: float = 0.3) -> np.ndarray:
    """[V] int8 per vertex: 1 a sole (largest weight on :data:`FOOT_JOINTS`, its rest-pose normal pointing down,
    ``n_y < sole_normal``), 2 the scalp (largest weight on the head, above the eyes, its rest normal up,
    ``n_y > scalp_normal``), else 0."""
    from omnifit_data.body.geometry import vertex_normals

    names = list(model.joint_names)
    dom = np.asarray(model.weights.cpu()).argmax(1)
    vt = np.asarray(model.v_template.cpu(), dtype=np.float64)
    ny = vertex_normals(vt, np.asarray(model.faces, dtype=np.int64))[:, 1]
    out = np.zeros(len(dom), np.int8)
    out[np.isin(dom, [names.index(n) for n in FOOT_JOINTS]) & (ny < sole_normal)] = 1
    eyes = [names.index(n) for n in ("left_eye_smplhf", "right_eye_smplhf") if n in names]
    eye_y = float(np.asarray(model.J_template.cpu())[eyes, 1].mean()) if eyes else np.inf
    out[(dom == names.index("head")) & (vt[:, 1] > eye_y) & (ny > scalp_normal)] = 2
    return out


def _pose(model: BodyModel, kin: SubsetKinematics, x: torch.Tensor):
    """(landmark-slot state, the whole posed body [B,V,3] float64 numpy) of packed parameters ``x`` [B,P]."""
    st = kin.pose_state(x)
    transforms = (st.rot, st.P, st.rel)
    if kin.compiled and model.posedirs is None and model.device.type == "cpu":
        V = _skin_compiled(model, x, transforms).vertices
    else:
        with torch.no_grad():
            V = model.forward_with_transforms(unpack_params(x, kin.num_betas).to(dtype=model.dtype, device=model.device),
                                              *transforms).vertices
    return st, V.detach().cpu().double().numpy()


def cloud_cues(normals: np.ndarray, offsets: np.ndarray, usable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gate's cues of B clouds matched to their bodies: (one-sidedness [B], looseness [B] in metres).

    ``normals`` [B,N,3]: the unit normals of each point's matched vertex; ``offsets`` [B,N]: the points' signed
    distances along them (positive outside); ``usable`` [B,N] bools: the points that count (close to their
    vertex's normal line). One-sidedness is the length of the mean normal, looseness the median offset."""
    u = usable.astype(np.float64)
    cnt = np.maximum(u.sum(1), 1.0)
    side = np.linalg.norm((normals * u[..., None]).sum(1) / cnt[:, None], axis=-1)
    loose = np.array([np.median(o[m]) if m.any() else 0.0 for o, m in zip(offsets, usable)])
    return side, loose


def refine_to_cloud(body_model: BodyModel, fit: FitResult, landmarks: torch.Tensor, landmark_ids, weights: torch.Tensor,
                    points: torch.Tensor, options: RefineOptions | None = None, seed: int = 0, return_info: bool = False):
    """The landmark fit ``fit`` refined against its clouds (see the module doc).

    Args:
        body_model: the model ``fit`` was made with.
        fit: a :func:`~omnifit_model.fitting.fit_to_landmarks` result (batch B).
        landmarks: [B,M,3] the landmarks it was fitted to (metres); ``landmark_ids`` their M vertex ids or
            :class:`~omnifit_data.body.surface.SurfacePoints` (each the exact point on its triangle's posed corners).
        weights: [B,M] their fitting weights (the confidences).
        points: [B,N,3] the clouds, metres, in the landmarks' frame.
        seed: the point subset.
        return_info: also return a :class:`RefineInfo` (the gate's cues and levels, the costs).
    Returns:
        FitResult (``method`` "fast+cloud"; ``residuals`` the refined body's landmark distances [B,M]), and the
        :class:`RefineInfo` with ``return_info``.
    """
    o = options if options is not None else RefineOptions()
    t0 = time.perf_counter()
    m = body_model
    lm = torch.as_tensor(landmarks).detach().cpu().double()
    B, M = lm.shape[:2]
    pts = torch.as_tensor(points).detach().cpu().double()
    if pts.ndim != 3 or pts.shape[0] != B or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape [{B}, N, 3] (one cloud per fitted body), got {list(pts.shape)}")
    if fit.batch_size != B:
        raise ValueError(f"the fit has {fit.batch_size} bodies but landmarks {B}")
    w = torch.as_tensor(weights).detach().cpu().double().expand(B, M)
    ids = landmark_ids if isinstance(landmark_ids, SurfacePoints) else torch.as_tensor(landmark_ids, dtype=torch.long).cpu()
    with scoped_threads(o.threads):
        kin = _kinematics(m, ids)
        x, info, st = _solve(m, kin, fit, lm, w, pts, o, seed)
        moved = unpack_params(x, m.num_betas)
        params = BodyParams(**{f.name: getattr(moved if f.name in FREE else fit.params, f.name) for f in dataclasses.fields(BodyParams)})
        # _finish times from its t0: the landmark fit's time and this one's
        out = _finish(m, params, lm.to(m.dtype), ids, fit.iterations + o.iterations, t0 - fit.wall_time, "fast+cloud",
                      fit.converged, (st.rot, st.P, st.rel), kin, x)
    return (out, info) if return_info else out


def _solve(m: BodyModel, kin: SubsetKinematics, fit: FitResult, lm: torch.Tensor, w: torch.Tensor, pts: torch.Tensor,
           o: RefineOptions, seed: int):
    """(packed parameters [B,P] at the end, RefineInfo, the landmark kinematics' state there)."""
    buf = _buffers(m)
    B = lm.shape[0]
    tl = kin.to_slots(lm)
    swl = kin.to_slots((w / w.sum(1, keepdim=True).clamp_min(1e-12)).sqrt(), pad_zero=True)
    N = pts.shape[1]
    g = torch.Generator().manual_seed(int(seed))
    sel = torch.arange(N) if N <= o.points else torch.randperm(N, generator=g)[: o.points].sort().values
    cloud = np.ascontiguousarray(pts[:, sel].numpy())
    n = cloud.shape[1]
    x = pack_params(fit.params.map(lambda a: a.detach().cpu().double()), kin.num_coeffs)
    nb = m.num_betas
    free = np.r_[0 : 3 + 3 * FREE_JOINTS, 3 + 3 * NUM_JOINTS : 3 + 3 * NUM_JOINTS + nb]  # packed columns that move
    pose_cols = np.arange(6, 3 + 3 * FREE_JOINTS)  # the body pose (joints 1..21), the same columns in both layouts
    theta0 = x[:, pose_cols].numpy().copy()
    cw = o.weight / (n * o.scale * o.scale)  # each point's factor on rho (the mean over the subset, in the scale's units)

    def matched(V):
        """(j, n, r, usable) of the cloud on posed bodies V: the usable points lie near their vertex's normal line."""
        j, nrm, r, d2 = cloudterm.match(buf.graph, V, cloud, REACH)
        return j, nrm, r, (d2 - r * r) < o.tangent**2

    st, V = _pose(m, kin, x)
    j, nrm, r, ok = matched(V)
    side, loose = cloud_cues(nrm, r, ok)
    level = np.zeros(B, np.int64)
    if o.gate:
        level = np.where(loose > o.loose, np.where(side > o.one_sided, 2, 1), 0)
    s_out = np.array([o.scale, o.loose_scale, o.gate_scale])[level]

    offsets = np.array([o.offset, o.foot_offset, o.scalp_offset])

    def cloud_term(r, ok, j):
        """Per body: cost [B], and per point the IRLS weight [B,n] and the residual [B,n] (n.(v - p) + offset).

        A sole's or the scalp's point costs nothing anywhere from ``offset`` to its own offset outside the body
        (a flat zone: no weight there); nearer than ``offset`` it costs as any point, beyond its own offset it pulls."""
        hi = offsets[buf.offset_class[j]]
        flat = (r > o.offset) & (r < hi)
        ok = ok & ~flat
        e = np.where(r > hi, r - hi, r - o.offset)  # beyond the expected clothing: > 0 outside
        s2 = np.where(e > 0, s_out[:, None], o.scale) ** 2
        e2 = e * e
        q = s2 / (s2 + e2)
        return cw * (s2 * e2 / (s2 + e2) * ok).sum(1), cw * q * q * ok, -e

    def total_cost(state, xx, cc):
        return (swl.numpy() ** 2 * kin.squared_residuals(state, tl)).sum(1) + cc + o.anchor * ((xx[:, pose_cols].numpy() - theta0) ** 2).sum(1)

    cc, wt, res = cloud_term(r, ok, j)
    cost = total_cost(st, x, cc)
    cost_start = cost.copy()
    mu = np.full(B, o.damping)
    ne = None
    for _ in range(o.iterations):
        if ne is None:  # new normal equations only where a step was taken
            ne = _normal_equations(buf, kin, x, st, tl, swl, j, nrm, wt, res, free, pose_cols, theta0, o)
        H, grad, Minv = ne
        diag = np.diagonal(H, axis1=1, axis2=2)
        dd = np.maximum(diag, 0.1 * diag.mean(1, keepdims=True)) + 1e-12
        step = np.zeros((B, x.shape[1]))
        step[:, free] = -np.linalg.solve(H + mu[:, None, None] * (dd[:, :, None] * np.eye(len(free))), grad[..., None])[..., 0]
        x_new = x + kin.params_step(torch.from_numpy(step), Minv)
        st_new, V_new = _pose(m, kin, x_new)
        j_new, nrm_new, r_new, ok_new = matched(V_new)
        cc_new, wt_new, res_new = cloud_term(r_new, ok_new, j_new)
        cost_new = total_cost(st_new, x_new, cc_new)
        better = np.isfinite(cost_new) & (cost_new <= cost)
        mu = np.where(better, np.maximum(mu / 3.0, 1e-9), mu * 4.0)
        if not better.any():
            continue
        ne = None
        bt = torch.from_numpy(better)
        x = torch.where(bt[:, None], x_new, x)
        st = st_new.where(bt, st)
        bn = better[:, None]
        j, r, wt, res = (np.where(bn, a, b) for a, b in ((j_new, j), (r_new, r), (wt_new, wt), (res_new, res)))
        nrm = np.where(bn[..., None], nrm_new, nrm)
        cost = np.where(better, cost_new, cost)
    return x, RefineInfo(side, loose, level, s_out, cost_start, cost), st


def _normal_equations(buf: _Model, kin: SubsetKinematics, x, st, tl, swl, j, nrm, wt, res, free, pose_cols, theta0,
                      o: RefineOptions):
    """(H [B,F,F], g [B,F], Minv) of the whole cost over the free columns ``free`` (world-frame pose increments)."""
    B = x.shape[0]
    _, Hl, gl, Minv = kin.normal_equations_slots(x, tl, swl, st)
    H = Hl.double().numpy()[:, free[:, None], free[None, :]].copy()
    g = gl.double().numpy()[:, free].copy()
    xn = x.numpy()
    coeffs = xn[:, 3 + 3 * NUM_JOINTS :]
    R, P, rel = st.R.numpy(), st.P.numpy(), st.rel.numpy()
    for b in range(B):
        use = wt[b] > 0
        if not use.any():
            continue
        ids, inv = np.unique(j[b][use], return_inverse=True)
        Wv = np.bincount(inv, weights=wt[b][use], minlength=ids.size)
        Gv = np.bincount(inv, weights=(wt[b] * res[b])[use], minlength=ids.size)
        first = np.zeros(ids.size, np.int64)
        first[inv[::-1]] = np.flatnonzero(use)[::-1]  # a point of each vertex: they share its normal
        rows = cloudterm.plane_rows(buf.rows, ids, nrm[b][first], coeffs[b], R[b], P[b], rel[b], FREE_JOINTS)
        H[b] += rows.T @ (rows * Wv[:, None])
        g[b] += rows.T @ Gv
    # the anchor on the body pose: theta moves by Minv_k delta_k
    Mi = Minv.numpy()[:, 1:FREE_JOINTS]  # Bx21x3x3
    dth = (xn[:, pose_cols] - theta0).reshape(B, -1, 3)
    MtM = np.einsum("bkji,bkjl->bkil", Mi, Mi)
    Mtd = np.einsum("bkji,bkj->bki", Mi, dth)
    for k, c in enumerate(pose_cols.reshape(-1, 3)):
        H[:, c[:, None], c[None, :]] += o.anchor * MtM[:, k]
        g[:, c] += o.anchor * Mtd[:, k]
    return H, g, Minv
