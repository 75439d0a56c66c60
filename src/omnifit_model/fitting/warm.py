"""Compile the fitter's kernels once after installing: ``python -m omnifit_model.fitting.warm`` (``make`` runs it).

One fit on the open model runs every kernel of :mod:`~omnifit_model.fitting.kernels`, and numba
caches the machine code beside that module (or in the user's cache directory where that is
read-only), so that the first fit after installing does not pay the compilation (tens of seconds).
It sits above the entry points it calls (:mod:`~omnifit_model.fitting.api`); the kernels import nothing
of the fitter.
"""

from __future__ import annotations

import time

__all__ = ["warm"]


def warm() -> float:
    """Compile every kernel by one fit on the open model; returns the seconds it took."""
    import torch

    from omnifit_data.body import load_body_model
    from omnifit_model.fitting.api import fit_to_landmarks

    t = time.perf_counter()
    model = load_body_model("open")
    ids = model.landmarks(600).indices
    with torch.no_grad():
        lm = model(model.zero_params(1)).vertices[:, ids]
    fit_to_landmarks(model, lm, ids)
    return time.perf_counter() - t


if __name__ == "__main__":
    from omnifit_model.fitting.kernels import AVAILABLE

    print(f"omnifit: the fitting kernels are compiled and cached ({warm():.1f} s)" if AVAILABLE
          else "omnifit: numba is not installed; the fitter runs in numpy")
