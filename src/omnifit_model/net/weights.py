"""The shipped weights file format (``*.safetensors``) of every network: landmark network, scale predictor, image adapter.

A weights file holds the model's tensors (fp16 or fp32) with the provenance as JSON in the file's
metadata (key ``omnifit``, with the network's ``format``), self-contained. :func:`read_weights` refuses
a file of another format and names a truncated or damaged one; the loaders of :mod:`omnifit_model.net`
refuse another architecture, landmark set or body model. The trainer (:mod:`omnifit_model.train`)
writes these files; the networks read them without it (docs/architecture.md).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from omnifit_data.body.fileio import atomic_write

__all__ = ["save_weights", "read_weights", "FORMAT", "SCALE_FORMAT", "ADAPTER_FORMAT", "FORMATS"]

FORMAT = "omnifit-landmark-net/1"
SCALE_FORMAT = "omnifit-scale-net/1"
ADAPTER_FORMAT = "omnifit-image-adapter/1"
#: every network's format (landmark network, scale predictor, image adapter)
FORMATS = (FORMAT, SCALE_FORMAT, ADAPTER_FORMAT)


def save_weights(path: str | Path, model_state: dict[str, torch.Tensor], meta: dict[str, Any], half: bool = True,
                 format: str = FORMAT) -> Path:
    """Write ``model_state`` (fp16 when ``half``) and ``meta`` (JSON) as one safetensors file, atomically;
    ``format`` names the network (:data:`FORMAT`: landmarks, :data:`SCALE_FORMAT`: scale)."""
    from safetensors.torch import save

    tensors = {}
    for k, v in model_state.items():
        v = v.detach().cpu().contiguous()
        tensors[k] = v.half() if half and v.is_floating_point() else v
    blob = save(tensors, metadata={"omnifit": json.dumps({**meta, "format": format}, sort_keys=True)})
    path = Path(path)
    with atomic_write(path, "wb") as f:
        f.write(blob)
    return path


def read_weights(path: str | Path, format: str = FORMAT) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(float32 tensors, provenance) of a safetensors file written by :func:`save_weights` for ``format``."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    data = path.read_bytes()
    try:
        tensors = load(data)
        header_len = int.from_bytes(data[:8], "little")
        meta_raw = json.loads(data[8 : 8 + header_len]).get("__metadata__", {}).get("omnifit")
    except (SafetensorError, ValueError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable safetensors checkpoint (truncated or damaged: {e})") from None
    if meta_raw is None:
        raise ValueError(f"{path}: metadata field 'omnifit' is missing (not an OmniFit checkpoint)")
    meta = json.loads(meta_raw)
    if meta.get("format") != format:
        raise ValueError(f"{path}: metadata field 'format' is {meta.get('format')!r}, expected {format!r}")
    return {k: (v.float() if v.is_floating_point() else v) for k, v in tensors.items()}, meta
