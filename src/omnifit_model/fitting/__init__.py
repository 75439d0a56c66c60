"""SMPL-X fitting: landmarks -> SMPL-X (the paper's schedule and a fast LM solver), and a scan baseline.

```python
from omnifit_model.fitting import fit_to_landmarks, fit_to_points
res = fit_to_landmarks(model, landmarks, ids)            # method="fast" (default) or "paper"
res.params, res.vertices, res.joints, res.residuals      # residuals [B, M] in metres
```

On predicted landmarks (noisy, with outliers) pass the confidences as ``weights``: the default
``fast`` solver weighs every landmark by its confidence and by a Geman-McClure kernel
(``LMOptions(robust="geman_mcclure", robust_scale=0.05)``; ``robust="none"`` for plain least
squares), holds weakly observed parameters with noise-scaled priors that vanish on exact input
(:class:`Priors`), and runs single-threaded inside the call (``LMOptions.threads``), restoring the
caller's thread settings afterwards.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from omnifit_data.lazy import lazy_front

# names load on first use (PEP 562, omnifit_data.lazy): the command-line module imports this package without torch
_LAZY = {
    "FitResult": "result",
    "LMOptions": "lm",
    "PAPER_SCHEDULE": "paper",
    "Priors": "priors",
    "RefineOptions": "refine",
    "ScanOptions": "icp",
    "check_landmark_inputs": "api",
    "fit_to_landmarks": "api",
    "fit_to_points": "icp",
    "mean_body_at_centroid": "icp",
    "mpjpe": "metrics",
    "per_vertex_error": "metrics",
    "refine_to_cloud": "refine",
    "v2v": "metrics",
}

__all__ = [
    "FitResult",
    "LMOptions",
    "PAPER_SCHEDULE",
    "Priors",
    "RefineOptions",
    "ScanOptions",
    "check_landmark_inputs",
    "fit_to_landmarks",
    "fit_to_points",
    "mean_body_at_centroid",
    "mpjpe",
    "per_vertex_error",
    "refine_to_cloud",
    "v2v",
]

if TYPE_CHECKING:
    from omnifit_model.fitting.api import check_landmark_inputs, fit_to_landmarks
    from omnifit_model.fitting.icp import ScanOptions, fit_to_points, mean_body_at_centroid
    from omnifit_model.fitting.lm import LMOptions
    from omnifit_model.fitting.metrics import mpjpe, per_vertex_error, v2v
    from omnifit_model.fitting.paper import PAPER_SCHEDULE
    from omnifit_model.fitting.priors import Priors
    from omnifit_model.fitting.refine import RefineOptions, refine_to_cloud
    from omnifit_model.fitting.result import FitResult

__getattr__, __dir__ = lazy_front(__name__, _LAZY)
