"""The scale predictor's weights file: provenance and loading (timm-style: refuses another architecture)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omnifit_model.net.scale_net import ScaleNet, ScaleNetConfig

__all__ = ["scale_provenance", "load_scale_net"]


def scale_provenance(config: ScaleNetConfig, input_points: int = 2048, **extra: Any) -> dict[str, Any]:
    """What a scale checkpoint records: its architecture, the point count it reads at inference
    (``input_points``, its validation count) and the training data's identity (``extra``)."""
    return {"task": "scale", "model": config.to_dict(), "input_points": int(input_points), **extra}


def load_scale_net(path: str | Path) -> tuple[ScaleNet, dict[str, Any]]:
    """(network in eval mode, provenance) of a scale predictor ``.safetensors`` written by the trainer.

    Refuses a landmark checkpoint (its ``format``), a file without the model config and weights that do
    not match the architecture in the metadata.
    """
    from omnifit_model.net.build import load_matching
    from omnifit_model.net.weights import SCALE_FORMAT, read_weights

    tensors, meta = read_weights(path, SCALE_FORMAT)
    if "model" not in meta:
        raise ValueError(f"{path}: metadata field 'model' is missing")
    net = ScaleNet(ScaleNetConfig.from_dict(meta["model"], f"{path}: model"))
    load_matching(net, tensors, path)
    return net.eval(), meta
