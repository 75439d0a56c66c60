"""Tests of omnifit_model.fitting: Jacobians, solvers, scan baseline, bad input, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from omnifit_data.body import BodyParams, load_body_model
from omnifit_data.body.lbs import batch_rodrigues
from omnifit_model.fitting import (
    PAPER_SCHEDULE,
    LMOptions,
    ScanOptions,
    fit_to_landmarks,
    fit_to_points,
    mean_body_at_centroid,
    mpjpe,
    so3,
    v2v,
)
from omnifit_model.fitting.jacobian import SubsetKinematics, pack_params, unpack_params
from omnifit_model.fitting.so3 import (
    det3,
    inverse_left_jacobian_so3,
    kabsch,
    left_jacobian_so3,
    matrix_to_axis_angle,
    rotation_from_cov,
    skew,
)
from omnifit_model.fitting.starts import rigid_alignment, segment_init_with_state
from omnifit_model.testing.bodies import offset_surface_points, random_bodies

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "fixtures" / "tiny_smplx.npz"


@pytest.fixture(scope="session")
def open_model():
    return load_body_model("open")


@pytest.fixture(scope="session")
def open_ids(open_model):
    return open_model.landmarks(600).indices


@pytest.fixture(scope="session")
def tiny_model():
    return load_body_model(TINY)


@pytest.fixture(scope="session")
def open_bodies(open_model, open_ids):
    p = random_bodies(open_model, 8, torch.Generator().manual_seed(123), eye_max_angle=0.0)
    with torch.no_grad():
        out = open_model(p)
    return p, out, out.vertices[:, open_ids].double()


# -- maths -------------------------------------------------------------------------------------------
def test_left_jacobian_matches_finite_differences():
    g = torch.Generator().manual_seed(0)
    r = torch.randn(5, 3, generator=g, dtype=torch.float64)
    Jl = left_jacobian_so3(r)
    R = batch_rodrigues(r)
    h = 1e-6
    for q in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[q] = h
        dR = (batch_rodrigues(r + e) - batch_rodrigues(r - e)) / (2 * h)
        W = dR @ R.transpose(-1, -2)  # = [Jl e_q]x
        w = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=-1)
        torch.testing.assert_close(w, Jl[:, :, q], atol=1e-8, rtol=0)


def test_inverse_left_jacobian_and_skew():
    g = torch.Generator().manual_seed(3)
    r = torch.randn(6, 3, generator=g, dtype=torch.float64) * torch.tensor([1e-9, 1e-4, 0.3, 1.0, 2.0, 3.0], dtype=torch.float64)[:, None]
    eye = torch.eye(3, dtype=torch.float64).expand(6, 3, 3)
    torch.testing.assert_close(inverse_left_jacobian_so3(r) @ left_jacobian_so3(r), eye, atol=1e-12, rtol=0)
    v = torch.randn(4, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close((skew(r[:4]) @ v.unsqueeze(-1)).squeeze(-1), torch.linalg.cross(r[:4], v), atol=1e-14, rtol=0)


def test_world_frame_step_map(open_model, open_ids):
    """The solver's pose unknowns are world-frame rotations of each joint's subtree: the step map
    turns them into axis-angle changes that move the landmarks as the world-frame Jacobian predicts."""
    kin = SubsetKinematics(open_model, open_ids[::4])
    g = torch.Generator().manual_seed(8)
    x = 0.4 * torch.randn(1, kin.num_params, generator=g, dtype=torch.float64)
    st = kin.pose_state(x)
    d = torch.zeros(1, kin.num_params, dtype=torch.float64)
    k = 18  # left elbow: its whole subtree turns about the elbow joint
    w = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64) * 1e-6
    d[:, 3 + 3 * k : 6 + 3 * k] = w
    step = kin.params_step(d, kin.step_map(st.theta, st.R))
    moved = kin.pose_state(x + step).verts - st.verts  # BxLx3 slot order
    u = st.verts - st.joints[:, k : k + 1]  # lever arm about the elbow (only subtree vertices move)
    expect = torch.linalg.cross(w.expand_as(u[0]), u[0]).unsqueeze(0) * kin.W[:, k].view(1, -1, 1)
    # vertices skinned fully inside the subtree follow the rigid rotation exactly (to first order)
    inside = kin.W[:, k] > 1 - 1e-9
    assert int(inside.sum()) > 5
    torch.testing.assert_close(moved[:, inside], expect[:, inside], atol=1e-11, rtol=0)


def test_axis_angle_round_trip_including_near_pi():
    g = torch.Generator().manual_seed(1)
    axis = torch.randn(200, 3, generator=g, dtype=torch.float64)
    axis = axis / axis.norm(dim=1, keepdim=True)
    angle = torch.linspace(0.0, math.pi - 1e-7, 200, dtype=torch.float64)[:, None]
    r = axis * angle
    back = matrix_to_axis_angle(batch_rodrigues(r))
    torch.testing.assert_close(batch_rodrigues(back), batch_rodrigues(r), atol=1e-6, rtol=0)
    torch.testing.assert_close(back[:150], r[:150], atol=1e-9, rtol=0)


def test_kabsch_recovers_a_rigid_motion_with_weights():
    g = torch.Generator().manual_seed(2)
    src = torch.randn(2, 30, 3, generator=g, dtype=torch.float64)
    R = batch_rodrigues(torch.tensor([[0.3, -1.2, 2.0], [3.0, 0.1, 0.0]], dtype=torch.float64))
    t = torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.5]], dtype=torch.float64)
    tgt = src @ R.transpose(1, 2) + t[:, None]
    w = torch.ones(2, 30, dtype=torch.float64)
    tgt[:, :5] += 10.0  # outliers with zero weight
    w[:, :5] = 0
    R2, t2 = kabsch(src, tgt, w)
    torch.testing.assert_close(R2, R, atol=1e-10, rtol=0)
    torch.testing.assert_close(t2, t, atol=1e-10, rtol=0)


@pytest.mark.parametrize("path", ["small-compiled", "svd-numpy", "svd-torch", "eigh"])
def test_rotation_from_cov_is_the_best_proper_rotation(path, monkeypatch):
    """Every path: reflected and degenerate covariances still give det +1 rotations, each at least as
    good (tr R^T C) as any of 2000 random rotations, and equal to the SVD form of Kabsch where that is
    unique; det3 equals LAPACK's determinant."""
    if path == "small-compiled" and not so3.COMPILED:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(so3, "SMALL_BATCH", 0 if path == "eigh" else 1000)
    monkeypatch.setattr(so3, "COMPILED", path == "small-compiled")
    g = torch.Generator().manual_seed(6)
    C = torch.randn(60, 3, 3, generator=g, dtype=torch.float64)
    C[:10] = -C[:10]
    C[10:15, :, 2] = C[10:15, :, 1]  # rank 2
    C[15:20] = torch.randn(5, 3, 1, generator=g, dtype=torch.float64) @ torch.randn(5, 1, 3, generator=g, dtype=torch.float64)  # rank 1
    C[20] = 0.0
    C[21] = torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(det3(C), torch.linalg.det(C), atol=1e-12, rtol=0)
    np.testing.assert_allclose(det3(C.numpy()), np.linalg.det(C.numpy()), atol=1e-12, rtol=0)
    R = rotation_from_cov(C.requires_grad_(path == "svd-torch")).detach()
    C = C.detach()
    eye = torch.eye(3, dtype=torch.float64).expand(60, 3, 3)
    torch.testing.assert_close(R @ R.transpose(1, 2), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(60, dtype=torch.float64), atol=1e-12, rtol=0)
    Q = batch_rodrigues(torch.randn(2000, 3, generator=g, dtype=torch.float64) * 2)
    best = (R * C).sum((1, 2))
    others = torch.einsum("qij,bij->bq", Q, C)
    assert bool((best[:, None] >= others - 1e-9).all())
    U, _, Vh = torch.linalg.svd(C)
    d = torch.linalg.det(U @ Vh)
    ref = U @ torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1)) @ Vh
    unique = torch.ones(60, dtype=torch.bool)
    unique[15:21] = False
    torch.testing.assert_close(R[unique], ref[unique], atol=1e-12, rtol=0)
    Rn = rotation_from_cov(C.numpy())  # numpy in, numpy out
    assert isinstance(Rn, np.ndarray)
    torch.testing.assert_close(torch.from_numpy(Rn)[unique], ref[unique], atol=1e-12, rtol=0)
    torch.testing.assert_close(R[21], torch.eye(3, dtype=torch.float64))


def test_errors_golden_values():
    a = torch.zeros(1, 2, 3, dtype=torch.float64)
    b = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    assert float(v2v(a, b)) == pytest.approx(3.0)
    assert float(mpjpe(a, b)) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="BxNx3"):
        v2v(a, b[:, :1])


# -- kinematics and Jacobians ------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["tiny", "open"])
def test_subset_forward_equals_forward_subset(which, tiny_model, open_model, open_ids):
    model = tiny_model if which == "tiny" else open_model
    ids = np.arange(0, model.num_vertices, 3) if which == "tiny" else open_ids
    kin = SubsetKinematics(model, ids)
    x = 0.4 * torch.randn(3, kin.num_params, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    st = kin.evaluate(x, with_jacobian=False)
    ref = model.forward_subset(unpack_params(x, kin.num_betas).to(model.dtype), ids)
    torch.testing.assert_close(st.vertices, ref.vertices.double(), atol=2e-6, rtol=0)
    torch.testing.assert_close(st.joints, ref.joints.double(), atol=2e-6, rtol=0)
    torch.testing.assert_close(pack_params(unpack_params(x, kin.num_betas), kin.num_coeffs), x)


def test_pointer_jumping_fk_equals_lbs(open_model, open_ids):
    from omnifit_data.body.lbs import batch_rigid_transform

    kin = SubsetKinematics(open_model, open_ids[:10])
    g = torch.Generator().manual_seed(11)
    rot = batch_rodrigues(torch.randn(3, 55, 3, generator=g, dtype=torch.float64))
    J = torch.randn(3, 55, 3, generator=g, dtype=torch.float64)
    for a, b in zip(kin._forward_kinematics(rot.numpy(), J.numpy()), batch_rigid_transform(rot, J, open_model.parents)):
        torch.testing.assert_close(torch.from_numpy(a), b, atol=1e-12, rtol=0)


def test_host_rodrigues_equals_lbs():
    from omnifit_model.fitting.so3 import rodrigues

    g = torch.Generator().manual_seed(12)
    r = torch.randn(200, 3, generator=g, dtype=torch.float64) * 2
    r[:3] = torch.tensor([[0.0, 0.0, 0.0], [1e-9, -2e-9, 0.0], [0.0, 0.0, 3.1]], dtype=torch.float64)
    torch.testing.assert_close(torch.from_numpy(rodrigues(r.numpy())), batch_rodrigues(r), atol=1e-14, rtol=0)


@pytest.mark.parametrize("which", ["tiny", "open"])
def test_analytic_jacobian_matches_forward_mode(which, tiny_model, open_model, open_ids):
    """The analytic LBS Jacobian (with pose correctives for the tiny SMPL-X fixture) equals jacfwd of the
    body model's own (torch, float64) forward."""
    model = load_body_model(TINY if which == "tiny" else "open", dtype=torch.float64)
    ids = np.arange(0, model.num_vertices, 5) if which == "tiny" else open_ids[::6]
    kin = SubsetKinematics(model, ids)
    assert (kin.posedirs is not None) == (which == "tiny")
    x = 0.5 * torch.randn(2, kin.num_params, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    jac = kin.evaluate(x).jacobian
    for b in range(2):
        ref = torch.func.jacfwd(lambda xx: model(unpack_params(xx[None], kin.num_betas)).vertices[0, ids])(x[b])
        torch.testing.assert_close(jac[b], ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("which,layout", [("tiny", {}), ("open", {}), ("open", {"compiled": False}), ("open", {"chunk": 4, "max_explicit": 0, "compiled": False}),
                                          ("open", {"chunk": 64, "max_explicit": 12, "compiled": False})])
def test_normal_equations_match_dense_jacobian(which, layout, tiny_model, open_model, open_ids):
    """The slot normal equations (the compiled kernel where numba is installed, and the numpy reference with
    cover-path moments + explicit joints in any chunk layout) equal J^T W J."""
    model = tiny_model if which == "tiny" else open_model
    ids = np.arange(model.num_vertices) if which == "tiny" else open_ids
    kin = SubsetKinematics(model, ids, ne_dtype=torch.float64, **layout)
    if "chunk" in layout:
        G, rmax, ce = kin.slot_shape
        assert rmax <= layout["chunk"] and ce >= 1
    g = torch.Generator().manual_seed(5)
    B, M = 2, len(ids)
    x = 0.4 * torch.randn(B, kin.num_params, generator=g, dtype=torch.float64)
    tg = torch.randn(B, M, 3, generator=g, dtype=torch.float64)
    sw = torch.rand(B, M, generator=g, dtype=torch.float64)
    cost, H, grad = kin.normal_equations(x, tg, sw)
    st = kin.evaluate(x)
    r = ((st.vertices - tg) * sw[..., None]).reshape(B, -1)
    Jw = (st.jacobian * sw[..., None, None]).reshape(B, 3 * M, -1)
    torch.testing.assert_close(H, Jw.transpose(1, 2) @ Jw, atol=1e-9, rtol=1e-12)
    torch.testing.assert_close(grad, (Jw.transpose(1, 2) @ r[..., None]).squeeze(-1), atol=1e-9, rtol=1e-12)
    torch.testing.assert_close(cost, (r * r).sum(1), atol=1e-9, rtol=1e-12)


# -- landmark fitting -----------------------------------------------------------------------------------
def test_fast_fit_exact_landmarks_open_model(open_model, open_ids, open_bodies):
    _, gt, lm = open_bodies
    res = fit_to_landmarks(open_model, lm, open_ids)
    e = v2v(res.vertices.double(), gt.vertices.double()) * 100
    j = mpjpe(res.joints.double(), gt.joints.double()) * 100
    assert res.residuals.shape == (8, 600)
    assert float(e.median()) < 0.02 and float(e.max()) < 0.1, e
    assert float(j.median()) < 0.02 and float(j.max()) < 0.1, j
    assert bool(res.converged.all())
    assert res.iterations <= LMOptions().max_iters and res.wall_time > 0
    # deterministic: same inputs, bitwise-identical parameters
    res2 = fit_to_landmarks(open_model, lm, open_ids)
    assert torch.equal(res.params.body_pose, res2.params.body_pose)


def test_fast_fit_with_pose_correctives_tiny_fixture(tiny_model):
    """A real SMPL-X-layout file with posedirs goes through the same code path and is recovered."""
    ids = np.arange(tiny_model.num_vertices)
    p = random_bodies(tiny_model, 4, torch.Generator().manual_seed(6), max_angle=0.6)
    with torch.no_grad():
        gt = tiny_model(p)
    res = fit_to_landmarks(tiny_model, gt.vertices[:, ids], ids)
    e = v2v(res.vertices.double(), gt.vertices.double()) * 100
    assert float(e.max()) < 1e-2, e
    # the pose correctives were needed: a fit without them cannot be this exact
    assert tiny_model.has_pose_correctives


def test_one_sided_weights_and_noise(open_model, open_ids, open_bodies):
    _, gt, lm = open_bodies
    from omnifit_data.body.geometry import vertex_normals

    vis = np.stack([vertex_normals(v, open_model.faces)[open_ids][:, 2] > 0 for v in gt.vertices.double().numpy()])
    w = torch.as_tensor(vis, dtype=torch.float64)
    res = fit_to_landmarks(open_model, lm[:4], open_ids, weights=w[:4])
    assert float(res.residuals[w[:4] > 0].mean()) < 1e-4  # converged on what it sees
    e = v2v(res.vertices.double(), gt.vertices[:4].double()) * 100
    assert float(e.median()) < 1.0, e
    noisy = lm[:4] + 0.01 * torch.randn(lm[:4].shape, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    e2 = v2v(fit_to_landmarks(open_model, noisy, open_ids).vertices.double(), gt.vertices[:4].double()) * 100
    assert float(e2.mean()) < 1.0, e2


def test_paper_schedule_is_the_published_one(tiny_model):
    assert [(s.steps, s.lr) for s in PAPER_SCHEDULE] == [(20, 0.5), (30, 0.5), (20, 0.2)]
    assert PAPER_SCHEDULE[0].params == ("transl",)
    assert "betas[:2]" in PAPER_SCHEDULE[1].params and "transl" not in PAPER_SCHEDULE[1].params
    ids = np.arange(tiny_model.num_vertices)
    p = random_bodies(tiny_model, 2, torch.Generator().manual_seed(8), max_angle=0.3)
    with torch.no_grad():
        gt = tiny_model(p)
    res = fit_to_landmarks(tiny_model, gt.vertices, ids, method="paper")
    assert res.iterations == 70 and res.method == "paper"
    start = (tiny_model(tiny_model.zero_params(2)).vertices - gt.vertices).norm(dim=-1).mean()
    assert float(res.residuals.mean()) < float(start)
    assert torch.count_nonzero(res.params.betas[:, 2:]).item() > 0  # stage 3 frees all betas


def test_bad_landmark_input(open_model, open_ids, open_bodies):
    lm = open_bodies[2][:1].clone()
    bad = lm.clone()
    bad[0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="landmarks contain NaN"):
        fit_to_landmarks(open_model, bad, open_ids)
    bad[0, 3, 1] = float("inf")
    with pytest.raises(ValueError, match="NaN or infinite"):
        fit_to_landmarks(open_model, bad, open_ids, method="paper")
    with pytest.raises(ValueError, match="landmark_ids has 599 ids"):
        fit_to_landmarks(open_model, lm, open_ids[:-1])
    with pytest.raises(ValueError, match=r"landmarks must have shape \[B, M, 3\]"):
        fit_to_landmarks(open_model, lm[..., :2], open_ids)
    with pytest.raises(ValueError, match="landmark_ids must lie in"):
        fit_to_landmarks(open_model, lm, np.full(600, 10**6))
    with pytest.raises(ValueError, match="weights must have shape"):
        fit_to_landmarks(open_model, lm, open_ids, weights=np.ones(5))
    with pytest.raises(ValueError, match="method must be one of"):
        fit_to_landmarks(open_model, lm, open_ids, method="slow")

    with pytest.raises(ValueError, match="LMOptions.chunk"):
        LMOptions(chunk=0)
    with pytest.raises(ValueError, match="LMOptions.solve_dtype"):
        LMOptions(solve_dtype=torch.float16)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_damped_solve_exact_on_definite_and_damps_indefinite(dtype):
    from omnifit_model.fitting.lm import _damped_solve

    g = torch.Generator().manual_seed(2)
    J = torch.randn(40, 6, generator=g, dtype=torch.float64)
    H = torch.stack([J.T @ J, torch.diag(torch.tensor([1.0, -1.0, 1.0, 2.0, 1.0, 1.0], dtype=torch.float64))])
    rhs = torch.randn(2, 6, generator=g, dtype=torch.float64)
    s = _damped_solve(H, rhs, np.zeros(2), LMOptions(), dtype)  # mu = 0: no damping where H is definite
    assert s.dtype == dtype and bool(torch.isfinite(s).all())
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(s[0].double(), -torch.linalg.solve(H[0], rhs[0]), atol=tol, rtol=tol)
    # the indefinite matrix is damped until it is positive definite: a descent direction
    assert float((s[1].double() * rhs[1]).sum()) < 0


def test_priors_pull_towards_zero_and_keep_the_fit(open_model, open_ids, open_bodies):
    """Weak priors shrink shape and pose a little and keep the fit close; a tight joint-angle
    hinge caps the fitted angles near its limit."""
    from omnifit_model.fitting.priors import Priors

    _, gt, lm = open_bodies
    lm, verts = lm[:3], gt.vertices[:3].double()
    free = fit_to_landmarks(open_model, lm, open_ids)
    weak = fit_to_landmarks(open_model, lm, open_ids, priors=Priors(betas=1e-5, pose=1e-6))
    assert float(weak.params.betas.norm()) < float(free.params.betas.norm())
    assert float(weak.params.body_pose.norm()) < float(free.params.body_pose.norm())
    assert float(v2v(weak.vertices.double(), verts).mean()) < 0.01  # metres
    # the hinge trades slowly against the data (a few per cent per step): run it to a tighter tolerance than
    # the default, which is tuned for the noise floor of predicted landmarks
    capped = fit_to_landmarks(open_model, lm, open_ids, priors=Priors(joint_limit=10.0, max_angle=0.3), options=LMOptions(tol=1e-3))
    ang = lambda r: r.params.body_pose.reshape(3, -1, 3).norm(dim=-1)  # noqa: E731
    assert float(ang(capped).max()) < 0.6 < float(ang(free).max())  # the hinge trades against the data: no hard cap


def test_weak_joint_refinement_improves_the_start(open_model, open_ids):
    """Collars, neck, feet and fingers have few landmarks of their own: the refined segment start
    puts them much closer, which saves solver iterations."""
    p = random_bodies(open_model, 16, torch.Generator().manual_seed(11), max_angle=math.pi / 4, eye_max_angle=0.0)
    with torch.no_grad():
        lm = open_model(p).vertices[:, open_ids].double()
    kin = SubsetKinematics(open_model, open_ids)
    w = torch.ones(16, len(open_ids), dtype=torch.float64)
    R, _, _ = rigid_alignment(kin, lm, w)
    truth = pack_params(p.to(torch.float64), kin.num_coeffs)

    weak = [12, 13, 14] + list(range(25, 55))  # neck, collars, fingers

    def weak_error(x):  # mean world-rotation angle error of the weakly observed joints, degrees
        def world(th):
            rot = batch_rodrigues(th.reshape(-1, 55, 3))
            out = [rot[:, 0]]
            for j in range(1, 55):
                out.append(out[int(kin.parents[j])] @ rot[:, j])
            return torch.stack(out, 1)
        Wa, Wb = world(x[:, 3:168]), world(truth[:, 3:168])
        c = (((Wa.transpose(-1, -2) @ Wb).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
        return float(torch.rad2deg(torch.acos(c[:, weak])).mean())

    x_ref, _ = segment_init_with_state(kin, lm, w, root_R=R, refine=True)
    x_old, _ = segment_init_with_state(kin, lm, w, root_R=R, refine=False)
    assert weak_error(x_ref) < 0.7 * weak_error(x_old)
    r_ref = fit_to_landmarks(open_model, lm, open_ids)
    assert bool(r_ref.converged.all()) and r_ref.iterations <= 4


def test_better_start_keeps_the_better_of_segment_and_rigid(open_model, open_ids, open_bodies):
    from omnifit_model.fitting.fixed_scale import _better_start

    lm = open_bodies[2][:4]
    kin = SubsetKinematics(open_model, open_ids)
    w = torch.ones(4, len(open_ids), dtype=torch.float64)
    xs, st = segment_init_with_state(kin, lm, w)
    x0, _ = _better_start(kin, lm, w, xs, st, good_rms=0.0)  # always compared: the segment start wins
    assert torch.equal(x0, xs)
    bad = xs.clone()
    bad[:2, 3:168] = 2.0  # two wildly wrong segment starts
    x1, st1 = _better_start(kin, lm, w, bad, kin.pose_state(bad))
    R, t, _ = rigid_alignment(kin, lm[:2], w[:2])
    from omnifit_model.fitting.starts import rigid_params

    torch.testing.assert_close(x1[:2], rigid_params(kin, R, t))
    assert torch.equal(x1[2:], bad[2:])
    torch.testing.assert_close(st1.verts, kin.pose_state(x1).verts)


def test_results_are_ordinary_tensors(open_model, open_ids, open_bodies):
    """The solver runs in inference mode; what it returns must still work with autograd and in place."""
    for lm in (open_bodies[2][:1], open_bodies[2]):
        r = fit_to_landmarks(open_model, lm, open_ids, options=LMOptions(chunk=4))
        for t in (r.params.betas, r.params.body_pose, r.vertices, r.joints, r.residuals, r.converged):
            assert not t.is_inference()
        x = r.params.body_pose.clone().requires_grad_(True)
        (x * r.params.body_pose).sum().backward()
        r.vertices.add_(0.0)


def test_chunked_solve_matches_one_batch(open_model, open_ids, open_bodies):
    """Solving in chunks (the default, for cache locality) or one body at a time gives the same fits as
    one batch (up to float32 rounding, which differs by batch in the scatters and GEMMs)."""
    lm = open_bodies[2][:5]
    a = fit_to_landmarks(open_model, lm, open_ids, options=LMOptions(chunk=2))
    b = fit_to_landmarks(open_model, lm, open_ids, options=LMOptions(chunk=64))
    c = fit_to_landmarks(open_model, lm[3:4], open_ids)
    assert a.vertices.shape == b.vertices.shape == (5, open_model.num_vertices, 3)
    assert a.converged.shape == (5,) and a.residuals.shape == (5, len(open_ids))
    torch.testing.assert_close(a.vertices, b.vertices, atol=1e-5, rtol=0)
    torch.testing.assert_close(c.vertices[0], b.vertices[3], atol=1e-5, rtol=0)
    # (a weakly observed joint's angle can move by ~1e-4 rad with the rounding; the body does not)
    torch.testing.assert_close(a.params.body_pose, b.params.body_pose, atol=1e-3, rtol=0)
    torch.testing.assert_close(c.params.body_pose[0], b.params.body_pose[3], atol=1e-3, rtol=0)
    torch.testing.assert_close(a.joints, b.joints, atol=1e-5, rtol=0)


# -- scan baseline -------------------------------------------------------------------------------------
def test_fit_to_points_beats_mean_body_at_centroid(open_model):
    g = torch.Generator().manual_seed(9)
    p = random_bodies(open_model, 1, g, max_angle=0.4, eye_max_angle=0.0)
    with torch.no_grad():
        gt = open_model(p)
    pts = offset_surface_points(open_model, p, 4000, g)
    fast = ScanOptions(body_vertices=400, fine_vertices=800, cloud_points=1200, steps=(15, 25, 25, 10))
    res = fit_to_points(open_model, pts, options=fast)
    with torch.no_grad():
        base = open_model(mean_body_at_centroid(open_model, pts))
    e = float(v2v(res.vertices.double(), gt.vertices.double()))
    eb = float(v2v(base.vertices.double(), gt.vertices.double()))
    assert e < 0.5 * eb and e < 0.08, (e, eb)
    assert res.residuals.shape == (1, 4000)


def test_fit_to_points_gives_each_body_the_same_fit_in_any_batch(open_model):
    """A body's fit is bit-identical alone, first or last in a batch, with any batch-mates (same generator seed)."""
    g = torch.Generator().manual_seed(4)
    p = random_bodies(open_model, 3, g, max_angle=0.4, eye_max_angle=0.0)
    pts = offset_surface_points(open_model, p, 900, g)
    o = ScanOptions(body_vertices=200, fine_vertices=300, cloud_points=600, steps=(4, 4, 4, 4), yaw_candidates=2)
    batch = fit_to_points(open_model, pts, options=o, generator=torch.Generator().manual_seed(1))
    flipped = fit_to_points(open_model, pts.flip(0), options=o, generator=torch.Generator().manual_seed(1))
    for b in range(3):
        alone = fit_to_points(open_model, pts[b : b + 1], options=o, generator=torch.Generator().manual_seed(1))
        torch.testing.assert_close(batch.vertices[b : b + 1], alone.vertices, atol=0, rtol=0)
        torch.testing.assert_close(flipped.vertices[2 - b : 3 - b], alone.vertices, atol=0, rtol=0)
        torch.testing.assert_close(batch.residuals[b : b + 1], alone.residuals, atol=0, rtol=0)
        for k, v in alone.params.to_numpy().items():
            np.testing.assert_array_equal(batch.params.to_numpy()[k][b : b + 1], v)
    assert batch.vertices.shape == (3, open_model.num_vertices, 3) and batch.residuals.shape == (3, 900)


def test_bad_point_input(open_model):
    with pytest.raises(ValueError, match="at least"):
        fit_to_points(open_model, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="at least"):
        fit_to_points(open_model, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        fit_to_points(open_model, np.full((100, 3), np.nan))
    with pytest.raises(ValueError, match="non-zero extent"):
        fit_to_points(open_model, np.ones((100, 3)))
    with pytest.raises(ValueError, match=r"points must have shape"):
        fit_to_points(open_model, np.ones((100, 2)))


# -- CLI ---------------------------------------------------------------------------------------------------
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "omnifit.cli", *args], capture_output=True, text=True, cwd=ROOT)


def test_cli_fit_landmarks_npy_and_json(tmp_path, open_model, open_bodies):
    p, gt, lm = open_bodies
    f = tmp_path / "lmk.npy"
    np.save(f, lm[0].numpy().astype(np.float32))
    out = _cli("fit", "landmarks", str(f), "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr
    assert "residual [cm]" in out.stdout
    back = BodyParams.load_npz(tmp_path / "o" / "params.npz", num_betas=open_model.num_betas,
                               num_expression=open_model.num_expression)
    with torch.no_grad():
        v = open_model(back).vertices
    assert float(v2v(v.double(), gt.vertices[:1].double())) < 1e-3
    import trimesh

    mesh = trimesh.load(tmp_path / "o" / "body.obj", process=False)
    assert mesh.vertices.shape == (open_model.num_vertices, 3)
    j = tmp_path / "lmk.json"
    j.write_text(json.dumps({"landmarks": lm[1].tolist()}))
    assert _cli("fit", "landmarks", str(j), "--out", str(tmp_path / "j")).returncode == 0


def test_cli_errors_are_clean(tmp_path, open_bodies):
    lm = open_bodies[2][0].numpy().copy()
    lm[0, 0] = np.nan
    f = tmp_path / "bad.npy"
    np.save(f, lm)
    out = _cli("fit", "landmarks", str(f), "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "omnifit: error:" in out.stderr and "NaN" in out.stderr
    assert "Traceback" not in out.stderr
    out = _cli("fit", "landmarks", str(tmp_path / "missing.npy"), "--out", str(tmp_path / "o"))
    assert out.returncode == 2 and "not found" in out.stderr
    pc = tmp_path / "one.ply"
    import trimesh

    trimesh.PointCloud(np.zeros((1, 3))).export(pc)
    out = _cli("fit", "scan", str(pc), "--out", str(tmp_path / "s"))
    assert out.returncode == 2 and "at least" in out.stderr and "Traceback" not in out.stderr


# -- slow: the acceptance figures -------------------------------------------------------------------------
@pytest.mark.slow
def test_oracle_accuracy_200_bodies(open_model, open_ids):
    p = random_bodies(open_model, 200, torch.Generator().manual_seed(0), eye_max_angle=0.0)
    with torch.no_grad():
        gt = open_model(p)
    vs, js = [], []
    for s in range(0, 200, 50):
        r = fit_to_landmarks(open_model, gt.vertices[s : s + 50, open_ids], open_ids)
        vs.append(v2v(r.vertices.double(), gt.vertices[s : s + 50].double()))
        js.append(mpjpe(r.joints.double(), gt.joints[s : s + 50].double()))
    for e in (torch.cat(vs) * 100, torch.cat(js) * 100):
        assert float(e.median()) <= 0.02 and float(e.mean()) <= 0.05 and float(torch.quantile(e, 0.99)) <= 0.5


@pytest.mark.slow
def test_fast_is_much_faster_than_paper_at_batch_1(open_model, open_ids, open_bodies):
    """Regression guard only (CPU time, one body): the target is 50x; benchmarks/bench_fitting.py
    measures the real ratio in back-to-back pairs (see BENCHMARKS.md)."""
    import time

    lm = open_bodies[2][:1]
    fit_to_landmarks(open_model, lm, open_ids)
    t = time.process_time()
    rf = fit_to_landmarks(open_model, lm, open_ids)
    tf = time.process_time() - t
    t = time.process_time()
    rp = fit_to_landmarks(open_model, lm, open_ids, method="paper")
    tp = time.process_time() - t
    assert tp / tf > 5 and float(rf.residuals.mean()) <= float(rp.residuals.mean())
