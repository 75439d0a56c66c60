"""The cloud term of the refinement: matches of cloud points on the posed body, and their point-to-plane rows.

Numba kernels with numpy fallbacks, for models without pose correctives (see below for the others).

**Matching.** The cloud refinement (:mod:`omnifit_model.fitting.refine`) needs, at every iteration, each
cloud point's nearest vertex on the whole posed body (13,718 vertices on the open model), that vertex's
normal and the point's signed distance along it (positive outside). :func:`match` finds the exact nearest
vertex: per body, the vertices are sorted into a uniform grid of 3 cm cells (one counting sort), and each
point searches growing shells of cells around its own until no cell left can hold a closer vertex. A walk
on the mesh from the previous match would be cheaper but is not exact: where the body moves by a few
centimetres, a point beside the arm or between the legs has its nearest vertex on another limb, many edges
away (on two bodies moved by 2 cm and turned by 3 degrees, such a walk ended at the nearest vertex for
93 % of the points, the others up to 5 cm farther). A KD-tree rebuilt per body and iteration is exact too;
on 2,000 points of validation clouds it took 3.8 ms per body against 2.1 ms for the grid (this 2-core
machine, load about 2). It is the fallback without numba and the tests' reference.

Vertex normals are the area-weighted normals of each vertex's faces, computed at the matched vertices
only (:func:`omnifit_data.body.geometry.vertex_normals` is the full-mesh reference; tests check they agree).

**Point-to-plane rows.** A point ``p`` matched to vertex ``i`` with normal ``n`` has the residual
``n . (v_i(x) - p)``; :func:`plane_rows` gives its derivative (one row, not three) with respect to the
refinement's free parameters, in the world-frame pose increments of
:meth:`~omnifit_model.fitting.jacobian.SubsetKinematics.normal_equations_slots` (derivation in
:mod:`omnifit_model.fitting.jacobian`), ``n`` held fixed:

    [ n^T (translation) | (u_ik x n)^T for the joints k < joints | n^T (T_i dirs_i + sum_d w_id E_d) (betas) ]

with the lever arm ``u_ik = sum_{d in sub(k)} w_id x_id - W_ik P_k`` (``x_id`` vertex i moved by joint d,
``W_ik = sum_{d in sub(k)} w_id``), the blended rotation ``T_i = sum_d w_id R_d`` and ``E_d`` the sum of
``(R_par(k) - R_k) Jdirs_k`` along d's root path. The kernel visits each vertex's few influences and
their root paths; the numpy form (dense over the 55 joints) is its reference. Pose correctives are left
out of the rows (their share of a vertex's motion is small); the residuals themselves always come from
the model's full forward.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from omnifit_model.fitting import kernels

__all__ = ["GRID_CELL", "MeshGraph", "RowsLayout", "match", "mesh_graph", "nearest_vertices", "plane_rows", "rows_layout"]

#: the matching grid's cell (metres) and its most cells per body (a larger body gets larger cells)
GRID_CELL = 0.03
GRID_CELLS = 200_000


@dataclasses.dataclass(frozen=True)
class MeshGraph:
    """A triangle mesh's faces and each vertex's faces (V vertices, F faces), for the normals at matched vertices.

    Attributes:
        faces: Fx3 int64 (counter-clockwise seen from outside).
        vf_ptr, vf_idx: each vertex's faces (CSR: the faces of vertex v are ``vf_idx[vf_ptr[v]:vf_ptr[v + 1]]``).
    """

    faces: np.ndarray
    vf_ptr: np.ndarray
    vf_idx: np.ndarray


def mesh_graph(faces: np.ndarray, num_vertices: int) -> MeshGraph:
    """The :class:`MeshGraph` of ``faces`` [F,3] over ``num_vertices`` vertices."""
    f = np.ascontiguousarray(faces, dtype=np.int64)
    vf = np.stack([f.reshape(-1), np.repeat(np.arange(len(f)), 3)], 1)
    vf = vf[np.argsort(vf[:, 0], kind="stable")]
    vf_ptr = np.searchsorted(vf[:, 0], np.arange(num_vertices + 1)).astype(np.int64)
    return MeshGraph(f, vf_ptr, np.ascontiguousarray(vf[:, 1]))


def nearest_vertices(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[B,N] int64: each point's nearest vertex (``vertices`` [B,V,3], ``points`` [B,N,3]), by a KD-tree per body."""
    out = np.empty(points.shape[:2], np.int64)
    for b in range(len(points)):
        out[b] = cKDTree(vertices[b], balanced_tree=False, compact_nodes=False).query(points[b], workers=1)[1]
    return out


def match(graph: MeshGraph, vertices: np.ndarray, points: np.ndarray, reach: float = np.inf):
    """Each point's nearest vertex of posed ``vertices`` [B,V,3], that vertex's normal and the point's offset along it.

    ``points`` [B,N,3]. Returns (j [B,N] int64 the nearest vertices, n [B,N,3] their unit normals, r [B,N] the
    signed distances ``n . (p - v_j)`` (m, positive outside), d2 [B,N] the squared distances ``|p - v_j|^2`` (m^2)).
    Exact: the compiled grid search and the KD-tree of the fallback find the same vertex (up to exact ties). A point
    with no vertex within ``reach`` (metres) is left unmatched: j -1, n and r 0, d2 inf (the grid search of a point
    far from the body visits every cell up to its distance; the refinement's kernel ignores such points anyway).
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    p = np.ascontiguousarray(points, dtype=np.float64)
    B, N = p.shape[:2]
    j = np.empty((B, N), np.int64)
    n, r, d2 = np.empty((B, N, 3)), np.empty((B, N)), np.empty((B, N))
    if _match_compiled is not None:
        _match_compiled(V, p, graph.faces, graph.vf_ptr, graph.vf_idx, GRID_CELL, GRID_CELLS, float(reach), j, n, r, d2)
        return j, n, r, d2
    from omnifit_data.body.geometry import vertex_normals

    j = nearest_vertices(V, p)
    for b in range(B):
        nv = vertex_normals(V[b], graph.faces)[j[b]]
        d = p[b] - V[b][j[b]]
        n[b], r[b], d2[b] = nv, (d * nv).sum(1), (d * d).sum(1)
    far = d2 > reach * reach
    j[far], n[far], r[far], d2[far] = -1, 0.0, 0.0, np.inf
    return j, n, r, d2


def _match(V, p, faces, vf_ptr, vf_idx, cell_min, max_cells, reach, j, n, r, d2):
    """The kernel of :func:`match`: per body a uniform grid of its vertices (a counting sort into cells), then per
    point a search in growing shells of cells around its own until no unvisited cell can hold a closer vertex; then
    the matched vertex's normal and the point's offset (fills ``j``, ``n``, ``r``, ``d2``)."""
    B, N = j.shape
    nv = V.shape[1]
    cid = np.empty(nv, np.int64)
    order = np.empty(nv, np.int64)
    for b in range(B):
        lo0, lo1, lo2 = V[b, 0, 0], V[b, 0, 1], V[b, 0, 2]
        hi0, hi1, hi2 = lo0, lo1, lo2
        for v in range(nv):
            lo0, hi0 = min(lo0, V[b, v, 0]), max(hi0, V[b, v, 0])
            lo1, hi1 = min(lo1, V[b, v, 1]), max(hi1, V[b, v, 1])
            lo2, hi2 = min(lo2, V[b, v, 2]), max(hi2, V[b, v, 2])
        cell = max(cell_min, ((hi0 - lo0) * (hi1 - lo1) * (hi2 - lo2) / max_cells) ** (1.0 / 3.0))
        g0, g1, g2 = int((hi0 - lo0) / cell) + 1, int((hi1 - lo1) / cell) + 1, int((hi2 - lo2) / cell) + 1
        start = np.zeros(g0 * g1 * g2 + 1, np.int64)
        for v in range(nv):
            c = (int((V[b, v, 0] - lo0) / cell) * g1 + int((V[b, v, 1] - lo1) / cell)) * g2 + int((V[b, v, 2] - lo2) / cell)
            cid[v] = c
            start[c + 1] += 1
        for c in range(g0 * g1 * g2):
            start[c + 1] += start[c]
        fill = start[:-1].copy()
        for v in range(nv):
            order[fill[cid[v]]] = v
            fill[cid[v]] += 1
        for i in range(N):
            px, py, pz = p[b, i, 0], p[b, i, 1], p[b, i, 2]
            q0, q1, q2 = int(np.floor((px - lo0) / cell)), int(np.floor((py - lo1) / cell)), int(np.floor((pz - lo2) / cell))
            # the first shell that reaches the grid (its Chebyshev distance in cells)
            ring = max(0, -q0, q0 - g0 + 1, -q1, q1 - g1 + 1, -q2, q2 - g2 + 1)
            best = np.inf
            bi = -1
            while True:
                for a in range(max(q0 - ring, 0), min(q0 + ring, g0 - 1) + 1):
                    fa = a == q0 - ring or a == q0 + ring
                    for c1 in range(max(q1 - ring, 0), min(q1 + ring, g1 - 1) + 1):
                        f1 = fa or c1 == q1 - ring or c1 == q1 + ring
                        z0, z1 = max(q2 - ring, 0), min(q2 + ring, g2 - 1)
                        step = 1 if f1 else 2 * ring  # inside the shell's faces only its two z ends are new
                        c2 = z0 if f1 else q2 - ring
                        while c2 <= z1:
                            if c2 >= z0:
                                c = (a * g1 + c1) * g2 + c2
                                for k in range(start[c], start[c + 1]):
                                    v = order[k]
                                    ex, ey, ez = px - V[b, v, 0], py - V[b, v, 1], pz - V[b, v, 2]
                                    dq = ex * ex + ey * ey + ez * ez
                                    if dq < best or (dq == best and v < bi):
                                        best, bi = dq, v
                            c2 += step
                # every vertex not yet visited lies outside the block of cells q +- ring
                lb = min(px - (lo0 + (q0 - ring) * cell), lo0 + (q0 + ring + 1) * cell - px,
                         py - (lo1 + (q1 - ring) * cell), lo1 + (q1 + ring + 1) * cell - py,
                         pz - (lo2 + (q2 - ring) * cell), lo2 + (q2 + ring + 1) * cell - pz)
                covers = q0 - ring <= 0 and q0 + ring >= g0 - 1 and q1 - ring <= 0 and q1 + ring >= g1 - 1 \
                    and q2 - ring <= 0 and q2 + ring >= g2 - 1
                if (bi >= 0 and best <= lb * lb) or covers or lb > reach:
                    break
                ring += 1
            if bi < 0 or best > reach * reach:
                j[b, i], d2[b, i], r[b, i] = -1, np.inf, 0.0
                n[b, i, 0] = n[b, i, 1] = n[b, i, 2] = 0.0
                continue
            j[b, i] = bi
            d2[b, i] = best
            nx = ny = nz = 0.0
            for k in range(vf_ptr[bi], vf_ptr[bi + 1]):
                f = vf_idx[k]
                a0, c1_, c2_ = faces[f, 0], faces[f, 1], faces[f, 2]
                ux, uy, uz = V[b, c1_, 0] - V[b, a0, 0], V[b, c1_, 1] - V[b, a0, 1], V[b, c1_, 2] - V[b, a0, 2]
                wx, wy, wz = V[b, c2_, 0] - V[b, a0, 0], V[b, c2_, 1] - V[b, a0, 1], V[b, c2_, 2] - V[b, a0, 2]
                nx += uy * wz - uz * wy
                ny += uz * wx - ux * wz
                nz += ux * wy - uy * wx
            nn = np.sqrt(nx * nx + ny * ny + nz * nz)
            if nn > 0.0:
                nx, ny, nz = nx / nn, ny / nn, nz / nn
            n[b, i, 0], n[b, i, 1], n[b, i, 2] = nx, ny, nz
            r[b, i] = nx * (px - V[b, bi, 0]) + ny * (py - V[b, bi, 1]) + nz * (pz - V[b, bi, 2])


@dataclasses.dataclass(frozen=True)
class RowsLayout:
    """A body model's buffers for :func:`plane_rows` (float64, host).

    Attributes:
        parents: 55 parents (-1 at the root); ancestors: 55x55 bools, ``[d, k]`` when k is d or an ancestor of d.
        v_template: Vx3; dirs: Vx3xK shape directions (betas first); J_dirs: 55x3xK.
        weights: Vx55 skinning weights; infl_ptr, infl_joint, infl_w: their non-zero entries per vertex (CSR).
        num_betas: K's leading betas (the rest, the expression, stay fixed).
    """

    parents: np.ndarray
    ancestors: np.ndarray
    v_template: np.ndarray
    dirs: np.ndarray
    J_dirs: np.ndarray
    weights: np.ndarray
    infl_ptr: np.ndarray
    infl_joint: np.ndarray
    infl_w: np.ndarray
    num_betas: int


def rows_layout(model) -> RowsLayout:
    """The :class:`RowsLayout` of a :class:`~omnifit_data.body.model.BodyModel`."""
    f64 = lambda t: np.ascontiguousarray(t.detach().cpu().double().numpy())  # noqa: E731
    parents = np.asarray([-1] + model.parents.tolist()[1:], np.int64)
    J = parents.size
    anc = np.eye(J, dtype=bool)
    for d in range(1, J):
        anc[d] |= anc[parents[d]]
    w = f64(model.weights)
    nz = w > 0
    ptr = np.concatenate([[0], np.cumsum(nz.sum(1))]).astype(np.int64)
    rows, cols = np.nonzero(nz)
    return RowsLayout(parents, anc, f64(model.v_template), f64(model.dirs), f64(model.J_dirs), w, ptr,
                      cols.astype(np.int64), np.ascontiguousarray(w[rows, cols]), int(model.num_betas))


def plane_rows(layout: RowsLayout, vids: np.ndarray, normals: np.ndarray, coeffs: np.ndarray, R: np.ndarray,
               P: np.ndarray, rel: np.ndarray, joints: int = 22) -> np.ndarray:
    """[A, 3 + 3 joints + num_betas] point-to-plane rows (see the module doc) of one body's vertices ``vids`` [A]
    with unit normals ``normals`` [A,3]; ``coeffs`` [K] its shape and expression coefficients, ``R`` [55,3,3] world
    rotations, ``P`` [55,3] posed joints without the translation, ``rel`` [55,3,4] rest-to-posed transforms (float64);
    ``joints``: the pose joints with columns (the first ones: 22 are the root and the body)."""
    lay = layout
    E = _shape_paths(lay, R)  # 55x3xKb
    vids = np.ascontiguousarray(vids, dtype=np.int64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    c = np.ascontiguousarray(coeffs, dtype=np.float64)
    if _rows_compiled is not None:
        out = np.zeros((vids.size, 3 + 3 * joints + lay.num_betas))
        _rows_compiled(vids, nrm, c, lay.v_template, lay.dirs, lay.infl_ptr, lay.infl_joint, lay.infl_w, lay.parents,
                       np.ascontiguousarray(R), np.ascontiguousarray(P), np.ascontiguousarray(rel), E, joints, out)
        return out
    return _rows_numpy(lay, vids, nrm, c, R, P, rel, E, joints)


def _shape_paths(lay: RowsLayout, R: np.ndarray) -> np.ndarray:
    """55x3xKb: ``E_d``, the sum of ``(R_par(k) - R_k) Jdirs_k`` over k on d's root path (betas only)."""
    Rp = np.concatenate([np.eye(3)[None], R[lay.parents[1:]]])
    D = (Rp - R) @ lay.J_dirs[:, :, : lay.num_betas]
    return np.ascontiguousarray(np.einsum("dk,kab->dab", lay.ancestors.astype(np.float64), D))


def _rows_numpy(lay: RowsLayout, vids, nrm, c, R, P, rel, E, joints: int) -> np.ndarray:
    """The numpy reference of the rows kernel: dense over the 55 joints."""
    Kb = lay.num_betas
    t = lay.v_template[vids] + lay.dirs[vids] @ c  # Ax3 shaped rest vertices
    w = lay.weights[vids]  # Ax55
    x = np.einsum("dab,ib->ida", rel[:, :, :3], t) + rel[None, :, :, 3]  # Ax55x3: vertex moved by each joint
    sub = lay.ancestors.T.astype(np.float64)[:joints]  # [k, d]: d in the subtree of k
    u = np.einsum("kd,id,ida->ika", sub, w, x) - (w @ sub.T)[..., None] * P[None, :joints]
    pose = np.cross(u, nrm[:, None, :]).reshape(len(vids), -1)
    Js = np.einsum("id,dab,ibk->iak", w, R, lay.dirs[vids][:, :, :Kb]) + np.einsum("id,dak->iak", w, E)
    shape = np.einsum("ia,iak->ik", nrm, Js)
    return np.concatenate([nrm, pose, shape], 1)


def _rows(vids, nrm, c, v_template, dirs, infl_ptr, infl_joint, infl_w, parents, R, P, rel, E, joints, out):
    """The kernel of :func:`plane_rows` (fills ``out`` [A, 3 + 3 joints + Kb], zeroed)."""
    K = dirs.shape[2]
    Kb = E.shape[2]
    S0 = 3 + 3 * joints
    u = np.zeros((joints, 3))
    for a in range(vids.size):
        i = vids[a]
        nx, ny, nz = nrm[a, 0], nrm[a, 1], nrm[a, 2]
        t0, t1, t2 = v_template[i, 0], v_template[i, 1], v_template[i, 2]
        for k in range(K):
            t0 += dirs[i, 0, k] * c[k]
            t1 += dirs[i, 1, k] * c[k]
            t2 += dirs[i, 2, k] * c[k]
        out[a, 0], out[a, 1], out[a, 2] = nx, ny, nz
        u[:] = 0.0
        for q in range(infl_ptr[i], infl_ptr[i + 1]):
            d = infl_joint[q]
            w = infl_w[q]
            x0 = rel[d, 0, 0] * t0 + rel[d, 0, 1] * t1 + rel[d, 0, 2] * t2 + rel[d, 0, 3]
            x1 = rel[d, 1, 0] * t0 + rel[d, 1, 1] * t1 + rel[d, 1, 2] * t2 + rel[d, 1, 3]
            x2 = rel[d, 2, 0] * t0 + rel[d, 2, 1] * t1 + rel[d, 2, 2] * t2 + rel[d, 2, 3]
            k = d
            while k >= 0:  # every joint whose subtree holds d
                if k < joints:
                    u[k, 0] += w * (x0 - P[k, 0])
                    u[k, 1] += w * (x1 - P[k, 1])
                    u[k, 2] += w * (x2 - P[k, 2])
                k = parents[k]
            # shape: n^T (w R_d dirs_i + w E_d)
            m0 = w * (nx * R[d, 0, 0] + ny * R[d, 1, 0] + nz * R[d, 2, 0])
            m1 = w * (nx * R[d, 0, 1] + ny * R[d, 1, 1] + nz * R[d, 2, 1])
            m2 = w * (nx * R[d, 0, 2] + ny * R[d, 1, 2] + nz * R[d, 2, 2])
            for k in range(Kb):
                out[a, S0 + k] += (m0 * dirs[i, 0, k] + m1 * dirs[i, 1, k] + m2 * dirs[i, 2, k]
                                   + w * (nx * E[d, 0, k] + ny * E[d, 1, k] + nz * E[d, 2, k]))
        for k in range(joints):  # (u x n)
            out[a, 3 + 3 * k] = u[k, 1] * nz - u[k, 2] * ny
            out[a, 4 + 3 * k] = u[k, 2] * nx - u[k, 0] * nz
            out[a, 5 + 3 * k] = u[k, 0] * ny - u[k, 1] * nx


_match_compiled = kernels._jit(_match) if kernels.AVAILABLE else None  # no fastmath: exact distances
_rows_compiled = kernels._jit(_rows, fastmath=True) if kernels.AVAILABLE else None
