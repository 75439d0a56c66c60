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
from omnifit_model.fitting.so3 import kabsch, matrix_to_axis_angle, rotation_from_cov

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


@dataclasses.dataclass(frozen=True)
class _SegmentPlan:
    """Per-kinematics constants of the segment start (numpy): the K landmarks that belong to a
    segment (``keep``; ``order`` sorts them by segment, ``starts`` / ``segs``: where each present
    segment's run begins and which joint it is), their skin weights ``sw`` and rest positions
    ``src`` [K,3]; ``cand``: the joints with enough landmarks to be usable; ``cand_mask`` [55]
    (root excluded); ``src_all`` [55]: each joint's nearest candidate ancestor (the root counts);
    ``par0``: parents with the root its own parent."""

    keep: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    segs: np.ndarray
    sw: np.ndarray
    src: np.ndarray
    cand: np.ndarray
    cand_mask: np.ndarray
    src_all: np.ndarray
    par0: np.ndarray


def _segment_plan(kin: SubsetKinematics, min_weight: float, min_count: int) -> _SegmentPlan:
    seg, sw = _segments(kin, min_weight)
    keep = np.flatnonzero(seg >= 0)
    sk = seg[keep]
    order = np.argsort(sk, kind="stable")
    segs, starts = np.unique(sk[order], return_index=True)
    cand = np.flatnonzero(np.bincount(sk, minlength=NUM_JOINTS) >= min_count)
    par0 = kin.parents.detach().cpu().numpy().astype(np.int64).copy()
    par0[0] = 0
    is_cand = np.zeros(NUM_JOINTS, bool)
    is_cand[cand] = True
    src_all = np.arange(NUM_JOINTS)
    for j in range(1, NUM_JOINTS):  # parents precede their children
        src_all[j] = j if is_cand[j] else src_all[par0[j]]
    cand_mask = is_cand.copy()
    cand_mask[0] = False
    src = kin.rest_vertices().detach().cpu().double().numpy()[keep]
    return _SegmentPlan(keep, order, starts, segs, sw[keep], src, cand, cand_mask, src_all, par0)


def segment_init_with_state(
    kin: SubsetKinematics, targets: torch.Tensor, weights: torch.Tensor, min_weight: float = 0.6, min_count: int = 3,
    root_R: torch.Tensor | None = None, refine: bool = True,
) -> tuple[torch.Tensor, PoseState]:
    """:func:`segment_init` and ``kin.pose_state`` of its result (posed once, for the solver).
    ``root_R``: the whole-body Kabsch rotation Bx3x3 when the caller has it (:func:`rigid_alignment`; it
    stands in for the pelvis segment where that is not usable, and is only computed here when needed).
    ``refine``: refine the weakly observed joints (:func:`_refine_weak`); off only for comparisons.

    The closed-form part runs in float64 numpy on the host (it is a few hundred operations on arrays
    of a few thousand numbers, where numpy's per-call cost is a fraction of torch's), as is ``kin``'s
    pose of the result and the translation."""
    B = targets.shape[0]
    dt, dev = targets.dtype, targets.device
    key = (min_weight, min_count)
    cached = kin.__dict__.get("_segment_plan")
    if cached is None or cached[0] != key:
        cached = kin._segment_plan = (key, _segment_plan(kin, min_weight, min_count))
    pl: _SegmentPlan = cached[1]
    J = NUM_JOINTS
    y = targets.detach().cpu().double().numpy()  # BxMx3
    wv = weights.detach().cpu().double().numpy()  # BxM
    tgt = y[:, pl.keep]  # BxKx3
    wts = wv[:, pl.keep] * pl.sw  # BxK
    # every segment's moments, summed over its run of landmarks: [w, [w > 0], w x, w y, w y x^T, w y y^T]
    wy = wts[..., None] * tgt
    feats = np.concatenate([wts[..., None], (wts > 0)[..., None], wts[..., None] * pl.src, wy,
                            (wy[..., :, None] * pl.src[:, None, :]).reshape(B, -1, 9),
                            (wy[..., :, None] * tgt[..., None, :]).reshape(B, -1, 9)], -1)
    mom = np.zeros((B, J, feats.shape[-1]))
    mom[:, pl.segs] = np.add.reduceat(feats[:, pl.order], pl.starts, axis=1)
    wsum, count = mom[..., 0], mom[..., 1]
    inv = 1.0 / np.maximum(wsum, 1e-12)[..., None]
    mu_s, mu_t = mom[..., 2:5] * inv, mom[..., 5:8] * inv
    cov = mom[..., 8:17].reshape(B, J, 3, 3) - wsum[..., None, None] * mu_t[..., :, None] * mu_s[..., None, :]
    spread = mom[..., 17:26].reshape(B, J, 3, 3) - wsum[..., None, None] * mu_t[..., :, None] * mu_t[..., None, :]  # target scatter
    # not collinear: the second eigenvalue of the scatter is not negligible
    tr = np.trace(spread, axis1=-2, axis2=-1)
    pair = 0.5 * (tr * tr - (spread * spread).sum((-1, -2)))  # s1 s2 + s1 s3 + s2 s3
    usable = (count >= min_count) & (pair > 1e-3 * tr * tr)
    # Kabsch rotations only where a segment can be usable (the others are replaced below anyway)
    R = np.broadcast_to(np.eye(3), (B, J, 3, 3)).copy()
    R[:, pl.cand] = rotation_from_cov(cov[:, pl.cand])
    if root_R is None and not usable[:, 0].all():  # the pelvis alone does not fix the root somewhere
        root_R = rigid_alignment(kin, targets, weights)[0]
    if root_R is not None:
        R[:, 0] = np.where(usable[:, 0, None, None], R[:, 0], root_R.detach().cpu().double().numpy())
    # world -> local along the tree; an unusable segment takes the rotation of its nearest usable
    # ancestor (the root always counts as usable): the cached map where the usable segments are
    # exactly the candidates, else pointer jumping (log2(depth) gathers)
    if (usable[:, 1:] == pl.cand_mask[1:]).all():
        src_j = np.broadcast_to(pl.src_all, (B, J))
    else:
        src_j = np.where(usable, np.arange(J), pl.par0)
        src_j[:, 0] = 0
        for _ in range(max(1, int(np.ceil(np.log2(len(kin.levels)))) + 1)):
            src_j = np.where(np.take_along_axis(usable, src_j, 1) | (src_j == 0), src_j, np.take_along_axis(src_j, src_j, 1))
    world = R[np.arange(B)[:, None], src_j]
    if refine:
        world = _refine_weak(kin, y, wv, world, R, mu_s, mu_t, usable, min_weight)
    local = world.copy()
    local[:, 1:] = np.swapaxes(world[:, pl.par0[1:]], -1, -2) @ world[:, 1:]
    xn = np.zeros((B, kin.num_params))
    xn[:, 3 : 3 + 3 * J] = matrix_to_axis_angle(local).reshape(B, -1)
    x = torch.from_numpy(xn)
    # translation: match the weighted centroids
    st = kin.pose_state(x, torch.from_numpy(local))
    v = kin.from_slots(st.verts).numpy()
    wn = wv / np.maximum(wv.sum(1, keepdims=True), 1e-12)
    xn[:, :3] = ((y - v) * wn[..., None]).sum(1)
    return x.to(device=dev, dtype=dt), st.translated(x[:, :3])


@dataclasses.dataclass
class _WeakPlan:
    """Weakly observed joints in waves (a wave's parents are strong or in an earlier wave).

    The n weak joints of all waves, in wave order, each with A own landmarks and C strong
    children (padded): ``joints`` / ``parent`` [n]; ``lm`` [n*A] landmark ids; ``lm_w`` [n,A] skin
    weights (0: padding); ``child`` [n*C] joint ids; ``child_ok`` [n,C] (0: padding); ``bone``
    [n,3,1] rest offset parent -> joint; ``X`` [n,A+C,3] rest points relative to the joint; ``X2``
    [n,A+C] their squared norms; ``waves``: (start, stop) of each wave along n; ``Jr`` [55,3]
    the rest joints (mean shape)."""

    joints: np.ndarray
    parent: np.ndarray
    lm: np.ndarray
    lm_w: np.ndarray
    child: np.ndarray
    child_ok: np.ndarray
    bone: np.ndarray
    X: np.ndarray
    X2: np.ndarray
    waves: list[tuple[int, int]]
    Jr: np.ndarray


def _weak_plan(kin: SubsetKinematics, min_weight: float, min_strong: int, own_weight: float) -> _WeakPlan:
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
    pa = np.asarray([par[k] for k in order], np.int64)
    order = np.asarray(order, np.int64)
    bone = (Jr[order] - Jr[pa])[:, :, None] if n else np.zeros((0, 3, 1))
    return _WeakPlan(order, pa, lm.reshape(-1), lm_w, ch.reshape(-1), ch_ok, bone, X, (X * X).sum(-1), waves, Jr)


def _refine_weak(kin, targets, weights, world, R, mu_s, mu_t, usable, min_weight, min_strong=6, own_weight=0.3,
                 child_weight=4.0, reg=0.05):
    """(numpy: targets BxMx3, weights BxM, world / R Bx55x3x3, mu_s / mu_t Bx55x3, usable Bx55.)
    World rotations of weakly observed joints (few own landmarks: collars, neck, feet, fingers),
    parents first: a Kabsch about the joint's estimated position of its own landmarks and of its
    well-observed children's estimated joint positions, pulled towards its parent's rotation
    (which fixes what the data leave free, e.g. a finger's twist)."""
    key = (min_weight, min_strong, own_weight)
    cached = kin.__dict__.get("_weak_plan")
    if cached is None or cached[0] != key:
        cached = kin._weak_plan = (key, _weak_plan(kin, min_weight, min_strong, own_weight))
    pl: _WeakPlan = cached[1]
    if not pl.waves:
        return world
    B, n = targets.shape[0], pl.joints.shape[0]
    # joint positions of the usable segments: where their Kabsch puts the rest joint
    Ph = mu_t - (R @ (mu_s - pl.Jr)[..., None])[..., 0]  # BxJx3
    # the targets of every wave at once: own landmarks and strong children's joints (known before any wave)
    Y = np.concatenate([targets[:, pl.lm].reshape(B, n, -1, 3), Ph[:, pl.child].reshape(B, n, -1, 3)], 2)
    cw = child_weight * weights.sum(1) / np.maximum((weights > 0).sum(1), 1)  # B: a child joint counts as a few landmarks
    wt = np.concatenate([weights[:, pl.lm].reshape(B, n, -1) * pl.lm_w,
                         usable[:, pl.child].reshape(B, n, -1) * pl.child_ok * cw[:, None, None]], 2)  # Bxnx(A+C)
    lam = (reg * (wt * pl.X2).sum(-1) + 1e-12)[..., None, None]
    YW = Y * wt[..., None]
    W = world.copy()
    for a, b in pl.waves:
        ks, par = pl.joints[a:b], pl.parent[a:b]
        Rp = W[:, par]  # Bxnx3x3
        Pk = Ph[:, par] + (Rp @ pl.bone[a:b])[..., 0]  # Bxnx3 joint positions
        # sum w (y - Pk) x^T = sum w y x^T - Pk (sum w x)^T
        Cv = np.swapaxes(YW[:, a:b], -1, -2) @ pl.X[a:b] - Pk[..., :, None] * (wt[:, a:b, None, :] @ pl.X[a:b])
        W[:, ks] = rotation_from_cov(Cv + lam[:, a:b] * Rp)
        Ph[:, ks] = Pk
    return W
