"""Dense landmark sets on the open model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from omnifit_data.body import LandmarkSet
from omnifit_data.body.landmarks import farthest_point_sampling, outer_surface_mask


def test_default_set_is_600_deterministic_and_outer(open_model):
    a = open_model.landmarks()
    b = open_model.landmarks(600, {"head": 120, "body": 300, "hands": 180}, seed=0)
    assert a.count == 600 and a.allocation == {"body": 300, "head": 120, "hands": 180}
    np.testing.assert_array_equal(a.indices, b.indices)
    assert len(np.unique(a.indices)) == 600
    r = open_model.regions.vertex
    for name, k in a.allocation.items():
        assert (r[a.indices[a.mask(name)]] == open_model.regions.code(name)).all() and a.mask(name).sum() == k
    outer = open_model.extra["omnifit_outer_surface"]
    assert outer[a.indices].all()
    interior = open_model.extra["omnifit_interior"]
    assert interior.sum() > 100 and not interior[a.indices].any()


def test_outer_surface_mask_drops_hidden_geometry(open_model):
    v, f = open_model.v_template.numpy(), open_model.faces
    outer = outer_surface_mask(v, f)
    interior = open_model.extra["omnifit_interior"]
    assert outer.mean() > 0.8
    assert outer[interior].mean() < 0.2  # mouth cavity, tongue and eye backs are hidden from outside


def test_other_counts_and_seeds(open_model):
    s = open_model.landmarks(100, seed=1)
    assert s.count == 100 and sum(s.allocation.values()) == 100
    assert not np.array_equal(s.indices, open_model.landmarks(100, seed=2).indices)
    with pytest.raises(ValueError, match="sums to"):
        open_model.landmarks(10, {"head": 5, "body": 3, "hands": 1})
    with pytest.raises(ValueError, match="unknown region"):
        open_model.landmarks(10, {"feet": 10})


def test_json_roundtrip_checks_model(tmp_path, open_model, tiny_npz):
    from omnifit_data.body import load_body_model

    lm = open_model.landmarks(60)
    path = lm.save_json(tmp_path / "lmk.json")
    back = LandmarkSet.load_json(path, open_model)
    np.testing.assert_array_equal(back.indices, lm.indices)
    assert json.loads(path.read_text())["model_checksum"] == open_model.checksum
    with pytest.raises(ValueError, match="another model"):
        LandmarkSet.load_json(path, load_body_model(tiny_npz, cache=False))
    (tmp_path / "bad.json").write_text('{"schema": "x"}')
    with pytest.raises(ValueError, match="bad.json.*'schema'"):
        LandmarkSet.load_json(tmp_path / "bad.json")


def test_fps_spreads_points():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    idx = farthest_point_sampling(pts, 50, seed=0)
    sel = pts[idx]
    d = np.linalg.norm(sel[:, None] - sel[None], axis=-1) + np.eye(50) * 1e9
    rand = pts[rng.choice(2000, 50, replace=False)]
    dr = np.linalg.norm(rand[:, None] - rand[None], axis=-1) + np.eye(50) * 1e9
    assert d.min() > dr.min()  # FPS keeps points apart
    assert len(np.unique(idx)) == 50
