"""Training checkpoints: the full training state (exact resume).

* Training state, ``ckpt-last.pt`` / ``ckpt-best.pt``: model, optimizer, scheduler, step,
  data position (epoch, batch within the epoch), torch RNG state, the resolved config and the
  provenance (landmark ids, body-model checksum, training-data manifest hash). Written
  atomically (temp file, fsync, rename), so a kill never leaves half a checkpoint.

The shipped weights (``*.safetensors``) are the networks' own file format: :mod:`omnifit_model.net.weights`.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from omnifit_data.body.fileio import atomic_write
from omnifit_model.net.weights import FORMATS

__all__ = ["save_state", "load_state"]


def save_state(path: str | Path, state: dict[str, Any]) -> Path:
    """Atomically ``torch.save`` ``state`` to ``path``."""
    buf = io.BytesIO()
    torch.save(state, buf)
    path = Path(path)
    with atomic_write(path, "wb") as f:
        f.write(buf.getbuffer())
    return path


def load_state(path: str | Path) -> dict[str, Any]:
    """A training state written by :func:`save_state`; a one-line error for a missing or damaged file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # truncated zip, pickle errors, ...
        raise ValueError(f"{path}: not a readable training checkpoint ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(state, dict) or state.get("format") not in FORMATS:
        raise ValueError(f"{path}: field 'format' must be one of {list(FORMATS)} (not an OmniFit training checkpoint)")
    return state
