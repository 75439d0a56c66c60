"""Build a landmark network for a body model's landmark set, and load one from a weights file (timm-style)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from omnifit_data.body.landmarks import LandmarkSet
from omnifit_data.body.model import BodyModel
from omnifit_model.net.landmark_net import LandmarkNet, LandmarkNetConfig
from omnifit_model.net.normalize import normalize_cloud

__all__ = ["landmark_template", "build_landmark_net", "checkpoint_body_checksum", "load_landmark_net", "load_matching", "provenance"]


def landmark_template(body_model: BodyModel, ids: np.ndarray) -> torch.Tensor:
    """[M,3] rest-template positions of vertices ``ids``, in the template's own [-0.9, 0.9] frame."""
    vt = body_model.v_template.detach().cpu().float()[None]
    norm, _, _ = normalize_cloud(vt)
    return norm[0, torch.as_tensor(np.asarray(ids), dtype=torch.long)]


def build_landmark_net(config: LandmarkNetConfig, body_model: BodyModel, landmarks: LandmarkSet) -> LandmarkNet:
    if config.num_landmarks != landmarks.count:
        raise ValueError(f"model.num_landmarks is {config.num_landmarks} but the landmark set has {landmarks.count}")
    return LandmarkNet(config, landmark_template(body_model, landmarks.indices))


def provenance(config: LandmarkNetConfig, landmarks: LandmarkSet, **extra: Any) -> dict[str, Any]:
    """What a checkpoint records so that it refuses to run against anything else."""
    return {"model": config.to_dict(),
            "landmarks": {"count": landmarks.count, "allocation": landmarks.allocation, "seed": landmarks.seed,
                          "indices": landmarks.indices.tolist(), "region": landmarks.region.tolist()},
            "body_model_checksum": landmarks.model_checksum, **extra}


def checkpoint_body_checksum(path: str | Path) -> str:
    """The checksum of the body model a landmark checkpoint was trained for (its metadata only; no weights read)."""
    import json

    from safetensors import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            meta = json.loads((f.metadata() or {}).get("omnifit") or "{}")
    except Exception as e:  # a damaged or foreign file: the weights reader's own check names what is wrong
        from omnifit_model.net.weights import read_weights

        read_weights(path)
        raise ValueError(f"{path}: not a readable OmniFit checkpoint ({type(e).__name__}: {e})") from None
    if "body_model_checksum" not in meta:
        raise ValueError(f"{path}: metadata field 'body_model_checksum' is missing (not an OmniFit landmark checkpoint)")
    return str(meta["body_model_checksum"])


def load_landmark_net(path: str | Path, body_model: BodyModel) -> tuple[LandmarkNet, LandmarkSet, dict[str, Any]]:
    """(network in eval mode, its landmark set, provenance) of a ``.safetensors`` file written by the trainer.

    Refuses a file made for another body model or landmark set, or for another architecture.
    """
    from omnifit_model.net.weights import read_weights

    tensors, meta = read_weights(path)
    if meta.get("body_model_checksum") != body_model.checksum:
        raise ValueError(f"{path}: field 'body_model_checksum' is {str(meta.get('body_model_checksum'))[:12]}..., but the body model "
                         f"({body_model.source}) has {body_model.checksum[:12]}...: this checkpoint was trained for another body model")
    try:
        cfg = LandmarkNetConfig.from_dict(meta["model"], f"{path}: model")
        lm = meta["landmarks"]
        expected = body_model.landmarks(int(lm["count"]), lm.get("allocation"), int(lm.get("seed", 0)))
    except KeyError as e:
        raise ValueError(f"{path}: metadata field {e} is missing") from None
    if not np.array_equal(expected.indices, np.asarray(lm["indices"], dtype=np.int64)):
        raise ValueError(f"{path}: field 'landmarks.indices' differs from the body model's {expected.count}-landmark set "
                         "(the checkpoint belongs to another landmark set)")
    net = build_landmark_net(cfg, body_model, expected)
    load_matching(net, tensors, path)
    return net.eval(), expected, meta


def load_matching(net: torch.nn.Module, tensors: dict[str, torch.Tensor], path: str | Path) -> None:
    """Load ``tensors`` into ``net``; a one-line error naming ``path`` when keys or shapes differ."""
    own = net.state_dict()
    missing = [k for k in own if k not in tensors]
    unexpected = [k for k in tensors if k not in own]
    bad_shapes = [k for k, v in tensors.items() if k in own and own[k].shape != v.shape]
    if missing or unexpected or bad_shapes:
        raise ValueError(f"{path}: the weights do not match the architecture in its metadata "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]}, shape mismatch {bad_shapes[:3]})")
    net.load_state_dict(tensors)
