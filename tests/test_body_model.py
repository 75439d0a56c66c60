"""BodyModel on the tiny SMPL-X-layout fixture: file formats, forward_subset, params I/O, errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from omnifit_data.body import BodyModel, BodyParams, load_body_model
from omnifit_data.body.modelfile import ModelFileError, UnsafeModelFileError, read_model_file


def _params(model: BodyModel, B: int, seed: int, scale: float = 0.5) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    p = model.zero_params(B)
    r = lambda *s: torch.randn(*s, generator=g, dtype=model.dtype)  # noqa: E731
    p.betas, p.expression = r(B, model.num_betas), r(B, model.num_expression)
    p.global_orient, p.body_pose = scale * r(B, 1, 3), scale * r(B, 21, 3)
    p.left_hand_pose, p.right_hand_pose = scale * r(B, 15, 3), scale * r(B, 15, 3)
    p.jaw_pose, p.leye_pose, p.reye_pose = scale * r(B, 1, 3), scale * r(B, 1, 3), scale * r(B, 1, 3)
    p.transl = r(B, 3)
    return p


def test_npz_and_pkl_load_identically(tiny_npz, tiny_pkl):
    a = load_body_model(tiny_npz, cache=False, dtype=torch.float64)
    b = load_body_model(tiny_pkl, cache=False, dtype=torch.float64)
    assert a.checksum == b.checksum
    assert a.has_pose_correctives and a.num_betas == 10 and a.num_expression == 10
    p = _params(a, 4, seed=0)
    oa, ob = a(p), b(p)
    assert torch.equal(oa.vertices, ob.vertices) and torch.equal(oa.joints, ob.joints)


def test_pickle_that_runs_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("echo pwned > /dev/null",))

    bad = tmp_path / "SMPLX_NEUTRAL.pkl"
    with open(bad, "wb") as f:
        pickle.dump({"v_template": np.zeros((3, 3)), "evil": Evil()}, f, protocol=2)
    with pytest.raises(UnsafeModelFileError, match=r"refusing to load 'posix\.system'|refusing to load 'os\.system'"):
        read_model_file(bad)
    with pytest.raises(UnsafeModelFileError):
        load_body_model(bad, cache=False)


def test_missing_field_and_bad_shapes_name_file_and_field(tmp_path, tiny_npz):
    a = dict(np.load(tiny_npz))
    del a["weights"]
    p = tmp_path / "broken.npz"
    np.savez(p, **a)
    with pytest.raises(ModelFileError, match=r"broken\.npz.*'weights'"):
        load_body_model(p, cache=False)
    a = dict(np.load(tiny_npz))
    a["shapedirs"] = a["shapedirs"][:10]
    np.savez(p, **a)
    with pytest.raises(ModelFileError, match="'shapedirs'"):
        load_body_model(p, cache=False)
    a = dict(np.load(tiny_npz))
    a["kintree_table"] = a["kintree_table"].copy()
    a["kintree_table"][0, 5] = 1
    np.savez(p, **a)
    with pytest.raises(ModelFileError, match="kinematic tree"):
        load_body_model(p, cache=False)


def test_missing_model_says_where_it_looked(monkeypatch, tmp_path):
    monkeypatch.setenv("OMNIFIT_BODY_MODELS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"smplx/SMPLX_NEUTRAL\.npz.*smpl-x\.is\.tue\.mpg\.de"):
        load_body_model("smplx", cache=False)
    monkeypatch.delenv("OMNIFIT_BODY_MODELS")
    with pytest.raises(FileNotFoundError, match="OMNIFIT_BODY_MODELS is not set"):
        load_body_model("smplx", cache=False)
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_body_model(tmp_path / "nope.npz", cache=False)


def test_smplx_env_layout_resolves(monkeypatch, tmp_path, tiny_npz):
    (tmp_path / "smplx").mkdir()
    (tmp_path / "smplx" / "SMPLX_NEUTRAL.npz").write_bytes(tiny_npz.read_bytes())
    monkeypatch.setenv("OMNIFIT_BODY_MODELS", str(tmp_path))
    m = load_body_model("smplx", cache=False)
    assert m.num_vertices == 440


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_forward_subset_equals_full_forward(tiny_npz, dtype):
    m = load_body_model(tiny_npz, cache=False, dtype=dtype)
    p = _params(m, 6, seed=2)
    full = m(p)
    ids = torch.tensor([5, 0, 439, 17, 17, 230])
    sub = m.forward_subset(p, ids)
    assert torch.allclose(sub.vertices, full.vertices[:, ids], atol=1e-6, rtol=0)
    assert torch.equal(sub.joints, full.joints)
    with pytest.raises(IndexError):
        m.forward_subset(p, [440])


def test_forward_with_transforms_equals_forward(tiny_npz):
    """Given the forward kinematics of the params, only the skinning runs; the result is the forward's."""
    from omnifit_data.body import lbs

    m = load_body_model(tiny_npz, cache=False, dtype=torch.float64)
    p = _params(m, 3, seed=7)
    rot = lbs.batch_rodrigues(p.full_pose())
    joints, _, rel = lbs.batch_rigid_transform(rot, m.rest_joints(m._coeffs(p)), m.parents)
    out, ref = m.forward_with_transforms(p, rot, joints, rel), m(p)
    torch.testing.assert_close(out.vertices, ref.vertices, atol=1e-12, rtol=0)
    torch.testing.assert_close(out.joints, ref.joints, atol=1e-12, rtol=0)


def test_gradients_flow_and_dtype_moves_invalidate_cache(tiny_npz):
    m = load_body_model(tiny_npz, cache=False)
    p = _params(m, 2, seed=4)
    p.body_pose.requires_grad_(True)
    m.forward_subset(p, [1, 2, 3]).vertices.sum().backward()
    assert p.body_pose.grad is not None and torch.isfinite(p.body_pose.grad).all()
    m64 = m.to(torch.float64)
    out = m64.forward_subset(_params(m64, 2, seed=4), [1, 2, 3])
    assert out.vertices.dtype == torch.float64


def test_golden_values_tiny(tiny_npz):
    """Tight golden check of the numerics (values computed once with this implementation and
    cross-checked against smplx.lbs in test_body_lbs)."""
    m = load_body_model(tiny_npz, cache=False, dtype=torch.float64)
    out = m(_params(m, 1, seed=3))
    golden = np.load(tiny_npz.parent / "golden_tiny.npz")
    np.testing.assert_allclose(out.vertices[0].numpy(), golden["vertices"], atol=1e-10, rtol=0)
    np.testing.assert_allclose(out.joints[0].numpy(), golden["joints"], atol=1e-10, rtol=0)


def test_params_npz_roundtrip_and_errors(tmp_path, tiny_npz):
    m = load_body_model(tiny_npz, cache=False)
    p = _params(m, 3, seed=5)
    path = p.save_npz(tmp_path / "p.npz")
    z = np.load(path)
    assert z["body_pose"].shape == (3, 63) and z["left_hand_pose"].shape == (3, 45) and z["transl"].shape == (3, 3)
    q = BodyParams.load_npz(path)
    for name in ("betas", "body_pose", "left_hand_pose", "transl", "jaw_pose"):
        assert torch.equal(getattr(p, name), getattr(q, name))
    assert torch.allclose(m(p).vertices, m(q).vertices)
    np.savez(tmp_path / "bad.npz", body_pose=np.full((1, 63), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match=r"bad\.npz.*'body_pose'.*NaN"):
        BodyParams.load_npz(tmp_path / "bad.npz")
    np.savez(tmp_path / "pca.npz", left_hand_pose=np.zeros((1, 12), dtype=np.float32))
    with pytest.raises(ValueError, match="PCA hand poses"):
        BodyParams.load_npz(tmp_path / "pca.npz")
    with pytest.raises(ValueError, match="shape"):
        BodyParams(**{**{n: getattr(p, n) for n in ("betas", "global_orient", "left_hand_pose", "right_hand_pose", "jaw_pose",
                                                     "leye_pose", "reye_pose", "expression", "transl")},
                      "body_pose": torch.zeros(3, 20, 3)})
    # fewer betas than the model are padded, more are refused
    few = BodyParams.load_npz(path, num_betas=4)
    assert few.betas.shape == (3, 4)
    m(few)
    with pytest.raises(ValueError, match="betas"):
        m(BodyParams.load_npz(path, num_betas=12))
