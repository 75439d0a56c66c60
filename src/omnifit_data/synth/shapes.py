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
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["CLIP", "STATURE_RANGE_M", "OPEN_MODEL_NAME", "is_open_model", "sample_betas", "statures"]

CLIP = 3.0
STATURE_RANGE_M = (1.45, 2.05)
OPEN_MODEL_NAME = "omnifit-open-smplx"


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


def sample_betas(rng: np.random.Generator, body_model, max_attempts: int = 20) -> np.ndarray:
    """One shape: ``num_betas`` float64 betas (see the module docstring).

    Args:
        rng: the generator (the only randomness).
        body_model: a :class:`~omnifit_data.body.BodyModel`.
    Returns:
        [num_betas] float64.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    n = int(body_model.num_betas)
    if not is_open_model(body_model):
        return rng.normal(0.0, 1.0, size=n)
    lo, hi = STATURE_RANGE_M
    for _ in range(max_attempts):
        b = np.clip(rng.normal(0.0, 1.0, size=n), -CLIP, CLIP)
        s = float(statures(body_model, b)[0])
        if lo <= s <= hi:
            return b
    return b * 0.5  # practically unreachable; a milder shape of the same direction
