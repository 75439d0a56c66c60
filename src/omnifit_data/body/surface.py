"""Points on a body model's surface: :class:`SurfacePoints`, and the closest point on a triangle mesh.

A landmark is either a vertex id or a point inside a triangle (three corner vertex ids and barycentric
weights). :class:`SurfacePoints` holds both: a vertex id ``i`` is the triangle-free special case
``corners = (i, i, i)``, ``bary = (1, 0, 0)``. Everything that reads a model's per-vertex buffers at
landmarks (the fitter's subset forward, the refinement, the residuals) goes through :meth:`SurfacePoints.gather`
(interpolated rows of a per-vertex array) or :meth:`SurfacePoints.points` (the points on posed vertices).

:func:`closest_points` projects query points onto a mesh exactly (point-triangle distance), with a KD-tree
over the mesh's vertices to choose candidate triangles: pure numpy and scipy, no spatial index package.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["SurfacePoints", "closest_points", "points_at", "vertex_faces"]


@dataclasses.dataclass(frozen=True)
class SurfacePoints:
    """M points on a mesh's surface.

    Attributes:
        corners: Mx3 int64 vertex ids of each point's triangle (``(i, i, i)`` for a vertex id ``i``).
        bary: Mx3 float64 barycentric weights (non-negative, rows sum to 1).
        face: M int64 triangle index into the mesh's faces, -1 where a point is a vertex id.
    """

    corners: np.ndarray
    bary: np.ndarray
    face: np.ndarray

    def __post_init__(self) -> None:
        c = np.ascontiguousarray(self.corners, dtype=np.int64)
        b = np.ascontiguousarray(self.bary, dtype=np.float64)
        f = np.ascontiguousarray(self.face, dtype=np.int64).reshape(-1)
        if c.ndim != 2 or c.shape[1] != 3 or b.shape != c.shape or f.shape != (c.shape[0],):
            raise ValueError(f"SurfacePoints: corners [M,3], bary [M,3] and face [M] must agree, got "
                             f"{list(c.shape)}, {list(b.shape)}, {list(f.shape)}")
        if not np.isfinite(b).all() or (b < -1e-9).any() or not np.allclose(b.sum(1), 1.0, atol=1e-6):
            raise ValueError("SurfacePoints: bary must be finite, non-negative and sum to 1 per point")
        object.__setattr__(self, "corners", c)
        object.__setattr__(self, "bary", b)
        object.__setattr__(self, "face", f)

    @classmethod
    def from_vertex_ids(cls, ids) -> SurfacePoints:
        """The points at vertex ids ``ids`` [M]."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        bary = np.zeros((ids.size, 3))
        bary[:, 0] = 1.0
        return cls(np.repeat(ids[:, None], 3, axis=1), bary, np.full(ids.size, -1, np.int64))

    @classmethod
    def from_faces(cls, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> SurfacePoints:
        """Points in triangles ``face`` [M] of the mesh ``faces`` [F,3] with weights ``bary`` [M,3]."""
        face = np.asarray(face, dtype=np.int64).reshape(-1)
        return cls(np.asarray(faces, dtype=np.int64)[face], bary, face)

    def __len__(self) -> int:
        return int(self.corners.shape[0])

    @property
    def vertex_ids(self) -> np.ndarray | None:
        """M vertex ids when every point is a vertex (weight 1 on its first corner), else None."""
        if np.all(self.bary[:, 0] == 1.0):
            return self.corners[:, 0].copy()
        return None

    def max_index(self) -> int:
        return int(self.corners.max()) if len(self) else -1

    def subset(self, idx) -> SurfacePoints:
        """The points ``idx`` (an index array or a boolean mask)."""
        return SurfacePoints(self.corners[idx], self.bary[idx], self.face[idx])

    def key(self) -> bytes:
        """Bytes that identify the set (cache keys)."""
        return self.corners.tobytes() + self.bary.tobytes()

    def gather(self, a, axis: int = 0):
        """Rows of a per-vertex array interpolated at the points: ``a`` [..., V, ...] along ``axis`` ->
        [..., M, ...]. numpy arrays and torch tensors alike (the result has ``a``'s kind and dtype)."""
        ids = self.vertex_ids
        axis = axis % _ndim(a)
        if _is_tensor(a):
            import torch

            if ids is not None:
                return a.index_select(axis, torch.as_tensor(ids, device=a.device))
            rows = a.index_select(axis, torch.as_tensor(self.corners.reshape(-1), device=a.device))
            shape = list(a.shape)
            shape[axis : axis + 1] = [len(self), 3]
            rows = rows.reshape(shape)
            w = torch.as_tensor(self.bary, dtype=a.dtype, device=a.device).reshape(len(self), 3, *([1] * (a.ndim - axis - 1)))
            return (rows * w).sum(axis + 1)
        a = np.asarray(a)
        if ids is not None:
            return np.take(a, ids, axis=axis)
        rows = np.take(a, self.corners, axis=axis)  # [..., M, 3, ...]
        w = self.bary.reshape(len(self), 3, *([1] * (a.ndim - axis - 1))).astype(np.result_type(a.dtype, np.float32))
        return (rows * w).sum(axis + 1)

    def points(self, vertices):
        """[..., M, 3] points on posed vertices [..., V, 3] (numpy or torch): the exact barycentric positions."""
        return self.gather(vertices, axis=-2 if _ndim(vertices) >= 2 else 0)

    def to_json(self) -> dict:
        return {"corners": self.corners.tolist(), "bary": self.bary.tolist(), "face": self.face.tolist()}


def _is_tensor(a) -> bool:
    return type(a).__module__.startswith("torch")


def _ndim(a) -> int:
    return a.ndim if hasattr(a, "ndim") else np.asarray(a).ndim


def vertex_faces(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of vertices to the faces that use them: (ptr [V+1], face ids [3F])."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1)
    order = np.argsort(f, kind="stable")
    ptr = np.zeros(num_vertices + 1, np.int64)
    np.add.at(ptr, f + 1, 1)
    return np.cumsum(ptr), order // 3


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric weights [...,3] of the closest points of triangles (a, b, c) [...,3] to points p [...,3]
    (Ericson, Real-Time Collision Detection, 5.1.5), vectorised over every leading axis."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    shape = p.shape[:-1]
    out = np.empty((*shape, 3))
    done = np.zeros(shape, bool)

    def put(mask, u, v, w):
        m = mask & ~done
        out[m] = np.stack([u[m] if np.ndim(u) else np.full(m.sum(), u), v[m] if np.ndim(v) else np.full(m.sum(), v),
                           w[m] if np.ndim(w) else np.full(m.sum(), w)], -1)
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), 1.0, 0.0, 0.0)  # vertex a
        put((d3 >= 0) & (d4 <= d3), 0.0, 1.0, 0.0)  # vertex b
        put((d6 >= 0) & (d5 <= d6), 0.0, 0.0, 1.0)  # vertex c
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1.0 - t, t, np.zeros(shape))  # edge ab
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1.0 - t, np.zeros(shape), t)  # edge ac
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.zeros(shape), 1.0 - t, t)  # edge bc
        den = va + vb + vc
        v, w = vb / den, vc / den
        put(np.ones(shape, bool), 1.0 - v - w, v, w)  # inside
    out[~np.isfinite(out).all(-1)] = (1.0, 0.0, 0.0)  # degenerate triangles: their first corner
    return out


def closest_points(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 12,
                   tree=None, adjacency=None, chunk: int = 2048) -> tuple[SurfacePoints, np.ndarray]:
    """The closest point on the mesh (``vertices`` [V,3], ``faces`` [F,3]) to each of ``points`` [N,3].

    Candidates are the triangles around the ``k`` nearest vertices (a KD-tree over ``vertices``); among them the
    exact point-triangle distance decides. The nearest triangle of a query always touches one of its nearest
    vertices unless the mesh's triangles are much larger than their spacing (body meshes: exact in practice).
    ``tree`` (a ``scipy.spatial.cKDTree`` of ``vertices``) and ``adjacency`` (:func:`vertex_faces`) may be passed
    in when the same mesh is queried repeatedly.

    Returns:
        (SurfacePoints of the N closest points, their distances [N] in the input's units).
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    tree = tree if tree is not None else cKDTree(V)
    ptr, fids = adjacency if adjacency is not None else vertex_faces(F, len(V))
    k = min(k, len(V))
    face = np.empty(len(p), np.int64)
    bary = np.empty((len(p), 3))
    dist = np.empty(len(p))
    for s in range(0, len(p), chunk):  # bounded working set: [chunk, k * faces per vertex, 3, 3]
        face[s : s + chunk], bary[s : s + chunk], dist[s : s + chunk] = _closest_chunk(p[s : s + chunk], V, F, tree, ptr, fids, k)
    return SurfacePoints.from_faces(F, face, bary), dist


def _closest_chunk(p, V, F, tree, ptr, fids, k):
    _, nn = tree.query(p, k=k)
    nn = nn.reshape(len(p), k)
    counts = ptr[nn + 1] - ptr[nn]  # faces around each neighbour
    width = max(int(counts.max()) if counts.size else 0, 1)
    # candidate faces [N, k * width] (padding repeats a real candidate)
    idx = ptr[nn][..., None] + np.minimum(np.arange(width), np.maximum(counts[..., None] - 1, 0))
    cand = fids[idx].reshape(len(p), -1)
    tri = V[F[cand]]  # [N, C, 3, 3]
    q = np.broadcast_to(p[:, None, :], tri.shape[:2] + (3,))
    bc = _closest_on_triangles(q, tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
    d2 = (((bc[..., None] * tri).sum(-2) - q) ** 2).sum(-1)
    best = d2.argmin(1)
    rows = np.arange(len(p))
    bary = np.clip(bc[rows, best], 0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    return cand[rows, best], bary, np.sqrt(d2[rows, best])


def points_at(vertices, landmarks):
    """[B,M,3] landmark positions on posed vertices [B,V,3] (a tensor): ``landmarks`` are M vertex ids (a tensor or
    array) or :class:`SurfacePoints`."""
    if isinstance(landmarks, SurfacePoints):
        return landmarks.points(vertices)
    import torch

    return vertices.index_select(1, torch.as_tensor(landmarks, dtype=torch.long, device=vertices.device).reshape(-1))
