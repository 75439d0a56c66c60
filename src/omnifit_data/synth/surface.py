"""Area-uniform point sampling on triangle meshes, with normals and colours.

Pure numpy functions. A point is drawn by picking a face with probability
proportional to its area (inverse CDF on the cumulative areas) and a uniform
point inside it (the square-root barycentric map), so the points are i.i.d.
uniform over the surface area. Normals are either the exact face normals or the
barycentric interpolation of area-weighted vertex normals (re-normalised);
colours are the barycentric interpolation of vertex colours.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from omnifit_data.body.geometry import vertex_normals

__all__ = ["FaceGeometry", "SurfaceSamples", "face_geometry", "sample_faces", "sample_surface"]


@dataclasses.dataclass(frozen=True)
class FaceGeometry:
    """Per-face quantities of a triangle mesh, computed once and shared by the stages.

    Attributes:
        triangles: Fx3x3 float64 corner positions of every face.
        normals: Fx3 float64 unit face normals (zero for degenerate faces).
        areas: F float64 face areas, m^2.
        total_area: their sum, m^2.
    """

    triangles: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    total_area: float

    def points(self, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Nx3 float64 positions of barycentric points (face_index [N], bary [N,3])."""
        return np.einsum("ij,ijk->ik", bary, self.triangles[face_index])


def face_geometry(vertices: np.ndarray, faces: np.ndarray) -> FaceGeometry:
    """Unit normals and areas of every face (Vx3 vertices, Fx3 faces)."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    dbl = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, dbl[:, None], out=np.zeros_like(cross), where=dbl[:, None] > 0)
    areas = 0.5 * dbl
    return FaceGeometry(triangles=tri, normals=normals, areas=areas, total_area=float(areas.sum()))


@dataclasses.dataclass
class SurfaceSamples:
    """Points on a mesh surface.

    Attributes:
        points: Nx3 float64 positions, same units as the mesh.
        face_index: N int64 face of each point.
        bary: Nx3 float64 barycentric coordinates of each point in its face.
        normals: Nx3 float64 unit normals.
        colors: Nx3 uint8 colours, or None when the mesh has none.
    """

    points: np.ndarray
    face_index: np.ndarray
    bary: np.ndarray
    normals: np.ndarray
    colors: np.ndarray | None


def sample_faces(weights: np.ndarray, count: int, rng: np.random.Generator,
                 dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` faces with probability proportional to ``weights`` (F, e.g. areas) and
    a uniform barycentric point in each.

    The faces come **sorted** (ascending): the uniforms are drawn directly as sorted order
    statistics (normalised cumulative sums of exponential spacings), which makes the search on
    the cumulative weights and the later vertex gathers cache-friendly (~3x faster). The points
    are still i.i.d. as a set; callers that need a random order shuffle (``sample_surface`` does).

    Returns:
        face_index: count int64 (ascending); bary: countx3 ``dtype`` (rows sum to 1; float32 is ~3x
        cheaper to draw and enough where the points go to float32 anyway).
    """
    cdf = np.cumsum(weights, dtype=np.float64)
    total = cdf[-1] if len(cdf) else 0.0
    if not total > 0:
        raise ValueError("cannot sample points on a surface of zero area")
    spacing = rng.standard_exponential(count + 1)
    u = np.cumsum(spacing[:-1])
    u *= total / (u[-1] + spacing[-1]) if count else 1.0
    face = np.searchsorted(cdf, u, side="right")
    np.minimum(face, len(cdf) - 1, out=face)
    r = rng.random(2 * count, dtype=dtype)
    s = np.sqrt(r[:count])
    st = s * r[count:]
    bary = np.empty((count, 3), dtype=dtype)
    bary[:, 0] = 1.0 - s
    bary[:, 1] = s - st
    bary[:, 2] = st
    return face.astype(np.int64, copy=False), bary


def interpolate(values: np.ndarray, faces: np.ndarray, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex ``values`` (VxC) at points (face_index, bary); NxC float64."""
    corner = faces[face_index]
    v = np.asarray(values, dtype=np.float64)
    return (v[corner[:, 0]] * bary[:, :1]) + (v[corner[:, 1]] * bary[:, 1:2]) + (v[corner[:, 2]] * bary[:, 2:3])


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    count: int,
    rng: np.random.Generator,
    vertex_colors: np.ndarray | None = None,
    normals: str = "smooth",
    geometry: FaceGeometry | None = None,
    vertex_normal_array: np.ndarray | None = None,
    face_weights: np.ndarray | None = None,
) -> SurfaceSamples:
    """``count`` points area-uniform on the mesh (Vx3 vertices, Fx3 faces).

    Args:
        vertex_colors: Vx3 (or Vx4) uint8 colours to interpolate; None for no colours.
        normals: "smooth" (interpolated area-weighted vertex normals) or "face" (exact face normals).
        geometry: precomputed :func:`face_geometry` (computed when None).
        vertex_normal_array: precomputed :func:`omnifit_data.body.geometry.vertex_normals` for ``normals="smooth"``.
        face_weights: F sampling weights replacing the areas (e.g. areas masked to visible faces);
            points stay uniform per unit area on the faces with weight = area.
    """
    if normals not in ("smooth", "face"):
        raise ValueError(f"normals must be 'smooth' or 'face', got {normals!r}")
    faces = np.asarray(faces)
    g = geometry if geometry is not None else face_geometry(vertices, faces)
    face_index, bary = sample_faces(g.areas if face_weights is None else face_weights, count, rng)
    points = g.points(face_index, bary)
    if normals == "face":
        nrm = g.normals[face_index]
    else:
        vn = vertex_normal_array if vertex_normal_array is not None else vertex_normals(vertices, faces, g.normals * g.areas[:, None])
        nrm = interpolate(vn, faces, face_index, bary)
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        bad = length[:, 0] < 1e-8  # opposite normals cancelling: fall back to the face normal
        nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 1e-8)
        nrm[bad] = g.normals[face_index[bad]]
    colors = None
    if vertex_colors is not None:
        c = interpolate(np.asarray(vertex_colors)[:, :3], faces, face_index, bary)
        colors = np.clip(np.rint(c), 0, 255).astype(np.uint8)
    order = rng.permutation(count)  # random order (sample_faces returns the faces sorted)
    if colors is not None:
        colors = colors[order]
    return SurfaceSamples(points=points[order], face_index=face_index[order], bary=bary[order], normals=nrm[order],
                          colors=colors)
