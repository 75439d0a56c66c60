"""Robust kernels for the fitters' data terms (pure functions of squared distances).

A kernel ``rho`` maps a squared distance ``r2 = |v - y|^2`` (m^2) to a cost in m^2 that equals
``r2`` for distances well below the scale ``s`` (metres) and grows slowly (Cauchy) or not at all
(Geman-McClure) beyond it:

==================  =============================  ===============================
kernel              ``rho(r2)``                    IRLS weight ``rho'(r2)``
==================  =============================  ===============================
``"none"``          ``r2``                         ``1``
``"cauchy"``        ``s^2 log(1 + r2 / s^2)``      ``s^2 / (s^2 + r2)``
``"geman_mcclure"`` ``s^2 r2 / (s^2 + r2)``        ``(s^2 / (s^2 + r2))^2``
==================  =============================  ===============================

Iteratively reweighted least squares (IRLS) minimises ``sum_i w_i rho(r2_i)`` by solving weighted
least-squares problems with the weights ``w_i rho'(r2_i)``: the gradient of both is the same at the
current point. The Levenberg-Marquardt fitter (:mod:`omnifit_model.fitting.lm`) and the scan baseline
(:mod:`omnifit_model.fitting.icp`) take their kernels from here.

The functions accept numpy arrays and torch tensors (autograd flows through :func:`rho`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["KERNELS", "check_kernel", "rho", "irls_weight"]

KERNELS = ("none", "cauchy", "geman_mcclure")


def check_kernel(kernel, scale, owner: str = "LMOptions") -> None:
    """Raise ValueError naming ``owner``'s field for an unknown kernel name or a scale that is not a
    finite positive number of metres."""
    if kernel not in KERNELS:
        raise ValueError(f"{owner}.robust must be one of {list(KERNELS)}, got {kernel!r}")
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"{owner}.robust_scale must be a finite positive distance in metres, got {scale!r}")


def _log1p(a):
    return torch.log1p(a) if isinstance(a, torch.Tensor) else np.log1p(a)


def rho(kernel: str, r2, scale: float):
    """Robust costs (m^2) of squared distances ``r2`` (any shape, m^2) at ``scale`` (m)."""
    if kernel == "none":
        return r2
    s2 = scale * scale
    if kernel == "cauchy":
        return s2 * _log1p(r2 / s2)
    if kernel == "geman_mcclure":
        return s2 * r2 / (s2 + r2)
    raise ValueError(f"unknown robust kernel {kernel!r}; expected one of {list(KERNELS)}")


def irls_weight(kernel: str, r2, scale: float):
    """IRLS weights ``rho'(r2)`` (dimensionless, in (0, 1]) of squared distances ``r2`` (m^2)."""
    if kernel == "none":
        return r2 * 0 + 1
    s2 = scale * scale
    if kernel == "cauchy":
        return s2 / (s2 + r2)
    if kernel == "geman_mcclure":
        q = s2 / (s2 + r2)
        return q * q
    raise ValueError(f"unknown robust kernel {kernel!r}; expected one of {list(KERNELS)}")
