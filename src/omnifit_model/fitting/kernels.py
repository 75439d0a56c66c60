"""Compiled kernels (numba) of the landmark solver, for models without pose correctives.

* :func:`pose`: the forward of :meth:`SubsetKinematics.pose_state` (Rodrigues, forward kinematics,
  shape blend, skinning of the slots), one loop per body.
* :func:`normal_equations`: the cost, normal equations and step map of
  :meth:`SubsetKinematics.normal_equations_slots` (derivation in :mod:`omnifit_model.fitting.jacobian`),
  one loop over the landmarks of each body instead of some forty array operations, which at batch
  1 cost mostly their own overhead (about 5 ms per linearisation, against about 1 ms).
* :func:`rotations_from_cov`: Kabsch rotations of the starts (Horn's quaternion method).
* :func:`skin`: the full body of the solution (``BodyModel.forward_with_transforms``), visiting
  each vertex's few influences only.

The numpy and torch forms stay the references (tests check the kernels against them) and the
fallback where numba is absent. Every kernel treats each body on its own, so a body's result does
not depend on the batch it came in. ``python -m omnifit_model.fitting.warm`` compiles them
into numba's on-disk cache (``make`` does it once after installing).

Per landmark ``i`` with cover joint ``c`` (the deepest joint whose subtree holds all its
influences), every joint ``k`` on the root path of ``c`` sees the lever arm ``u_ik = v_i - s_i P_k``;
the landmark adds its moments (``sum sw^2 v v^T``, ``sum sw^2 s v``, ...) to ``c`` once, a pass up
the tree sums them over subtrees, and the pose-pose, pose-shape, pose-translation and gradient
blocks of every joint follow from the moments of its subtree. Joints strictly below ``c`` that
influence the landmark (its *explicit* joints, a few at most) get their lever arms directly;
their cross terms with the cover path go through one 4x3 moment per (cover, explicit joint) pair.
The shape Gram is one GEMM of the stacked weighted shape Jacobians.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

# numba is a dependency; without it (an exotic platform), or with OMNIFIT_COMPILED=0 in the environment
# (the numpy solver, e.g. to compare against), the numpy references run instead
AVAILABLE = os.environ.get("OMNIFIT_COMPILED", "1").strip() != "0"
if AVAILABLE:
    try:
        import numba
    except ImportError:  # pragma: no cover - exercised only where numba cannot be installed
        AVAILABLE = False
if not AVAILABLE:
    numba = None

__all__ = ["AVAILABLE", "KernelLayout", "SkinLayout", "kernel_layout", "normal_equations", "pose", "rotations_from_cov", "skin", "skin_layout"]


@dataclasses.dataclass(frozen=True)
class KernelLayout:
    """Per-slot structure the kernel walks (L slots, J = 55 joints; ragged lists in CSR form).

    parent: J parents (parent[k] < k, -1 at the root); cover: L cover joints; s: L skin-weight sums;
    infl_ptr / infl_joint / infl_w: each slot's influences ``d`` and weights ``w_id``;
    ex_ptr / ex_joint / ex_W / ex_pair: each slot's explicit joints ``e``, ``W_ie`` (the weight of its
    subtree) and the index of its (cover, e) pair; pair_cover / pair_joint: those pairs;
    insub: JxJ, ``insub[e, d]`` when d lies in the subtree of e; anc_k / anc_l: the ordered
    ancestor pairs (k is l or an ancestor of l)."""

    parent: np.ndarray
    cover: np.ndarray
    s: np.ndarray
    infl_ptr: np.ndarray
    infl_joint: np.ndarray
    infl_w: np.ndarray
    ex_ptr: np.ndarray
    ex_joint: np.ndarray
    ex_W: np.ndarray
    ex_pair: np.ndarray
    pair_cover: np.ndarray
    pair_joint: np.ndarray
    insub: np.ndarray
    anc_k: np.ndarray
    anc_l: np.ndarray


def _influences(weights: np.ndarray):
    """Each row's positive entries of ``weights`` [N,J] in CSR form: (ptr N+1, joint, weight)."""
    infl = weights > 0
    return (np.concatenate([[0], np.cumsum(infl.sum(1))]).astype(np.int64), np.nonzero(infl)[1].astype(np.int64),
            np.ascontiguousarray(weights[infl]))


def kernel_layout(parents: np.ndarray, weights: np.ndarray) -> KernelLayout:
    """The :class:`KernelLayout` of L slots with skin weights ``weights`` [L,J] (every row with an
    influence) in a tree ``parents`` [J] (parents[0] = -1, parents[k] < k)."""
    parents = np.asarray(parents, np.int64)
    J = parents.size
    if parents[0] != -1 or np.any(parents[1:] >= np.arange(1, J)) or np.any(parents[1:] < 0):
        raise ValueError("kernel_layout: parents must list every joint after its parent, the root first")
    anc = np.eye(J, dtype=bool)  # anc[d, a]: a is d or an ancestor of d
    for d in range(1, J):
        anc[d] |= anc[parents[d]]
    insub = anc.T.copy()  # insub[e, d]: d in the subtree of e
    infl = weights > 0
    if not infl.any(1).all():
        raise ValueError("kernel_layout: every slot needs a joint with a positive skin weight")
    depth = anc.sum(1)
    common = (infl[:, :, None] <= anc[None]).all(1)  # [i, a]: a is an ancestor-or-self of every influence of i
    cover = np.argmax(np.where(common, depth[None], -1), axis=1)  # the deepest such joint
    W = weights @ insub.T.astype(weights.dtype)  # W[i, k] = sum_{d in sub(k)} w_id
    infl_ptr, infl_joint, infl_w = _influences(weights.astype(np.float64))
    # explicit joints: influence the slot (W > 0) and lie strictly below its cover
    below = (W > 0) & ~anc[cover]
    ex_ptr = np.concatenate([[0], np.cumsum(below.sum(1))]).astype(np.int64)
    ex_slot, ex_joint = np.nonzero(below)
    pairs, ex_pair = np.unique(np.stack([cover[ex_slot], ex_joint], 1), axis=0, return_inverse=True)
    anc_l, anc_k = np.nonzero(anc)
    return KernelLayout(
        parents, np.asarray(cover, np.int64), weights.sum(1).astype(np.float64), infl_ptr, infl_joint, infl_w,
        ex_ptr, ex_joint.astype(np.int64), W[ex_slot, ex_joint].astype(np.float64), ex_pair.reshape(-1).astype(np.int64),
        pairs[:, 0].astype(np.int64).copy(), pairs[:, 1].astype(np.int64).copy(), insub, anc_k.astype(np.int64), anc_l.astype(np.int64),
    )


def _cross_block(H, r0, c0, Q):
    """``H[r0:r0+3, c0:c0+3] += tr(Q) I - Q^T``; Q 3x3."""
    tr = Q[0, 0] + Q[1, 1] + Q[2, 2]
    for a in range(3):
        for b in range(3):
            H[r0 + a, c0 + b] -= Q[b, a]
        H[r0 + a, c0 + a] += tr


def _ne(x, P, R, rel, t, verts, targets, sw, dirs, J_dirs, parent, cover, s_row, infl_ptr, infl_joint, infl_w,
        ex_ptr, ex_joint, ex_W, ex_pair, pair_cover, pair_joint, insub, anc_k, anc_l, cost, H, g, Minv):
    """The kernel (see :func:`normal_equations`); fills ``cost`` [B], zeroed ``H`` [B,Pn,Pn] and ``g``
    [B,Pn], and ``Minv`` [B,55,3,3]."""
    B, L = sw.shape
    J = parent.shape[0]
    K = dirs.shape[2]
    S0 = 3 + 3 * J  # first shape column
    npair = pair_cover.shape[0]
    D = np.empty((J, 3, K))
    E = np.empty((J, 3, K))
    Svv = np.empty((J, 3, 3))
    Ssv = np.empty((J, 3))
    Sv = np.empty((J, 3))
    Ss = np.empty(J)
    Sss = np.empty(J)
    Mv = np.empty((J, 3, K))
    M0 = np.empty((J, 3, K))
    gV = np.empty((J, 3))
    gR = np.empty((J, 3))
    X = np.empty((npair, 4, 3))
    Jsw = np.empty((L * 3, K))
    rw = np.empty(L * 3)
    Js0 = np.empty(K)
    Js1 = np.empty(K)
    Js2 = np.empty(K)
    maxex = 1
    for i in range(L):
        maxex = max(maxex, ex_ptr[i + 1] - ex_ptr[i])
    U = np.empty((maxex, 3))
    Q = np.empty((3, 3))
    v = np.empty((L, 3))  # posed slots without the translation
    rr = np.empty((L, 3))  # weighted residuals sw (verts - targets)
    for b in range(B):
        Hb = H[b]
        gb = g[b]
        cb = 0.0
        for i in range(L):
            for a in range(3):
                v[i, a] = verts[b, i, a] - x[b, a]
                ra = sw[b, i] * (verts[b, i, a] - targets[b, i, a])
                rr[i, a] = ra
                cb += ra * ra
        cost[b] = cb
        # D_k = (R_par(k) - R_k) Jdirs_k; E_k = sum of D along k's root path
        for k in range(J):
            p = parent[k]
            for a in range(3):
                for j in range(K):
                    acc = 0.0
                    for q in range(3):
                        rp = (1.0 if a == q else 0.0) if p < 0 else R[b, p, a, q]
                        acc += (rp - R[b, k, a, q]) * J_dirs[k, q, j]
                    D[k, a, j] = acc
                    E[k, a, j] = acc if p < 0 else acc + E[p, a, j]
        Svv[:] = 0.0
        Ssv[:] = 0.0
        Sv[:] = 0.0
        Ss[:] = 0.0
        Sss[:] = 0.0
        Mv[:] = 0.0
        M0[:] = 0.0
        gV[:] = 0.0
        gR[:] = 0.0
        X[:] = 0.0
        htt = 0.0
        nv = 0  # rows of Jsw / rw filled (the slots with a weight)
        Ht0, Ht1, Ht2 = Hb[0, S0:], Hb[1, S0:], Hb[2, S0:]
        for i in range(L):
            w1 = sw[b, i]
            if w1 == 0.0:
                continue
            rw[3 * nv] = rr[i, 0]
            rw[3 * nv + 1] = rr[i, 1]
            rw[3 * nv + 2] = rr[i, 2]
            gb[0] += w1 * rr[i, 0]
            gb[1] += w1 * rr[i, 1]
            gb[2] += w1 * rr[i, 2]
            w2 = w1 * w1
            c = cover[i]
            s = s_row[i]
            v0, v1, v2 = v[i, 0], v[i, 1], v[i, 2]
            r0, r1, r2 = rr[i, 0], rr[i, 1], rr[i, 2]
            t0, t1, t2 = t[b, i, 0], t[b, i, 1], t[b, i, 2]
            # blended rotation T_i = sum_d w_id R_d
            T00 = T01 = T02 = T10 = T11 = T12 = T20 = T21 = T22 = 0.0
            for n in range(infl_ptr[i], infl_ptr[i + 1]):
                Rd = R[b, infl_joint[n]]
                wd = infl_w[n]
                T00 += wd * Rd[0, 0]
                T01 += wd * Rd[0, 1]
                T02 += wd * Rd[0, 2]
                T10 += wd * Rd[1, 0]
                T11 += wd * Rd[1, 1]
                T12 += wd * Rd[1, 2]
                T20 += wd * Rd[2, 0]
                T21 += wd * Rd[2, 1]
                T22 += wd * Rd[2, 2]
            # shape Jacobian Js = T dirs_i + s E_c + sum_e W_ie D_e (rows Js0, Js1, Js2)
            di = dirs[i]
            Ec = E[c]
            for j in range(K):
                d0, d1, d2 = di[0, j], di[1, j], di[2, j]
                Js0[j] = T00 * d0 + T01 * d1 + T02 * d2 + s * Ec[0, j]
                Js1[j] = T10 * d0 + T11 * d1 + T12 * d2 + s * Ec[1, j]
                Js2[j] = T20 * d0 + T21 * d1 + T22 * d2 + s * Ec[2, j]
            ne = ex_ptr[i + 1] - ex_ptr[i]
            for m in range(ne):
                n = ex_ptr[i] + m
                e = ex_joint[n]
                We = ex_W[n]
                De = D[e]
                for j in range(K):
                    Js0[j] += We * De[0, j]
                    Js1[j] += We * De[1, j]
                    Js2[j] += We * De[2, j]
                # lever arm u_ie = sum_{d in sub(e)} w_id x_id - W_ie P_e, x_id = rel_d [t_i; 1]
                u0 = -We * P[b, e, 0]
                u1 = -We * P[b, e, 1]
                u2 = -We * P[b, e, 2]
                for n2 in range(infl_ptr[i], infl_ptr[i + 1]):
                    d = infl_joint[n2]
                    if insub[e, d]:
                        wd = infl_w[n2]
                        Md = rel[b, d]
                        u0 += wd * (Md[0, 0] * t0 + Md[0, 1] * t1 + Md[0, 2] * t2 + Md[0, 3])
                        u1 += wd * (Md[1, 0] * t0 + Md[1, 1] * t1 + Md[1, 2] * t2 + Md[1, 3])
                        u2 += wd * (Md[2, 0] * t0 + Md[2, 1] * t1 + Md[2, 2] * t2 + Md[2, 3])
                U[m, 0], U[m, 1], U[m, 2] = u0, u1, u2
            # the weighted shape rows (the shape Gram and gradient come from one GEMM below)
            Jr0, Jr1, Jr2 = Jsw[3 * nv], Jsw[3 * nv + 1], Jsw[3 * nv + 2]
            nv += 1
            for j in range(K):
                Jr0[j] = w1 * Js0[j]
                Jr1[j] = w1 * Js1[j]
                Jr2[j] = w1 * Js2[j]
                Ht0[j] += w2 * Js0[j]  # translation-shape
                Ht1[j] += w2 * Js1[j]
                Ht2[j] += w2 * Js2[j]
            htt += w2
            # cover-path moments, at the cover joint (summed over subtrees below)
            Sc = Svv[c]
            Sc[0, 0] += w2 * v0 * v0
            Sc[0, 1] += w2 * v0 * v1
            Sc[0, 2] += w2 * v0 * v2
            Sc[1, 0] += w2 * v1 * v0
            Sc[1, 1] += w2 * v1 * v1
            Sc[1, 2] += w2 * v1 * v2
            Sc[2, 0] += w2 * v2 * v0
            Sc[2, 1] += w2 * v2 * v1
            Sc[2, 2] += w2 * v2 * v2
            ws = w2 * s
            Ssv[c, 0] += ws * v0
            Ssv[c, 1] += ws * v1
            Ssv[c, 2] += ws * v2
            Sv[c, 0] += w2 * v0
            Sv[c, 1] += w2 * v1
            Sv[c, 2] += w2 * v2
            Ss[c] += ws
            Sss[c] += ws * s
            Mc = Mv[c]
            Nc = M0[c]
            for j in range(K):
                j0, j1, j2 = Js0[j], Js1[j], Js2[j]
                Mc[0, j] += w2 * (v1 * j2 - v2 * j1)
                Mc[1, j] += w2 * (v2 * j0 - v0 * j2)
                Mc[2, j] += w2 * (v0 * j1 - v1 * j0)
                Nc[0, j] += ws * j0
                Nc[1, j] += ws * j1
                Nc[2, j] += ws * j2
            gV[c, 0] += w1 * (v1 * r2 - v2 * r1)
            gV[c, 1] += w1 * (v2 * r0 - v0 * r2)
            gV[c, 2] += w1 * (v0 * r1 - v1 * r0)
            gR[c, 0] += w1 * s * r0
            gR[c, 1] += w1 * s * r1
            gR[c, 2] += w1 * s * r2
            # explicit joints: their own blocks, and their moments with the cover path
            for m in range(ne):
                n = ex_ptr[i] + m
                e = ex_joint[n]
                pe = 3 + 3 * e
                u0, u1, u2 = U[m, 0], U[m, 1], U[m, 2]
                Xp = X[ex_pair[n]]
                for q in range(3):
                    uq = w2 * U[m, q]
                    Xp[0, q] += v0 * uq
                    Xp[1, q] += v1 * uq
                    Xp[2, q] += v2 * uq
                    Xp[3, q] += s * uq
                for m2 in range(m, ne):
                    e2 = ex_joint[ex_ptr[i] + m2]
                    for a in range(3):
                        for q in range(3):
                            Q[a, q] = w2 * U[m, a] * U[m2, q]
                    if e2 >= e:  # the upper triangle only (mirrored at the end)
                        _cross_block(Hb, pe, 3 + 3 * e2, Q)
                    else:
                        _cross_block(Hb, 3 + 3 * e2, pe, Q.T)
                H0, H1, H2 = Hb[pe, S0:], Hb[pe + 1, S0:], Hb[pe + 2, S0:]
                for j in range(K):
                    j0, j1, j2 = Js0[j], Js1[j], Js2[j]
                    H0[j] += w2 * (u1 * j2 - u2 * j1)
                    H1[j] += w2 * (u2 * j0 - u0 * j2)
                    H2[j] += w2 * (u0 * j1 - u1 * j0)
                gb[pe] += w1 * (u1 * r2 - u2 * r1)
                gb[pe + 1] += w1 * (u2 * r0 - u0 * r2)
                gb[pe + 2] += w1 * (u0 * r1 - u1 * r0)
                # translation-pose: -[sum w2 u]x
                Hb[0, pe + 1] += w2 * u2
                Hb[0, pe + 2] -= w2 * u1
                Hb[1, pe] -= w2 * u2
                Hb[1, pe + 2] += w2 * u0
                Hb[2, pe] += w2 * u1
                Hb[2, pe + 1] -= w2 * u0
        # subtree sums (children after their parents: walk backwards)
        for k in range(J - 1, 0, -1):
            p = parent[k]
            for a in range(3):
                for q in range(3):
                    Svv[p, a, q] += Svv[k, a, q]
                Ssv[p, a] += Ssv[k, a]
                Sv[p, a] += Sv[k, a]
                gV[p, a] += gV[k, a]
                gR[p, a] += gR[k, a]
                for j in range(K):
                    Mv[p, a, j] += Mv[k, a, j]
                    M0[p, a, j] += M0[k, a, j]
            Ss[p] += Ss[k]
            Sss[p] += Sss[k]
        # pose-pose on cover paths: Q_kl = sum sw^2 (v - s P_k)(v - s P_l)^T over the landmarks below l
        for n in range(anc_k.shape[0]):
            k = anc_k[n]
            ll = anc_l[n]
            for a in range(3):
                for q in range(3):
                    Q[a, q] = (Svv[ll, a, q] - Ssv[ll, a] * P[b, ll, q] - P[b, k, a] * Ssv[ll, q]
                               + Sss[ll] * P[b, k, a] * P[b, ll, q])
            _cross_block(Hb, 3 + 3 * k, 3 + 3 * ll, Q)  # k <= l: the upper triangle
        # cover path x explicit joint: sum sw^2 (v - s P_k) u_e^T for every k on the cover's root path
        for pr in range(npair):
            e = pair_joint[pr]
            k = pair_cover[pr]
            while k >= 0:
                for a in range(3):
                    for q in range(3):
                        Q[a, q] = X[pr, a, q] - P[b, k, a] * X[pr, 3, q]
                _cross_block(Hb, 3 + 3 * k, 3 + 3 * e, Q)  # k above e: the upper triangle
                k = parent[k]
        # per joint, from its subtree's moments: pose-shape, gradient, translation-pose
        for k in range(J):
            pk = 3 + 3 * k
            P0, P1, P2 = P[b, k, 0], P[b, k, 1], P[b, k, 2]
            for j in range(K):
                m0, m1, m2 = M0[k, 0, j], M0[k, 1, j], M0[k, 2, j]
                Hb[pk, S0 + j] += Mv[k, 0, j] - (P1 * m2 - P2 * m1)
                Hb[pk + 1, S0 + j] += Mv[k, 1, j] - (P2 * m0 - P0 * m2)
                Hb[pk + 2, S0 + j] += Mv[k, 2, j] - (P0 * m1 - P1 * m0)
            q0, q1, q2 = gR[k, 0], gR[k, 1], gR[k, 2]
            gb[pk] += gV[k, 0] - (P1 * q2 - P2 * q1)
            gb[pk + 1] += gV[k, 1] - (P2 * q0 - P0 * q2)
            gb[pk + 2] += gV[k, 2] - (P0 * q1 - P1 * q0)
            u0 = Sv[k, 0] - Ss[k] * P0
            u1 = Sv[k, 1] - Ss[k] * P1
            u2 = Sv[k, 2] - Ss[k] * P2
            Hb[0, pk + 1] += u2
            Hb[0, pk + 2] -= u1
            Hb[1, pk] -= u2
            Hb[1, pk + 2] += u0
            Hb[2, pk] += u1
            Hb[2, pk + 1] -= u0
        # shape: Gram and gradient of the weighted rows; translation-shape and translation blocks
        Jv = Jsw[: 3 * nv]
        Hss = Jv.T @ Jv
        gs = Jv.T @ rw[: 3 * nv]
        for j in range(K):
            for j2 in range(K):
                Hb[S0 + j, S0 + j2] = Hss[j, j2]
            gb[S0 + j] = gs[j]
        for a in range(3):
            Hb[a, a] = htt
        # the lower triangle mirrors the upper one (H is exactly symmetric), in tiles that stay in cache
        n_ = S0 + K
        for r0_ in range(0, n_, 16):
            for c0_ in range(0, r0_ + 1, 16):
                for r_ in range(r0_, min(r0_ + 16, n_)):
                    for c_ in range(c0_, min(c0_ + 16, r_)):
                        Hb[r_, c_] = Hb[c_, r_]
        # the step map Minv_k = J_l(theta_k)^-1 R_par(k)^T (so3.inverse_left_jacobian_so3, the same expansion)
        for k in range(J):
            r0, r1, r2 = x[b, 3 + 3 * k], x[b, 4 + 3 * k], x[b, 5 + 3 * k]
            a2 = r0 * r0 + r1 * r1 + r2 * r2
            if a2 < 1e-6:
                cc = 1.0 / 12.0 + a2 / 720.0
            else:
                half = 0.5 * np.sqrt(a2)
                cc = (1.0 - half / np.tan(half)) / max(a2, 1e-12)
            d = 1.0 - cc * a2
            Q[0, 0] = d + cc * r0 * r0
            Q[0, 1] = cc * r0 * r1 + 0.5 * r2
            Q[0, 2] = cc * r0 * r2 - 0.5 * r1
            Q[1, 0] = cc * r1 * r0 - 0.5 * r2
            Q[1, 1] = d + cc * r1 * r1
            Q[1, 2] = cc * r1 * r2 + 0.5 * r0
            Q[2, 0] = cc * r2 * r0 + 0.5 * r1
            Q[2, 1] = cc * r2 * r1 - 0.5 * r0
            Q[2, 2] = d + cc * r2 * r2
            p = parent[k]
            for a in range(3):
                for q in range(3):
                    if p < 0:
                        Minv[b, k, a, q] = Q[a, q]
                    else:  # (Q R_p^T)[a, q] = sum_m Q[a, m] R_p[q, m]
                        Minv[b, k, a, q] = Q[a, 0] * R[b, p, q, 0] + Q[a, 1] * R[b, p, q, 1] + Q[a, 2] * R[b, p, q, 2]


def _pose(x, rot_in, has_rot, J_template, J_dirs, v_template, dirs, parent, infl_ptr, infl_joint, infl_w,
          theta, rot, P, R, rel, tT, A, verts, joints):
    """The kernel of :func:`pose`: fills the output arrays (the last nine arguments)."""
    B = x.shape[0]
    J = parent.shape[0]
    K = dirs.shape[2]
    L = dirs.shape[0]
    S0 = 3 + 3 * J
    Jr = np.empty((J, 3))
    for b in range(B):
        for k in range(J):
            r0, r1, r2 = x[b, 3 + 3 * k], x[b, 4 + 3 * k], x[b, 5 + 3 * k]
            theta[b, k, 0], theta[b, k, 1], theta[b, k, 2] = r0, r1, r2
            if has_rot:
                for a in range(3):
                    for q in range(3):
                        rot[b, k, a, q] = rot_in[b, k, a, q]
            else:  # Rodrigues, with the small-angle expansion of so3.rodrigues
                a2 = r0 * r0 + r1 * r1 + r2 * r2
                if a2 < 1e-16:
                    sa = 1.0 - a2 / 6.0
                    ca = 0.5 - a2 / 24.0
                else:
                    an = np.sqrt(a2)
                    sa = np.sin(an) / an
                    ca = (1.0 - np.cos(an)) / a2
                # I + s [r]x + c [r]x^2, [r]x^2 = r r^T - a2 I
                rot[b, k, 0, 0] = 1.0 + ca * (r0 * r0 - a2)
                rot[b, k, 0, 1] = -sa * r2 + ca * r0 * r1
                rot[b, k, 0, 2] = sa * r1 + ca * r0 * r2
                rot[b, k, 1, 0] = sa * r2 + ca * r1 * r0
                rot[b, k, 1, 1] = 1.0 + ca * (r1 * r1 - a2)
                rot[b, k, 1, 2] = -sa * r0 + ca * r1 * r2
                rot[b, k, 2, 0] = -sa * r1 + ca * r2 * r0
                rot[b, k, 2, 1] = sa * r0 + ca * r2 * r1
                rot[b, k, 2, 2] = 1.0 + ca * (r2 * r2 - a2)
            for a in range(3):
                acc = J_template[k, a]
                for j in range(K):
                    acc += J_dirs[k, a, j] * x[b, S0 + j]
                Jr[k, a] = acc
        # forward kinematics (parents before children)
        for k in range(J):
            p = parent[k]
            if p < 0:
                for a in range(3):
                    for q in range(3):
                        R[b, k, a, q] = rot[b, k, a, q]
                    P[b, k, a] = Jr[k, a]
            else:
                for a in range(3):
                    for q in range(3):
                        R[b, k, a, q] = R[b, p, a, 0] * rot[b, k, 0, q] + R[b, p, a, 1] * rot[b, k, 1, q] + R[b, p, a, 2] * rot[b, k, 2, q]
                    P[b, k, a] = (R[b, p, a, 0] * (Jr[k, 0] - Jr[p, 0]) + R[b, p, a, 1] * (Jr[k, 1] - Jr[p, 1])
                                  + R[b, p, a, 2] * (Jr[k, 2] - Jr[p, 2]) + P[b, p, a])
            for a in range(3):
                for q in range(3):
                    rel[b, k, a, q] = R[b, k, a, q]
                rel[b, k, a, 3] = P[b, k, a] - (R[b, k, a, 0] * Jr[k, 0] + R[b, k, a, 1] * Jr[k, 1] + R[b, k, a, 2] * Jr[k, 2])
                joints[b, k, a] = P[b, k, a] + x[b, a]
        # shape blend and skinning of the slots
        for i in range(L):
            for a in range(3):
                acc = v_template[i, a]
                for j in range(K):
                    acc += dirs[i, a, j] * x[b, S0 + j]
                tT[b, a, i] = acc
            for a in range(3):
                for q in range(4):
                    A[b, a, q, i] = 0.0
            for n in range(infl_ptr[i], infl_ptr[i + 1]):
                d = infl_joint[n]
                wd = infl_w[n]
                for a in range(3):
                    for q in range(4):
                        A[b, a, q, i] += wd * rel[b, d, a, q]
            t0, t1, t2 = tT[b, 0, i], tT[b, 1, i], tT[b, 2, i]
            for a in range(3):
                verts[b, i, a] = A[b, a, 0, i] * t0 + A[b, a, 1, i] * t1 + A[b, a, 2, i] * t2 + A[b, a, 3, i] + x[b, a]



def _skin(vt, transl, rel, infl_ptr, infl_joint, infl_w, out):
    """The kernel of :func:`skin`: fills ``out`` [B,V,3] from shaped rest vertices ``vt`` [B,3,V]."""
    B, _, V = vt.shape
    for b in range(B):
        rb = rel[b]
        for i in range(V):
            t0, t1, t2 = vt[b, 0, i], vt[b, 1, i], vt[b, 2, i]
            a0, a1, a2 = transl[b, 0], transl[b, 1], transl[b, 2]
            for n in range(infl_ptr[i], infl_ptr[i + 1]):
                m = rb[infl_joint[n]]
                w = infl_w[n]
                a0 += w * (m[0, 0] * t0 + m[0, 1] * t1 + m[0, 2] * t2 + m[0, 3])
                a1 += w * (m[1, 0] * t0 + m[1, 1] * t1 + m[1, 2] * t2 + m[1, 3])
                a2 += w * (m[2, 0] * t0 + m[2, 1] * t1 + m[2, 2] * t2 + m[2, 3])
            out[b, i, 0] = a0
            out[b, i, 1] = a1
            out[b, i, 2] = a2




def _rotations(cov, out):
    """The kernel of :func:`rotations_from_cov` (Horn's quaternion method, cyclic Jacobi on 4x4)."""
    N = np.empty((4, 4))
    V = np.empty((4, 4))
    for n in range(cov.shape[0]):
        # S[a, b] = sum w x_a y_b (source x target) = cov[b, a]
        Sxx, Sxy, Sxz = cov[n, 0, 0], cov[n, 1, 0], cov[n, 2, 0]
        Syx, Syy, Syz = cov[n, 0, 1], cov[n, 1, 1], cov[n, 2, 1]
        Szx, Szy, Szz = cov[n, 0, 2], cov[n, 1, 2], cov[n, 2, 2]
        N[0, 0] = Sxx + Syy + Szz
        N[0, 1] = N[1, 0] = Syz - Szy
        N[0, 2] = N[2, 0] = Szx - Sxz
        N[0, 3] = N[3, 0] = Sxy - Syx
        N[1, 1] = Sxx - Syy - Szz
        N[1, 2] = N[2, 1] = Sxy + Syx
        N[1, 3] = N[3, 1] = Szx + Sxz
        N[2, 2] = -Sxx + Syy - Szz
        N[2, 3] = N[3, 2] = Syz + Szy
        N[3, 3] = -Sxx - Syy + Szz
        for a in range(4):
            for q in range(4):
                V[a, q] = 1.0 if a == q else 0.0
        scale = 0.0
        for a in range(4):
            for q in range(4):
                scale += N[a, q] * N[a, q]
        for _ in range(30):  # cyclic Jacobi sweeps: quadratic convergence, a handful suffice
            off = 0.0
            for a in range(3):
                for q in range(a + 1, 4):
                    off += N[a, q] * N[a, q]
            if off <= 1e-32 * scale or off == 0.0:
                break
            for p_ in range(3):
                for q in range(p_ + 1, 4):
                    apq = N[p_, q]
                    if apq == 0.0:
                        continue
                    theta = (N[q, q] - N[p_, p_]) / (2.0 * apq)
                    t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    c = 1.0 / np.sqrt(t * t + 1.0)
                    s_ = t * c
                    for k in range(4):  # N <- J^T N J, V <- V J
                        akp, akq = N[k, p_], N[k, q]
                        N[k, p_] = c * akp - s_ * akq
                        N[k, q] = s_ * akp + c * akq
                    for k in range(4):
                        apk, aqk = N[p_, k], N[q, k]
                        N[p_, k] = c * apk - s_ * aqk
                        N[q, k] = s_ * apk + c * aqk
                    for k in range(4):
                        vkp, vkq = V[k, p_], V[k, q]
                        V[k, p_] = c * vkp - s_ * vkq
                        V[k, q] = s_ * vkp + c * vkq
        best = 0
        for a in range(1, 4):
            if N[a, a] > N[best, best]:
                best = a
        w, x, y, z = V[0, best], V[1, best], V[2, best], V[3, best]
        nq = np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / nq, x / nq, y / nq, z / nq
        out[n, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
        out[n, 0, 1] = 2.0 * (x * y - w * z)
        out[n, 0, 2] = 2.0 * (x * z + w * y)
        out[n, 1, 0] = 2.0 * (x * y + w * z)
        out[n, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
        out[n, 1, 2] = 2.0 * (y * z - w * x)
        out[n, 2, 0] = 2.0 * (x * z - w * y)
        out[n, 2, 1] = 2.0 * (y * z + w * x)
        out[n, 2, 2] = 1.0 - 2.0 * (x * x + y * y)


if AVAILABLE:
    def _jit(fn, **kw):
        """``numba.njit`` with the on-disk cache, or without it where numba finds no writable cache
        directory (a read-only install without a user cache: every process then compiles once)."""
        try:
            return numba.njit(cache=True, nogil=True, **kw)(fn)
        except RuntimeError:  # numba: "cannot cache function ...: no locator available"
            return numba.njit(nogil=True, **kw)(fn)

    _cross_block = _jit(_cross_block, inline="always")
    _ne_compiled = _jit(_ne, fastmath=True)
    _pose_compiled = _jit(_pose)  # no fastmath: the forward is exact float64
    _skin_compiled = _jit(_skin, fastmath=True)
    _rotations_compiled = _jit(_rotations)
else:  # pragma: no cover
    _ne_compiled = _pose_compiled = _skin_compiled = _rotations_compiled = None


def normal_equations(layout: KernelLayout, x, P, R, rel, t, verts, targets, sw, dirs, J_dirs):
    """Gauss-Newton normal equations of ``sum_i sw_i^2 |v_i(x) - y_i|^2`` in the world-frame pose
    parametrisation of :meth:`SubsetKinematics.normal_equations_slots`: cost B, H BxPnxPn, g BxPn and
    the step map Minv Bx55x3x3 (all float64).

    x: BxPn packed parameters; P: Bx55x3 posed joints, R: Bx55x3x3 world rotations, rel: Bx55x3x4
    rest-to-posed transforms, t: BxLx3 shaped rest slots, verts: BxLx3 posed slots (the
    translation included) of ``x``; targets: BxLx3 slot-ordered targets, sw: BxL square-root weights
    (metres, float64); dirs: Lx3xK shape directions of the slots, J_dirs: 55x3xK of the joints."""
    if _ne_compiled is None:
        raise RuntimeError("the compiled normal equations need numba (pip install numba)")
    B, L = sw.shape
    J, K = J_dirs.shape[0], J_dirs.shape[2]
    Pn = 3 + 3 * J + K
    cost, H, g, Minv = np.empty(B), np.zeros((B, Pn, Pn)), np.zeros((B, Pn)), np.empty((B, J, 3, 3))
    c = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    lay = layout
    _ne_compiled(c(x), c(P), c(R), c(rel), c(t), c(verts), c(targets), c(sw), dirs, J_dirs, lay.parent, lay.cover, lay.s,
                 lay.infl_ptr, lay.infl_joint, lay.infl_w, lay.ex_ptr, lay.ex_joint, lay.ex_W, lay.ex_pair,
                 lay.pair_cover, lay.pair_joint, lay.insub, lay.anc_k, lay.anc_l, cost, H, g, Minv)
    return cost, H, g, Minv

def pose(layout: KernelLayout, x: np.ndarray, rot: np.ndarray | None, J_template, J_dirs, v_template, dirs):
    """The subset forward for packed parameters ``x`` [B,P] (float64): theta Bx55x3, rot Bx55x3x3
    (``rot`` when given, else Rodrigues of theta), P Bx55x3, R Bx55x3x3, rel Bx55x3x4, tT Bx3xL
    (shaped rest slots, coordinate-major), A Bx3x4xL (blended transforms), verts BxLx3 and
    joints Bx55x3 (with the translation): the fields of :class:`~omnifit_model.fitting.jacobian.PoseState`.
    J_template 55x3, J_dirs 55x3xK, v_template Lx3, dirs Lx3xK: the model's buffers."""
    if _pose_compiled is None:
        raise RuntimeError("the compiled forward needs numba (pip install numba)")
    B = x.shape[0]
    J, L = J_dirs.shape[0], dirs.shape[0]
    out = (np.empty((B, J, 3)), np.empty((B, J, 3, 3)), np.empty((B, J, 3)), np.empty((B, J, 3, 3)), np.empty((B, J, 3, 4)),
           np.empty((B, 3, L)), np.empty((B, 3, 4, L)), np.empty((B, L, 3)), np.empty((B, J, 3)))
    has_rot = rot is not None
    rot_in = np.ascontiguousarray(rot, dtype=np.float64) if has_rot else out[1]
    lay = layout
    _pose_compiled(np.ascontiguousarray(x, dtype=np.float64), rot_in, has_rot, J_template, J_dirs, v_template, dirs,
                   lay.parent, lay.infl_ptr, lay.infl_joint, lay.infl_w, *out)
    return out


@dataclasses.dataclass(frozen=True)
class SkinLayout:
    """A whole body's buffers for :func:`skin` (V vertices, K coefficients), in the model's dtype:
    v_template 3xV and dirs Kx3V (coordinate-major: the shape blend is one GEMM), and each vertex's
    influences (CSR: infl_ptr V+1, infl_joint, infl_w)."""

    v_template: np.ndarray
    dirs: np.ndarray
    infl_ptr: np.ndarray
    infl_joint: np.ndarray
    infl_w: np.ndarray


def skin_layout(v_template: np.ndarray, dirs: np.ndarray, weights: np.ndarray) -> SkinLayout:
    """The :class:`SkinLayout` of a model without pose correctives: v_template Vx3, dirs Vx3xK,
    weights VxJ."""
    return SkinLayout(np.ascontiguousarray(v_template.T), np.ascontiguousarray(dirs.transpose(2, 1, 0).reshape(dirs.shape[2], -1)),
                      *_influences(weights))


def skin(layout: SkinLayout, coeffs: np.ndarray, transl: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Posed vertices BxVx3 (the layout's dtype) of coefficients BxK, translations Bx3 and
    rest-to-posed transforms Bx55x3x4: the shape blend (one GEMM) and the skinning of
    ``BodyModel.forward_with_transforms`` without pose correctives, the skinning visiting each
    vertex's few influences only (the dense form multiplies every joint's transform by every vertex's weight)."""
    if _skin_compiled is None:
        raise RuntimeError("the compiled skinning needs numba (pip install numba)")
    dt = layout.v_template.dtype
    c = lambda a: np.ascontiguousarray(a, dtype=dt)  # noqa: E731
    B = coeffs.shape[0]
    vt = layout.v_template + (c(coeffs) @ layout.dirs).reshape(B, 3, -1)
    out = np.empty((B, vt.shape[2], 3), dt)
    _skin_compiled(vt, c(transl), c(rel), layout.infl_ptr, layout.infl_joint, layout.infl_w, out)
    return out


def rotations_from_cov(cov: np.ndarray) -> np.ndarray:
    """Kabsch rotations ...x3x3 (float64) of cross-covariances ...x3x3 ``sum w y x^T`` (target x
    source): the proper R maximising ``tr(R^T cov)``, by Horn's quaternion method (the eigenvector of
    the largest eigenvalue of a symmetric 4x4, by Jacobi sweeps: about a microsecond per matrix, where
    LAPACK's 3x3 SVD costs several). Where the optimum is not unique (rank-1 or zero covariances)
    it is one of the optimal rotations."""
    if _rotations_compiled is None:
        raise RuntimeError("the compiled rotations need numba (pip install numba)")
    flat = np.ascontiguousarray(cov, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty_like(flat)
    _rotations_compiled(flat, out)
    return out.reshape(cov.shape)
