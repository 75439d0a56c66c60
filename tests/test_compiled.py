"""The compiled solver kernels (omnifit_model.fitting.kernels) against their numpy and torch references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.body import load_body_model
from omnifit_model.fitting import LMOptions, fit_to_landmarks, kernels, v2v
from omnifit_model.fitting.jacobian import SubsetKinematics, pack_params, unpack_params
from omnifit_model.testing.bodies import perturb_landmarks, random_bodies

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


@pytest.fixture(scope="module")
def model():
    return load_body_model("open")


@pytest.fixture(scope="module")
def ids(model):
    return np.asarray(model.landmarks(600).indices)


@pytest.fixture(scope="module")
def x(model):
    kin = SubsetKinematics(model, np.arange(10))
    x = pack_params(random_bodies(model, 4, torch.Generator().manual_seed(7)), kin.num_coeffs).double()
    x[0, 3:6] = 0.0  # a root at exactly zero angle
    x[1, 6:9] = 1e-9  # and a joint below the small-angle threshold
    x[2, 9:12] = torch.tensor([0.0, 0.0, 3.1], dtype=torch.float64)  # and one near pi
    return x


def test_compiled_pose_equals_numpy(model, ids, x):
    kc, kn = SubsetKinematics(model, ids), SubsetKinematics(model, ids, compiled=False)
    assert kc.compiled and not kn.compiled
    a, b = kc.pose_state(x), kn.pose_state(x)
    for name, u, w in zip(("theta", "rot", "P", "R", "rel", "t", "A", "verts", "joints"), a.astuple(), b.astuple()):
        assert u.shape == w.shape, name
        torch.testing.assert_close(u, w, atol=1e-14, rtol=0, msg=name)
    # with the caller's rotations
    torch.testing.assert_close(kc.pose_state(x, b.rot).verts, b.verts, atol=1e-14, rtol=0)


@pytest.mark.parametrize("ne_dtype", [torch.float64, torch.float32])
def test_compiled_normal_equations_equal_numpy(model, ids, x, ne_dtype):
    """Cost, H, g and the step map of the kernel equal the numpy reference (which a test in test_fitting.py checks
    against the dense Jacobian), with zero-weight slots and weights of any size."""
    kc, kn = SubsetKinematics(model, ids, ne_dtype=ne_dtype), SubsetKinematics(model, ids, ne_dtype=ne_dtype, compiled=False)
    g = torch.Generator().manual_seed(8)
    st = kc.pose_state(x)
    tg = st.verts + 0.05 * torch.randn(st.verts.shape, generator=g, dtype=torch.float64)
    sw = torch.rand(x.shape[0], kc.num_slots, generator=g, dtype=torch.float64) * torch.as_tensor(kc._slot_valid_np)
    sw[0, ::3] = 0.0
    a = kc.normal_equations_slots(x, tg, sw, st)
    b = kn.normal_equations_slots(x, tg, sw, kn.pose_state(x))
    tol = 1e-12 if ne_dtype == torch.float64 else 1e-6
    for name, u, w in zip(("cost", "H", "g", "Minv"), a, b):
        assert u.dtype == w.dtype and u.shape == w.shape, name
        scale = float(w.double().abs().max())
        assert float((u.double() - w.double()).abs().max()) <= tol * scale, name
    H = a[1].double()
    torch.testing.assert_close(H, H.transpose(1, 2), atol=0, rtol=0)  # exactly symmetric


def test_compiled_skin_equals_forward_with_transforms(model, ids, x):
    kin = SubsetKinematics(model, ids)
    st = kin.pose_state(x)
    lay = kernels.skin_layout(model.v_template.numpy(), model.dirs.numpy(), model.weights.numpy())
    got = kernels.skin(lay, x[:, 3 + 3 * 55 :].numpy(), x[:, :3].numpy(), st.rel.numpy())
    with torch.no_grad():
        ref = model.forward_with_transforms(unpack_params(x, kin.num_betas).to(model.dtype), st.rot, st.P, st.rel)
    assert got.dtype == np.float32 and got.shape == tuple(ref.vertices.shape)
    np.testing.assert_allclose(got, ref.vertices.numpy(), atol=2e-6, rtol=0)


def test_compiled_fit_equals_numpy_fit(model, ids):
    """The whole fast fit with the kernels equals the numpy solver's (the same iterations, the same body to
    float32 rounding), on noisy landmarks with outliers."""
    p = random_bodies(model, 4, torch.Generator().manual_seed(9), eye_max_angle=0.0)
    with torch.no_grad():
        gt = model(p)
    lm = perturb_landmarks(gt.vertices[:, ids].double(), torch.Generator().manual_seed(10), 0.01, 0.05, 0.15)
    a = fit_to_landmarks(model, lm, ids)
    from omnifit_model.fitting import fixed_scale

    cache = model.__dict__.get("_omnifit_fit_kin", {})
    key = torch.as_tensor(ids).numpy().tobytes()
    saved = cache.get(key)
    cache[key] = SubsetKinematics(model, ids, compiled=False)
    try:
        b = fit_to_landmarks(model, lm, ids)
    finally:
        if saved is None:
            cache.pop(key, None)
        else:
            cache[key] = saved
    assert fixed_scale._kinematics(model, torch.as_tensor(ids)).compiled
    assert a.iterations == b.iterations
    assert float((a.vertices - b.vertices).abs().max()) < 1e-4  # metres
    assert float(v2v(a.vertices, gt.vertices).mean()) < 0.01
    # the exact-landmark accuracy holds with the kernels
    c = fit_to_landmarks(model, gt.vertices[:, ids], ids, options=LMOptions())
    assert float(v2v(c.vertices, gt.vertices).median()) < 2e-4


def test_kernel_layout_checks_its_tree():
    w = np.ones((2, 3)) / 3
    with pytest.raises(ValueError, match="parents"):
        kernels.kernel_layout(np.array([-1, 2, 0]), w)
    with pytest.raises(ValueError, match="skin weight"):
        kernels.kernel_layout(np.array([-1, 0, 1]), np.array([[1.0, 0, 0], [0, 0, 0]]))
    lay = kernels.kernel_layout(np.array([-1, 0, 1]), np.array([[0.0, 0.5, 0.5], [1.0, 0, 0]]))
    assert lay.cover.tolist() == [1, 0]  # the deepest joint above every influence
    assert lay.ex_joint.tolist() == [2]  # joint 2 lies below the first slot's cover


def test_environment_switch_runs_the_numpy_solver():
    """``OMNIFIT_COMPILED=0`` (documented in README) turns the kernels off for the whole process, and the fit
    still works there, through the numpy reference."""
    import os
    import subprocess
    import sys

    code = (
        "import torch\n"
        "from omnifit_data.body import load_body_model\n"
        "from omnifit_model.fitting import fit_to_landmarks, kernels, so3\n"
        "from omnifit_model.fitting.fixed_scale import _kinematics\n"
        "m = load_body_model('open'); ids = m.landmarks(600).indices\n"
        "lm = m(m.zero_params(1)).vertices[:, ids].detach()\n"
        "fit = fit_to_landmarks(m, lm, ids)\n"
        "assert not kernels.AVAILABLE and not so3.COMPILED\n"
        "assert not _kinematics(m, torch.as_tensor(ids)).compiled\n"
        "print(float(fit.residuals.mean()))\n"
    )
    env = {**os.environ, "OMNIFIT_COMPILED": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout.strip().splitlines()[-1]) < 1e-3  # metres: the rest pose is fitted exactly
