"""Weak priors for the second-order fitters, as least-squares residual blocks.

Each prior adds ``sum r^2`` to the cost and ``J^T J`` / ``J^T r`` to the normal
equations of the packed parameter vector (layout of
:mod:`omnifit_model.fitting.jacobian`: ``[transl 3 | pose 55x3 | betas S | expression E]``).

* ``betas``: ``lambda * |betas|^2`` and ``lambda * |expression|^2`` (both unit-variance PCA);
* ``pose``: ``lambda * |theta_j|^2`` over every joint but the root orientation;
* ``joint_limit``: ``lambda * max(0, |theta_j| - limit)^2``, a hinge on each joint's
  rotation angle (radians), again excluding the root.

The data term these are weighed against is the *weighted mean* squared landmark
distance in m^2, so the weights do not depend on the landmark count.

**Noise-scaled priors** (``noise_*``): zero-mean Gaussian priors whose weight follows the data's own
noise level, as a maximum a posteriori fit with an unknown noise variance does. With ``C`` the data
cost at the current linearisation (the weighted mean robust squared distance, about ``3 sigma^2``
for isotropic noise of ``sigma`` metres per coordinate) and ``n`` the landmarks with positive weight,
a parameter of prior precision ``p`` (``1 / variance``; unit-variance PCA coefficients: ``p = 1``;
a joint's axis-angle components: ``1 / rad^2``) gets the term ``C / (3 n) * p * x^2``. On exact
landmarks ``C`` falls to ~0 and the prior vanishes with it (the exact fit is unchanged); on noisy
ones it holds the weakly observed parameters (fingers, expression, jaw) near their prior mean
instead of fitting the noise. The weights are frozen within one linearisation, so every
accept/reject test of the solver compares costs under the same weights.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

__all__ = ["Priors", "add_priors", "noise_precision", "noise_level"]

NUM_JOINTS = 55
POSE0 = 3  # first pose entry of the packed vector
COEF0 = 3 + 3 * NUM_JOINTS
# SMPL-X joint groups of the noise-scaled pose priors
BODY_JOINTS = range(1, 22)  # pelvis's children to the wrists
FACE_JOINTS = range(22, 25)  # jaw, left eye, right eye
HAND_JOINTS = range(25, 55)  # the 30 finger joints


NOISE_FIELDS = ("noise_shape", "noise_expression", "noise_body", "noise_face", "noise_hands")


@dataclasses.dataclass(frozen=True)
class Priors:
    """Prior weights. The fixed ones (``betas``, ``pose``, ``joint_limit``: dimensionless
    multipliers of m^2-scale costs) are off by default: on exact landmarks a fixed prior biases
    the answer. The noise-scaled ones (``noise_*``, precisions, see the module doc) are on by
    default: they vanish on exact landmarks and hold weakly observed parameters on noisy ones
    (defaults measured in ``benchmarks/bench_fitting.py``). ``Priors(noise_shape=0, noise_expression=0,
    noise_body=0, noise_face=0, noise_hands=0)`` switches every prior off.

    Attributes:
        betas: weight of the shape/expression L2 term (0 disables it).
        pose: weight of the pose L2 term on non-root joints.
        joint_limit: weight of the joint-angle hinge.
        max_angle: angle (radians) beyond which the hinge acts.
        noise_shape: noise-scaled precision of the shape coefficients (unit-variance PCA: 1).
        noise_expression: noise-scaled precision of the expression coefficients.
        noise_body: noise-scaled precision (1 / rad^2) of the 21 body joints' axis-angles.
        noise_face: the same for the jaw and the eyes.
        noise_hands: the same for the 30 finger joints.
        noise_floor: rms landmark distance (metres) below which the noise-scaled priors are off
            (3 mm: a fit that close is converging on exact landmarks, not fitting noise; measured in
            ``benchmarks/bench_fitting.py``: against 1 mm, exact landmarks take 2.38 instead of 2.69
            iterations at batch 1 for the same V2V, and the noisy rows, from sigma = 0.5 cm (8.7 mm rms) up,
            are unchanged).
    """

    betas: float = 0.0
    pose: float = 0.0
    joint_limit: float = 0.0
    max_angle: float = 2.5
    noise_shape: float = 1.0
    noise_expression: float = 1.0
    noise_body: float = 4.0
    noise_face: float = 4.0
    noise_hands: float = 4.0
    noise_floor: float = 3e-3

    @property
    def active(self) -> bool:
        """Whether any fixed prior term is switched on."""
        return self.betas > 0 or self.pose > 0 or self.joint_limit > 0

    @property
    def noise_active(self) -> bool:
        """Whether any noise-scaled prior is switched on."""
        return any(getattr(self, f) > 0 for f in NOISE_FIELDS)

    def __post_init__(self) -> None:
        for f in ("betas", "pose", "joint_limit", "max_angle", "noise_floor", *NOISE_FIELDS):
            v = getattr(self, f)
            if not (v >= 0 and v < float("inf")):
                raise ValueError(f"Priors.{f} must be a finite non-negative number, got {v}")


def noise_precision(priors: Priors, num_betas: int, num_expression: int) -> torch.Tensor:
    """P precisions of the packed parameters under the noise-scaled priors (float64; 0 for the
    translation and the root orientation, which no prior touches)."""
    p = np.zeros(COEF0 + num_betas + num_expression)
    for joints, v in ((BODY_JOINTS, priors.noise_body), (FACE_JOINTS, priors.noise_face), (HAND_JOINTS, priors.noise_hands)):
        p[POSE0 + 3 * joints.start : POSE0 + 3 * joints.stop] = v
    p[COEF0 : COEF0 + num_betas] = priors.noise_shape
    p[COEF0 + num_betas :] = priors.noise_expression
    return torch.from_numpy(p)


def noise_level(data_cost: np.ndarray, observed: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """B weights ``C / (3 n)`` of the noise-scaled priors (numpy): ``data_cost`` B (weighted mean
    squared distance, m^2), ``observed`` B landmark counts with positive weight; 0 where the rms
    distance ``sqrt(C)`` is below ``floor`` metres (a fit that close is not fitting noise)."""
    return np.where(data_cost < floor * floor, 0.0, data_cost) / (3.0 * np.maximum(observed, 1))


def add_priors(
    x: torch.Tensor,
    priors: Priors,
    H: torch.Tensor | None = None,
    g: torch.Tensor | None = None,
    Minv: torch.Tensor | None = None,
    diag: torch.Tensor | None = None,
) -> torch.Tensor:
    """Prior cost [B] at packed parameters ``x`` [B,P]; adds to ``H`` [B,P,P] and / or ``g`` [B,P] in place when given.

    ``Minv`` [B,55,3,3]: when ``H`` and ``g`` use world-frame pose increments (``dtheta_k = Minv_k delta_k``,
    :meth:`SubsetKinematics.normal_equations_slots`), the pose terms are mapped into that frame
    (``Minv^T H Minv``, ``Minv^T g`` per joint). ``diag`` [B,P]: per-body weights ``d`` of extra L2 terms
    ``sum_p d_p x_p^2`` (the noise-scaled priors: ``noise_level(...)[:, None] * noise_precision(...)``;
    the root's six entries must be 0). All tensors live on the host (the solver's); the arithmetic runs
    in numpy on views of them, which costs a fraction of the same small torch ops per solver iteration."""
    xn = x.detach().cpu().numpy()
    B, P = xn.shape
    Hn = None if H is None else H.numpy()
    gn = None if g is None else g.numpy()
    dn = None if diag is None else diag.detach().cpu().numpy()
    cost = np.zeros(B, dtype=xn.dtype)
    if priors.betas > 0 or dn is not None:
        c = xn[:, COEF0:]
        lam = priors.betas + (0.0 if dn is None else dn[:, COEF0:])
        cost += (lam * c * c).sum(1)
        if Hn is not None:
            k = np.arange(COEF0, P)
            Hn[:, k, k] += lam
        if gn is not None:
            gn[:, COEF0:] += lam * c
    if priors.pose <= 0 and priors.joint_limit <= 0 and dn is None:
        return torch.from_numpy(cost)
    th = xn[:, POSE0 + 3 : COEF0].reshape(B, NUM_JOINTS - 1, 3)
    lam = priors.pose + (0.0 if dn is None else dn[:, POSE0 + 3 : COEF0].reshape(B, NUM_JOINTS - 1, 3))
    if Hn is None and gn is None and priors.joint_limit <= 0:  # the cost alone (a trial step): no blocks
        return torch.from_numpy(cost + (lam * th * th).sum((1, 2)))
    hb = np.zeros((B, NUM_JOINTS - 1, 3, 3))  # d2 / dtheta_j^2 of the pose terms (block diagonal)
    gb = np.zeros((B, NUM_JOINTS - 1, 3))
    if priors.pose > 0 or dn is not None:
        cost += (lam * th * th).sum((1, 2))
        hb[..., [0, 1, 2], [0, 1, 2]] += lam
        gb += lam * th
    if priors.joint_limit > 0:
        ang = np.linalg.norm(th, axis=-1)
        excess = np.maximum(ang - priors.max_angle, 0.0)
        lam = priors.joint_limit
        cost += lam * (excess * excess).sum(1)
        n = th / np.maximum(ang, 1e-12)[..., None]  # d|theta|/dtheta
        active = (excess > 0)[..., None]
        hb += lam * active[..., None] * n[..., :, None] * n[..., None, :]
        gb += lam * active * excess[..., None] * n
    if Minv is not None:
        M1 = Minv.numpy()[:, 1:]
        M1t = M1.swapaxes(-1, -2)
        hb = M1t @ hb @ M1
        gb = (M1t @ gb[..., None])[..., 0]
    if Hn is not None:
        Hn[:, _POSE_ROWS, _POSE_COLS] += hb.reshape(B, -1)
    if gn is not None:
        gn[:, POSE0 + 3 : COEF0] += gb.reshape(B, -1)
    return torch.from_numpy(cost)


# flat (row, column) indices of the 3x3 pose blocks of joints 1..54 in H, in (joint, row, column) order
_POSE_ROWS = (POSE0 + 3 + 3 * np.arange(NUM_JOINTS - 1)[:, None, None] + np.arange(3)[None, :, None] + np.zeros(3, int)).reshape(-1)
_POSE_COLS = (POSE0 + 3 + 3 * np.arange(NUM_JOINTS - 1)[:, None, None] + np.zeros(3, int)[None, :, None] + np.arange(3)).reshape(-1)
