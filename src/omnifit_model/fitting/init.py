"""Closed-form starting points for the landmark fitter.

* :func:`rigid_init`: one weighted Kabsch of the rest-pose, mean-shape landmarks onto
  the targets (root orientation and translation only).
* :func:`segment_init`: a weighted Kabsch *per body segment* (the landmarks a joint
  dominates), turned into local axis-angles along the kinematic tree. Segments with
  too few visible landmarks inherit their parent's world rotation (local identity).
  Joints with few landmarks of their own (collars, neck, feet, finger segments) are
  then refined parents first (:func:`_refine_weak`): a Kabsch about the joint's
  estimated position of its own landmarks and its well-observed children's estimated
  joints, pulled towards the parent's rotation. On exact landmarks this halves their
  rotation error and Levenberg-Marquardt then needs 2 iterations for most bodies.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from omnifit_model.fitting.jacobian import NUM_JOINTS, PoseState, SubsetKinematics
from omnifit_model.fitting.rigid import kabsch, matrix_to_axis_angle, rotation_from_cov

__all__ = ["rigid_init", "rigid_alignment", "rigid_params", "segment_init", "segment_init_with_state"]


def rigid_init(kin: SubsetKinematics, targets: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """BxP packed parameters: rest pose and mean shape, rigidly aligned to ``targets`` [B,M,3]."""
    R, t, _ = rigid_alignment(kin, targets, weights)
    return rigid_params(kin, R, t)


def rigid_alignment(
    kin: SubsetKinematics, targets: torch.Tensor, weights: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The whole-body Kabsch of the rest-pose, mean-shape landmarks onto ``targets``: rotation Bx3x3,
    translation Bx3 (``v = R v0 + t``) and the aligned landmarks BxMx3 (landmark order), in closed
    form: at rest pose only the root rotates."""
    v0 = kin.rest_vertices().to(targets.dtype)
    R, t = kabsch(v0, targets, weights)
    return R, t, v0 @ R.transpose(1, 2) + t.unsqueeze(1)


def rigid_params(kin: SubsetKinematics, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """BxP packed parameters of the rigid start ``v = R v0 + t`` (root orientation and translation)."""
    x = t.new_zeros(t.shape[0], kin.num_params)
    J0 = kin.rest_joint(x[:, 3 + 3 * NUM_JOINTS :].to(kin.dtype)).to(t.dtype)  # Bx3 root joint
    # v = R (v0 - J0) + J0 + transl  ==  R v0 + t
    x[:, :3] = t - J0 + (R @ J0.unsqueeze(-1)).squeeze(-1)
    x[:, 3:6] = matrix_to_axis_angle(R)
    return x


def _dominant(kin: SubsetKinematics) -> tuple[np.ndarray, np.ndarray]:
    """Per landmark (landmark order), its dominant joint and its skin weight to that joint."""
    w = kin.weights[kin.landmark_slot].detach().cpu().double().numpy()  # Mx55
    dom = w.argmax(1)
    return dom, w[np.arange(len(w)), dom]


def _segments(kin: SubsetKinematics, min_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Per landmark, the joint it belongs to (-1: none) and its skin weight to that joint."""
    dom, wd = _dominant(kin)
    return np.where(wd >= min_weight, dom, -1), np.where(wd >= min_weight, wd, 0.0)


def segment_init(
    kin: SubsetKinematics, targets: torch.Tensor, weights: torch.Tensor, min_weight: float = 0.6, min_count: int = 3
) -> torch.Tensor:
    """BxP packed parameters from per-segment rigid alignments (see module doc)."""
    return segment_init_with_state(kin, targets, weights, min_weight, min_count)[0]


def segment_init_with_state(
    kin: SubsetKinematics, targets: torch.Tensor, weights: torch.Tensor, min_weight: float = 0.6, min_count: int = 3,
    root_R: torch.Tensor | None = None, refine: bool = True,
) -> tuple[torch.Tensor, PoseState]:
    """:func:`segment_init` and ``kin.pose_state`` of its result (posed once, for the solver).
    ``root_R``: the whole-body Kabsch rotation Bx3x3 when the caller has it (:func:`rigid_alignment`; it
    stands in for the pelvis segment where that is not usable, and is only computed here when needed).
    ``refine``: refine the weakly observed joints (:func:`_refine_weak`); off only for comparisons."""
    B, M = targets.shape[:2]
    dt, dev = targets.dtype, targets.device
    cache = getattr(kin, "_init_cache", None)
    if cache is None or cache[:2] != (min_weight, min_count):
        seg, sw = _segments(kin, min_weight)
        keep = np.flatnonzero(seg >= 0)
        cand = np.flatnonzero(np.bincount(seg[keep], minlength=NUM_JOINTS) >= min_count)  # segments that can be usable
        # where exactly the candidate segments are usable (every landmark seen, none collinear), each
        # joint takes its nearest candidate ancestor's rotation (the root always counts): a fixed map
        par = kin.parents.tolist()
        is_cand = np.zeros(NUM_JOINTS, bool)
        is_cand[cand] = True
        is_cand[0] = True
        src_all = np.arange(NUM_JOINTS)
        for j in range(1, NUM_JOINTS):  # parents precede their children
            src_all[j] = j if is_cand[j] else src_all[par[j]]
        with torch.inference_mode(False):  # caches outlive the call: plain tensors
            kin._init_cache = (min_weight, min_count, torch.as_tensor(keep, device=dev), torch.as_tensor(seg[keep], device=dev),
                               torch.as_tensor(sw[keep], dtype=dt, device=dev), torch.as_tensor(cand, device=dev),
                               torch.as_tensor(is_cand & (np.arange(NUM_JOINTS) > 0), device=dev), torch.as_tensor(src_all, device=dev))
    _, _, keep, seg, sw, cand, cand_mask, src_all = kin._init_cache
    J = NUM_JOINTS
    src = kin.rest_vertices().to(dt)[keep]  # Kx3
    tgt = targets[:, keep]  # BxKx3
    wts = weights[:, keep] * sw  # BxK
    # every segment's moments in one scatter: [w, [w > 0], w x, w y, w y x^T, w y y^T] per landmark
    wy = wts.unsqueeze(-1) * tgt
    feats = torch.cat([wts.unsqueeze(-1), (wts > 0).to(dt).unsqueeze(-1), wts.unsqueeze(-1) * src, wy,
                       (wy.unsqueeze(-1) * src.unsqueeze(-2)).flatten(2), (wy.unsqueeze(-1) * tgt.unsqueeze(-2)).flatten(2)], -1)
    mom = feats.new_zeros(B, J, feats.shape[-1]).index_add_(1, seg, feats)  # BxJx26
    wsum, count = mom[..., 0], mom[..., 1]
    inv = 1.0 / wsum.clamp_min(1e-12).unsqueeze(-1)
    mu_s, mu_t = mom[..., 2:5] * inv, mom[..., 5:8] * inv
    cov = mom[..., 8:17].view(B, J, 3, 3) - wsum[..., None, None] * mu_t.unsqueeze(-1) * mu_s.unsqueeze(-2)
    spread = mom[..., 17:26].view(B, J, 3, 3) - wsum[..., None, None] * mu_t.unsqueeze(-1) * mu_t.unsqueeze(-2)  # target scatter
    # not collinear: the second eigenvalue of the scatter is not negligible
    tr = torch.diagonal(spread, dim1=-2, dim2=-1).sum(-1)
    pair = 0.5 * (tr * tr - (spread * spread).sum((-1, -2)))  # s1 s2 + s1 s3 + s2 s3
    usable = (count >= min_count) & (pair > 1e-3 * tr * tr)
    # Kabsch rotations only where a segment can be usable (the others are replaced below anyway)
    R = torch.eye(3, dtype=dt, device=dev).repeat(B, J, 1, 1).index_copy_(1, cand, rotation_from_cov(cov.index_select(1, cand)))
    if root_R is None and not bool(usable[:, 0].all()):  # the pelvis alone does not fix the root somewhere
        root_R = rigid_alignment(kin, targets, weights)[0]
    if root_R is not None:
        R[:, 0] = torch.where(usable[:, 0, None, None], R[:, 0], root_R)
    # world -> local along the tree; an unusable segment takes the rotation of its nearest usable
    # ancestor (the root always counts as usable): the cached map where the usable segments are
    # exactly the candidates, else pointer jumping (log2(depth) gathers)
    par = kin.parents.clone()
    par[0] = 0
    if bool((usable[:, 1:] == cand_mask[1:]).all()):
        src_j = src_all.expand(B, J)
    else:
        src_j = torch.where(usable, torch.arange(J, device=dev), par.to(dev).expand(B, J))  # BxJ
        src_j[:, 0] = 0
        for _ in range(max(1, int(np.ceil(np.log2(len(kin.levels)))) + 1)):
            src_j = torch.where(usable.gather(1, src_j) | (src_j == 0), src_j, src_j.gather(1, src_j))
    world = R.gather(1, src_j[:, :, None, None].expand(B, J, 3, 3))
    if refine:
        world = _refine_weak(kin, targets, weights, world, R, mu_s, mu_t, usable, min_weight)
    local = world.clone()
    local[:, 1:] = world[:, par[1:]].transpose(-1, -2) @ world[:, 1:]
    x = targets.new_zeros(B, kin.num_params)
    x[:, 3 : 3 + 3 * J] = matrix_to_axis_angle(local).reshape(B, -1)
    # translation: match the weighted centroids
    st = kin.pose_state(x, local)
    v = kin.from_slots(st.verts).to(dt)
    wn = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
    x[:, :3] = ((targets - v) * wn.unsqueeze(-1)).sum(1)
    return x, st.translated(x[:, :3])



@dataclasses.dataclass
class _WeakPlan:
    """Weakly observed joints in waves (a wave's parents are strong or in an earlier wave).

    The n weak joints of all waves, in wave order, each with A own landmarks and C strong
    children (padded): ``joints`` / ``parent`` [n]; ``lm`` [n*A] landmark ids; ``lm_w`` [n,A] skin
    weights (0: padding); ``child`` [n*C] joint ids; ``child_ok`` [n,C] (0: padding); ``bone``
    [n,3,1] rest offset parent -> joint; ``X`` [n,A+C,3] rest points relative to the joint; ``X2``
    [n,A+C] their squared norms; ``waves``: (start, stop) of each wave along n."""

    joints: torch.Tensor
    parent: torch.Tensor
    lm: torch.Tensor
    lm_w: torch.Tensor
    child: torch.Tensor
    child_ok: torch.Tensor
    bone: torch.Tensor
    X: torch.Tensor
    X2: torch.Tensor
    waves: list[tuple[int, int]]


def _weak_plan(kin: SubsetKinematics, min_weight: float, min_strong: int, own_weight: float, dtype) -> _WeakPlan:
    """The weakly observed joints (fewer than ``min_strong`` landmarks of skin weight ``min_weight``
    or more), parents before children; joints with neither own landmarks nor strong children are
    left out (they inherit their parent's rotation anyway)."""
    dom, wd = _dominant(kin)
    counts = np.bincount(dom[wd >= min_weight], minlength=NUM_JOINTS)
    par = kin.parents.tolist()
    weak = {k for k in range(1, NUM_JOINTS) if counts[k] < min_strong}
    own = {k: np.flatnonzero((dom == k) & (wd >= own_weight)) for k in weak}
    kids = {k: [c for c in range(1, NUM_JOINTS) if par[c] == k and c not in weak] for k in weak}
    todo = sorted(k for k in weak if len(own[k]) or kids[k])
    order, waves = [], []
    while todo:
        ks = [k for k in todo if par[k] not in todo]
        todo = [k for k in todo if k not in ks]
        waves.append((len(order), len(order) + len(ks)))
        order += ks
    Jr = kin.J_template.detach().cpu().double().numpy()
    rest = kin.rest_vertices().detach().cpu().double().numpy()
    n, A, C = len(order), max([1] + [len(own[k]) for k in order]), max([1] + [len(kids[k]) for k in order])
    lm, lm_w = np.zeros((n, A), np.int64), np.zeros((n, A))
    ch, ch_ok = np.zeros((n, C), np.int64), np.zeros((n, C))
    X = np.zeros((n, A + C, 3))
    for i, k in enumerate(order):
        o, c = own[k], kids[k]
        lm[i, : len(o)], lm_w[i, : len(o)] = o, wd[o]
        ch[i, : len(c)], ch_ok[i, : len(c)] = c, 1.0
        X[i, : len(o)] = rest[o] - Jr[k]
        X[i, A : A + len(c)] = Jr[c] - Jr[k]
    pa = [par[k] for k in order]
    t = lambda a, **kw: torch.as_tensor(a, device=kin.device, **kw)  # noqa: E731
    f = {"dtype": dtype}
    return _WeakPlan(t(order, dtype=torch.int64), t(pa, dtype=torch.int64), t(lm.reshape(-1)), t(lm_w, **f), t(ch.reshape(-1)),
                     t(ch_ok, **f), t((Jr[order] - Jr[pa])[:, :, None] if n else np.zeros((0, 3, 1)), **f), t(X, **f),
                     t((X * X).sum(-1), **f), waves)


def _refine_weak(kin, targets, weights, world, R, mu_s, mu_t, usable, min_weight, min_strong=6, own_weight=0.3,
                 child_weight=4.0, reg=0.05):
    """World rotations of weakly observed joints (few own landmarks: collars, neck, feet, fingers),
    parents first: a Kabsch about the joint's estimated position of its own landmarks and of its
    well-observed children's estimated joint positions, pulled towards its parent's rotation
    (which fixes what the data leave free, e.g. a finger's twist)."""
    key = (min_weight, min_strong, own_weight, targets.dtype)
    cached = kin.__dict__.get("_weak_plan")
    if cached is None or cached[0] != key:
        with torch.inference_mode(False):  # caches outlive the call: plain tensors
            cached = kin._weak_plan = (key, _weak_plan(kin, min_weight, min_strong, own_weight, targets.dtype))
    pl: _WeakPlan = cached[1]
    if not pl.waves:
        return world
    B, n = targets.shape[0], pl.joints.shape[0]
    Jr = kin.J_template.to(targets.dtype)
    # joint positions of the usable segments: where their Kabsch puts the rest joint
    Ph = mu_t - (R @ (mu_s - Jr).unsqueeze(-1)).squeeze(-1)  # BxJx3
    # the targets of every wave at once: own landmarks and strong children's joints (known before any wave)
    Y = torch.cat([targets.index_select(1, pl.lm).view(B, n, -1, 3), Ph.index_select(1, pl.child).view(B, n, -1, 3)], 2)
    cw = child_weight * weights.sum(1) / (weights > 0).sum(1).clamp_min(1)  # B: a child joint counts as a few landmarks
    wt = torch.cat([weights.index_select(1, pl.lm).view(B, n, -1) * pl.lm_w,
                    usable.index_select(1, pl.child).view(B, n, -1) * pl.child_ok * cw[:, None, None]], 2)  # Bxnx(A+C)
    lam = (reg * (wt * pl.X2).sum(-1) + 1e-12)[..., None, None]
    YW = Y * wt.unsqueeze(-1)
    W = world.clone()
    for a, b in pl.waves:
        ks, par = pl.joints[a:b], pl.parent[a:b]
        Rp = W.index_select(1, par)  # Bxnx3x3
        Pk = Ph.index_select(1, par) + (Rp @ pl.bone[a:b]).squeeze(-1)  # Bxnx3 joint positions
        # sum w (y - Pk) x^T = sum w y x^T - Pk (sum w x)^T
        Cv = YW[:, a:b].transpose(-1, -2) @ pl.X[a:b] - Pk.unsqueeze(-1) * (wt[:, a:b].unsqueeze(-2) @ pl.X[a:b])
        Rk = rotation_from_cov(torch.addcmul(Cv, lam[:, a:b], Rp))
        W.index_copy_(1, ks, Rk)
        Ph.index_copy_(1, ks, Pk)
    return W
