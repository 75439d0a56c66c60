"""What every method shares: the prediction record, the method base class, the input cloud in metres."""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import numpy as np

__all__ = ["Prediction", "Method", "check_options", "metric_points", "sample_seed", "subsample"]


@dataclasses.dataclass
class Prediction:
    """One method's answer for one sample.

    Attributes:
        vertices: [V,3] float32 metres, the predicted body (None: the method gives joints only).
        joints: [55,3] float32 metres, SMPL-X joints (None when not given).
        params: SMPL-X parameters, flat keys (``betas``, ``global_orient`` [3], ``body_pose`` [63], ...), or None.
        seconds: wall time the method spent on this sample (a batch's time split evenly).
    """

    vertices: np.ndarray | None
    joints: np.ndarray | None
    params: dict[str, np.ndarray] | None = None
    seconds: float = 0.0


def check_options(owner: str, options: dict[str, Any], valid) -> None:
    """Raise one ValueError naming the unknown keys of ``options`` (a typo: the nearest valid key) and every valid one."""
    unknown = sorted(set(options) - set(valid))
    if unknown:
        import difflib

        close = [c for k in unknown for c in difflib.get_close_matches(k, list(valid), n=1)]
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"{owner}: unknown option(s) {unknown}{hint}; valid: {sorted(valid) or 'none (it takes no options)'}")


def metric_points(sample) -> np.ndarray:
    """The sample's input cloud in metres: ``X_norm * scale + center`` (the identity unless "-scaled")."""
    pts = np.asarray(sample.points, dtype=np.float64)
    return (pts * float(sample.scale) + np.asarray(sample.center, dtype=np.float64)).astype(np.float32)


def sample_seed(sample_id: str, seed: int = 0) -> int:
    """A per-sample seed from its id (stable across runs, batching and worker counts)."""
    return (zlib.crc32(sample_id.encode()) + 1_000_003 * int(seed)) % (2**31)


def subsample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    """At most ``n`` of ``points`` (a seeded random subset, order kept)."""
    if len(points) <= n:
        return points
    idx = np.sort(np.random.default_rng(seed).choice(len(points), n, replace=False))
    return points[idx]


class Method:
    """A runnable method: turns split samples into predictions.

    Subclasses set ``name`` / ``version``, take their options as keyword arguments (the
    ``methods.<name>`` block of an eval config) and implement :meth:`predict`.
    ``batch_size`` is how many samples one :meth:`predict` call gets (a fixed plan over the split,
    so results never depend on the worker count).

    ``valid_options``: the option keys the method reads (None: it checks them itself); any other key is a
    ValueError that lists the valid ones. ``file_options``: the keys that name a file or a named asset (a
    checkpoint, an adapter); given explicitly (any value but ``"default"``), they turn an unavailable
    method into an error instead of a skip (:func:`omnifit_eval.runner.run_eval`).
    """

    name: str = ""
    version: str = "1"
    batch_size: int = 1
    valid_options: tuple[str, ...] | None = ()
    file_options: tuple[str, ...] = ()

    def __init__(self, body_model, **options: Any) -> None:
        self.model = body_model
        self.options = dict(options)
        if self.valid_options is not None:
            check_options(self.name or type(self).__name__, self.options, self.valid_options)

    def named_options(self) -> dict[str, Any]:
        """The ``file_options`` given explicitly (not left out, not "default")."""
        return {k: self.options[k] for k in self.file_options if self.options.get(k) not in (None, "default")}

    def unavailable(self, split=None) -> str | None:
        """None when the method can run (on ``split``), else a one-line reason (the run is skipped with it)."""
        return None

    def config(self) -> dict[str, Any]:
        """What determines the predictions (hashed into the run's config hash)."""
        return {"name": self.name, "version": self.version, "options": self.options}

    def predict(self, samples: list, split) -> list[Prediction]:  # pragma: no cover - abstract
        raise NotImplementedError


def _numpy_params(params) -> dict[str, np.ndarray]:
    """BodyParams (batch 1) as flat float32 arrays without the batch axis."""
    return {k: v[0] for k, v in params.to_numpy().items()}


def predictions_from_fit(result, seconds: float) -> list[Prediction]:
    """Per-sample Predictions from a batched FitResult (time split evenly)."""
    B = result.vertices.shape[0]
    verts = result.vertices.detach().cpu().float().numpy()
    joints = result.joints.detach().cpu().float().numpy()
    return [Prediction(verts[b], joints[b], _numpy_params(result.params[b : b + 1]), seconds / B) for b in range(B)]
