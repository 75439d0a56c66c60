"""Pure LBS functions: against the smplx package's reference implementation and analytic facts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.body import lbs
from omnifit_data.body.modelfile import read_model_file


def test_rodrigues_matches_closed_form_and_is_smooth_at_zero():
    g = torch.Generator().manual_seed(0)
    r = torch.randn(64, 3, generator=g, dtype=torch.float64)
    R = lbs.batch_rodrigues(r)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(R @ R.transpose(1, 2), eye.expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64, dtype=torch.float64), atol=1e-12)
    # rotating the axis leaves it fixed
    assert torch.allclose((R @ r.unsqueeze(-1)).squeeze(-1), r, atol=1e-12)
    z = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    Rz = lbs.batch_rodrigues(z)
    assert torch.equal(Rz[0].detach(), eye)
    Rz.sum().backward()
    assert torch.isfinite(z.grad).all()
    # 90 degrees about z
    Rq = lbs.batch_rodrigues(torch.tensor([[0.0, 0.0, np.pi / 2]], dtype=torch.float64))[0]
    assert torch.allclose(Rq @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 1, 0], dtype=torch.float64), atol=1e-12)


def test_kinematic_levels_rejects_bad_trees():
    with pytest.raises(ValueError, match="root"):
        lbs.kinematic_levels(torch.tensor([0, 0]))
    with pytest.raises(ValueError, match="precede"):
        lbs.kinematic_levels(torch.tensor([-1, 2, 0]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_lbs_matches_smplx_reference_on_tiny_model(tiny_npz, dtype):
    smplx_lbs = pytest.importorskip("smplx.lbs")
    a = read_model_file(tiny_npz)
    V = a["v_template"].shape[0]
    g = torch.Generator().manual_seed(1)
    B = 5
    coeffs = torch.randn(B, 20, generator=g, dtype=dtype)
    pose = 0.6 * torch.randn(B, 55, 3, generator=g, dtype=dtype)
    t = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype)  # noqa: E731
    parents = torch.as_tensor(a["kintree_table"][0].astype(np.int64))
    parents[0] = -1
    posedirs = t(a["posedirs"])
    v, j = lbs.lbs(coeffs, pose, t(a["v_template"]), t(a["shapedirs"]), posedirs, t(a["J_regressor"]), parents, t(a["weights"]))
    rv, rj = smplx_lbs.lbs(coeffs, pose.reshape(B, -1), t(a["v_template"]), t(a["shapedirs"]),
                           posedirs.reshape(V * 3, -1).T,
                           t(a["J_regressor"]), parents, t(a["weights"]))
    tol = 1e-5 if dtype == torch.float32 else 1e-7  # smplx adds 1e-8 to rotation vectors before the norm
    assert torch.allclose(v, rv, atol=tol)
    assert torch.allclose(j, rj, atol=tol)

