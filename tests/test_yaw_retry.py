"""Yaw retries: turned predictions come back in the input frame, the kept fit is the one closest to the cloud,
and a cloud the network is sure of is left exactly as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from omnifit_model.infer import OmniFitPipeline
from omnifit_model.yaw_retry import cloud_to_body_distance, yaw_angles, yaw_matrices


@pytest.fixture(scope="module")
def tiny_pipe(open_model, tiny_landmark_checkpoint):
    return OmniFitPipeline.from_checkpoint(tiny_landmark_checkpoint, open_model, num_points=400, retry_yaws=4)


def _cloud(open_model, n=600, seed=0):
    v = open_model(open_model.zero_params(1)).vertices[0].numpy()
    return v[np.random.default_rng(seed).choice(len(v), n, replace=False)] + np.array([0.0, 1.0, 0.0])


def test_yaw_matrices():
    R = yaw_matrices(torch.tensor([0.0, math.pi / 2, 1.0], dtype=torch.float64))
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(3, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(3, dtype=torch.float64))
    assert torch.equal(R[0], torch.eye(3, dtype=torch.float64))
    # a quarter turn about +Y takes +X to -Z and keeps +Y
    assert torch.allclose(R[1] @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64), atol=1e-12)
    assert torch.allclose(R[1] @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(yaw_angles(8), torch.arange(1, 8, dtype=torch.float64) * math.pi / 4)


def test_cloud_to_body_distance():
    rng = np.random.default_rng(0)
    v = torch.from_numpy(rng.uniform(-1, 1, size=(2, 500, 3)))
    on = v[:, :300]
    assert np.allclose(cloud_to_body_distance(on, v), 0.0)
    # a cloud 3 cm above an isolated body: 3 cm; 50 cm away: the cap (10 cm)
    one = torch.zeros(1, 1, 3, dtype=torch.float64)
    pts = torch.tensor([[[0.0, 0.03, 0.0], [0.0, 0.5, 0.0]]], dtype=torch.float64)
    assert np.allclose(cloud_to_body_distance(pts, one), [(0.03 + 0.10) / 2])
    with pytest.raises(ValueError, match="2 clouds but 1 bodies"):
        cloud_to_body_distance(v, v[:1])


def test_turned_predictions_come_back_in_the_input_frame(tiny_pipe, open_model):
    """Predicting a cloud at a yaw turn = predicting the turned cloud and turning its landmarks back."""
    x = torch.from_numpy(_cloud(open_model, 400)).float()[None]
    a = torch.tensor([0.7], dtype=torch.float64)
    lm, sp = tiny_pipe._predict(x, yaw=a)
    R = yaw_matrices(a)[0]
    lm_t, sp_t = tiny_pipe._predict((x.double() @ R.T).float())
    assert torch.allclose(lm, (lm_t.double() @ R).float(), atol=1e-5)
    assert torch.allclose(sp, sp_t, atol=1e-6)
    # with an up axis: the cloud is first turned upright, then about the vertical
    Rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)  # takes +Y to -X
    xs = (x.double() @ Rz.T).float()
    lm_up, _ = tiny_pipe._predict(xs, up=[-1.0, 0.0, 0.0], yaw=a)
    assert torch.allclose(lm_up, (lm.double() @ Rz.T).float(), atol=1e-4)


def test_always_keeps_the_fit_closest_to_the_cloud(tiny_pipe, open_model):
    clouds = np.stack([_cloud(open_model, 400, seed=s) for s in (0, 1)])
    off = tiny_pipe(clouds, yaw_retry="off", refine="off")  # the distances the retries compare: landmark fits
    res = tiny_pipe(clouds, yaw_retry="always", refine="off")
    assert res.retried.tolist() == [True, True] and not off.retried.any()
    assert torch.isnan(off.cloud_distance).all() and torch.equal(off.yaw, torch.zeros(2, dtype=torch.float64))
    x = torch.from_numpy(clouds)
    d_off = cloud_to_body_distance(x, off.vertices)
    d_kept = cloud_to_body_distance(x, res.vertices)
    assert np.allclose(d_kept, res.cloud_distance.numpy(), atol=1e-9)
    assert (d_kept <= d_off + 1e-12).all()
    assert all(float(y) == 0.0 or any(abs(float(y) - float(a)) < 1e-12 for a in yaw_angles(4)) for y in res.yaw)
    for b in range(2):  # the kept landmarks are the prediction at the kept turn; the fit is theirs
        lm, _ = tiny_pipe._predict(x[b : b + 1].float(), yaw=res.yaw[b : b + 1])
        assert torch.allclose(res.landmarks[b], lm[0], atol=1e-5)
    assert res.vertices.shape == off.vertices.shape and res.params.batch_size == 2
    assert res.timings["retry"] > 0 and off.timings["retry"] == 0


def test_a_sure_cloud_is_left_alone(open_model):
    """The shipped network is sure of a body: ``auto`` retries nothing and gives exactly the ``off`` result."""
    pipe = OmniFitPipeline.from_checkpoint("default", open_model)
    body = _cloud(open_model, 5000)
    res, off = pipe(body), pipe(body, yaw_retry="off")
    assert not res.retried.any() and not res.low_confidence.any()
    assert torch.equal(res.vertices, off.vertices) and torch.equal(res.landmarks, off.landmarks)


def test_bad_options(tiny_pipe):
    with pytest.raises(ValueError, match="yaw_retry must be one of"):
        tiny_pipe(np.zeros((400, 3)), yaw_retry="sometimes")
    with pytest.raises(ValueError, match="retry_yaws must be an integer >= 2"):
        OmniFitPipeline(tiny_pipe.net, tiny_pipe.landmarks, tiny_pipe.body_model, retry_yaws=1)
    with pytest.raises(ValueError, match="yaw_retry must be one of"):
        OmniFitPipeline(tiny_pipe.net, tiny_pipe.landmarks, tiny_pipe.body_model, yaw_retry=True)


def test_retries_carry_the_images_along(open_model):
    """A retried cloud with a view: every turned candidate sees the same view (its camera turned with the cloud)."""
    from omnifit_model.net.camera import check_camera
    from omnifit_model.viewfiles import default_front_camera

    pipe = OmniFitPipeline.from_checkpoint("default", open_model, adapter="default")
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    sphere = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.8 + np.array([0.0, 0.9, 0.0])  # no body: unsure
    img = rng.integers(0, 255, size=(128, 128, 3), dtype=np.uint8)
    cam = check_camera(default_front_camera(sphere, img.shape[:2]), "camera")
    res = pipe([sphere, sphere], images=[[img], [img]], cameras=[[cam], [cam]])
    assert res.retried.tolist() == [True, True] and res.vertices.shape == (2, open_model.num_vertices, 3)
    assert torch.equal(res.landmarks[0], res.landmarks[1])  # the same cloud and view: the same candidates and choice
