"""Body shapes: betas from a realistic adult distribution.

* **The open model** (``omnifit-open-smplx``): its betas are a PCA over anny's calibrated
  adult phenotype distribution (ages 18-70, WHO-calibrated stature / weight / muscle /
  proportions) scaled to unit variance, so N(0, I) reproduces that distribution. We clip each
  coefficient to +-:data:`CLIP` (no PCA-tail monsters) and redraw, from the same generator,
  the rare shapes whose stature falls outside :data:`STATURE_RANGE_M`.
* **Any other SMPL-X-layout file** (e.g. a real ``SMPLX_NEUTRAL.npz``): N(0, I), the SMPL-X
  convention for a shape prior.

The open model is recognised by its ``omnifit_model_name`` field (see
:attr:`BodyModel.extra <omnifit_data.body.BodyModel.extra>`).

``mode="wide"`` (any model) widens the distribution for training beyond typical adults: a rest
stature uniform in :data:`WIDE_STATURE_RANGE_M` (children to very tall adults), the other
coefficients N(0, :data:`WIDE_SIGMA`^2) clipped to +-:data:`WIDE_CLIP`, and the first coefficient
(the stature direction of the open model: about 10 cm per unit) solved by a few secant steps so
that the rest stature meets the drawn one within 5 mm. The linear shape space folds the surface
when extrapolated far (on the open model the feet and hips fold below about 1.25 m): a draw whose rest
mesh has more than :data:`WIDE_MAX_FLIPS` faces turned against the mean shape's is redrawn, so the
shortest statures are rarer than the uniform draw. ``mode="adult"`` is the default above and draws
exactly what it always drew.

``mode="child"`` (the open model only) draws children's proportions, which the adult PCA's N(0, I)
never reaches (a larger head, shorter legs for the stature): a row of the children's bank
(``children.npz`` beside the model, anny's calibrated children of ages 4-17 projected on the 16 shape
components, :mod:`omnifit_data.synth.children`) plus Gaussian jitter of :data:`CHILD_JITTER`
times the bank's spread per coefficient, redrawn when the mesh folds as in ``wide`` mode.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["CLIP", "STATURE_RANGE_M", "OPEN_MODEL_NAME", "SHAPE_MODES", "WIDE_STATURE_RANGE_M", "WIDE_SIGMA", "WIDE_CLIP",
           "WIDE_MAX_FLIPS", "CHILD_JITTER", "CHILD_BANK_FILE", "child_bank", "flipped_faces",
           "is_open_model", "sample_betas", "statures"]

CLIP = 3.0
STATURE_RANGE_M = (1.45, 2.05)
OPEN_MODEL_NAME = "omnifit-open-smplx"
SHAPE_MODES: tuple[str, ...] = ("adult", "wide", "child")
WIDE_STATURE_RANGE_M = (1.0, 2.3)
WIDE_SIGMA = 1.5
WIDE_CLIP = 4.5
WIDE_MAX_FLIPS = 25
#: the jitter added to a bank child, in units of the bank's standard deviation per coefficient
CHILD_JITTER = 0.25
#: the children's bank, beside the open model (written by :mod:`omnifit_data.synth.children`)
CHILD_BANK_FILE = "children.npz"
#: the first coefficient's range in ``wide`` mode (the open model reaches 1.0 m at about -7, 2.3 m at about +6)
_WIDE_B0 = 10.0


def is_open_model(body_model) -> bool:
    """True for the open SMPL-X-layout model (``omnifit_model_name`` metadata)."""
    name = body_model.extra.get("omnifit_model_name")
    return name is not None and str(np.asarray(name).reshape(-1)[0]).startswith(OPEN_MODEL_NAME)


def statures(body_model, betas: np.ndarray) -> np.ndarray:
    """Rest-pose statures (metres, extent along Y) of NxS betas."""
    betas = np.atleast_2d(np.asarray(betas, dtype=np.float64))
    p = body_model.zero_params(len(betas))
    p.betas = torch.as_tensor(betas, dtype=body_model.dtype, device=body_model.device)
    with torch.no_grad():
        return body_model.stature(p).cpu().numpy().astype(np.float64)


def sample_betas(rng: np.random.Generator, body_model, max_attempts: int = 20, mode: str = "adult") -> np.ndarray:
    """One shape: ``num_betas`` float64 betas (see the module docstring).

    Args:
        rng: the generator (the only randomness).
        body_model: a :class:`~omnifit_data.body.BodyModel`.
        mode: "adult" (the default distribution), "wide" (statures 1.0-2.3 m, wider coefficients) or
            "child" (children's proportions from the bank; the open model only).
    Returns:
        [num_betas] float64.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if mode not in SHAPE_MODES:
        raise ValueError(f"unknown shape mode {mode!r}; valid: {list(SHAPE_MODES)}")
    n = int(body_model.num_betas)
    if mode == "wide":
        return _sample_wide(rng, body_model, n, max_attempts)
    if mode == "child":
        return _sample_child(rng, body_model, n, max_attempts)
    if not is_open_model(body_model):
        return rng.normal(0.0, 1.0, size=n)
    lo, hi = STATURE_RANGE_M
    for _ in range(max_attempts):
        b = np.clip(rng.normal(0.0, 1.0, size=n), -CLIP, CLIP)
        s = float(statures(body_model, b)[0])
        if lo <= s <= hi:
            return b
    return b * 0.5  # practically unreachable; a milder shape of the same direction


def _sample_wide(rng: np.random.Generator, body_model, n: int, max_attempts: int) -> np.ndarray:
    """``wide`` mode (module docstring): a drawn rest stature met by the first coefficient."""
    lo, hi = WIDE_STATURE_RANGE_M
    for _ in range(max_attempts):
        target = float(rng.uniform(lo, hi))
        b = np.clip(rng.normal(0.0, WIDE_SIGMA, size=n), -WIDE_CLIP, WIDE_CLIP)
        if n == 0:
            return b
        b[0] = 0.0
        s0 = float(statures(body_model, b)[0])
        b1 = b.copy()
        b1[0] = 1.0
        slope = float(statures(body_model, b1)[0]) - s0
        if abs(slope) < 1e-4:
            continue
        x, s = 0.0, s0
        for _ in range(4):
            x = float(np.clip(x + (target - s) / slope, -_WIDE_B0, _WIDE_B0))
            b[0] = x
            s = float(statures(body_model, b)[0])
            if abs(s - target) < 0.005:
                break
        if abs(s - target) < 0.005 and flipped_faces(body_model, b) <= WIDE_MAX_FLIPS:
            return b
    return np.clip(b, -CLIP, CLIP) * 0.5  # practically unreachable; a milder shape of the same direction


_CHILD_BANK: list[np.ndarray] = []


def child_bank() -> np.ndarray:
    """[N,16] float64: the children's bank's shape coefficients on the open model (read once), less the
    few children whose own rest mesh folds more than :data:`WIDE_MAX_FLIPS` faces."""
    if not _CHILD_BANK:
        from omnifit_data.body.registry import OPEN_MODEL_PATH

        path = OPEN_MODEL_PATH.parent / CHILD_BANK_FILE
        with np.load(path) as z:
            keep = np.asarray(z["flipped_faces"]) <= WIDE_MAX_FLIPS
            _CHILD_BANK.append(np.asarray(z["betas"], dtype=np.float64)[keep])
    return _CHILD_BANK[0]


def _sample_child(rng: np.random.Generator, body_model, n: int, max_attempts: int) -> np.ndarray:
    """``child`` mode (module docstring): a bank child plus jitter, redrawn when the mesh folds."""
    if not is_open_model(body_model):
        raise ValueError("shape mode 'child' needs the open body model: its children's bank holds the open "
                         "model's shape coefficients")
    bank = child_bank()
    k = min(n, bank.shape[1])
    spread = bank[:, :k].std(0)
    b = np.zeros(n)
    for _ in range(max(1, max_attempts)):
        row = bank[int(rng.integers(len(bank)))]
        b[:k] = row[:k] + rng.normal(0.0, CHILD_JITTER, size=k) * spread
        if flipped_faces(body_model, b) <= WIDE_MAX_FLIPS:
            return b
    b[:k] = row[:k]  # practically unreachable: the bank child itself (none of them folds)
    return b


_MEAN_NORMALS: dict[str, np.ndarray] = {}


def _rest_face_normals(body_model, betas: np.ndarray) -> np.ndarray:
    p = body_model.zero_params(1)
    p.betas = torch.as_tensor(np.asarray(betas, dtype=np.float64)[None], dtype=body_model.dtype, device=body_model.device)
    with torch.no_grad():
        v = body_model(p).vertices[0].cpu().numpy().astype(np.float64)
    f = np.asarray(body_model.faces.cpu() if hasattr(body_model.faces, "cpu") else body_model.faces, dtype=np.int64)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def flipped_faces(body_model, betas: np.ndarray) -> int:
    """Faces of the rest mesh of ``betas`` whose normal points against the mean shape's (a fold)."""
    key = f"{body_model.checksum}:{body_model.dtype}"
    n0 = _MEAN_NORMALS.get(key)
    if n0 is None:
        n0 = _MEAN_NORMALS[key] = _rest_face_normals(body_model, np.zeros(int(body_model.num_betas)))
    return int(np.count_nonzero(np.sum(_rest_face_normals(body_model, betas) * n0, axis=1) < 0.0))
