"""Cloud refinement of a landmark fit (omnifit_model.fitting.refine), on the real open body model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from omnifit_model.fitting import RefineOptions, fit_to_landmarks, refine_to_cloud, v2v
from omnifit_model.fitting.testbodies import offset_surface_points, perturb_landmarks, random_bodies


@pytest.fixture(scope="module")
def scene(open_model):
    """4 random bodies, their 600 landmarks with 3 cm noise, and a 'clothed' cloud 1-2 cm off each body."""
    g = torch.Generator().manual_seed(3)
    p = random_bodies(open_model, 4, g, max_angle=math.pi / 6)
    lset = open_model.landmarks(600)
    ids = torch.as_tensor(lset.indices)
    with torch.no_grad():
        truth = open_model(p).vertices
    noisy = perturb_landmarks(truth[:, ids], g, sigma=0.03).to(open_model.dtype)
    cloud = offset_surface_points(open_model, p, 3000, g, offset=(0.005, 0.015))
    return truth, ids, noisy, cloud


def test_refinement_pulls_a_noisy_landmark_fit_onto_the_cloud(open_model, scene):
    truth, ids, noisy, cloud = scene
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy, ids, weights=w)
    ref = refine_to_cloud(open_model, fit, noisy, ids, w, cloud)
    before, after = v2v(fit.vertices, truth), v2v(ref.vertices, truth)  # [B] metres
    assert ref.method == "fast+cloud" and ref.vertices.shape == truth.shape and ref.residuals.shape == noisy.shape[:2]
    assert bool((after < before).all()), (before, after)
    assert float(after.mean()) < 0.9 * float(before.mean()), (before, after)  # measured: 1.22 -> 0.91 cm
    # hands and face keep the landmark fit's values; only root, translation, body pose and shape move
    for name in ("left_hand_pose", "right_hand_pose", "jaw_pose", "expression"):
        assert torch.equal(getattr(ref.params, name), getattr(fit.params, name))
    assert not torch.equal(ref.params.body_pose, fit.params.body_pose)


def test_refinement_keeps_an_exact_fit(open_model, scene):
    truth, ids, _, _ = scene
    exact = truth[:, ids]
    w = torch.ones(exact.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, exact, ids, weights=w)
    cloud = truth[:, torch.randperm(truth.shape[1], generator=torch.Generator().manual_seed(0))[:3000]]
    ref = refine_to_cloud(open_model, fit, exact, ids, w, cloud)
    # the cloud and the landmarks agree; what moves is the matching's bias: the points are matched to 2,600 of the
    # 13,718 vertices, so some lie beyond the 1.5 cm margin from their match and pull (measured 2.2-2.7 mm)
    assert float(v2v(ref.vertices, truth).max()) < 0.004


def test_refinement_is_seeded(open_model, scene):
    truth, ids, noisy, cloud = scene
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy[:1], ids, weights=w[:1])
    o = RefineOptions(steps=5)
    a = refine_to_cloud(open_model, fit, noisy[:1], ids, w[:1], cloud[:1], o, seed=1)
    b = refine_to_cloud(open_model, fit, noisy[:1], ids, w[:1], cloud[:1], o, seed=1)
    assert torch.equal(a.vertices, b.vertices)


@pytest.mark.parametrize("kwargs, match", [
    ({"weight": -1.0}, r"RefineOptions.weight must be a finite number >= 0"),
    ({"lr": 0.0}, r"RefineOptions.lr must be a finite number > 0"),
    ({"scale": float("nan")}, r"RefineOptions.scale must be a finite number > 0"),
    ({"steps": 0}, r"RefineOptions.steps must be an integer >= 1"),
    ({"points": 2.5}, r"RefineOptions.points must be an integer >= 1"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RefineOptions(**kwargs)


def test_clouds_must_match_the_fit(open_model, scene):
    truth, ids, noisy, cloud = scene
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy[:2], ids, weights=w[:2])
    with pytest.raises(ValueError, match=r"points must have shape \[2, N, 3\]"):
        refine_to_cloud(open_model, fit, noisy[:2], ids, w[:2], cloud[:3])


def test_pipeline_refine_mode(tiny_landmark_checkpoint, open_model):
    from omnifit_model.infer import OmniFitPipeline

    pipe = OmniFitPipeline.from_checkpoint(tiny_landmark_checkpoint, open_model, num_points=400)
    v = open_model(open_model.zero_params(1)).vertices[0].numpy()
    pts = v[np.random.default_rng(0).choice(len(v), 2000, replace=False)]
    off = pipe(pts)
    on = pipe(pts, refine="cloud", yaw_retry="off")
    assert off.timings["refine"] == 0.0 and on.timings["refine"] > 0.0 and on.fit.method == "fast+cloud"
    assert torch.equal(on.landmarks, off.landmarks) and not torch.equal(on.vertices, off.vertices)
    with pytest.raises(ValueError, match=r"refine must be one of \['off', 'cloud'\], got 'icp'"):
        pipe(pts, refine="icp")
