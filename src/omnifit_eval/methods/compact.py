"""``omnifit-compact``: the landmark predictor's pipeline (:mod:`omnifit_model.infer`).

Variants by name suffix: ``+scale`` (the input is the normalised cloud and the pipeline's scale
predictor restores metres: ``scale="predict"``; the prediction, in the frame ``X_norm * factor``, is
placed at the sample's ``center``), ``+adapter`` (the image adapter, with the sample's front render),
``+multiview`` (all 4 rendered views) and ``+refine`` (the landmark fit refined against the cloud:
``refine="cloud"``, :mod:`omnifit_model.fitting.refine`, the pipeline's default; without it the method scores the
landmark fit alone, ``refine="off"``). A variant the installed pipeline does not offer, a missing ``omnifit_model.infer``
or a missing / mismatched default checkpoint makes the method *unavailable* with a one-line note: the run
skips it; a checkpoint or adapter named in the options that cannot be used is an error.

On a split whose body model is not the network's own (a user's SMPL-X file, e.g. the 4D-DRESS splits), the
network's landmarks are carried to that model through the body-model bridge
(:mod:`omnifit_data.body.correspond`, computed once and cached); the run's config records the bridge and its
quality figures (``bridge``), so its predictions are cached apart from the open model's.
"""

from __future__ import annotations

import inspect
import time
from pathlib import Path

import numpy as np

from omnifit_eval.methods.base import Method, Prediction, metric_points

__all__ = ["OmniFitCompact", "VARIANTS"]

VARIANTS = ("scale", "adapter", "multiview", "refine")


class OmniFitCompact(Method):
    """Options: ``checkpoint`` (default "default"), ``scale_checkpoint`` (``+scale``; default "default"), ``adapter``
    (``+adapter`` / ``+multiview``; default "default" = adapter-v3), ``batch_size``, ``up`` (the input's up axis when
    not +Y), ``yaw_retry`` (``"auto"``, the default, ``"off"`` or ``"always"``: :mod:`omnifit_model.yaw_retry`). ``+adapter`` shows the front view, ``+multiview`` all 4 views of each synthetic sample, rendered by
    :mod:`omnifit_eval.datasets.views` (``python -m omnifit_eval.datasets.views FAMILY``)."""

    name = "omnifit-compact"
    version = "2"  # 2: the fit's confidence weights min(1, 2 cm / spread) (1: its square)
    valid_options = ("checkpoint", "scale_checkpoint", "adapter", "batch_size", "up", "yaw_retry")
    file_options = ("checkpoint", "scale_checkpoint", "adapter")  # named explicitly and unusable: an error, not a skip

    def __init__(self, body_model, variants: tuple[str, ...] = (), **options):
        super().__init__(body_model, **options)
        bad = [v for v in variants if v not in VARIANTS]
        if bad:
            raise ValueError(f"omnifit-compact: unknown variant(s) {bad}; valid: {list(VARIANTS)}")
        self.variants = tuple(variants)
        self.name = "omnifit-compact" + "".join(f"+{v}" for v in self.variants)
        self.batch_size = int(options.get("batch_size", 8))
        self._pipe = None
        self._why: str | None = None

    def _pipeline(self):
        if self._pipe is None and self._why is None:
            try:
                from omnifit_model.infer import OmniFitPipeline
            except ImportError as e:
                self._why = f"omnifit_model.infer is not available ({e})"
                return None
            try:
                extra = ({"scale": "predict", "scale_checkpoint": self.options.get("scale_checkpoint", "default")}
                         if "scale" in self.variants else {})
                if self._views_wanted():
                    extra["adapter"] = self.options.get("adapter", "default")
                extra["yaw_retry"] = self.options.get("yaw_retry", "auto")
                # explicit, so that the name keeps its meaning whatever the pipeline's default
                extra["refine"] = "cloud" if "refine" in self.variants else "off"
                self._pipe = OmniFitPipeline.from_checkpoint(self.options.get("checkpoint", "default"), body_model=self.model,
                                                             **extra)
            except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
                self._why = f"no usable checkpoint: {e}"
                return None
            for v in self.variants:
                if v not in self._accepted():
                    self._why = f"the installed pipeline does not offer '+{v}'"
        return self._pipe

    def _accepted(self) -> set[str]:
        try:
            params = inspect.signature(self._pipe.__call__).parameters
        except (TypeError, ValueError):
            return set()
        have = set()
        if "scale" in params or "predict_scale" in params:
            have.add("scale")
        if "images" in params or "image" in params:
            have.add("adapter")
        if "views" in params or "multiview" in params or "images" in params:
            have.add("multiview")
        if "refine" in params:
            have.add("refine")
        return have

    def _views_wanted(self) -> list[int] | None:
        """Which rendered views the variant shows (None: no images)."""
        if "multiview" in self.variants:
            return [0, 1, 2, 3]
        return [0] if "adapter" in self.variants else None

    def _views_dir(self, split):
        """The rendered views of a synthetic split's family (None when there are none)."""
        from omnifit_eval.datasets.synthetic import FAMILIES
        from omnifit_eval.datasets.views import views_folder

        if split is None or getattr(split, "source", None) != "synthetic":
            return None
        fams = sorted((f for f in FAMILIES if split.name == f or split.name.startswith(f + "-")), key=len)
        for fam in reversed(fams):  # the family's own views, else the full family's (a -mini holds its first samples)
            for name in (fam, fam.removesuffix("-mini")):
                d = views_folder(Path(split.root).parent, name, 4, 128)
                if (d / "views.json").is_file():
                    return d
        return None

    def unavailable(self, split=None) -> str | None:
        self._pipeline()
        if self._why is None and self._views_wanted() and "scale" in self.variants:
            return f"{self.name}: +scale with images is not wired yet (the views' cameras are metric, the +scale input is normalised)"
        if self._why is None and self._views_wanted() and split is not None and self._views_dir(split) is None:
            return (f"{self.name}: split {split.name} has no rendered views (synthetic splits only: "
                    "python -m omnifit_eval.datasets.views FAMILY)")
        return self._why

    def config(self):
        cfg = super().config()
        cfg["name"] = self.name
        if self._pipeline() is not None:  # the weights' hash: a new checkpoint is a new prediction cache
            from omnifit_data.body.fileio import sha256_file
            from omnifit_model.infer import base_checkpoint, checkpoint_path

            adapter = self.options.get("adapter", "default") if self._views_wanted() else None
            cfg["checkpoint_sha256"] = sha256_file(checkpoint_path(base_checkpoint(self.options.get("checkpoint", "default"), adapter)))
            cfg["yaw_retry"] = {"mode": self._pipe.yaw_retry, "yaws": self._pipe.retry_yaws}  # a new retry rule: new predictions
            if self._pipe.bridge is not None:  # another body model than the network's: the landmarks went over the bridge
                cfg["bridge"] = {k: v for k, v in self._pipe.bridge.summary().items() if k != "cached"}
            if "refine" in self.variants:
                import dataclasses

                from omnifit_model.fitting import RefineOptions

                cfg["refine"] = dataclasses.asdict(self._pipe.refine_options or RefineOptions())
            if self._views_wanted():
                from omnifit_model.infer import ADAPTER_CHECKPOINTS

                cfg["adapter_sha256"] = sha256_file(checkpoint_path(self.options.get("adapter", "default"), ADAPTER_CHECKPOINTS))
            if "scale" in self.variants:
                from omnifit_model.infer import scale_checkpoint_path

                cfg["scale_checkpoint_sha256"] = sha256_file(scale_checkpoint_path(self.options.get("scale_checkpoint", "default")))
        return cfg

    def predict(self, samples, split):
        pipe = self._pipeline()
        if pipe is None:
            raise ValueError(f"{self.name}: {self._why}")
        kwargs = {}
        offset = np.zeros((len(samples), 1, 3), np.float32)
        if "scale" in self.variants:
            clouds = [np.asarray(s.points, np.float32) for s in samples]
            kwargs["scale"] = "predict"
            offset = np.stack([np.asarray(s.center, np.float32) for s in samples])[:, None]
        else:
            clouds = [metric_points(s) for s in samples]
        if self.options.get("up") is not None:
            kwargs["up"] = self.options["up"]
        sel = self._views_wanted()
        if sel is not None:
            from omnifit_eval.datasets.views import load_views

            vdir = self._views_dir(split)
            if vdir is None:
                raise ValueError(self.unavailable(split))
            vs = [load_views(vdir, int(s.id)) for s in samples]
            kwargs["images"] = [[v[0][k] for k in sel] for v in vs]
            kwargs["cameras"] = [[v[2][k] for k in sel] for v in vs]
        t0 = time.perf_counter()
        res = pipe(clouds, **kwargs)  # a list: the pipeline reduces each cloud to its own point count
        dt = time.perf_counter() - t0
        verts = np.asarray(res.vertices.detach().cpu().float() if hasattr(res.vertices, "detach") else res.vertices, np.float32) + offset
        joints = np.asarray(res.joints.detach().cpu().float() if hasattr(res.joints, "detach") else res.joints, np.float32) + offset
        params = res.params.to_numpy() if hasattr(res.params, "to_numpy") else None
        if params is not None and "transl" in params:  # the same shift as the vertices (transl is a pure translation)
            params["transl"] = params["transl"] + offset[:, 0]
        return [Prediction(verts[b], joints[b], None if params is None else {k: v[b] for k, v in params.items()}, dt / len(samples))
                for b in range(len(samples))]
