"""The scan cleaning of :func:`omnifit_data.scanprep.clean_mesh`, vectorised: MeshLab's filters, same results.

:func:`omnifit_data.scanprep.clean_mesh` runs five MeshLab (VCG) filters. Through pymeshlab they take about
12 CPU-seconds on a 1M-vertex / 2M-face scan (the vertex merge, the two topological counts and the
component removal the largest steps; ``add_mesh`` alone copies for a second or two), so this module
does the same steps in numpy / scipy (about 3 CPU-seconds there), following the VCG code
(``vcg/complex/algorithms/clean.h``) and pymeshlab's parameter handling
step by step so that the output is the same, vertex for vertex and face for face:

1. :func:`merge_close_vertices` (``meshing_merge_close_vertices``; VCG ``ClusterVertex`` then
   ``RemoveDuplicateVertex``): the threshold is a float32 (pymeshlab's ``PureValue``); vertices are
   visited in index order and each not yet visited one takes every unvisited vertex closer than the
   threshold (``|p - q| < r``, in double) onto its position; vertices at one position become the
   lowest-index one, and faces left with a repeated vertex are deleted.
2. :func:`duplicate_faces` (``meshing_remove_duplicate_faces``): faces on the same three vertices. Which
   copy VCG keeps depends on ``std::sort``'s order of equal elements, so when there are duplicates this
   one step runs through pymeshlab itself (:func:`remove_duplicate_faces_meshlab`).
3. :func:`null_faces` (``meshing_remove_null_faces``): ``|(p1 - p0) x (p2 - p0)| <= 0``.
4. unreferenced vertices (``meshing_remove_unreferenced_vertices``).
5. :func:`face_components` and the debris removal (``meshing_remove_connected_component_by_diameter``):
   components of faces joined through shared edges (VCG's face-face adjacency, non-manifold edges
   included); a component whose corners' bounding-box diagonal is below ``debris`` x the mesh's goes.
   The mesh diagonal is MeshLab's stored box: the loaded vertices' box, refreshed only when step 4
   removed vertices; the threshold is computed in float32 as pymeshlab does (``PercentageValue``).

Every step keeps the survivors in their order. :func:`clean_mesh_meshlab` is the pymeshlab chain
itself, kept as the reference that the tests compare with.
"""

from __future__ import annotations

import numpy as np

__all__ = ["merge_close_vertices", "duplicate_faces", "null_faces", "face_components", "box_diagonal",
           "debris_threshold", "remove_duplicate_faces_meshlab", "clean_mesh_fast", "clean_mesh_meshlab"]


def _compact(vertices: np.ndarray, faces: np.ndarray, keep_vertex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop the vertices not in ``keep_vertex`` (V bools), renumbering the faces; order kept."""
    new_index = np.cumsum(keep_vertex, dtype=np.int64) - 1
    return vertices[keep_vertex], new_index[faces]


def merge_close_vertices(vertices: np.ndarray, faces: np.ndarray,
                         threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """VCG ``MergeCloseVertex`` (module doc, step 1): ``(vertices [V',3] float64, faces [F',3] int64)``."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if len(v) == 0:
        return v, f
    r = float(np.float32(threshold))  # pymeshlab's PureValue holds a float
    pairs = np.zeros((0, 2), np.int64)
    if len(v) > 1:
        # r == 0 (a threshold below float32's range): only RemoveDuplicateVertex's exact duplicates
        pairs = cKDTree(v, balanced_tree=False, compact_nodes=False).query_pairs(r * (1.0 + 1e-9), output_type="ndarray")
    if len(pairs):
        d = v[pairs[:, 0]] - v[pairs[:, 1]]
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])  # VCG Point3::Norm
        pairs = pairs[(dist < r) if r > 0 else (dist == 0)]
    keep = None
    if len(pairs):
        head = _greedy_heads(len(v), pairs)
        keep = head == np.arange(len(v))
        f = head[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 0] != f[:, 2]) & (f[:, 1] != f[:, 2])]  # RemoveDegenerateFace
    return (v, f) if keep is None else _compact(v, f, keep)


def _greedy_heads(n: int, pairs: np.ndarray) -> np.ndarray:
    """For every vertex, the vertex it merges into under ``ClusterVertex``'s index-order greedy pass.

    Visiting the vertices in index order, an unvisited vertex becomes a *head* and takes every
    unvisited neighbour. So a vertex is a head exactly when none of its lower-index neighbours is one
    (the lexicographically first maximal independent set), and a taken vertex belongs to its
    lowest-index head neighbour. Decided in vectorised rounds (each round settles every vertex whose
    lower neighbours are all settled), then in index order for whatever long chains remain.
    """
    lo = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    hi = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    state = np.zeros(n, np.int8)  # 0 undecided, 1 head, 2 taken
    has_lower = np.zeros(n, bool)
    has_lower[hi] = True
    state[~has_lower] = 1
    for _ in range(64):
        undecided = state == 0
        if not undecided.any():
            break
        head_below = np.zeros(n, bool)
        head_below[hi[state[lo] == 1]] = True
        open_below = np.bincount(hi, weights=(state[lo] == 0), minlength=n) > 0
        state[undecided & head_below] = 2
        state[undecided & ~head_below & ~open_below] = 1
    if (state == 0).any():  # long chains: finish in index order
        order = np.argsort(hi, kind="stable")
        hs, ls = hi[order], lo[order]
        starts = np.searchsorted(hs, np.arange(n + 1))
        for j in np.flatnonzero(state == 0):
            below = ls[starts[j]:starts[j + 1]]
            state[j] = 2 if (state[below] == 1).any() else 1
    head = np.arange(n, dtype=np.int64)
    taken = state[hi] == 2
    cand = state[lo] == 1
    sel = taken & cand
    # a taken vertex's head is its lowest head neighbour (head[] starts at the vertex itself, above any)
    np.minimum.at(head, hi[sel], lo[sel])
    return head


def _sorted_face_order(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(order, same)``: faces ordered by their sorted vertex triple, and where a face repeats the previous one."""
    key = np.sort(faces, axis=1)
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
    k = key[order]
    return order, (k[1:] == k[:-1]).all(1)


def duplicate_faces(faces: np.ndarray) -> int:
    """How many faces repeat another face's three vertices (in any order)."""
    if len(faces) < 2:
        return 0
    return int(_sorted_face_order(faces)[1].sum())


def null_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """F bools: faces of zero double area, ``|(p1 - p0) x (p2 - p0)| <= 0`` as VCG computes it."""
    p0, p1, p2 = (vertices[faces[:, k]] for k in range(3))
    a, b = p1 - p0, p2 - p0
    cx = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cy = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cz = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return np.sqrt(cx * cx + cy * cy + cz * cz) <= 0.0


def face_components(faces: np.ndarray, num_vertices: int) -> tuple[int, np.ndarray]:
    """``(count, F labels)``: components of faces that share an edge (VCG face-face adjacency)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nf = len(faces)
    if nf == 0:
        return 0, np.zeros(0, np.int64)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key = e[:, 0].astype(np.int64) * int(num_vertices) + e[:, 1]
    owner = np.tile(np.arange(nf, dtype=np.int64), 3)
    order = np.argsort(key, kind="stable")
    ks, os_ = key[order], owner[order]
    same = ks[1:] == ks[:-1]  # consecutive face-edges on the same edge: link their faces
    a, b = os_[:-1][same], os_[1:][same]
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(nf, nf)).tocsr()
    count, labels = connected_components(g, directed=False)
    return int(count), labels.astype(np.int64)


def box_diagonal(points: np.ndarray) -> float:
    """VCG ``Box3::Diag()`` of points: ``|min - max|``."""
    d = points.min(0) - points.max(0)
    return float(np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))


def debris_threshold(diagonal: float, debris: float) -> float:
    """pymeshlab's absolute value of ``PercentageValue(100 * debris)`` on a box of ``diagonal``, float32."""
    f32 = np.float32
    return float(f32(f32(diagonal) - f32(0.0)) * (f32(100.0 * debris) / f32(100)))


def remove_duplicate_faces_meshlab(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The faces that pymeshlab's ``meshing_remove_duplicate_faces`` keeps (its choice of copy), in order."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, np.float64), face_matrix=np.asarray(faces, np.int32)))
    ms.meshing_remove_duplicate_faces()
    out = np.asarray(ms.current_mesh().face_matrix(), np.int64)
    if ms.current_mesh().vertex_number() != len(vertices):  # the filter never touches vertices
        raise RuntimeError("pymeshlab changed the vertices while removing duplicate faces")
    return out


def clean_mesh_fast(vertices: np.ndarray, faces: np.ndarray, merge_distance: float = 1e-5,
                    debris: float = 0.05) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """:func:`clean_mesh_meshlab`'s result and report, computed as the module doc says."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    rep: dict[str, int] = {"vertices_in": int(len(v)), "faces_in": int(len(f))}
    diag_loaded = box_diagonal(v) if len(v) else 0.0
    if merge_distance > 0:
        v, f = merge_close_vertices(v, f, merge_distance)
    rep["merged_vertices"] = rep["vertices_in"] - len(v)
    f1 = len(f)
    if duplicate_faces(f):
        f = remove_duplicate_faces_meshlab(v, f)
    rep["duplicate_faces"] = f1 - len(f)
    f2 = len(f)
    if len(f):
        f = f[~null_faces(v, f)]
    rep["null_faces"] = f2 - len(f)
    used = np.zeros(len(v), bool)
    used[f.reshape(-1)] = True
    v3 = len(v)
    if not used.all():
        v, f = _compact(v, f, used)
    rep["unreferenced_vertices"] = v3 - len(v)
    diag = (box_diagonal(v) if len(v) else 0.0) if rep["unreferenced_vertices"] else diag_loaded
    f4 = len(f)
    before, labels = face_components(f, len(v))
    after = before
    if debris > 0 and f4 > 0:
        thr = debris_threshold(diag, debris)
        p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        order = np.argsort(labels, kind="stable")
        starts = np.flatnonzero(np.r_[True, np.diff(labels[order]) != 0])
        lo = np.minimum.reduceat(np.minimum(np.minimum(p0, p1), p2)[order], starts, axis=0)
        hi = np.maximum.reduceat(np.maximum(np.maximum(p0, p1), p2)[order], starts, axis=0)
        d = lo - hi  # component k's box: labels run 0..before-1, each present
        small = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]) < thr
        if small.any():
            f = f[~small[labels]]
            used = np.zeros(len(v), bool)
            used[f.reshape(-1)] = True
            v, f = _compact(v, f, used)
            after = face_components(f, len(v))[0] if len(f) else 0
    rep.update(debris_components=before - after, debris_faces=f4 - len(f), vertices_out=int(len(v)),
               faces_out=int(len(f)), components_out=int(after))
    return v, f, rep


def clean_mesh_meshlab(vertices: np.ndarray, faces: np.ndarray, merge_distance: float = 1e-5,
                       debris: float = 0.05) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The cleaning run through pymeshlab, filter by filter (the reference of :func:`clean_mesh_fast`)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, np.float64), face_matrix=np.asarray(faces, np.int32)))
    rep: dict[str, int] = {"vertices_in": int(len(vertices)), "faces_in": int(len(faces))}

    def counts() -> tuple[int, int]:
        m = ms.current_mesh()
        return m.vertex_number(), m.face_number()

    def components() -> int:
        if ms.current_mesh().face_number() == 0:
            return 0
        return int(ms.get_topological_measures()["connected_components_number"])

    v0, _ = counts()
    if merge_distance > 0:
        ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(float(merge_distance)))
    v1, f1 = counts()
    rep["merged_vertices"] = v0 - v1
    ms.meshing_remove_duplicate_faces()
    v2, f2 = counts()
    rep["duplicate_faces"] = f1 - f2
    ms.meshing_remove_null_faces()
    v3, f3 = counts()
    rep["null_faces"] = f2 - f3
    ms.meshing_remove_unreferenced_vertices()
    v4, f4 = counts()
    rep["unreferenced_vertices"] = v3 - v4
    before = components()
    if debris > 0 and f4 > 0:
        ms.meshing_remove_connected_component_by_diameter(mincomponentdiag=pymeshlab.PercentageValue(100.0 * debris),
                                                          removeunref=True)
    v5, f5 = counts()
    after = components()
    rep.update(debris_components=before - after, debris_faces=f4 - f5, vertices_out=v5, faces_out=f5, components_out=after)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64), rep
