"""What the inference pipeline's settings may be, checked once: the shipped checkpoints (names -> files),
the scale and refinement modes, and the spread above which a fit counts as low-confidence.

:mod:`omnifit_model.infer` (the pipeline) and :mod:`omnifit_model.batch` (files and folders of scans) both
read these; they live below both so that neither imports the other for them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["CHECKPOINT_DIR", "CHECKPOINTS", "ADAPTER_CHECKPOINTS", "ADAPTER_BASES", "SCALE_CHECKPOINTS", "SCALE_MODES",
           "REFINE_MODES", "LOW_CONFIDENCE_SPREAD_M", "base_checkpoint", "checkpoint_path", "scale_checkpoint_path",
           "parse_scale", "check_refine"]

CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
CHECKPOINTS = {"default": "compact-v2", "compact-v1": "compact-v1", "compact-v2": "compact-v2"}
ADAPTER_CHECKPOINTS = {"default": "adapter-v3", "adapter-v1": "adapter-v1", "adapter-v2": "adapter-v2", "adapter-v3": "adapter-v3"}
#: the landmark network each shipped adapter was trained on (an adapter refuses any other)
ADAPTER_BASES = {"adapter-v1": "compact-v1", "adapter-v2": "compact-v2", "adapter-v3": "compact-v2"}
SCALE_CHECKPOINTS = {"default": "scale-v2", "scale-v1": "scale-v1", "scale-v2": "scale-v2"}
SCALE_MODES = ("metric", "predict")


def base_checkpoint(checkpoint: str | Path = "default", adapter: str | Path | None = None) -> str | Path:
    """The landmark network to load: ``checkpoint``, except that ``"default"`` with a shipped adapter
    name means that adapter's own base (:data:`ADAPTER_BASES`), which need not be the default network."""
    if adapter is not None and str(checkpoint) == "default" and str(adapter) in ADAPTER_CHECKPOINTS:
        return ADAPTER_BASES[ADAPTER_CHECKPOINTS[str(adapter)]]
    return checkpoint


def checkpoint_path(name: str | Path, shipped: dict[str, str] = CHECKPOINTS) -> Path:
    """A shipped checkpoint's file (``"default"``, ``"compact-v2"``; the names of ``shipped``) or the given path."""
    if str(name) in shipped:
        p = CHECKPOINT_DIR / f"{shipped[str(name)]}.safetensors"
        if not p.is_file():
            raise FileNotFoundError(f"the shipped checkpoint {name!r} is not installed ({p} is missing)")
        return p
    p = Path(name)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint not found: {p} (shipped names: {sorted(shipped)})")
    return p


def scale_checkpoint_path(name: str | Path) -> Path:
    """A shipped scale predictor's file (``"default"``, ``"scale-v1"``, ``"scale-v2"``) or the given path."""
    return checkpoint_path(name, SCALE_CHECKPOINTS)


def parse_scale(value, option: str = "scale") -> str | float:
    """``"metric"``, ``"predict"`` or a positive finite factor (a number or its text); a one-line error naming
    ``option`` otherwise."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text in SCALE_MODES:
            return text
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{option} must be 'predict', 'metric' or a positive factor, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{option} must be 'predict', 'metric' or a positive factor, got {value!r}")
    f = float(value)
    if not (np.isfinite(f) and f > 0):
        raise ValueError(f"{option} must be a finite factor > 0 (input units -> metres), got {value!r}")
    return f


#: ``"cloud"`` (the default): refine the landmark fit against the cloud (:mod:`omnifit_model.fitting.refine`);
#: ``"off"``: the landmark fit is the result
REFINE_MODES = ("off", "cloud")


def check_refine(mode: str) -> str:
    """A validated refinement mode (one of :data:`REFINE_MODES`)."""
    if mode not in REFINE_MODES:
        raise ValueError(f"refine must be one of {list(REFINE_MODES)}, got {mode!r}")
    return mode


#: a cloud whose landmarks' median predicted spread exceeds this (metres) gets ``PipelineResult.low_confidence``.
#: Measured with compact-v2 on the pinned splits (200 clouds each): a typical cloud's median spread is 2.8-4.7 cm;
#: above 10 cm lie 0 / 0 / 8 / 24 of the cape / cape-partial / 4ddress / 4ddress-partial clouds, among them
#: 6 of the 7 that end above 15 cm V2V (the network itself wrong there, landmark errors of 27-60 cm).
LOW_CONFIDENCE_SPREAD_M = 0.10
