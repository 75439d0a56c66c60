"""Per-model data the clothing needs, computed once and cached (keyed by the model's checksum).

* a refined body topology: faces of the body (not head, not hands) whose longest template
  edge exceeds :data:`REFINE_EDGE_M` are split 1-to-4 at edge midpoints, neighbours 1-to-2 or
  1-to-3 (red-green closure, no T-junctions), so that wrinkles of ~2 cm are resolved. The
  first ``V`` refined vertices are the body's own; every new vertex is an edge midpoint, so
  positions, blend shapes and skinning weights carry over by the linear map ``S`` (Nx V);
* body coordinates on the refined template (T-pose rest, Y up, +Z forward): heights, the
  distance along the arm, region flags (head, hands, feet, interior) and named height levels
  taken from the joints (so the same rules work for the open model and a real SMPL-X file);
* a row-normalised adjacency for smoothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from omnifit_data.body.skeleton import JOINT_NAMES

__all__ = ["REFINE_EDGE_M", "BodyMap", "body_map", "refine_topology"]

REFINE_EDGE_M = 0.014
J = {name: i for i, name in enumerate(JOINT_NAMES)}
_HEAD = [J["head"], J["jaw"], J["left_eye_smplhf"], J["right_eye_smplhf"]]
_HANDS = [J["left_wrist"], J["right_wrist"]] + list(range(25, 55))
_FEET = [J["left_ankle"], J["right_ankle"], J["left_foot"], J["right_foot"]]


@dataclasses.dataclass
class BodyMap:
    """Refined topology and body coordinates of one model (see the module docstring).

    Attributes:
        V: number of body vertices; N: refined vertices (first V are the body's).
        S: NxV sparse float64 map body -> refined vertices (rows: one-hot or two halves).
        faces: Fx3 int64 refined triangles (outward).
        weights: Nx55 sparse (CSR) float64 skinning weights of the refined vertices.
        adjacency: VxV sparse row-normalised adjacency of the body vertices.
        refined_adjacency: NxN sparse row-normalised adjacency (with self) of the refined vertices.
        x, y, z: N template coordinates (metres); ax = |x|.
        head, hands, feet, interior: N bools (dominant-joint regions; interior = mouth/eye cavities).
        levels: named template heights (metres): ankle, knee, crotch, hip, waist, spine2, armpit,
            shoulder, neck, head, top, floor.
        x_shoulder, x_wrist: lateral positions of the shoulder and wrist joints.
        z_neck: forward position of the neck axis; head_front_z / head_back_z: head extent.
        joints: 55x3 template joints.
    """

    V: int
    N: int
    S: sp.csr_matrix
    faces: np.ndarray
    weights: sp.csr_matrix
    adjacency: sp.csr_matrix
    refined_adjacency: sp.csr_matrix
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    ax: np.ndarray
    head: np.ndarray
    hands: np.ndarray
    feet: np.ndarray
    interior: np.ndarray
    levels: dict
    x_shoulder: float
    x_wrist: float
    z_neck: float
    head_front_z: float
    head_back_z: float
    joints: np.ndarray


def _adjacency(n: int, faces: np.ndarray, self_loops: bool) -> sp.csr_matrix:
    """Row-normalised vertex adjacency (optionally with self loops)."""
    r = faces[:, [0, 1, 2, 1, 2, 0]].reshape(-1)
    c = faces[:, [1, 2, 0, 0, 1, 2]].reshape(-1)
    if self_loops:
        r = np.concatenate([r, np.arange(n)])
        c = np.concatenate([c, np.arange(n)])
    A = sp.csr_matrix((np.ones(r.size), (r, c)), shape=(n, n))
    A.data[:] = 1.0
    deg = np.asarray(A.sum(1)).reshape(-1)
    return (sp.diags(1.0 / np.maximum(deg, 1)) @ A).tocsr()


def refine_topology(num_vertices: int, faces: np.ndarray, split_face: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Red-green midpoint refinement.

    Args:
        num_vertices: V.
        faces: Fx3 triangles.
        split_face: F bools, the faces to split 1-to-4 (their neighbours are split 1-to-2 / 1-to-3).
    Returns:
        S: NxV sparse map (first V rows identity, then one row 0.5/0.5 per split edge);
        new_faces: Fx3 int64 refined triangles with the orientation of their parents.
    """
    faces = np.asarray(faces, dtype=np.int64)
    F = len(faces)
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # F x 3 x 2
    key = np.sort(e, axis=2).reshape(-1, 2)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(F, 3)
    split_edge = np.zeros(len(uniq), dtype=bool)
    split_edge[inv[split_face].reshape(-1)] = True
    mid = np.full(len(uniq), -1, dtype=np.int64)
    mid[split_edge] = num_vertices + np.arange(int(split_edge.sum()))
    fs = split_edge[inv]  # F x 3 (edge ab, bc, ca)
    m = mid[inv]
    count = fs.sum(1)
    out = [faces[count == 0]]
    for r in range(3):  # rotate so the pattern is canonical
        a, b, c = faces[:, r], faces[:, (r + 1) % 3], faces[:, (r + 2) % 3]
        mab, mbc, mca = m[:, r], m[:, (r + 1) % 3], m[:, (r + 2) % 3]
        sab, sbc, sca = fs[:, r], fs[:, (r + 1) % 3], fs[:, (r + 2) % 3]
        one = (count == 1) & sab
        out += [np.stack([a, mab, c], 1)[one], np.stack([mab, b, c], 1)[one]]
        two = (count == 2) & sab & sbc & ~sca
        out += [np.stack([mab, b, mbc], 1)[two], np.stack([a, mab, mbc], 1)[two], np.stack([a, mbc, c], 1)[two]]
    three = count == 3
    a, b, c = faces[three, 0], faces[three, 1], faces[three, 2]
    mab, mbc, mca = m[three, 0], m[three, 1], m[three, 2]
    out += [np.stack([a, mab, mca], 1), np.stack([b, mbc, mab], 1), np.stack([c, mca, mbc], 1), np.stack([mab, mbc, mca], 1)]
    new_faces = np.concatenate(out, axis=0)
    ends = uniq[split_edge]
    n_new = len(ends)
    rows = np.concatenate([np.arange(num_vertices), np.repeat(num_vertices + np.arange(n_new), 2)])
    cols = np.concatenate([np.arange(num_vertices), ends.reshape(-1)])
    vals = np.concatenate([np.ones(num_vertices), np.full(2 * n_new, 0.5)])
    S = sp.csr_matrix((vals, (rows, cols)), shape=(num_vertices + n_new, num_vertices))
    return S, new_faces


def _build(body_model) -> BodyMap:
    vt = body_model.v_template.detach().cpu().numpy().astype(np.float64)
    faces = np.asarray(body_model.faces, dtype=np.int64)
    W = body_model.weights.detach().cpu().numpy().astype(np.float64)
    Jt = body_model.J_template.detach().cpu().numpy().astype(np.float64)
    V = len(vt)
    dom = W.argmax(1)
    head_v, hands_v, feet_v = np.isin(dom, _HEAD), np.isin(dom, _HANDS), np.isin(dom, _FEET)
    interior_v = np.asarray(body_model.extra.get("omnifit_interior", np.zeros(V, bool)), bool).reshape(-1)
    if interior_v.shape != (V,):
        interior_v = np.zeros(V, bool)
    tri = vt[faces]
    longest = np.max(np.stack([np.linalg.norm(tri[:, k] - tri[:, (k + 1) % 3], axis=1) for k in range(3)], 1), 1)
    body_face = ~(head_v | hands_v)[faces].any(1)
    S, new_faces = refine_topology(V, faces, body_face & (longest > REFINE_EDGE_M))
    N = S.shape[0]
    X = S @ vt
    Ws = np.asarray(S @ W)
    head = (S @ head_v.astype(float)) > 0.99
    hands = (S @ hands_v.astype(float)) > 0.99
    feet = (S @ feet_v.astype(float)) > 0.49
    interior = (S @ interior_v.astype(float)) > 0.99
    A = _adjacency(V, faces, self_loops=False)
    Ar = _adjacency(N, new_faces, self_loops=True)
    Ws[np.abs(Ws) < 1e-6] = 0.0

    def jy(name: str) -> float:
        return float(Jt[J[name], 1])

    hip, knee, ankle = jy("left_hip"), jy("left_knee"), jy("left_ankle")
    thigh = hip - knee
    levels = {
        "floor": float(vt[:, 1].min()),
        "ankle": ankle,
        "knee": knee,
        "crotch": hip - 0.4 * thigh,
        "hip": hip,
        "pelvis": jy("pelvis"),
        "waist": jy("spine1") + 0.6 * (jy("spine2") - jy("spine1")),
        "spine2": jy("spine2"),
        "armpit": jy("left_shoulder") - 0.2 * (jy("left_shoulder") - jy("spine2")) - 0.04,
        "shoulder": jy("left_shoulder"),
        "neck": jy("neck"),
        "head": jy("head"),
        "top": float(vt[:, 1].max()),
        "thigh": thigh,
        "shin": knee - ankle,
    }
    hz = vt[head_v, 2] if head_v.any() else vt[:, 2]

    return BodyMap(
        V=V, N=N, S=S.tocsr(), faces=new_faces, weights=sp.csr_matrix(Ws),
        adjacency=A, refined_adjacency=Ar,
        x=X[:, 0], y=X[:, 1], z=X[:, 2], ax=np.abs(X[:, 0]), head=head, hands=hands, feet=feet, interior=interior,
        levels=levels, x_shoulder=float(abs(Jt[J["left_shoulder"], 0])), x_wrist=float(abs(Jt[J["left_wrist"], 0])),
        z_neck=float(Jt[J["neck"], 2]), head_front_z=float(hz.max()), head_back_z=float(hz.min()), joints=Jt,
    )


_CACHE: dict[str, BodyMap] = {}


def body_map(body_model) -> BodyMap:
    """The cached :class:`BodyMap` of a body model (keyed by its checksum)."""
    bm = _CACHE.get(body_model.checksum)
    if bm is None:
        if len(_CACHE) > 4:
            _CACHE.clear()
        bm = _CACHE[body_model.checksum] = _build(body_model)
    return bm
