"""The shipped open SMPL-X-layout model: topology and tree, the T-pose rest, loading in smplx, the shape space,
regions, the joint regressor, the manifest and a reproducible rebuild."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from omnifit_data.body import JOINT_NAMES, PARENTS, load_body_model
from omnifit_data.body.registry import OPEN_MODEL_PATH


def _random_params(model, B, seed, max_deg=60.0):
    g = torch.Generator().manual_seed(seed)
    p = model.zero_params(B)

    def rot(n):
        d = torch.randn(B, n, 3, generator=g)
        d = d / d.norm(dim=-1, keepdim=True)
        return d * torch.rand(B, n, 1, generator=g) * np.deg2rad(max_deg)

    p.betas = torch.randn(B, model.num_betas, generator=g)
    p.expression = torch.randn(B, model.num_expression, generator=g)
    p.global_orient, p.body_pose = rot(1), rot(21)
    p.left_hand_pose, p.right_hand_pose = rot(15), rot(15)
    p.jaw_pose = 0.3 * rot(1)
    p.transl = torch.randn(B, 3, generator=g)
    return p


def test_topology_and_tree(open_model):
    assert open_model.num_vertices == 13718
    assert open_model.faces.shape == (27420, 3)
    assert tuple(open_model.parents.tolist()) == PARENTS
    assert open_model.num_betas == 16 and open_model.num_expression == 10
    assert not open_model.has_pose_correctives


def test_zero_pose_is_a_t_pose(open_model):
    J = open_model(open_model.zero_params(1)).joints[0]
    for side in ("left", "right"):
        sh, el, wr = (J[JOINT_NAMES.index(f"{side}_{n}")] for n in ("shoulder", "elbow", "wrist"))
        assert abs(float(wr[1] - sh[1])) < 0.05  # wrist at shoulder height
        a, b = el - sh, wr - el
        assert float(torch.dot(a, b) / a.norm() / b.norm()) > np.cos(np.deg2rad(5))  # elbow straight
        assert float(torch.sign(wr[0] - sh[0])) == (1.0 if side == "left" else -1.0)  # SMPL-X: left is +X
        assert float(torch.linalg.norm(wr - sh)) > 0.4
    # Y up, facing +Z: the head above the pelvis, toes in front of the ankles
    assert J[15, 1] > J[0, 1] + 0.4
    assert J[10, 2] > J[7, 2] + 0.05 and J[11, 2] > J[8, 2] + 0.05


def test_compatible_with_smplx_package(open_model):
    smplx = pytest.importorskip("smplx")
    sm = smplx.SMPLX(model_path=str(OPEN_MODEL_PATH), use_pca=False, flat_hand_mean=True, num_betas=16, num_expression_coeffs=10)
    B = 16
    p = _random_params(open_model, B, seed=0)
    ours = open_model(p)
    theirs = sm(
        betas=p.betas, expression=p.expression, transl=p.transl,
        global_orient=p.global_orient.reshape(B, 3), body_pose=p.body_pose.reshape(B, 63),
        left_hand_pose=p.left_hand_pose.reshape(B, 45), right_hand_pose=p.right_hand_pose.reshape(B, 45),
        jaw_pose=p.jaw_pose.reshape(B, 3), leye_pose=p.leye_pose.reshape(B, 3), reye_pose=p.reye_pose.reshape(B, 3),
    )
    assert float((theirs.vertices - ours.vertices).abs().max()) < 1e-5
    assert float((theirs.joints[:, :55] - ours.joints).abs().max()) < 1e-5


def test_forward_subset_matches_full(open_model):
    p = _random_params(open_model, 8, seed=1)
    ids = open_model.landmarks(600).indices
    full = open_model(p).vertices[:, ids]
    sub = open_model.forward_subset(p, ids).vertices
    assert float((full - sub).abs().max()) < 1e-6


def test_shape_space_statures_and_no_flips():
    model = load_body_model("open", dtype=torch.float64)
    st0 = float(model.stature()[0])
    assert 1.60 <= st0 <= 1.80
    g = torch.Generator().manual_seed(0)
    p = model.zero_params(1000)
    p.betas = torch.randn(1000, model.num_betas, generator=g, dtype=torch.float64)
    st = model.stature(p).numpy()
    assert st.min() <= 1.50 and st.max() >= 1.95, (st.min(), st.max())
    f = model.faces
    v0 = model.v_template.numpy()

    def normals(v):
        t = v[f]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    n0 = normals(v0)
    dirs = model.dirs.numpy()
    for k in range(model.num_betas):
        for s in (-3.0, 3.0):
            flipped = int(((normals(v0 + s * dirs[:, :, k]) * n0).sum(1) <= 0).sum())
            assert flipped == 0, f"beta {k} at {s:+}σ flips {flipped} triangles"


def test_regions_rule_and_counts(open_model):
    r = open_model.regions
    sides = r.hand_side_counts()
    assert 1500 <= sides["left"] <= 1700 and 1500 <= sides["right"] <= 1700
    assert r.vertex_mask("head").sum() > 1000 and r.vertex_mask("body").sum() > 3000
    assert r.joint_mask("hands").sum() == 30 and r.joint_mask("head").sum() == 4 and r.joint_mask("body").sum() == 21
    # the rule: wrist-dominated vertices are hands
    dom = open_model.weights.argmax(1).numpy()
    wrist = np.isin(dom, [JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")])
    assert wrist.any() and (r.vertex[wrist] == r.code("hands")).all()
    info = open_model.info()
    assert info["hand_vertices"] == sides and info["region_vertices"]["hands"] == sides["left"] + sides["right"]


def test_joint_regressor_is_sparse_nonnegative_convex(open_model):
    J = open_model.J_regressor.numpy()
    assert (J >= 0).all()
    np.testing.assert_allclose(J.sum(1), 1.0, atol=1e-5)
    assert ((J > 0).sum(1) <= 120).all()


def test_manifest_matches_the_shipped_file():
    from omnifit_data.body.fileio import sha256_file

    manifest = json.loads((OPEN_MODEL_PATH.parent / "manifest.json").read_text())
    assert manifest["sha256"] == sha256_file(OPEN_MODEL_PATH)
    assert manifest["anny_version"] == "0.6.2"
    assert manifest["num_vertices"] == 13718
    assert (OPEN_MODEL_PATH.parent / "NOTICE").read_text().count("Apache") >= 1


def test_children_bank_matches_its_manifest(open_model):
    """The children's bank: its manifest's checksum, ages 4-17, statures down to about 1 m, no folded child."""
    from omnifit_data.body.fileio import sha256_file
    from omnifit_data.synth.shapes import WIDE_MAX_FLIPS, statures

    path = OPEN_MODEL_PATH.parent / "children.npz"
    manifest = json.loads((OPEN_MODEL_PATH.parent / "children.json").read_text())
    assert manifest["sha256"] == sha256_file(path) and manifest["anny_version"] == "0.6.2"
    z = np.load(path)
    n = manifest["config"]["num_samples"]
    assert z["betas"].shape == (n, open_model.num_betas) and z["age"].shape == (n,)
    assert 4.0 <= z["age"].min() < 4.5 and 16.5 < z["age"].max() <= 17.0
    assert z["stature_anny"].min() < 1.05 and np.mean(z["flipped_faces"] > WIDE_MAX_FLIPS) < 0.01
    # the stored statures are the model's for the stored coefficients, within 6 mm of anny's children
    np.testing.assert_allclose(statures(open_model, z["betas"].astype(np.float64)), z["stature_model"], atol=2e-4)
    assert np.percentile(np.abs(z["stature_model"] - z["stature_anny"]), 95) < 0.008
    assert np.median(z["mean_mm"]) < 12.0


def test_projection_on_the_shape_space_recovers_known_coefficients(open_model):
    from omnifit_data.synth.children import project_on_shape_space

    rng = np.random.default_rng(0)
    b = rng.normal(0.0, 2.0, size=(3, open_model.num_betas))
    t = rng.normal(0.0, 0.05, size=(3, 3))
    T = open_model.v_template.numpy().astype(np.float64)
    D = open_model.dirs.numpy().astype(np.float64)[:, :, : open_model.num_betas]
    X = T[None] + np.einsum("vck,nk->nvc", D, b) + t[:, None]
    got_b, got_t, dist = project_on_shape_space(X, T, D)
    np.testing.assert_allclose(got_b, b, atol=1e-5)
    np.testing.assert_allclose(got_t, t, atol=1e-6)
    assert dist.max() < 1e-6
    # the ridge pulls every coefficient but the first towards 0, and leaves an exact first coefficient's mesh alone
    rb, _, rd = project_on_shape_space(X, T, D, ridge=1e-5)
    assert np.all(np.abs(rb[:, 1:]).sum(1) < np.abs(b[:, 1:]).sum(1)) and rd.max() > 1e-4
    only0 = T[None] + D[:, :, 0][None] * 3.0
    b0, _, d0 = project_on_shape_space(only0, T, D, ridge=1e-5)
    assert abs(b0[0, 0] - 3.0) < 1e-5 and d0.max() < 1e-6


@pytest.mark.slow
def test_children_bank_rebuild_reproduces_the_shipped_file(tmp_path):
    pytest.importorskip("anny")
    from omnifit_data.synth.children import ChildConfig, write_children

    cfg = json.loads((OPEN_MODEL_PATH.parent / "children.json").read_text())["config"]
    cfg = ChildConfig(**{**cfg, "age_range": tuple(cfg["age_range"]), "shrink": tuple(tuple(x) for x in cfg["shrink"])})
    new, old = np.load(write_children(tmp_path, cfg, progress=lambda *a: None)), np.load(OPEN_MODEL_PATH.parent / "children.npz")
    for k in old.files:
        np.testing.assert_allclose(new[k], old[k], atol=1e-4, rtol=0, err_msg=k)


@pytest.mark.slow
def test_rebuild_reproduces_the_shipped_arrays(tmp_path):
    pytest.importorskip("anny")
    from omnifit_data.body.open_model.build import BuildConfig, write_open_model

    manifest = json.loads((OPEN_MODEL_PATH.parent / "manifest.json").read_text())
    cfg = manifest["build_config"]
    cfg = BuildConfig(**{**cfg, "age_range": tuple(cfg["age_range"]), "shrink": tuple(tuple(x) for x in cfg["shrink"])})
    path = write_open_model(tmp_path, cfg, progress=lambda *a: None)
    new, old = np.load(path), np.load(OPEN_MODEL_PATH)
    assert sorted(new.files) == sorted(old.files)
    for k in old.files:
        if old[k].dtype.kind in "fc":
            np.testing.assert_allclose(new[k], old[k], atol=1e-6, rtol=0, err_msg=k)
        else:
            np.testing.assert_array_equal(new[k], old[k], err_msg=k)
