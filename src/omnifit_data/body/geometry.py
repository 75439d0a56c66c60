"""Small mesh-geometry functions of the body package (arrays in, arrays out), reused by synthesis and fitting."""

from __future__ import annotations

import numpy as np

__all__ = ["face_cross", "vertex_normals"]


def face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Fx3 float64 cross products of each face's edges: direction = normal, length = 2 x area."""
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, weighted_face_normals: np.ndarray | None = None) -> np.ndarray:
    """Vx3 float64 area-weighted unit vertex normals (zero where a vertex has no area).

    Args:
        vertices: Vx3; faces: Fx3 (counter-clockwise seen from outside).
        weighted_face_normals: optional Fx3 precomputed face normals times (any constant multiple
            of) their areas, e.g. :func:`face_cross`; computed when None.
    """
    faces = np.asarray(faces)
    wn = face_cross(vertices, faces) if weighted_face_normals is None else weighted_face_normals
    idx = faces.reshape(-1)
    rep = np.repeat(wn, 3, axis=0)
    vn = np.stack([np.bincount(idx, weights=rep[:, c], minlength=len(vertices)) for c in range(3)], axis=1)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, n, out=np.zeros_like(vn), where=n > 0)
