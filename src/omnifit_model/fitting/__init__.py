"""SMPL-X fitting: landmarks -> SMPL-X (the paper's schedule and a fast LM solver), and a scan baseline.

```python
from omnifit_model.fitting import fit_to_landmarks, fit_to_points
res = fit_to_landmarks(model, landmarks, ids)            # method="fast" (default) or "paper"
res.params, res.vertices, res.joints, res.residuals      # residuals [B, M] in metres
```
"""

from omnifit_model.fitting.api import check_landmark_inputs, fit_to_landmarks
from omnifit_model.fitting.errors import mpjpe, per_vertex_error, v2v
from omnifit_model.fitting.lm import LMOptions
from omnifit_model.fitting.paper import PAPER_SCHEDULE
from omnifit_model.fitting.priors import Priors
from omnifit_model.fitting.result import FitResult
from omnifit_model.fitting.scan import ScanOptions, fit_to_points, mean_body_at_centroid

__all__ = [
    "FitResult",
    "LMOptions",
    "PAPER_SCHEDULE",
    "Priors",
    "ScanOptions",
    "check_landmark_inputs",
    "fit_to_landmarks",
    "fit_to_points",
    "mean_body_at_centroid",
    "mpjpe",
    "per_vertex_error",
    "v2v",
]
