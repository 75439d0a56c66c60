"""Several shard folders read as one training set: :class:`ShardConcat`.

A training mix may come from more than one generated folder (``omnifit train landmarks --data A --data B``):
a second config adds bodies the first one lacks (children, bare bodies) without regenerating the first.
Each folder stays what ``omnifit data generate`` wrote, with its own manifest, config hash and checksums;
the concatenation only maps one index range onto the folders in the order given.

Randomness: folder ``k`` draws its per-sample streams (full or partial cloud, rotation, point subset) from
``seed + k``, so that sample ``i`` of the second folder does not repeat the draws of sample ``i`` of the first;
the first folder keeps ``seed`` (a run that started on it alone reads it as before). The ``index`` a sample
returns is its position in the concatenation, unique across folders.
"""

from __future__ import annotations

import bisect
import hashlib
import json
from collections.abc import Sequence
from typing import Any

from torch.utils.data import Dataset

__all__ = ["ShardConcat", "concat_data_id"]


class ShardConcat(Dataset):
    """The samples of ``parts`` (:class:`~omnifit_data.shards.reader.ShardDataset` s, two or more) in order.

    All parts must share the point-count range, the rotation mode, the fields and the seed they were opened
    with (the training task opens them alike); part ``k`` is re-seeded to ``seed + k`` (module docstring).
    Keys are what :class:`~omnifit_data.shards.reader.ShardBatchSampler` yields: ``(index, num_points, epoch)``
    or a plain int.

    Attributes:
        parts: the datasets; roots: their folders.
        manifest: a merged view for the trainer: ``config_hash`` (the list of the parts' config hashes),
            ``shards`` (every part's shard entries, in order), ``complete``, ``body_model`` (the parts' own,
            which must agree) and ``parts`` (each root with its manifest).
    """

    def __init__(self, parts: Sequence[Any]) -> None:
        parts = list(parts)
        if len(parts) < 2:
            raise ValueError(f"ShardConcat needs two or more shard folders, got {len(parts)}")
        first = parts[0]
        for p in parts[1:]:
            for name in ("points_range", "rotate", "fields", "seed"):
                if getattr(p, name) != getattr(first, name):
                    raise ValueError(f"{p.root}: its reader setting '{name}' {getattr(p, name)!r} differs from "
                                     f"{first.root}'s {getattr(first, name)!r} (the folders of one training set are read alike)")
            body, body0 = (p.manifest.get("body_model") or {}).get("checksum"), (first.manifest.get("body_model") or {}).get("checksum")
            if body != body0:
                raise ValueError(f"{p.root / 'manifest.json'}: field 'body_model.checksum' {str(body)[:12]}... differs from "
                                 f"{first.root}'s {str(body0)[:12]}... (one training set, one body model)")
        for k, p in enumerate(parts):
            p.seed = first.seed + k
        self.parts = parts
        self.roots = [p.root for p in parts]
        self.seed = first.seed
        self.points_range = first.points_range
        self.fields = first.fields
        self._starts = [0]
        for p in parts:
            self._starts.append(self._starts[-1] + len(p))
        self.manifest = {
            "config_hash": [p.manifest.get("config_hash") for p in parts],
            "shards": [s for p in parts for s in p.manifest["shards"]],
            "complete": all(bool(p.manifest.get("complete", False)) for p in parts),
            "body_model": first.manifest.get("body_model"),
            "parts": [{"root": str(p.root), "manifest": p.manifest} for p in parts],
        }

    def __len__(self) -> int:
        return self._starts[-1]

    def set_epoch(self, epoch: int) -> None:
        for p in self.parts:
            p.set_epoch(epoch)

    def __getitem__(self, key):
        if isinstance(key, tuple):
            index, count, epoch = (int(v) for v in key)
        else:
            index, count, epoch = int(key), None, None
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples in {', '.join(map(str, self.roots))}")
        k = bisect.bisect_right(self._starts, index) - 1
        local = index - self._starts[k]
        out = self.parts[k][local if count is None else (local, count, epoch)]
        out["index"] = out["index"] + self._starts[k]
        return out

    def close(self) -> None:
        for p in self.parts:
            p.close()


def concat_data_id(ids: Sequence[str]) -> str:
    """The content identity of several folders read together: sha256 of their own ids in order (one folder: its id)."""
    ids = list(ids)
    if len(ids) == 1:
        return ids[0]
    return hashlib.sha256(json.dumps(ids).encode()).hexdigest()
