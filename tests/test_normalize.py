"""Normalisation to [-0.9, 0.9] and the scale-distortion mode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifit_data.synth import normalize as nz


def test_longest_axis_spans_minus_to_plus_09():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [0.3, 0.9, 0.2] + [1.0, -2.0, 0.5]
    c, S = nz.normalization(pts)
    x = nz.normalize(pts, c, S)
    assert x[:, 1].min() == pytest.approx(-0.9, abs=1e-12) and x[:, 1].max() == pytest.approx(0.9, abs=1e-12)
    assert np.abs(x).max() == pytest.approx(0.9, abs=1e-12)
    assert np.allclose(0.5 * (x.min(0) + x.max(0)), 0.0, atol=1e-12)
    assert np.allclose(nz.denormalize(x, c, S), pts, atol=1e-12)
    assert S == pytest.approx((pts[:, 1].max() - pts[:, 1].min()) / 1.8)


def test_normalisation_is_invariant_to_distortion():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(300, 3))
    c, S = nz.normalization(pts)
    for k in (0.3, 1.0, 2.7):
        obs = nz.distort(pts, c, k)
        c2, S2 = nz.normalization(obs)
        assert np.allclose(c2, c) and S2 == pytest.approx(k * S)
        # the normalised input is the same; the metric body is c + (obs - c) / k
        assert np.allclose(nz.normalize(obs, c2, S2), nz.normalize(pts, c, S))
        assert np.allclose(nz.denormalize(nz.normalize(obs, c, k * S), c, S), pts)


def test_distortion_factor_is_log_uniform_in_range():
    rng = np.random.default_rng(2)
    k = np.array([nz.sample_distortion(rng, (0.3, 3.0)) for _ in range(4000)])
    assert k.min() >= 0.3 and k.max() <= 3.0
    logs = np.log(k)
    # log-uniform: mean of log k is the midpoint, quartiles evenly spaced
    assert abs(logs.mean() - 0.5 * (math.log(0.3) + math.log(3.0))) < 0.05
    assert abs(np.mean(k < 1.0) - 0.5) < 0.03
    assert nz.sample_distortion(rng, None) == 1.0
    assert nz.sample_distortion(rng, (2.0, 2.0)) == 2.0


def test_bad_input():
    with pytest.raises(ValueError, match="zero extent"):
        nz.normalization(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="Nx3"):
        nz.normalization(np.zeros((4, 2)))
