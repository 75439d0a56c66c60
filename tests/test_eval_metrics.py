"""omnifit_eval.metrics against hand-computed values (the open body model's regions)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_eval import metrics as M


@pytest.fixture(scope="module")
def posed(open_model):
    """Two posed open-model bodies (vertices [2,V,3], joints [2,55,3], float64)."""
    g = torch.Generator().manual_seed(3)
    p = open_model.zero_params(2)
    p.betas = torch.randn(2, open_model.num_betas, generator=g, dtype=open_model.dtype) * 0.5
    p.body_pose = torch.randn(2, 21, 3, generator=g, dtype=open_model.dtype) * 0.2
    with torch.no_grad():
        out = open_model(p)
    return out.vertices.double().numpy(), out.joints.double().numpy()


def test_identical_meshes_are_exactly_zero(open_model, posed):
    v, j = posed
    for a in M.ALIGNMENTS:
        r = M.score_batch(v, v, j, j, open_model.regions, alignment=a)
        for k, val in r.items():
            assert val.shape == (2,)
            assert np.all(val == 0.0) if a != "procrustes" else np.allclose(val, 0.0, atol=1e-9), (a, k, val)


def test_translation_is_its_distance_under_none_and_zero_otherwise(open_model, posed):
    v, j = posed
    t = np.array([0.03, -0.04, 0.0])  # 5 cm
    r = M.score_batch(v + t, v, j + t, j, open_model.regions, alignment="none")
    for k in M.METRICS[:-1]:
        np.testing.assert_allclose(r[k], 5.0, rtol=0, atol=1e-9, err_msg=k)
    for a in ("root", "procrustes"):
        r = M.score_batch(v + t, v, j + t, j, open_model.regions, alignment=a)
        for k in M.METRICS[:-1]:
            np.testing.assert_allclose(r[k], 0.0, atol=1e-7, err_msg=f"{a} {k}")


def test_root_alignment_moves_each_part_on_its_own_anchor(open_model, posed):
    v, j = posed
    regions = open_model.regions
    pv, pj = v.copy(), j.copy()
    head_v = regions.vertex == 1
    head_j = regions.joint == 1
    pv[:, head_v] += [0.0, 0.02, 0.0]  # the head alone shifted 2 cm ...
    pj[:, head_j] += [0.0, 0.02, 0.0]
    pj[:, 12] += [0.0, 0.02, 0.0]  # ... together with its anchor, the neck
    r = M.score_batch(pv, v, pj, j, regions, alignment="root")
    np.testing.assert_allclose(r["v2v_head_cm"], 0.0, atol=1e-9)
    np.testing.assert_allclose(r["v2v_all_cm"], 0.0, atol=1e-9)
    # the neck joint is a body joint: its own 2 cm error stays (body is anchored on the pelvis)
    np.testing.assert_allclose(r["mpjpe_body_cm"], 2.0 / 21, atol=1e-9)
    r = M.score_batch(pv, v, pj, j, regions, alignment="none")
    np.testing.assert_allclose(r["v2v_head_cm"], 2.0, atol=1e-9)


def test_procrustes_undoes_a_similarity(open_model, posed):
    from scipy.spatial.transform import Rotation

    v, j = posed
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    pv = 1.1 * v @ R.T + [0.1, 0.2, -0.3]
    pj = 1.1 * j @ R.T + [0.1, 0.2, -0.3]
    r = M.score_batch(pv, v, pj, j, open_model.regions, alignment="procrustes")
    assert r["v2v_all_cm"].max() < 1e-8 and r["mpjpe_all_cm"].max() < 1e-8
    s, Rp, _ = M.procrustes_transform(pv, v)
    np.testing.assert_allclose(s, 1 / 1.1, rtol=1e-10)
    np.testing.assert_allclose(Rp[0], R.T, atol=1e-10)


def test_regions_add_up_to_all_with_vertex_and_joint_counts(open_model, posed):
    v, j = posed
    rng = np.random.default_rng(0)
    pv = v + rng.normal(scale=0.01, size=v.shape)
    pj = j + rng.normal(scale=0.01, size=j.shape)
    reg = open_model.regions
    r = M.score_batch(pv, v, pj, j, reg)
    V, J = len(reg.vertex), len(reg.joint)
    codes = {"hands": 2, "head": 1, "body": 0}
    v_sum = sum((reg.vertex == c).sum() / V * r[f"v2v_{n}_cm"] for n, c in codes.items())
    j_sum = sum((reg.joint == c).sum() / J * r[f"mpjpe_{n}_cm"] for n, c in codes.items())
    np.testing.assert_allclose(v_sum, r["v2v_all_cm"], rtol=1e-12)
    np.testing.assert_allclose(j_sum, r["mpjpe_all_cm"], rtol=1e-12)
    assert (reg.joint == 0).sum() == 21 and (reg.joint == 1).sum() == 4 and (reg.joint == 2).sum() == 30


def test_mpjpe22_is_the_mean_over_the_first_22_joints(open_model, posed):
    v, j = posed
    pj = j.copy()
    pj[:, 3] += [0.22, 0.0, 0.0]  # 22 cm on one of the first 22 joints -> 1 cm mean
    pj[:, 40] += [0.0, 0.5, 0.0]  # a finger: outside the 22
    r = M.score_batch(None, None, pj, j, open_model.regions)
    np.testing.assert_allclose(r["mpjpe22_cm"], 1.0, atol=1e-12)
    np.testing.assert_allclose(r["mpjpe_all_cm"], 72.0 / 55, atol=1e-12)
    assert np.isnan(r["v2v_all_cm"]).all()
    # SMPL ground truth (24 joints): only mpjpe22 is defined
    r = M.score_batch(None, None, pj, j[:, :24], open_model.regions, joints_kind="smpl24")
    np.testing.assert_allclose(r["mpjpe22_cm"], 1.0, atol=1e-12)
    assert np.isnan(r["mpjpe_all_cm"]).all()


def test_bad_inputs_raise_naming_the_field(open_model, posed):
    v, j = posed
    with pytest.raises(ValueError, match="alignment"):
        M.score_batch(v, v, j, j, open_model.regions, alignment="icp")
    with pytest.raises(ValueError, match="gt_vertices"):
        M.score_batch(v, v[:, :100], j, j, open_model.regions)
    with pytest.raises(ValueError, match="gt_joints"):
        M.score_batch(v, v, j, j[:, :24], open_model.regions)


def test_summarize():
    s = M.summarize([1.0, 2.0, 3.0, 4.0, np.nan])
    assert s == {"mean": 2.5, "median": 2.5, "std": pytest.approx(np.std([1, 2, 3, 4])), "p90": pytest.approx(3.7), "n": 4}
    assert M.summarize([np.nan])["mean"] is None


def test_outside_share_catches_an_inflated_body(open_model):
    """A closed box 'garment' around a body: the body itself is inside (0), scaled up 1.6x it pokes out."""
    import trimesh

    with torch.no_grad():
        v = open_model(open_model.zero_params(1)).vertices[0].double().numpy()
    lo, hi = v.min(0) - 0.03, v.max(0) + 0.03
    box = trimesh.creation.box(bounds=[lo, hi])
    assert M.outside_share(v, box.vertices, box.faces, tolerance=0.0) == 0.0
    c = v.mean(0)
    inflated = (v - c) * 1.6 + c
    share = M.outside_share(inflated, box.vertices, box.faces, tolerance=0.0)
    # hand-count: vertices beyond the box
    expected = float((((inflated < lo) | (inflated > hi)).any(1)).mean())
    assert share == pytest.approx(expected, abs=1e-12) and share > 0.2
