"""Cloud refinement of a landmark fit (omnifit_model.fitting.refine), on the real open body model."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from omnifit_model.fitting import RefineOptions, fit_to_landmarks, refine_to_cloud, v2v
from omnifit_model.fitting.refine import cloud_cues
from omnifit_model.testing.bodies import offset_surface_points, perturb_landmarks, random_bodies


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
    # the scene's clothing is as thick on the soles and the scalp as elsewhere (no shoes, no hair): one offset
    uniform = RefineOptions(foot_offset=RefineOptions().offset, scalp_offset=RefineOptions().offset)
    ref = refine_to_cloud(open_model, fit, noisy, ids, w, cloud, uniform)
    before, after = v2v(fit.vertices, truth), v2v(ref.vertices, truth)  # [B] metres
    assert ref.method == "fast+cloud" and ref.vertices.shape == truth.shape and ref.residuals.shape == noisy.shape[:2]
    assert bool((after < before).all()), (before, after)
    assert float(after.mean()) < 0.7 * float(before.mean()), (before, after)  # measured: 1.22 -> 0.79 cm
    # the defaults expect shoes and hair there: those points pull only from farther out (measured 1.22 -> 0.74 cm)
    shod = v2v(refine_to_cloud(open_model, fit, noisy, ids, w, cloud).vertices, truth)
    assert float(shod.mean()) < 0.8 * float(before.mean()), (before, shod)
    # hands and face keep the landmark fit's values; only root, translation, body pose and shape move
    for name in ("left_hand_pose", "right_hand_pose", "jaw_pose", "expression"):
        assert torch.equal(getattr(ref.params, name), getattr(fit.params, name))
    assert not torch.equal(ref.params.body_pose, fit.params.body_pose)


def test_refinement_keeps_an_exact_fit(open_model, scene):
    """Exact landmarks and a cloud exactly ``offset`` outside the body: the landmark fit is nearly the optimum, and
    the body stays."""
    truth, ids, _, _ = scene
    exact = truth[:, ids]
    w = torch.ones(exact.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, exact, ids, weights=w)
    g = torch.Generator().manual_seed(0)
    p = random_bodies(open_model, 4, torch.Generator().manual_seed(3), max_angle=math.pi / 6)
    o = RefineOptions()
    cloud = offset_surface_points(open_model, p, 3000, g, offset=(o.offset, o.offset))
    ref, info = refine_to_cloud(open_model, fit, exact, ids, w, cloud, return_info=True)
    assert (info.gate == 0).all()  # a tight cloud
    # what moves it is the plane at the nearest vertex: between vertices a curved surface's points lie off it
    # (1.3 mm rms here), and the fit trades a little landmark cost for them (measured 0.8-1.6 mm V2V)
    assert float(v2v(ref.vertices, truth).max()) < 0.002


def test_refinement_is_seeded(open_model, scene):
    truth, ids, noisy, cloud = scene
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy[:1], ids, weights=w[:1])
    o = RefineOptions(iterations=2)
    a = refine_to_cloud(open_model, fit, noisy[:1], ids, w[:1], cloud[:1], o, seed=1)
    b = refine_to_cloud(open_model, fit, noisy[:1], ids, w[:1], cloud[:1], o, seed=1)
    c = refine_to_cloud(open_model, fit, noisy[:1], ids, w[:1], cloud[:1], o, seed=2)
    assert torch.equal(a.vertices, b.vertices) and not torch.equal(a.vertices, c.vertices)


def test_cloud_cues():
    """One-sidedness is the length of the usable points' mean normal, looseness their median offset."""
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    normals = np.stack([np.stack([x, -x, y, -y]), np.stack([x, x, x, -x])])  # all round; three of four one way
    offsets = np.array([[0.01, 0.02, 0.03, 0.5], [0.04, 0.05, 0.06, 0.07]])
    usable = np.array([[True, True, True, True], [True, True, True, False]])
    side, loose = cloud_cues(normals, offsets, usable)
    np.testing.assert_allclose(side, [0.0, 1.0], atol=1e-12)  # the second's unusable point (-x) does not count
    np.testing.assert_allclose(loose, [0.025, 0.05], atol=1e-12)


def _one_sided(model, params, cloud, view):
    """The points of each cloud whose nearest vertex faces ``view`` (a crude single-viewer scan), [B,K,3] (K: the fewest)."""
    from scipy.spatial import cKDTree

    from omnifit_data.body.geometry import vertex_normals

    with torch.no_grad():
        V = model(params).vertices.double().numpy()
    keep = []
    for b in range(len(V)):
        n = vertex_normals(V[b], model.faces)[cKDTree(V[b]).query(cloud[b].numpy())[1]]
        keep.append(cloud[b][torch.from_numpy(n @ np.asarray(view) > 0.2)])
    k = min(len(c) for c in keep)
    return torch.stack([c[:k] for c in keep])


def test_gate_levels(open_model, scene):
    """Tight full clouds pass as tight, loose ones as loose, loose ones seen from one side as such; gate=False treats
    every cloud as tight."""
    truth, ids, noisy, tight = scene
    g = torch.Generator().manual_seed(3)
    p = random_bodies(open_model, 4, g, max_angle=math.pi / 6)  # the scene's bodies
    loose = offset_surface_points(open_model, p, 6000, torch.Generator().manual_seed(1), offset=(0.02, 0.06))
    front = _one_sided(open_model, p, loose, (0.0, 0.0, 1.0))
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy, ids, weights=w)
    levels = {}
    for name, cloud in (("tight", tight), ("loose", loose), ("front", front)):
        levels[name] = refine_to_cloud(open_model, fit, noisy, ids, w, cloud, return_info=True)[1]
    assert (levels["tight"].gate == 0).all() and (levels["loose"].gate == 1).all() and (levels["front"].gate == 2).all()
    assert (levels["tight"].one_sided < 0.15).all() and (levels["front"].one_sided > 0.3).all()
    assert (levels["tight"].loose < 0.02).all() and (levels["loose"].loose > 0.02).all()
    o = RefineOptions()
    np.testing.assert_allclose(levels["front"].outside_scale, o.gate_scale)
    assert (levels["front"].cost_end <= levels["front"].cost_start).all()
    off = refine_to_cloud(open_model, fit, noisy, ids, w, front, RefineOptions(gate=False), return_info=True)[1]
    assert (off.gate == 0).all() and np.allclose(off.outside_scale, o.scale)


def test_numpy_paths_agree(open_model, scene, monkeypatch):
    """Without numba (the matching, the rows, the skinning and the landmark normal equations in numpy) the refinement
    ends at the same body."""
    from omnifit_model.fitting import cloudterm, kernels

    truth, ids, noisy, cloud = scene
    w = torch.ones(noisy.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, noisy[:2], ids, weights=w[:2])
    a = refine_to_cloud(open_model, fit, noisy[:2], ids, w[:2], cloud[:2])
    m = copy.deepcopy(open_model)
    for cached in ("_omnifit_refine", "_omnifit_fit_kin", "_omnifit_skin_layout"):
        m.__dict__.pop(cached, None)
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    monkeypatch.setattr(cloudterm, "_match_compiled", None)
    monkeypatch.setattr(cloudterm, "_rows_compiled", None)
    b = refine_to_cloud(m, fit, noisy[:2], ids, w[:2], cloud[:2])
    assert not b.vertices.equal(a.vertices)  # another path ran
    assert float(v2v(a.vertices, b.vertices).max()) < 1e-4


@pytest.mark.parametrize("kwargs, match", [
    ({"weight": -1.0}, r"RefineOptions.weight must be a finite number >= 0"),
    ({"gate_scale": 0.0}, r"RefineOptions.gate_scale must be a finite number > 0"),
    ({"scale": float("nan")}, r"RefineOptions.scale must be a finite number > 0"),
    ({"loose": True}, r"RefineOptions.loose must be a finite number >= 0"),
    ({"iterations": 0}, r"RefineOptions.iterations must be an integer >= 1"),
    ({"points": 2.5}, r"RefineOptions.points must be an integer >= 1"),
    ({"gate": 1}, r"RefineOptions.gate must be True or False"),
    ({"threads": 0}, r"RefineOptions.threads must be None or an integer >= 1"),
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
    off = pipe(pts, refine="off")
    on = pipe(pts, yaw_retry="off")  # refine="cloud" is the default
    assert off.timings["refine"] == 0.0 and on.timings["refine"] > 0.0 and on.fit.method == "fast+cloud"
    assert torch.equal(on.landmarks, off.landmarks) and not torch.equal(on.vertices, off.vertices)
    with pytest.raises(ValueError, match=r"refine must be one of \['off', 'cloud'\], got 'icp'"):
        pipe(pts, refine="icp")


def test_shoe_soles_do_not_pull_the_feet_down(open_model, scene):
    """A tight cloud over shoes with 2 cm soles: with one expected offset everywhere the soles drag the body down
    (it comes out taller); with the defaults' sole offset the feet stay on the body's own soles."""
    from omnifit_data.body.geometry import vertex_normals
    from omnifit_model.fitting.refine import offset_classes

    truth, ids, _, _ = scene
    exact = truth[:, ids]
    w = torch.ones(exact.shape[:2], dtype=open_model.dtype)
    fit = fit_to_landmarks(open_model, exact, ids, weights=w)
    p = random_bodies(open_model, 4, torch.Generator().manual_seed(3), max_angle=math.pi / 6)
    o = RefineOptions()
    cloud = offset_surface_points(open_model, p, 3000, torch.Generator().manual_seed(0), offset=(o.offset, o.offset))
    sole = np.flatnonzero(offset_classes(open_model) == 1)
    soles = []
    for b in range(truth.shape[0]):
        v = truth[b].double().numpy()
        n = vertex_normals(v, np.asarray(open_model.faces, dtype=np.int64))
        soles.append(torch.from_numpy(v[sole] + 0.02 * n[sole]))
    cloud = torch.cat([cloud.double(), torch.stack(soles)], 1)
    uniform = RefineOptions(foot_offset=o.offset, scalp_offset=o.offset)
    low = {}
    for name, opts in (("uniform", uniform), ("defaults", o)):
        ref = refine_to_cloud(open_model, fit, exact, ids, w, cloud, opts)
        low[name] = (ref.vertices[:, sole].double() - truth[:, sole].double()).norm(dim=-1).mean(1)  # [B] metres
    assert bool((low["defaults"] < 0.004).all()), low
    assert bool((low["uniform"] > 2 * low["defaults"]).all()), low
