"""Single-view partial point clouds, with Embree ray casting through trimesh + embreex.

Two modes:

* **view** (:func:`visible_points`): a viewer infinitely far away along ``view_dir``
  (orthographic visibility). Candidates are drawn area-uniform on the *front-facing*
  faces (``n · view_dir > 0``); one ray per candidate is cast from the point towards the
  viewer and the candidate is kept when the ray escapes (the point is the first surface
  the viewer's ray meets). Accepted points are therefore i.i.d. area-uniform on the
  truly visible surface — also on faces that are only partly visible, where a
  per-face test would leak hidden points. Rounds repeat until ``count`` points are
  accepted. The visible share of the clothed area is estimated as
  ``front-facing area × accepted / tested``.
* **depth** (:func:`depth_points`): a perspective depth sensor at ``distance`` metres
  along ``view_dir`` looking at the mesh centre; a square ray grid covers the mesh's
  bounding sphere, first hits are the points, with optional Gaussian noise on the
  depth (z along the optical axis). The grid is refined until at least ``count``
  pixels hit; ``count`` of them are kept at random.

Rays go through :class:`trimesh.ray.ray_pyembree.RayMeshIntersector` (Embree via embreex; the
pure-Python ray path is never used). The view mode hands its float32
candidate arrays straight to that intersector's embreex scene, in the scene's own shifted and
scaled frame (what trimesh does inside ``intersects_any``, minus its float64 round trip), because
at ~12,000 rays per sample the per-ray numpy overhead decides the stage's speed: the stage runs at
about half of raw Embree throughput on the same rays (``benchmarks/bench_synth.py``). Building the
scene (embreex's per-face upload loop and the BVH) costs ~2 µs per face and is timed separately.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from omnifit_data.synth.surface import FaceGeometry, face_geometry, sample_faces

__all__ = [
    "PARTIAL_MODES",
    "PartialCloud",
    "make_intersector",
    "random_view_direction",
    "rays_escape",
    "visible_points",
    "depth_points",
]

PARTIAL_MODES = ("view", "depth")
#: a ray starts this far from its point along the ray (metres), so that it does not re-hit its
#: own triangle; far below the 1 mm acceptance tolerance. (No offset along the normal: that would
#: move the ray off its line and let grazing points in creases pass as visible.) A rare self-hit at
#: extreme grazing angles only rejects a point, it never admits a hidden one.
RAY_OFFSET = 1e-4
UP = np.array([0.0, 1.0, 0.0])


@dataclasses.dataclass
class PartialCloud:
    """A single-view partial point cloud.

    Attributes:
        points: Npx3 float64 points, metres, world frame.
        face_index: Np int64 face of each point (-1 never occurs).
        view_dir: 3 float64 unit direction from the body towards the viewer.
        visible_share: estimated share of the mesh's surface area seen from ``view_dir``.
        rays: number of rays cast.
        stats: small dict (mode, rounds, accepted/tested, grid size, ...).
    """

    points: np.ndarray
    face_index: np.ndarray
    view_dir: np.ndarray
    visible_share: float
    rays: int
    stats: dict


def make_intersector(vertices: np.ndarray, faces: np.ndarray):
    """An Embree ray intersector for the mesh (trimesh's ``RayMeshIntersector``), with everything
    per mesh done now: the BVH is committed, and the float32 triangles in the scene's frame (what
    Embree stores; :func:`visible_points` draws its candidates on them) are attached."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    mesh = trimesh.Trimesh(v, f, process=False)
    inter = RayMeshIntersector(mesh)
    inter.intersects_first(mesh.vertices[:1] + 10.0 * mesh.scale, np.array([[1.0, 0.0, 0.0]]))  # commits the BVH
    wrap = _embree_frame(inter)
    if wrap is not None:
        inter.omnifit_triangles32 = ((v - wrap.origin) * wrap.scale).astype(np.float32)[f]
    return inter


def random_view_direction(rng: np.random.Generator, max_elevation_deg: float = 30.0) -> tuple[np.ndarray, float, float]:
    """A unit view direction uniform on the sphere band ``|elevation| <= max_elevation_deg`` (Y up):
    uniform azimuth, and sin(elevation) uniform so that the band is covered evenly.

    Returns:
        (direction [3] float64, azimuth_rad, elevation_rad).
    """
    az = float(rng.uniform(0.0, 2.0 * math.pi))
    s = math.sin(math.radians(max_elevation_deg))
    el = float(math.asin(rng.uniform(-s, s)))
    d = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    return d, az, el


def _embree_frame(intersector):
    """trimesh's embreex scene wrapper (``scene``, ``origin``, ``scale``) of a RayMeshIntersector, or None."""
    wrap = getattr(intersector, "_scene", None)
    if wrap is not None and all(hasattr(wrap, a) for a in ("scene", "origin", "scale")):
        return wrap
    return None


def rays_escape(intersector, origins: np.ndarray, direction: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """N bool: True where the ray from ``origins + offset * direction`` (Nx3, metres) along the unit
    ``direction`` (3) hits nothing.

    Casts through the intersector's embreex scene in trimesh's own precision frame (origins shifted
    and scaled exactly as ``RayMeshIntersector`` does, the same INTERSECT query), skipping only its
    float64 -> float32 -> float64 round trip and re-normalisation; any other intersector goes
    through the public ``intersects_any``.
    """
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    d = d / np.linalg.norm(d)
    wrap = _embree_frame(intersector)
    if wrap is None:
        dirs = np.broadcast_to(d, origins.shape)
        return ~intersector.intersects_any(origins + offset * d, dirs)
    o = ((origins - (wrap.origin - offset * d)) * wrap.scale).astype(np.float32)
    return wrap.scene.run(o, d.astype(np.float32).reshape(1, 3)) == -1  # one direction, broadcast by embreex


def _scene_triangles(intersector, wrap, geometry: FaceGeometry) -> np.ndarray:
    """Fx3x3 float32 triangles in the Embree scene's frame (from :func:`make_intersector`, else made now)."""
    tri = getattr(intersector, "omnifit_triangles32", None)
    if tri is None or len(tri) != len(geometry.triangles):
        tri = ((geometry.triangles - wrap.origin) * wrap.scale).astype(np.float32)
        intersector.omnifit_triangles32 = tri
    return tri


def visible_points(
    vertices: np.ndarray,
    faces: np.ndarray,
    view_dir: np.ndarray,
    count: int,
    rng: np.random.Generator,
    intersector=None,
    geometry: FaceGeometry | None = None,
    oversample: float = 1.04,
    max_rounds: int = 8,
) -> PartialCloud:
    """``count`` points area-uniform on the surface visible from far along ``view_dir`` (see module doc).

    With trimesh's Embree intersector the candidates are computed directly in the scene's float32
    frame (the precision Embree works in; world points come back to within ~2e-7 m) and cast through
    its embreex scene; any other intersector goes through ``intersects_any`` in float64.

    Args:
        vertices, faces: the mesh (Vx3 metres, Fx3).
        view_dir: 3 unit direction from the body towards the viewer.
        intersector: from :func:`make_intersector` (built when None).
        geometry: precomputed face normals/areas (computed when None).
        oversample: candidates per wanted point in later rounds, relative to the measured acceptance.
    """
    faces = np.asarray(faces)
    d = np.asarray(view_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    g = geometry if geometry is not None else face_geometry(vertices, faces)
    inter = intersector if intersector is not None else make_intersector(vertices, faces)
    front = np.flatnonzero(g.normals @ d > 0.0)  # front-facing faces
    weights = g.areas[front]
    front_area = float(weights.sum())
    if not front_area > 0:
        raise ValueError("no face of the mesh faces the viewer")
    wrap = _embree_frame(inter)
    if wrap is not None:
        tri32 = _scene_triangles(inter, wrap, g)
        shift = (RAY_OFFSET * wrap.scale * d).astype(np.float32)
        d32 = d.astype(np.float32).reshape(1, 3)  # embreex broadcasts a single direction to every ray
    got_p: list[np.ndarray] = []
    got_f: list[np.ndarray] = []
    got_i: list[np.ndarray] = []
    n_ok = tested = rounds = offset = 0
    rate = 0.85  # first guess of the unoccluded share of the front-facing area (naked body ~0.95, clothed ~0.87)
    while n_ok < count:
        if rounds >= max_rounds:
            raise RuntimeError(f"visibility: only {n_ok} of {count} visible points after {rounds} rounds")
        want = count - n_ok
        m = int(math.ceil(want / max(rate, 0.02) * oversample)) + 32
        fi, bary = sample_faces(weights, m, rng, np.float32 if wrap is not None else np.float64)  # faces sorted
        fi = front[fi]
        if wrap is not None:
            pts = np.einsum("ij,ijk->ik", bary, tri32[fi])  # scene frame, float32
            pts += shift
            ok = wrap.scene.run(pts, d32) == -1
        else:
            pts = g.points(fi, bary)
            ok = rays_escape(inter, pts, d, offset=RAY_OFFSET)
        tested += m
        rounds += 1
        idx = np.flatnonzero(ok)
        got_p.append(pts)
        got_f.append(fi)
        got_i.append(idx + offset)
        offset += m
        n_ok += len(idx)
        rate = max(n_ok / tested, 1e-3)
    # the accepted points are i.i.d. on the visible surface; a random subset of `count` in random order
    one = rounds == 1
    keep = (got_i[0] if one else np.concatenate(got_i))[rng.choice(n_ok, size=count, replace=False)]
    points = (got_p[0] if one else np.concatenate(got_p))[keep]
    face_index = (got_f[0] if one else np.concatenate(got_f))[keep]
    if wrap is not None:  # back to the world frame (undo the ray offset too)
        points = (points - shift).astype(np.float64) / wrap.scale + wrap.origin
    share = front_area * (n_ok / tested) / g.total_area
    stats = {"mode": "view", "rounds": rounds, "tested": tested, "accepted": n_ok,
             "front_facing_share": front_area / g.total_area}
    return PartialCloud(points=points, face_index=face_index, view_dir=d, visible_share=float(share), rays=tested, stats=stats)


def _camera_basis(direction: np.ndarray) -> np.ndarray:
    """3x3 rows (right, up, back) of a camera looking along ``-direction`` with Y roughly up."""
    back = direction / np.linalg.norm(direction)
    ref = UP if abs(back @ UP) < 0.99 else np.array([0.0, 0.0, 1.0])
    right = np.cross(ref, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return np.stack([right, up, back])


def depth_points(
    vertices: np.ndarray,
    faces: np.ndarray,
    view_dir: np.ndarray,
    count: int,
    rng: np.random.Generator,
    distance: float = 2.5,
    noise_sigma: float = 0.0,
    intersector=None,
    geometry: FaceGeometry | None = None,
    max_rounds: int = 4,
) -> PartialCloud:
    """Points of a perspective depth sensor at ``distance`` m along ``view_dir`` from the mesh's
    bounding-box centre (see module doc); Gaussian noise of ``noise_sigma`` m on the depth."""
    faces = np.asarray(faces)
    v = np.asarray(vertices, dtype=np.float64)
    d = np.asarray(view_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    g = geometry if geometry is not None else face_geometry(v, faces)
    inter = intersector if intersector is not None else make_intersector(v, faces)
    center = 0.5 * (v.min(0) + v.max(0))
    radius = float(np.linalg.norm(v - center, axis=1).max())
    if distance <= radius:
        raise ValueError(f"depth camera distance {distance} m is inside the mesh's bounding sphere ({radius:.3f} m)")
    eye = center + distance * d
    basis = _camera_basis(d)
    tan_half = math.tan(math.asin(radius / distance)) * 1.02
    res = int(math.ceil(math.sqrt(count / 0.25)))  # a body covers roughly a quarter of its bounding square
    rounds = rays = 0
    while True:
        rounds += 1
        xs = (np.arange(res) + 0.5) / res * 2.0 - 1.0
        gx, gy = np.meshgrid(xs * tan_half, -xs * tan_half)
        cam = np.stack([gx.ravel(), gy.ravel(), -np.ones(res * res)], axis=1)
        dirs = cam @ basis
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(eye, dirs.shape)
        locs, ray_idx, tri = inter.intersects_location(origins, dirs, multiple_hits=False)
        rays += len(dirs)
        if len(ray_idx) >= count or rounds >= max_rounds:
            break
        res = int(math.ceil(res * math.sqrt(1.25 * count / max(len(ray_idx), 1))))
    hits = len(ray_idx)
    if hits < count:
        raise RuntimeError(f"depth sensor: only {hits} hits for {count} points")
    # visible share: area of the faces any pixel of the grid sees (an estimate that grows with the grid)
    share = float(g.areas[np.unique(tri)].sum() / g.total_area)
    pick = np.sort(rng.choice(hits, size=count, replace=False))
    locs, ray_idx, tri = locs[pick], ray_idx[pick], tri[pick]
    if noise_sigma > 0:
        rd = dirs[ray_idx]
        cos = -(rd @ basis[2])  # cosine between the ray and the optical axis
        t = np.linalg.norm(locs - eye, axis=1)
        t = t + rng.normal(0.0, noise_sigma, size=len(t)) / cos
        locs = eye + rd * t[:, None]
    stats = {"mode": "depth", "rounds": rounds, "grid": res, "hits": int(hits), "distance": distance,
             "noise_sigma": noise_sigma}
    return PartialCloud(points=locs, face_index=tri.astype(np.int64), view_dir=d, visible_share=share, rays=rays, stats=stats)
