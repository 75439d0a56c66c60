"""Front renders: the camera faces the body's front, points project onto the mask (IoU >= 0.9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifit_data.synth import render as rd
from omnifit_data.synth.surface import sample_surface
from synth_standin import model, naked, posed_params


@pytest.fixture(scope="module")
def scene():
    m = model()
    p = posed_params(m, yaw=0.9)
    body = naked(m, p)
    img, mask, cam = rd.render_front(body.vertices, body.faces, body.vertex_colors, p.global_orient[0, 0].numpy(), 256)
    return m, p, body, img, mask, cam


def test_mask_matches_projected_full_cloud(scene):
    _, _, body, img, mask, cam = scene
    pts = sample_surface(body.vertices, body.faces, 20000, np.random.default_rng(0)).points
    iou = rd.mask_iou(rd.point_silhouette(pts, cam), mask)
    assert iou >= 0.9, iou
    # and the raw projection: most points land on the mask (the rest on silhouette-edge pixels)
    c = np.floor(rd.project(pts, cam)).astype(int)
    assert mask[c[:, 1], c[:, 0]].mean() > 0.9
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8 and mask.dtype == bool
    assert (img[~mask] == 0).all() and img[mask].mean() > 40  # lit foreground, black background
    # the view is framed: the silhouette touches (nearly) the image border on its longest side
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    assert max(rows[-1] - rows[0], cols[-1] - cols[0]) > 0.9 * 256


def test_camera_faces_the_body_front(scene):
    m, p, body, _, _, cam = scene
    yaw = 0.9
    assert np.allclose(cam["direction"], [math.sin(yaw), 0.0, math.cos(yaw)], atol=1e-9)
    # the front of the body (the +Z side of the rest pose) is nearer the camera than the back
    rest_z = m.v_template[:, 2].numpy()
    _, depth = rd.project(body.vertices, cam, return_depth=True)
    front, back = rest_z > np.quantile(rest_z, 0.9), rest_z < np.quantile(rest_z, 0.1)
    assert depth[front].mean() > depth[back].mean()


def test_project_maps_the_camera_frame():
    cam = {"center": [1.0, 2.0, 3.0], "half_extent": 0.5, "direction": [0.0, 0.0, 1.0], "up": [0.0, 1.0, 0.0],
           "resolution": [100, 200]}
    pts = np.array([[1.0, 2.0, 3.0], [1.0, 2.5, 3.0], [0.0, 1.5, 3.0], [1.0, 2.0, 4.0]])
    uv, depth = rd.project(pts, cam, return_depth=True)
    assert np.allclose(uv[0], [100.0, 50.0])  # centre of the image
    assert np.allclose(uv[1], [100.0, 0.0])  # half_extent up: top edge
    assert np.allclose(uv[2], [0.0, 100.0])  # left by half_extent * W / H, down by half_extent
    assert np.allclose(depth, [0.0, 0.0, 0.0, 1.0])


def test_front_direction_of_a_yawed_and_tilted_root():
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("y", 2.0) * Rotation.from_euler("x", 0.3)
    f = rd.front_direction(r.as_rotvec())
    assert np.allclose(f, [math.sin(2.0), 0.0, math.cos(2.0)], atol=1e-9)


def test_render_is_deterministic(scene):
    _, p, body, img, mask, _ = scene
    img2, mask2, _ = rd.render_front(body.vertices, body.faces, body.vertex_colors, p.global_orient[0, 0].numpy(), 256)
    assert np.array_equal(img, img2) and np.array_equal(mask, mask2)


def test_renderer_is_cached_per_size():
    a = rd._renderer(64, 64)
    assert rd._renderer(64, 64) is a and rd._renderer(32, 64) is not a
