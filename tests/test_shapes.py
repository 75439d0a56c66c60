"""Shapes: realistic adult betas for the open model, N(0, I) for other SMPL-X files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.body import load_body_model
from omnifit_data.synth.shapes import CLIP, STATURE_RANGE_M, is_open_model, sample_betas, statures


def test_open_model_detected(open_model, tiny_npz):
    assert is_open_model(open_model)
    assert not is_open_model(load_body_model(tiny_npz))


def test_open_model_betas_realistic(open_model):
    rng = np.random.default_rng(0)
    B = np.stack([sample_betas(rng, open_model) for _ in range(300)])
    assert B.shape == (300, open_model.num_betas) and B.dtype == np.float64
    assert np.abs(B).max() <= CLIP
    assert np.all(np.abs(B.mean(0)) < 0.25) and np.all((B.std(0) > 0.75) & (B.std(0) < 1.2))  # ~unit variance
    s = statures(open_model, B)
    lo, hi = STATURE_RANGE_M
    assert s.min() >= lo and s.max() <= hi
    assert s.max() - s.min() > 0.3 and s.std() > 0.06  # a real spread of statures
    # a range of body masses: volumes (1000 kg/m^3) of 20 shapes
    import trimesh

    p = open_model.zero_params(20)
    p.betas = torch.as_tensor(B[:20], dtype=open_model.dtype)
    with torch.no_grad():
        V = open_model.rest_vertices(p).numpy().astype(np.float64)
    vol = np.array([trimesh.Trimesh(v, open_model.faces, process=False).volume for v in V])
    assert vol.max() / vol.min() > 1.5


def test_determinism(open_model):
    a = sample_betas(np.random.default_rng(7), open_model)
    b = sample_betas(np.random.default_rng(7), open_model)
    assert np.array_equal(a, b)
    with pytest.raises(TypeError):
        sample_betas(7, open_model)


def test_other_models_get_standard_normal(tiny_npz):
    m = load_body_model(tiny_npz)
    b = sample_betas(np.random.default_rng(3), m)
    assert np.array_equal(b, np.random.default_rng(3).normal(0.0, 1.0, size=m.num_betas))
