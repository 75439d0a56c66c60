"""Runnable methods (one small registry) and the numbers reported in the literature.

```python
from omnifit_eval.methods import create_method, METHOD_NAMES
m = create_method("scan-icp", body_model, up=[0, 1, 0])   # options: the config's methods.<name> block
m.unavailable(split)        # None, or why it cannot run (the run skips it with that note)
preds = m.predict(samples, split)   # list[Prediction]: vertices [V,3] m, joints [55,3] m, params, seconds
```
Names: ``oracle-landmarks``, ``mean-body``, ``scan-icp``, ``omnifit-compact`` (``+scale``,
``+adapter``, ``+multiview``, ``+refine``, combinable: ``omnifit-compact+scale+adapter``) and ``external``
(a folder of predictions, see :mod:`omnifit_eval.methods.external`).
"""

from __future__ import annotations

from omnifit_eval.methods.base import Method, Prediction, check_options, metric_points
from omnifit_eval.methods.reported import REPORTED, SOURCE, reported_rows

__all__ = ["METHOD_NAMES", "Method", "Prediction", "REPORTED", "SOURCE", "create_method", "metric_points", "reported_rows"]

METHOD_NAMES: tuple[str, ...] = ("oracle-landmarks", "mean-body", "scan-icp", "omnifit-compact", "omnifit-compact+scale",
                                 "omnifit-compact+adapter", "omnifit-compact+multiview", "omnifit-compact+refine", "external")


def create_method(name: str, body_model, **options) -> Method:
    """The method called ``name`` with its options (a ValueError lists the valid names; an unknown option key, the
    valid keys)."""
    from omnifit_eval.methods import baselines, compact, external

    simple = {"oracle-landmarks": baselines.OracleLandmarks, "mean-body": baselines.MeanBody, "scan-icp": baselines.ScanICP}
    if name in simple:
        _check(name, simple[name], options)
        return simple[name](body_model, **options)
    if name.startswith("omnifit-compact"):
        _check(name, compact.OmniFitCompact, options)
        variants = tuple(v for v in name.removeprefix("omnifit-compact").split("+") if v)
        return compact.OmniFitCompact(body_model, variants=variants, **options)
    if name == "external" or name.startswith("external:"):
        if "folder" not in options:
            raise ValueError("method 'external' needs option 'folder' (the predictions folder)")
        _check(name, external.ExternalPredictions, options)
        label = options.pop("label", name.partition(":")[2] or "external")
        return external.ExternalPredictions(body_model, label=label, **options)
    raise ValueError(f"unknown method '{name}'; valid: {list(METHOD_NAMES)}")


def _check(name: str, cls, options: dict) -> None:
    """Unknown option keys of ``cls`` (its ``valid_options``): one ValueError under the name the user gave."""
    if cls.valid_options is not None:
        check_options(name, options, cls.valid_options)
