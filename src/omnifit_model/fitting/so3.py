"""Rotations (SO(3)), below the solver (:mod:`~omnifit_model.fitting.jacobian`) and the entry points.

Axis-angle <-> matrix (:func:`rodrigues`, :func:`matrix_to_axis_angle`), cross-product matrices
(:func:`skew`), the left Jacobian of the exponential and its inverse (:func:`left_jacobian_so3`,
:func:`inverse_left_jacobian_so3`), and the closed-form best rotation of a cross-covariance
(:func:`rotation_from_cov`; weighted Kabsch, :func:`kabsch`). Each takes numpy arrays or tensors where
its docstring says so; the compiled kernels (:mod:`~omnifit_model.fitting.kernels`) are the only import.
"""

from __future__ import annotations

import numpy as np
import torch

from omnifit_model.fitting import kernels

__all__ = ["det3", "kabsch", "matrix_to_axis_angle", "rotation_from_cov", "rodrigues", "skew", "left_jacobian_so3",
           "inverse_left_jacobian_so3"]


def kabsch(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Best rotation and translation with ``target ~ source @ R^T + t`` (least squares).

    Args:
        source: BxNx3 points (or Nx3, shared by the batch).
        target: BxNx3 points.
        weights: BxN non-negative weights (default: all ones); each row needs at least
            three non-collinear points of positive weight for a unique rotation.
    Returns:
        R: Bx3x3 proper rotations (det +1); t: Bx3.
    """
    if source.ndim == 2:
        source = source.unsqueeze(0).expand_as(target)
    if weights is None:
        weights = target.new_ones(target.shape[:2])
    w = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
    mu_s = (w.unsqueeze(-1) * source).sum(1)
    mu_t = (w.unsqueeze(-1) * target).sum(1)
    cov = torch.einsum("bn,bni,bnj->bij", w, target - mu_t.unsqueeze(1), source - mu_s.unsqueeze(1))
    R = rotation_from_cov(cov)
    t = mu_t - (R @ mu_s.unsqueeze(-1)).squeeze(-1)
    return R, t


def det3(m):
    """Determinants of ...x3x3 matrices (numpy array or tensor) in closed form, without the batched
    LU factorisation ``torch.linalg.det`` / ``numpy.linalg.det`` run (cofactor expansion along row 0)."""
    a, b, c = m[..., 0, :], m[..., 1, :], m[..., 2, :]
    return (a[..., 0] * (b[..., 1] * c[..., 2] - b[..., 2] * c[..., 1]) - a[..., 1] * (b[..., 0] * c[..., 2] - b[..., 2] * c[..., 0])
            + a[..., 2] * (b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0]))


SMALL_BATCH = 64  # rotation_from_cov: fewer matrices than this take the small-batch path (fewer array ops)
COMPILED = kernels.AVAILABLE  # the small-batch path: the compiled quaternion kernel (else numpy's batched SVD)


def rotation_from_cov(cov):
    """...x3x3 cross-covariances ``sum w y x^T`` (target x source, numpy array or tensor) -> the
    proper rotations R maximising ``tr(R^T cov)`` (Kabsch: ``U diag(1, 1, det(U V^T)) V^T`` for
    ``cov = U S V^T``), of the same kind.

    CPU tensors without gradient and numpy arrays are solved on the host (a fraction of torch's
    per-call cost on 3x3 matrices). Fewer than :data:`SMALL_BATCH` matrices: by the compiled
    quaternion kernel of :mod:`~omnifit_model.fitting.kernels` (:data:`COMPILED`; about 4x faster on
    the few dozen matrices of a start), else from numpy's batched SVD.
    More: with ``s_1 >= s_2 > 0`` the optimum maps the two leading right singular vectors onto the
    left ones and is proper, ``R = u_1 v_1^T + u_2 v_2^T + (u_1 x u_2)(v_1 x v_2)^T``, with
    ``v_1, v_2`` from one batched symmetric eigendecomposition of ``cov^T cov`` (per matrix about
    twice as fast as LAPACK's 3x3 SVD) and ``u_k = cov v_k / s_k``. Other tensors (autograd, GPU):
    torch's SVD. Every path gives a proper rotation for rank-1 and zero covariances too (every
    rotation about ``u_1``, or every rotation, is then optimal)."""
    if isinstance(cov, np.ndarray):
        return _rotations_np(cov)
    if cov.device.type == "cpu" and not cov.requires_grad:
        return torch.from_numpy(_rotations_np(cov.detach().numpy()))
    U, _, Vh = torch.linalg.svd(cov)
    return _svd_rotation(U, Vh, det3(U @ Vh))


def _rotations_np(cov: np.ndarray) -> np.ndarray:
    """:func:`rotation_from_cov` for a numpy array ...x3x3."""
    if cov[..., 0, 0].size < SMALL_BATCH:
        if COMPILED:
            return kernels.rotations_from_cov(cov).astype(cov.dtype, copy=False)
        U, _, Vh = np.linalg.svd(cov)
        return _svd_rotation(U, Vh, det3(U @ Vh))
    V = np.linalg.eigh(np.swapaxes(cov, -1, -2) @ cov)[1]  # eigenvalues ascending
    v1, v2 = V[..., 2], V[..., 1]
    a1, a2 = (cov @ v1[..., None])[..., 0], (cov @ v2[..., None])[..., 0]  # s_1 u_1, s_2 u_2
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    u1 = a1 / np.maximum(n1, 1e-300)
    b = a2 - (u1 * a2).sum(-1, keepdims=True) * u1
    n2 = np.linalg.norm(b, axis=-1, keepdims=True)
    u2 = b / np.maximum(n2, 1e-300)
    bad = n2 <= 1e-12 * np.maximum(n1, 1e-300)
    if bad.any():  # rank <= 1: complete u_1 (v_1 where cov = 0) by any orthonormal u_2
        u1 = np.where(n1 <= 1e-300, v1, u1)
        c = np.cross(u1, np.eye(3, dtype=cov.dtype)[np.abs(u1).argmin(-1)])
        u2 = np.where(bad, c / np.linalg.norm(c, axis=-1, keepdims=True), u2)
    Uf, Vf = _frame(u1, u2), _frame(v1, v2)
    return Uf @ np.swapaxes(Vf, -1, -2)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """...x3x3 matrices with columns ``a``, ``b`` and ``a x b`` (numpy's ``cross`` and ``stack`` cost
    several times these few multiplications on small arrays)."""
    out = np.empty((*a.shape, 3), a.dtype)
    out[..., 0], out[..., 1] = a, b
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    out[..., 0, 2], out[..., 1, 2], out[..., 2, 2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def _svd_rotation(U, Vh, det):
    """``U diag(1, 1, sign det) Vh`` for ...x3x3 SVD factors and ``det = det(U Vh)`` (numpy or torch)."""
    return U @ Vh - (2.0 * (det < 0))[..., None, None] * (U[..., :, 2:] @ Vh[..., 2:, :])


def matrix_to_axis_angle(R):
    """...x3x3 rotation matrices (numpy array or tensor, computed in numpy on the host) to ...x3
    axis-angle vectors (angle in [0, pi]), of the same kind.

    Stable near 0 (first-order) and near pi (axis from the symmetric part).
    """
    if isinstance(R, torch.Tensor):
        return torch.from_numpy(matrix_to_axis_angle(R.detach().cpu().numpy())).to(R)
    Rf = R.reshape(*R.shape[:-2], 9)
    cos = np.clip((Rf[..., 0] + Rf[..., 4] + Rf[..., 8] - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(cos)
    # vee(R - R^T): entries (2,1), (0,2), (1,0) minus (1,2), (2,0), (0,1) of the flattened matrix
    vee = Rf[..., [7, 2, 3]] - Rf[..., [5, 6, 1]]
    small = angle < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(small, 0.5 + angle * angle / 12.0, angle / (2.0 * np.maximum(np.sin(angle), 1e-12)))
    out = vee * scale[..., None]
    # near pi: axis from the symmetric part, (R + R^T) / 2 - cos I = (1 - cos) a a^T
    near_pi = angle > 3.0
    if near_pi.any():
        S = (0.5 * (R + np.swapaxes(R, -1, -2)) - cos[..., None, None] * np.eye(3)) / np.maximum(1.0 - cos, 1e-12)[..., None, None]
        k = np.diagonal(S, axis1=-2, axis2=-1).argmax(-1)
        col = np.take_along_axis(S, k[..., None, None].repeat(3, -2), -1)[..., 0]
        axis = col / np.maximum(np.linalg.norm(col, axis=-1, keepdims=True), 1e-12)
        sign = np.sign((axis * vee).sum(-1, keepdims=True))
        sign = np.where(sign == 0, 1.0, sign)
        out = np.where(near_pi[..., None], axis * sign * angle[..., None], out)
    return out


def rodrigues(r: np.ndarray) -> np.ndarray:
    """(numpy) ...x3 axis-angles to ...x3x3 rotations: the host-side twin of
    :func:`omnifit_data.body.lbs.batch_rodrigues` (same formula and small-angle expansion; a test
    checks they agree)."""
    a2 = (r * r).sum(-1)[..., None, None]
    eps2 = 1e-16
    small = a2 < eps2
    a = np.sqrt(np.maximum(a2, eps2))
    s = np.where(small, 1.0 - a2 / 6.0, np.sin(a) / a)
    c = np.where(small, 0.5 - a2 / 24.0, (1.0 - np.cos(a)) / (a * a))
    K = skew(r)
    out = s * K + c * (K @ K)
    out[..., [0, 1, 2], [0, 1, 2]] += 1.0
    return out


_SKEW = np.zeros((3, 9))
_SKEW[[2, 1, 2, 0, 1, 0], [1, 2, 3, 5, 6, 7]] = [-1, 1, 1, -1, -1, 1]  # row-major [[0,-z,y],[z,0,-x],[-y,x,0]]
_SKEW_CACHE: dict = {}


def skew(v):
    """...x3 vectors (numpy array or tensor) to ...x3x3 cross-product matrices ``[v]x`` of the same
    kind (one small GEMM)."""
    if isinstance(v, np.ndarray):
        return (v @ _SKEW).reshape(*v.shape, 3)
    key = (v.dtype, v.device)
    E = _SKEW_CACHE.get(key)
    if E is None:
        with torch.inference_mode(False):  # a cache that outlives the call: plain tensors
            E = _SKEW_CACHE[key] = torch.as_tensor(_SKEW, dtype=v.dtype, device=v.device)
    return (v @ E).view(*v.shape, 3)


def left_jacobian_so3(r: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of the SO(3) exponential at axis-angle ...x3 ``r``: ...x3x3.

    ``exp([r + d]x) ~ exp([J_l(r) d]x) exp([r]x)`` for small ``d``.
    """
    a2 = (r * r).sum(-1, keepdim=True).unsqueeze(-1)
    a = torch.sqrt(a2.clamp_min(1e-24))
    small = a2 < 1e-8
    c1 = torch.where(small, 0.5 - a2 / 24.0, (1.0 - torch.cos(a)) / a2.clamp_min(1e-24))
    c2 = torch.where(small, 1.0 / 6.0 - a2 / 120.0, (a - torch.sin(a)) / (a2 * a).clamp_min(1e-36))
    K = skew(r)
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return eye + c1 * K + c2 * (K @ K)


def inverse_left_jacobian_so3(r):
    """Inverse of :func:`left_jacobian_so3` at axis-angle ...x3 ``r`` (angle below 2 pi; numpy array or
    tensor, computed in numpy): ...x3x3, ``I - [r]x / 2 + c [r]x^2`` with
    ``c = (1 - (a / 2) cot(a / 2)) / a^2``, ``a = |r|``, written as ``(1 - c a^2) I - [r]x / 2 + c r r^T``
    (``[r]x^2 = r r^T - a^2 I``)."""
    if isinstance(r, torch.Tensor):
        return torch.from_numpy(inverse_left_jacobian_so3(r.detach().cpu().numpy())).to(r)
    a2 = (r * r).sum(-1)[..., None]
    half = 0.5 * np.sqrt(a2)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(a2 < 1e-6, 1.0 / 12.0 + a2 / 720.0, (1.0 - half / np.tan(half)) / np.maximum(a2, 1e-12))
    out = (c * r)[..., :, None] * r[..., None, :] - 0.5 * skew(r)
    out[..., [0, 1, 2], [0, 1, 2]] += 1.0 - c * a2
    return out
