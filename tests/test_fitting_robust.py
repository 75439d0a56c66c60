"""Tests of the fitters on predicted-like landmarks: robust kernels, noise-scaled priors, stopping,
scoped thread settings, bad options."""

from __future__ import annotations

import math

import numpy as np
import pytest
import threadpoolctl
import torch

from omnifit_data.body import load_body_model
from omnifit_model.fitting import LMOptions, Priors, ScanOptions, fit_to_landmarks, v2v
from omnifit_model.fitting import robust as rk
from omnifit_model.fitting.priors import COEF0, add_priors, noise_level, noise_precision
from omnifit_model.fitting.threads import scoped_threads
from omnifit_model.testing.bodies import perturb_landmarks, random_bodies

NO_PRIORS = Priors(noise_shape=0, noise_expression=0, noise_body=0, noise_face=0, noise_hands=0)


@pytest.fixture(scope="module")
def model():
    return load_body_model("open")


@pytest.fixture(scope="module")
def ids(model):
    return model.landmarks(600).indices


@pytest.fixture(scope="module")
def bodies(model, ids):
    p = random_bodies(model, 4, torch.Generator().manual_seed(123), eye_max_angle=0.0)
    with torch.no_grad():
        out = model(p)
    return out, out.vertices[:, ids].double()


@pytest.fixture(scope="module")
def exact_fit(model, ids, bodies):
    return fit_to_landmarks(model, bodies[1], ids)


# -- kernels -------------------------------------------------------------------------------------------
def test_kernel_golden_values():
    s = 0.03
    r2 = np.array([0.0, s * s, 4 * s * s])
    np.testing.assert_allclose(rk.rho("none", r2, s), r2, rtol=0, atol=0)
    np.testing.assert_allclose(rk.rho("geman_mcclure", r2, s), [0.0, 0.00045, 0.00072], rtol=1e-12)
    np.testing.assert_allclose(rk.rho("cauchy", r2, s), [0.0, 0.0009 * math.log(2), 0.0009 * math.log(5)], rtol=1e-12)
    np.testing.assert_allclose(rk.irls_weight("geman_mcclure", r2, s), [1.0, 0.25, 0.04], rtol=1e-12)
    np.testing.assert_allclose(rk.irls_weight("cauchy", r2, s), [1.0, 0.5, 0.2], rtol=1e-12)
    np.testing.assert_allclose(rk.irls_weight("none", r2, s), [1.0, 1.0, 1.0])


@pytest.mark.parametrize("kernel", rk.KERNELS)
def test_irls_weight_is_the_kernels_derivative(kernel):
    """IRLS weights are d rho / d r2 (autograd of the torch path) and numpy and torch agree."""
    r2 = torch.tensor([1e-6, 4e-4, 9e-4, 0.01, 0.25], dtype=torch.float64, requires_grad=True)
    (d,) = torch.autograd.grad(rk.rho(kernel, r2, 0.03).sum(), r2)
    torch.testing.assert_close(d, torch.as_tensor(rk.irls_weight(kernel, r2.detach().numpy(), 0.03)), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"robust_scale": 0.0}, "robust_scale"),
        ({"robust_scale": -0.01}, "robust_scale"),
        ({"robust_scale": float("nan")}, "robust_scale"),
        ({"robust_scale": float("inf")}, "robust_scale"),
        ({"robust_scale": "3cm"}, "robust_scale"),
        ({"robust": "huber"}, "robust"),
        ({"robust": None}, "robust"),
        ({"threads": 0}, "threads"),
        ({"threads": 1.5}, "threads"),
    ],
)
def test_bad_robust_options_are_clear_errors(kw, field):
    with pytest.raises(ValueError, match=rf"LMOptions\.{field} "):
        LMOptions(**kw)
    if field.startswith("robust"):
        with pytest.raises(ValueError, match=rf"ScanOptions\.{field} "):
            ScanOptions(**kw)


def test_empty_batch_is_a_clear_error(model, ids):
    with pytest.raises(ValueError, match="batch is empty"):
        fit_to_landmarks(model, np.zeros((0, len(ids), 3)), ids)


def test_bad_noise_prior_is_a_clear_error():
    with pytest.raises(ValueError, match="Priors.noise_hands"):
        Priors(noise_hands=-1.0)
    with pytest.raises(ValueError, match="Priors.noise_shape"):
        Priors(noise_shape=float("nan"))


# -- priors --------------------------------------------------------------------------------------------
def test_diagonal_priors_cost_gradient_and_hessian():
    """The per-body diagonal L2 term: cost sum d x^2, half-gradient d x, half-Hessian diag(d), root untouched."""
    g = torch.Generator().manual_seed(0)
    B, K = 2, 26
    P = COEF0 + K
    x = torch.randn(B, P, generator=g, dtype=torch.float64)
    prec = noise_precision(Priors(), 16, 10)
    assert prec.shape == (P,) and float(prec[:6].abs().sum()) == 0.0
    assert float(prec[3 + 3 * 30]) == Priors().noise_hands and float(prec[COEF0]) == Priors().noise_shape
    lvl = torch.from_numpy(noise_level(np.array([3e-4, 0.0]), np.array([600, 600])))
    torch.testing.assert_close(lvl, torch.tensor([3e-4 / 1800, 0.0], dtype=torch.float64))
    D = lvl[:, None] * prec
    H, gr = torch.zeros(B, P, P, dtype=torch.float64), torch.zeros(B, P, dtype=torch.float64)
    cost = add_priors(x, NO_PRIORS, H, gr, diag=D)
    torch.testing.assert_close(cost, (D * x * x).sum(1), rtol=1e-12, atol=0)
    torch.testing.assert_close(gr, D * x, rtol=1e-12, atol=0)
    torch.testing.assert_close(H, torch.diag_embed(D), rtol=1e-12, atol=0)
    assert float(cost[1]) == 0.0  # an exact fit (no data cost) has no prior


# -- fits ----------------------------------------------------------------------------------------------
def test_robust_default_keeps_exact_fits_exact(model, ids, bodies, exact_fit):
    out, lm = bodies
    e = v2v(exact_fit.vertices.double(), out.vertices.double()) * 100
    assert float(e.median()) < 0.02 and float(e.max()) < 0.05, e
    ls = fit_to_landmarks(model, lm, ids, options=LMOptions(robust="none"), priors=NO_PRIORS)
    d = v2v(exact_fit.vertices.double(), ls.vertices.double()) * 100
    assert float(d.max()) < 0.02, d  # the robust fit is the least-squares one on exact input


def test_a_few_far_outliers_barely_move_the_fit(model, ids, bodies, exact_fit):
    out, lm = bodies
    bad = lm.clone()
    pick = torch.tensor([5, 77, 150, 222, 301, 388, 420, 480, 530, 590])  # head, body and hands
    d = torch.randn(lm.shape[0], pick.numel(), 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    bad[:, pick] += 0.3 * d / d.norm(dim=-1, keepdim=True)  # 30 cm off
    robust = fit_to_landmarks(model, bad, ids)
    moved = v2v(robust.vertices.double(), exact_fit.vertices.double()) * 100
    assert float(moved.max()) < 0.05, moved  # cm
    plain = fit_to_landmarks(model, bad, ids, options=LMOptions(robust="none"), priors=NO_PRIORS)
    moved_plain = v2v(plain.vertices.double(), exact_fit.vertices.double()) * 100
    assert float(moved_plain.min()) > 10 * float(moved.max()), (moved, moved_plain)
    # the displaced landmarks keep their large residuals: the fit did not follow them
    assert float(robust.residuals[:, pick].min()) > 0.25


def test_many_outliers_do_not_stop_a_fit_at_its_least_squares_start(model, ids):
    """20 % of the landmarks 15 cm off: the start's least-squares step is pulled by them and rejected by the robust
    cost; the solver then linearises with the robust weights instead of creeping on with damped least-squares steps
    (which gained less than ``tol`` and ended 2 of these 32 bodies at 3.7 and 5.0 cm)."""
    p = random_bodies(model, 64, torch.Generator().manual_seed(0), max_angle=math.pi / 4, eye_max_angle=0.0)  # bench_fitting's
    with torch.no_grad():
        out = model(p)
    lm = perturb_landmarks(out.vertices[:, ids].double(), torch.Generator().manual_seed(105), 0.01, 0.2, 0.15)[:32]
    res = fit_to_landmarks(model, lm, ids, options=LMOptions(tol=3e-2))  # the default tol, stated: the rule matters there
    e = v2v(res.vertices.double(), out.vertices[:32].double()) * 100
    assert float(e.max()) < 0.8 and float(e.mean()) < 0.6, e


def test_noisy_landmarks_stop_early_and_the_priors_help(model, ids, bodies):
    out, lm = bodies
    noisy = perturb_landmarks(lm, torch.Generator().manual_seed(7), sigma=0.01)
    res = fit_to_landmarks(model, noisy, ids)
    e = v2v(res.vertices.double(), out.vertices.double()) * 100
    assert res.iterations < 15 and bool(res.converged.all()), res.iterations
    old = fit_to_landmarks(model, noisy, ids, options=LMOptions(robust="none", tol=1e-6), priors=NO_PRIORS)
    e_old = v2v(old.vertices.double(), out.vertices.double()) * 100
    assert float(e.mean()) < 0.9 * float(e_old.mean()) and float(e.mean()) < 0.62, (e, e_old)


def test_confidence_weights_combine_with_the_kernel(model, ids, bodies, exact_fit):
    """Zero-confidence landmarks are ignored however far off; positive weights still fit exactly."""
    _, lm = bodies
    bad = lm.clone()
    bad[:, :20] += 1.0
    w = torch.ones(lm.shape[:2], dtype=torch.float64) * torch.linspace(0.5, 2.0, lm.shape[1], dtype=torch.float64)
    w[:, :20] = 0.0
    res = fit_to_landmarks(model, bad, ids, weights=w)
    d = v2v(res.vertices.double(), exact_fit.vertices.double()) * 100
    assert float(d.max()) < 0.02, d


def test_perturb_landmarks_is_deterministic_and_exact_in_distance(bodies):
    _, lm = bodies
    a = perturb_landmarks(lm, torch.Generator().manual_seed(1), 0.0, 0.05, 0.15)
    b = perturb_landmarks(lm, torch.Generator().manual_seed(1), 0.0, 0.05, 0.15)
    assert torch.equal(a, b)
    dist = (a - lm).norm(dim=-1)
    moved = dist > 1e-9
    assert (moved.sum(1) == round(0.05 * lm.shape[1])).all()
    torch.testing.assert_close(dist[moved], torch.full_like(dist[moved], 0.15))
    with pytest.raises(ValueError, match="outlier_fraction"):
        perturb_landmarks(lm, torch.Generator(), 0.0, 1.5)


# -- threads -------------------------------------------------------------------------------------------
def _thread_state():
    return torch.get_num_threads(), sorted((i["internal_api"], i["prefix"], i["num_threads"]) for i in threadpoolctl.threadpool_info())


def test_fit_leaves_the_callers_thread_settings_unchanged(model, ids, bodies):
    _, lm = bodies
    before_torch = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with threadpoolctl.threadpool_limits(limits=2):
            state = _thread_state()
            fit_to_landmarks(model, lm[:1], ids)
            assert _thread_state() == state
            with pytest.raises(ValueError):  # a call that fails leaves them alone too
                fit_to_landmarks(model, lm[:1], ids, weights=torch.zeros(1, lm.shape[1]))
            assert _thread_state() == state
    finally:
        torch.set_num_threads(before_torch)


def test_scoped_threads_sets_and_restores():
    before = _thread_state()
    with scoped_threads(1):
        assert torch.get_num_threads() == 1
        assert all(i["num_threads"] == 1 for i in threadpoolctl.threadpool_info())
    assert _thread_state() == before
    with pytest.raises(RuntimeError), scoped_threads(1):
        raise RuntimeError("boom")
    assert _thread_state() == before
    with scoped_threads(None):
        assert _thread_state() == before
