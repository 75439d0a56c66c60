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


def test_wide_mode_spans_children_to_very_tall(open_model):
    """``mode="wide"``: rest statures over 1.0-2.3 m, coefficients beyond N(0, I), no folded meshes."""
    from omnifit_data.synth.shapes import WIDE_MAX_FLIPS, WIDE_STATURE_RANGE_M, flipped_faces

    rng = np.random.default_rng(1)
    B = np.stack([sample_betas(rng, open_model, mode="wide") for _ in range(120)])
    s = statures(open_model, B)
    lo, hi = WIDE_STATURE_RANGE_M
    assert s.min() >= lo - 0.01 and s.max() <= hi + 0.01
    assert (s < 1.35).sum() >= 5 and (s > 2.1).sum() >= 5  # both ends are there
    assert s.min() < STATURE_RANGE_M[0] - 0.15 and s.max() > STATURE_RANGE_M[1] + 0.15  # beyond the adult range
    assert np.all(B[:, 1:].std(0) > 1.2)  # wider than N(0, I)
    assert max(flipped_faces(open_model, b) for b in B[:30]) <= WIDE_MAX_FLIPS
    # the stature axis extrapolated to a child's size folds the mesh: what the fold check is for
    far = np.zeros(open_model.num_betas)
    far[0] = -7.0
    assert flipped_faces(open_model, far) > WIDE_MAX_FLIPS
    assert np.array_equal(sample_betas(np.random.default_rng(4), open_model, mode="wide"),
                          sample_betas(np.random.default_rng(4), open_model, mode="wide"))


def test_adult_mode_is_the_default_draw(open_model):
    for seed in range(5):
        assert np.array_equal(sample_betas(np.random.default_rng(seed), open_model),
                              sample_betas(np.random.default_rng(seed), open_model, mode="adult"))
    with pytest.raises(ValueError, match="valid: \\['adult', 'wide', 'child'\\]"):
        sample_betas(np.random.default_rng(0), open_model, mode="giant")


def _head_share(model, B: np.ndarray) -> np.ndarray:
    """(top of head - neck joint height) / rest stature, per shape: a child's head is a larger share."""
    p = model.zero_params(len(B))
    p.betas = torch.as_tensor(B, dtype=model.dtype)
    with torch.no_grad():
        v = model.rest_vertices(p).numpy().astype(np.float64)
        j = model.rest_joints(model._coeffs(p)).numpy().astype(np.float64)
    neck = model.joint_names.index("neck")
    top, sole = v[:, :, 1].max(1), v[:, :, 1].min(1)
    return (top - j[:, neck, 1]) / (top - sole)


def test_child_mode_draws_children_proportions(open_model):
    """``mode="child"``: children's statures and a child's larger head share."""
    from omnifit_data.synth.shapes import WIDE_MAX_FLIPS, child_bank, flipped_faces

    rng = np.random.default_rng(2)
    C = np.stack([sample_betas(rng, open_model, mode="child") for _ in range(60)])
    assert C.shape == (60, open_model.num_betas) and np.isfinite(C).all()
    s = statures(open_model, C)
    assert s.min() < 1.2 and s.max() > 1.6 and (s < STATURE_RANGE_M[0]).mean() > 0.4  # mostly below the adult range
    assert max(flipped_faces(open_model, b) for b in C[:20]) <= WIDE_MAX_FLIPS
    # a young child's head is a larger share of the stature than a typical adult's (about 0.175 against 0.148)
    A = np.stack([sample_betas(np.random.default_rng(100 + i), open_model) for i in range(40)])
    young = C[s < 1.3]
    assert len(young) >= 8
    assert np.median(_head_share(open_model, young)) > np.median(_head_share(open_model, A)) + 0.015
    # a draw is a bank child plus jitter: near a bank row, not on it
    bank = child_bank()
    d = np.linalg.norm(bank[None] - C[:, None, : bank.shape[1]], axis=-1).min(1)
    assert np.all(d > 1e-3) and np.median(d) < 0.5 * np.median(np.linalg.norm(bank - bank.mean(0), axis=1))
    assert np.array_equal(sample_betas(np.random.default_rng(5), open_model, mode="child"),
                          sample_betas(np.random.default_rng(5), open_model, mode="child"))


def test_child_mode_needs_the_open_model(tiny_npz):
    with pytest.raises(ValueError, match="shape mode 'child' needs the open body model"):
        sample_betas(np.random.default_rng(0), load_body_model(tiny_npz), mode="child")


def test_the_shard_schema_takes_the_childrens_coefficients():
    """Bank children (shape: child) reach coefficients of 10-11 with their jitter: `omnifit data verify` must take
    them (a range of +-10, the axis-angle one, failed 3 of 16 shards of a generated set)."""
    from omnifit_data.shards.schema import FIELDS
    from omnifit_data.synth.shapes import CHILD_JITTER, child_bank

    kind, lo, hi = next(f for f in FIELDS if f.name == "params/betas").check
    bank = child_bank()
    reach = np.abs(bank).max() + 6 * CHILD_JITTER * bank.std(0).max()  # six sigma of jitter beyond the bank
    assert kind == "range" and -lo == hi and hi > reach and np.abs(bank).max() > 10
