"""Any upright convention: up candidates from the principal axes, the choice by the fit (``up="auto"``), one up
per cloud, and each cloud's choice independent of its batch-mates."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.synth.surface import sample_surface
from omnifit_model.infer import OmniFitPipeline, _to_y_up
from omnifit_model.testing.objects import arms_down_body
from omnifit_model.upright import (
    AMBIGUOUS_RATIO,
    GATE_DISTANCE_M,
    GATE_RMS_M,
    RAW_AXIS_DEG,
    TILT_DEG,
    check_up,
    choice_score,
    gate_passes,
    nearest_box_axes,
    principal_axes,
    up_candidates,
)

Y = np.array([0.0, 1.0, 0.0])
#: rotations taking an upright (+Y) cloud into another convention (row vectors: x @ R.T)
CONVENTIONS = {
    "z-up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x-up": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "-y-up": np.diag([1.0, -1.0, -1.0]),
}


@pytest.fixture(scope="module")
def body(open_model) -> tuple[np.ndarray, np.ndarray]:
    """(a pinned-like upright cloud: 5,000 area-uniform points on the open model's mean body, arms lowered; its vertices)."""
    v = arms_down_body(open_model)
    return sample_surface(v, np.asarray(open_model.faces), 5000, np.random.default_rng(3)).points, v


@pytest.fixture(scope="module")
def pipe(open_model):
    return OmniFitPipeline.from_checkpoint("default", open_model)


@pytest.fixture(scope="module")
def alone(pipe, body):
    """Each convention's cloud fitted alone with ``up="auto"`` (and the upright one with the up given)."""
    cloud = body[0]
    out = {"given": pipe(cloud), "upright": pipe(cloud, up="auto")}
    for name, R in CONVENTIONS.items():
        out[name] = pipe(cloud @ R.T, up="auto")
    return out


def test_nearest_box_axes():
    axes, tilt = nearest_box_axes([0.2, 0.97, -0.1])
    assert axes.shape == (6, 3) and np.array_equal(axes[0], Y) and np.array_equal(axes[1], -Y)
    assert np.array_equal(axes[2], [1.0, 0.0, 0.0]) and np.array_equal(axes[3], [-1.0, 0.0, 0.0])  # then X, the next coordinate
    assert tilt == pytest.approx(np.degrees(np.arccos(0.97 / np.linalg.norm([0.2, 0.97, -0.1]))))
    axes, tilt = nearest_box_axes([0.0, -1.0, 0.0])  # the sign does not matter: the + side first
    assert np.array_equal(axes[0], Y) and tilt == 0.0
    assert sorted(map(tuple, axes)) == sorted(map(tuple, np.concatenate([np.eye(3), -np.eye(3)])))


def test_a_standing_body_has_two_candidates_in_every_convention(body):
    cloud = body[0]
    w, v = principal_axes(cloud)
    assert w[0] >= w[1] >= w[2] > 0 and abs(v[1, 0]) > 0.95  # the major axis of a standing body: the vertical
    for R in (np.eye(3), *CONVENTIONS.values()):
        c = up_candidates(cloud @ R.T)
        up = R @ Y
        assert not c.ambiguous and c.ratio < AMBIGUOUS_RATIO and c.tilt < TILT_DEG
        assert c.axes.shape == (2, 3) and np.allclose(c.axes[0], -c.axes[1])
        assert np.allclose(c.axes[0], np.abs(up)), "the + side of the axis comes first"
        assert any(np.allclose(a, up) for a in c.axes)


def test_ambiguous_clouds_get_every_axis():
    rng = np.random.default_rng(0)
    disc = rng.normal(size=(3000, 3)) * np.array([0.5, 0.45, 0.05])  # second variance ~ the first: a T-pose, a floor sit
    c = up_candidates(disc)
    assert c.ambiguous and c.ratio > AMBIGUOUS_RATIO and c.axes.shape == (6, 3)
    assert sorted(map(tuple, c.axes)) == sorted(map(tuple, np.concatenate([np.eye(3), -np.eye(3)])))
    d = np.ones(3) / np.sqrt(3.0)  # a rod along the cube's diagonal: 54.7 degrees from every box axis
    rod = rng.normal(size=(3000, 1)) * d + rng.normal(size=(3000, 3)) * 0.02
    c = up_candidates(rod)
    assert c.ambiguous and c.tilt > RAW_AXIS_DEG and c.axes.shape == (8, 3)
    assert np.allclose(np.abs(c.axes[6] @ d), 1.0, atol=1e-3) and np.allclose(c.axes[6], -c.axes[7])  # the major axis itself
    assert np.allclose(np.linalg.norm(c.axes, axis=1), 1.0)


def test_check_up():
    assert check_up(None, 3) is None and check_up("auto", 3) == "auto"
    u = check_up((0.0, 0.0, 2.0), 3)
    assert u.shape == (3, 3) and np.allclose(u, [[0.0, 0.0, 1.0]] * 3)
    u = check_up(torch.tensor([[0.0, 2.0, 0.0], [3.0, 0.0, 0.0]]), 2)
    assert np.allclose(u, [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="'auto'"):
        check_up("sideways", 1)
    with pytest.raises(ValueError, match=r"one per cloud \(\[2, 3\]\)"):
        check_up(np.zeros((3, 3)) + 1, 2)
    with pytest.raises(ValueError, match="finite and non-zero.*cloud 1"):
        check_up([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], 2)
    with pytest.raises(ValueError, match="finite and non-zero"):
        check_up([np.nan, 1.0, 0.0], 1)


def test_choice_score_and_gate():
    assert choice_score(0.02, 0.03) == pytest.approx(6e-4)
    assert np.allclose(choice_score([0.02, 0.02], [0.03, 0.03], [1.0, 2.0]), [6e-4, 1.5e-4])  # compared in input units
    assert gate_passes(GATE_RMS_M * 0.9, GATE_DISTANCE_M * 0.9)
    assert not gate_passes(GATE_RMS_M * 1.1, GATE_DISTANCE_M * 0.5) and not gate_passes(GATE_RMS_M * 0.5, GATE_DISTANCE_M * 1.1)


def test_y_up_matrices():
    ups = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 1.0, 0.0]])
    R = _to_y_up(ups)
    assert R.shape == (4, 3, 3) and torch.equal(R[0], torch.eye(3, dtype=torch.float64))  # a +Y row: exactly the identity
    u = ups / np.linalg.norm(ups, axis=1, keepdims=True)
    assert np.allclose(np.einsum("bij,bj->bi", R.numpy(), u), Y, atol=1e-12)
    assert np.allclose(torch.linalg.det(R).numpy(), 1.0)
    assert np.array_equal(R[2].numpy(), np.diag([1.0, -1.0, -1.0]))  # upside down: the half turn about X
    assert _to_y_up(np.array([[0.0, 1.0, 0.0]] * 2)) is None and _to_y_up([0.0, 1.0, 0.0]) is None


def test_any_convention_comes_back_with_its_up(alone):
    """A body cloud turned Z-up, X-up or upside down, without ``up``: the true up, the same body in the input frame."""
    ref = alone["given"]
    assert torch.equal(ref.up, torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)) and int(ref.up_tried[0]) == 0
    assert torch.isnan(ref.cloud_distance).all()
    up = alone["upright"]
    assert np.allclose(up.up[0].numpy(), Y) and int(up.up_tried[0]) == 1, "a clean upright body passes the gate"
    assert torch.allclose(up.vertices, ref.vertices, atol=1e-5) and float(up.cloud_distance[0]) < GATE_DISTANCE_M
    for name, R in CONVENTIONS.items():
        res = alone[name]
        assert np.allclose(res.up[0].numpy(), R @ Y, atol=1e-9), name
        v2v = np.linalg.norm(res.vertices[0].double().numpy() - ref.vertices[0].double().numpy() @ R.T, axis=-1).mean()
        assert v2v < 0.01, f"{name}: the fit differs from the upright one by {v2v * 100:.2f} cm"
    assert int(alone["-y-up"].up_tried[0]) == 2, "upside down: the first candidate (+Y) fails the gate, -Y wins"
    assert int(alone["z-up"].up_tried[0]) == 1 and int(alone["x-up"].up_tried[0]) == 1


def test_the_choice_is_per_cloud(pipe, body, alone):
    """In one batch, each cloud gets the up and the fit it gets alone."""
    cloud = body[0]
    names = ["z-up", "upright", "-y-up"]
    batch = np.stack([cloud @ CONVENTIONS[n].T if n in CONVENTIONS else cloud for n in names])
    res = pipe(batch, up="auto")
    for b, n in enumerate(names):
        assert torch.allclose(res.up[b], alone[n].up[0]) and int(res.up_tried[b]) == int(alone[n].up_tried[0])
        assert torch.allclose(res.vertices[b], alone[n].vertices[0], atol=2e-4)


def test_one_up_per_cloud_given(pipe, body, alone):
    cloud = body[0]
    R = CONVENTIONS["x-up"]
    res = pipe([cloud @ R.T, cloud], up=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert torch.equal(res.up, torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64))
    assert res.up_tried.tolist() == [0, 0] and res.timings["up"] == 0.0
    assert torch.allclose(res.vertices[1], alone["given"].vertices[0], atol=2e-4)
    assert torch.allclose(res.vertices[0], alone["x-up"].vertices[0], atol=2e-4)


def test_the_pipeline_default_and_bad_values(pipe, body):
    cloud = body[0] @ CONVENTIONS["z-up"].T
    auto = OmniFitPipeline(pipe.net, pipe.landmarks, pipe.body_model, up="auto", check_human=False)
    res = auto(cloud)
    assert np.allclose(res.up[0].numpy(), [0.0, 0.0, 1.0]) and res.human is None and res.not_human is None
    assert OmniFitPipeline(pipe.net, pipe.landmarks, pipe.body_model, up=(0, 0, 2)).up == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="up='auto' chooses the up axis by the fit"):
        pipe.predict_landmarks(cloud, up="auto")
    with pytest.raises(ValueError, match="up must be None, 'auto'"):
        pipe(cloud, up="sideways")
    with pytest.raises(ValueError, match="finite and non-zero"):
        pipe(cloud, up=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"one per cloud \(\[1, 3\]\)"):
        pipe(cloud, up=[[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def test_auto_up_carries_the_images_along(open_model, body):
    """With the image adapter: the cameras follow the chosen up, so a Z-up cloud and its camera (turned with it)
    give the upright fit, turned."""
    from omnifit_model.net.camera import check_camera
    from omnifit_model.viewfiles import default_front_camera

    pipe = OmniFitPipeline.from_checkpoint("default", open_model, adapter="default", check_human=False)
    cloud = body[0]
    img = np.random.default_rng(0).integers(0, 255, size=(128, 128, 3), dtype=np.uint8)
    cam = check_camera(default_front_camera(cloud, img.shape[:2]), "camera")
    R = CONVENTIONS["z-up"]
    cam_z = {**cam, **{k: np.asarray(cam[k], dtype=np.float64) @ R.T for k in ("center", "direction", "up")}}
    ref = pipe(cloud, images=[img], cameras=[cam], yaw_retry="off")
    res = pipe(cloud @ R.T, images=[img], cameras=[cam_z], up="auto", yaw_retry="off")
    assert np.allclose(res.up[0].numpy(), [0.0, 0.0, 1.0])
    assert torch.allclose(res.landmarks[0].double(), ref.landmarks[0].double() @ torch.from_numpy(R).T, atol=1e-3)
