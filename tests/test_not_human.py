"""Not a human: the measures on their own, and the pipeline flagging a cylinder, a box, a chair and two people
side by side while a body passes, with or without the up axis."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.body.skeleton import JOINT_NAMES
from omnifit_data.synth.surface import sample_surface
from omnifit_data.synth.visibility import visible_points
from omnifit_model.fitting.plausibility import (
    NOT_HUMAN_LIMITS,
    SINGLE_VIEW_MAX_FULL,
    body_part_masks,
    convex_share,
    not_human_measures,
    not_human_reasons,
    single_view_share,
)
from omnifit_model.infer import OmniFitPipeline
from omnifit_model.testing.objects import OBJECTS, arms_down_body, box_cloud, cylinder_cloud


@pytest.fixture(scope="module")
def body(open_model) -> tuple[np.ndarray, np.ndarray]:
    """(5,000 area-uniform points on the mean body with lowered arms, its vertices)."""
    v = arms_down_body(open_model)
    return sample_surface(v, np.asarray(open_model.faces), 5000, np.random.default_rng(1)).points, v


@pytest.fixture(scope="module")
def masks(open_model):
    return body_part_masks(open_model.weights.numpy(), JOINT_NAMES)


@pytest.fixture(scope="module")
def pipe(open_model):
    return OmniFitPipeline.from_checkpoint("default", open_model)


def test_body_part_masks(open_model, masks):
    head, upper = masks
    v = open_model(open_model.zero_params(1)).vertices[0].numpy()
    assert 500 < head.sum() < len(v) / 2 and (upper | ~head).all(), "the head is part of the upper body"
    assert v[head, 1].min() > v[~head, 1].mean(), "the head's vertices lie above the rest"
    assert v[~upper, 1].max() < v[head, 1].min() and v[~upper, 1].min() == v[:, 1].min(), "the lower body holds the feet"


def test_convex_share():
    rng = np.random.default_rng(0)
    assert convex_share(box_cloud(rng, 2000)) == 1.0 and convex_share(cylinder_cloud(rng, 2000)) > 0.99
    ball = rng.normal(size=(2000, 3))  # a filled ball: only its outer shell lies on the hull
    assert convex_share(ball, tol=0.05) < 0.2
    assert convex_share(np.c_[rng.random((100, 2)), np.zeros(100)]) == 1.0  # flat: no inside


def test_single_view_share(body, open_model):
    full = body[0]
    part = visible_points(body[1], np.asarray(open_model.faces), np.array([0.0, 0.0, 1.0]), 5000, np.random.default_rng(2)).points
    s_full, s_part = single_view_share(full), single_view_share(part)
    assert s_full < SINGLE_VIEW_MAX_FULL < s_part, (s_full, s_part)
    assert s_part > 0.9 and s_full < 0.65


def test_measures_of_a_body_on_its_own_cloud(body, masks):
    m = not_human_measures(body[0], body[1], *masks, landmark_rms_m=0.01)
    assert set(m) == {"convex_share", "far_upper_share", "head_uncovered", "landmark_rms_m", "single_view_share"}
    assert m["far_upper_share"] == 0.0 and m["head_uncovered"] < 0.02 and m["convex_share"] < 0.5
    assert not_human_reasons(m) == []
    # the same body shifted 30 cm: the cloud is no longer explained, and its head is in empty space
    shifted = not_human_measures(body[0], body[1] + np.array([0.3, 0.0, 0.0]), *masks, landmark_rms_m=0.01)
    reasons = not_human_reasons(shifted)
    assert shifted["far_upper_share"] > NOT_HUMAN_LIMITS["far_upper_share"] and shifted["head_uncovered"] > 0.5
    assert [r.split()[0] for r in reasons] == ["far_upper_share", "head_uncovered"]


def test_reasons_name_the_measure_and_skip_what_was_not_judged():
    m = {"convex_share": 0.97, "far_upper_share": 0.0, "head_uncovered": float("nan"), "landmark_rms_m": 0.2}
    reasons = not_human_reasons(m)
    assert len(reasons) == 2 and reasons[0].startswith("convex_share 0.97 > 0.9: 97% of the cloud lies on its convex hull")
    assert reasons[1].startswith("landmark_rms_m 0.2 > 0.11")
    assert not_human_reasons(m, {"convex_share": 0.99}) == []


def test_a_person_is_not_flagged(pipe, body):
    res = pipe(body[0], up="auto")
    assert res.not_human.tolist() == [False] and res.not_human_reasons(0) == []
    assert set(res.human) >= set(NOT_HUMAN_LIMITS) and all(v.shape == (1,) and v.dtype == torch.float64 for v in res.human.values())
    assert res.timings["human"] > 0


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_objects_are_flagged(pipe, open_model, name):
    """The cylinder, the box, the chair and two people side by side, with the up given (+Y) and found (auto).
    (Without the yaw retries, for time: ``benchmarks/bench_upright.py`` measures them with the default retries.)"""
    cloud = OBJECTS[name](np.random.default_rng(0), open_model)
    for up in ([0.0, 1.0, 0.0], "auto"):
        r = pipe(cloud, up=up, yaw_retry="off")
        assert bool(r.not_human[0]), f"{name}, up {up}: not flagged, measures {({k: round(float(v[0]), 3) for k, v in r.human.items()})}"
        reasons = r.not_human_reasons(0)
        assert reasons and all(x.split()[0] in NOT_HUMAN_LIMITS for x in reasons)


def test_a_z_up_cylinder_with_its_up_given_is_flagged(pipe):
    """A plain cylinder 1.75 m tall, Z-up, fitted with ``up=(0, 0, 1)``: a body fits it with a small residual, and it is
    flagged by the cloud's convexity."""
    cyl = cylinder_cloud(np.random.default_rng(5)) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T
    res = pipe(cyl, up=[0.0, 0.0, 1.0])
    assert bool(res.not_human[0]) and res.not_human_reasons(0)[0].startswith("convex_share")
    assert float(res.fit.residuals.double().square().mean().sqrt()) < 0.06, "the residual alone would not tell"
