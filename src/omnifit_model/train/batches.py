"""What every training task reads: shard datasets, a batch's own random stream, normalised landmark targets.

Shared by the tasks of :mod:`omnifit_model.train.tasks` (landmarks, scale) and
:mod:`omnifit_model.train.adapter_task` (the image adapter), below both.
"""

from __future__ import annotations

import hashlib
from typing import Any

import torch

from omnifit_model.net.normalize import normalize_cloud

__all__ = ["open_shards", "batch_generator", "landmark_targets"]


def open_shards(root, fields: tuple[str, ...], cfg, num_points, seed: int, train: bool = True, allow_incomplete: bool = False):
    """A :class:`ShardDataset`; validation (``train=False``) takes the manifest's own partial ratio."""
    from omnifit_data.shards.reader import ShardDataset

    return ShardDataset(root, fields=fields, num_points=num_points, partial_ratio=cfg.data.partial_ratio if train else None,
                        rotate=cfg.data.rotate, seed=seed, allow_incomplete=allow_incomplete)


def batch_generator(seed: int, batch: dict[str, Any]) -> torch.Generator:
    """A batch's own random stream: from the run seed and what the reader drew for these samples
    (indices, rotations, full/partial), so that a resumed run draws the same. (Not the global torch
    RNG: every DataLoader iterator draws from it, and a resumed run makes one more iterator.)"""
    h = hashlib.sha256(str(seed).encode())
    for k in ("index", "rotation", "is_partial"):
        if k in batch:
            h.update(batch[k].numpy().tobytes())
    return torch.Generator().manual_seed(int.from_bytes(h.digest()[:7], "little"))


def landmark_targets(batch: dict[str, Any], ids: torch.Tensor | None, device: torch.device):
    """(normalised cloud [B,N,3], normalised targets [B,M,3], centre [B,3], scale [B]) of a batch: the landmarks
    (``ids`` None) or the ground-truth vertices ``ids``, in the frame of :func:`~omnifit_model.net.normalize.normalize_cloud`."""
    pts = batch["points"].to(device, torch.float32)
    tgt = batch["landmarks"] if ids is None else batch["vertices"].index_select(1, ids)
    x, c, s = normalize_cloud(pts)
    return x, (tgt.to(device, torch.float32) - c[:, None]) / s[:, None, None], c, s
