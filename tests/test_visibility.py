"""Partial clouds: every point is truly visible, the visible share is right on known shapes,
depth-sensor points are first hits, view directions respect the elevation limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from omnifit_data.synth import visibility as vis
from synth_standin import model, naked, posed_params


@pytest.fixture(scope="module")
def body():
    m = model()
    return naked(m, posed_params(m))


def _hits_beyond(mesh: trimesh.Trimesh, points: np.ndarray, direction: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Independent check (a fresh trimesh Embree intersector): True where the ray from the point
    towards the viewer hits a surface farther than ``tol`` from the point."""
    inter = RayMeshIntersector(mesh)
    dirs = np.tile(direction, (len(points), 1))
    return inter.intersects_any(points + tol * direction, dirs)


def _on_faces(vertices, faces, points, face_index, tol=1e-6) -> bool:
    """True when every point lies in its triangle (plane distance and barycentric coordinates)."""
    tri = np.asarray(vertices, dtype=np.float64)[faces[face_index]]
    bary = trimesh.triangles.points_to_barycentric(tri, points)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    plane = np.abs(np.einsum("ij,ij->i", points - tri[:, 0], n))
    return bool((plane < tol).all() and (bary > -tol).all())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_partial_points_are_visible(body, seed):
    rng = np.random.default_rng(seed)
    d, _, _ = vis.random_view_direction(rng)
    pc = vis.visible_points(body.vertices, body.faces, d, 4000, rng)
    assert pc.points.shape == (4000, 3)
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    assert not _hits_beyond(mesh, pc.points, d).any()
    # on the surface, on front-facing faces
    assert _on_faces(body.vertices, body.faces, pc.points, pc.face_index)
    assert (mesh.face_normals[pc.face_index] @ d > 0).all()
    assert 0.2 < pc.visible_share < 0.6


def test_hidden_surface_is_excluded():
    """A sphere behind a larger box: no point of the occluded sphere part survives."""
    box = trimesh.creation.box(extents=[0.6, 0.6, 0.05])
    box.apply_translation([0.0, 0.0, 0.5])
    sph = trimesh.creation.icosphere(4, radius=0.5)
    scene = trimesh.util.concatenate([box, sph])
    d = np.array([0.0, 0.0, 1.0])
    pc = vis.visible_points(scene.vertices, scene.faces, d, 3000, np.random.default_rng(0))
    on_sphere = pc.face_index >= len(box.faces)
    # sphere points must lie outside the box's shadow |x|,|y| < 0.3
    shadowed = (np.abs(pc.points[:, 0]) < 0.3) & (np.abs(pc.points[:, 1]) < 0.3) & on_sphere
    assert not shadowed.any()
    assert on_sphere.any() and (~on_sphere).any()
    assert not _hits_beyond(scene, pc.points, d).any()


def test_visible_share_of_convex_shapes():
    sph = trimesh.creation.icosphere(5)
    rng = np.random.default_rng(3)
    d, _, _ = vis.random_view_direction(rng)
    pc = vis.visible_points(sph.vertices, sph.faces, d, 5000, rng)
    assert abs(pc.visible_share - 0.5) < 0.01
    cube = trimesh.creation.box(extents=[1, 1, 1])
    d = np.ones(3) / math.sqrt(3)
    pc = vis.visible_points(cube.vertices, cube.faces, d, 5000, rng)
    assert pc.visible_share == pytest.approx(0.5, abs=1e-9)  # three faces, no occlusion
    # area-uniform: each visible face of the cube gets a third of the points
    counts = np.bincount(np.argmax(np.abs(pc.points - 0.0) > 0.4999, axis=1), minlength=3)
    assert np.all(np.abs(counts / 5000 - 1 / 3) < 0.03)


def test_visibility_is_deterministic(body):
    d = np.array([0.3, 0.1, 0.95])
    d /= np.linalg.norm(d)
    a = vis.visible_points(body.vertices, body.faces, d, 2000, np.random.default_rng(5))
    b = vis.visible_points(body.vertices, body.faces, d, 2000, np.random.default_rng(5))
    assert np.array_equal(a.points, b.points) and a.visible_share == b.visible_share


def test_depth_points_are_first_hits(body):
    rng = np.random.default_rng(1)
    d, _, _ = vis.random_view_direction(rng)
    pc = vis.depth_points(body.vertices, body.faces, d, 3000, rng, distance=3.0, noise_sigma=0.0)
    assert pc.points.shape == (3000, 3)
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    center = 0.5 * (body.vertices.min(0) + body.vertices.max(0))
    eye = center + 3.0 * d
    to_eye = eye - pc.points
    dist_eye = np.linalg.norm(to_eye, axis=1)
    to_eye /= dist_eye[:, None]
    inter = RayMeshIntersector(mesh)
    # nothing between the point and the sensor (nor behind the sensor: the mesh is all in front)
    assert not inter.intersects_any(pc.points + 1e-3 * to_eye, to_eye).any()
    assert _on_faces(body.vertices, body.faces, pc.points, pc.face_index, tol=1e-5)


def test_depth_noise_has_the_asked_sigma(body):
    d = np.array([0.0, 0.0, 1.0])
    clean = vis.depth_points(body.vertices, body.faces, d, 3000, np.random.default_rng(2), noise_sigma=0.0)
    noisy = vis.depth_points(body.vertices, body.faces, d, 3000, np.random.default_rng(2), noise_sigma=0.004)
    # same pixels are picked (same stream up to the noise), so the offset is the noise itself
    assert np.array_equal(clean.face_index, noisy.face_index)
    off = np.linalg.norm(noisy.points - clean.points, axis=1)
    assert 0.0035 < np.sqrt(np.mean(off**2)) < 0.0055  # sigma / cos(angle), angles are small


def test_view_direction_band():
    rng = np.random.default_rng(0)
    el = np.array([vis.random_view_direction(rng, 30.0)[2] for _ in range(2000)])
    assert np.degrees(np.abs(el)).max() <= 30.0 + 1e-9
    assert np.degrees(np.abs(el)).max() > 28.0
    d = np.array([vis.random_view_direction(rng, 0.0)[0] for _ in range(10)])
    assert np.allclose(d[:, 1], 0.0) and np.allclose(np.linalg.norm(d, axis=1), 1.0)


def test_depth_camera_inside_mesh_is_an_error(body):
    with pytest.raises(ValueError, match="inside the mesh"):
        vis.depth_points(body.vertices, body.faces, np.array([0, 0, 1.0]), 100, np.random.default_rng(0), distance=0.2)
