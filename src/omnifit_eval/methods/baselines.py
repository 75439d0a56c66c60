"""The runnable baselines: the fitting floor, the trivial floor and the optimisation family.

* ``oracle-landmarks``: the ground-truth landmarks (``EvalSample.landmarks`` at
  ``Split.landmark_ids``) -> :func:`~omnifit_model.fitting.fit_to_landmarks`: what a perfect landmark
  predictor would reach; the floor of every landmark method.
* ``mean-body``: zero shape, rest pose, no rotation, its vertex centroid on the cloud's centroid
  (:func:`~omnifit_model.fitting.mean_body_at_centroid`).
* ``scan-icp``: :func:`~omnifit_model.fitting.fit_to_points` (Chamfer, coarse to fine), batched
  over a fixed plan of ``batch_size`` samples with the cloud cut to ``cloud_points`` (seeded per
  sample).

Inputs in metres: "-scaled" splits are restored with the sample's own ``scale`` / ``center``
(the ground-truth scale; only a scale-predicting method may do otherwise).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from omnifit_eval.methods.base import (
    Method,
    Prediction,
    check_options,
    metric_points,
    predictions_from_fit,
    sample_seed,
    subsample,
)

__all__ = ["OracleLandmarks", "MeanBody", "ScanICP"]


class OracleLandmarks(Method):
    """Options: ``fit`` ("fast" | "paper")."""

    name = "oracle-landmarks"
    version = "1"
    batch_size = 16
    valid_options = ("fit",)

    def __init__(self, body_model, **options):
        super().__init__(body_model, **options)
        if self.options.get("fit", "fast") not in ("fast", "paper"):
            raise ValueError(f"oracle-landmarks: option 'fit' must be fast or paper, got {self.options['fit']!r}")

    def predict(self, samples, split):
        from omnifit_model.fitting import fit_to_landmarks

        if split.landmark_ids is None or any(s.landmarks is None for s in samples):
            raise ValueError(f"oracle-landmarks: split {split.name} has no ground-truth landmarks")
        t0 = time.perf_counter()
        lm = np.stack([np.asarray(s.landmarks, np.float64) for s in samples])
        res = fit_to_landmarks(self.model, lm, np.asarray(split.landmark_ids), method=self.options.get("fit", "fast"))
        return predictions_from_fit(res, time.perf_counter() - t0)

    def unavailable(self, split=None):
        if split is not None and split.landmark_ids is None:
            return f"split {split.name} has no ground-truth landmarks"
        return None


class MeanBody(Method):
    """No options."""

    name = "mean-body"
    version = "1"
    batch_size = 16

    def predict(self, samples, split):
        from omnifit_model.fitting import mean_body_at_centroid

        out = []
        for s in samples:
            t0 = time.perf_counter()
            p = mean_body_at_centroid(self.model, metric_points(s)[None].astype(np.float64))
            with torch.no_grad():
                o = self.model(p)
            out.append(Prediction(o.vertices[0].float().numpy(), o.joints[0].float().numpy(),
                                  {k: v[0] for k, v in p.to_numpy().items()}, time.perf_counter() - t0))
        return out


class ScanICP(Method):
    """Options: ``up`` (world up, e.g. [0, 1, 0], or null: guessed from the cloud), ``batch_size``,
    and any :class:`~omnifit_model.fitting.ScanOptions` field (``steps``, ``cloud_points``, ...)."""

    name = "scan-icp"
    version = "2"  # 2: each body's fit independent of its batch (1: subsets seeded by the batch's first sample)
    valid_options = None  # ScanOptions' fields + up / batch_size / seed, checked below

    def __init__(self, body_model, **options):
        super().__init__(body_model, **options)
        from omnifit_model.fitting import ScanOptions

        fields = {f.name for f in dataclasses.fields(ScanOptions)}
        check_options("scan-icp", options, fields | {"up", "batch_size", "seed"})
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in options.items() if k in fields}
        self.scan_options = ScanOptions(**kw)
        self.batch_size = int(options.get("batch_size", 4))
        self.up = options.get("up")

    def predict(self, samples, split):
        """Each body's fit depends on its own sample only, never on its batch-mates: its cloud is cut to
        ``min(cloud_points, its size)`` points (seeded by its id), bodies whose cuts have the same size are fitted
        together, and the vertex and point subsets of :func:`fit_to_points` come from the run's ``seed`` alone
        (version 1 seeded them with the batch's first sample and cut every cloud to the batch's smallest)."""
        from omnifit_model.fitting import fit_to_points

        seed = int(self.options.get("seed", 0))
        clouds = [subsample(metric_points(s), self.scan_options.cloud_points, sample_seed(s.id, seed)) for s in samples]
        groups: dict[int, list[int]] = {}
        for b, c in enumerate(clouds):
            groups.setdefault(len(c), []).append(b)
        out: list[Prediction | None] = [None] * len(samples)
        for members in groups.values():
            pts = np.stack([clouds[b] for b in members]).astype(np.float64)
            t0 = time.perf_counter()
            res = fit_to_points(self.model, pts, self.scan_options, up=self.up,
                                generator=torch.Generator().manual_seed(sample_seed("scan-icp", seed)))
            for b, p in zip(members, predictions_from_fit(res, time.perf_counter() - t0)):
                out[b] = p
        return out
