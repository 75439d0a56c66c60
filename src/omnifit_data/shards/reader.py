"""Read shards for training: a map-style PyTorch Dataset, a batch sampler and a collate function.

``ShardDataset(root)`` indexes the samples a folder's ``manifest.json`` lists. HDF5 handles
are opened lazily, in the process that reads (so each DataLoader worker has its own), and
each shard is checked when it is opened: file size against the manifest (a truncated file
is an error), schema version, the fields needed; with ``verify=True`` also the sha256.
Every stored chunk carries a Fletcher-32 checksum, so a damaged chunk is an error on read,
and every float array is checked for NaN/inf before it is returned.

Per-sample randomness (full or partial view, the point subset, the rotation) comes from
``numpy.random.default_rng([seed, epoch, index])`` only, so a sample is the same whatever
``num_workers`` is or which worker reads it. The point count is shared by a batch: use
:class:`ShardBatchSampler` (it draws one count per batch from ``(seed, epoch, batch index)``
and hands it to the dataset inside each key) with :func:`collate`, or :meth:`ShardDataset.loader`.

A rotation (``rotate="yaw"`` about +Y, or ``"so3"``, uniform) about the world origin is applied
to points, normals, view_dir, landmarks, joints, vertices and norm_center, and to the SMPL-X
``global_orient`` and ``transl`` so that the parameters still produce the rotated body
(see :func:`rotate_params`); the image, mask and camera (and the optional extra views and their cameras) stay in
the unrotated frame, and ``rotation`` [3,3] is returned.
"""

from __future__ import annotations

import bisect
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from omnifit_data.body.fileio import sha256_file
from omnifit_data.configio import check_fields
from omnifit_data.shards.manifest import load_manifest
from omnifit_data.shards.schema import FIELD_BY_NAME, PARAM_KEYS, check_shard_schema
from omnifit_data.shards.verify import open_shard

__all__ = ["READER_FIELDS", "ShardDataset", "ShardBatchSampler", "collate", "rotate_params", "random_rotation"]

# reader field -> stored fields it reads
READER_FIELDS: dict[str, tuple[str, ...]] = {
    "points": ("points_full", "points_partial"),  # the full or the partial cloud, one per sample
    "normals": ("normals_full",),  # full samples only (partial_ratio must be 0)
    "colors": ("colors_full",),
    "view_dir": ("view_dir",),
    "image": ("image",),
    "mask": ("mask",),
    "landmarks": ("landmarks",),
    "joints": ("joints",),
    "vertices": ("vertices",),
    "params": tuple(f"params/{k}" for k in PARAM_KEYS),
    "norm_center": ("norm_center",),
    "norm_scale": ("norm_scale",),
    "camera": ("camera",),
    "meta": ("meta",),
    "views": ("views", "view_masks", "view_cameras"),  # schema 2, optional: returns views, view_masks, view_cameras
}
DEFAULT_FIELDS = ("points", "landmarks", "joints", "params")
_POINT_FIELDS = ("points", "normals", "colors")


def random_rotation(rng: np.random.Generator, mode: str | None) -> np.ndarray:
    """A 3x3 float64 rotation: identity (None), about +Y (``"yaw"``) or uniform on SO(3) (``"so3"``)."""
    if mode is None:
        return np.eye(3)
    if mode == "yaw":
        a = rng.uniform(0.0, 2 * np.pi)
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    if mode == "so3":  # Shoemake's uniform unit quaternion
        u1, u2, u3 = rng.random(3)
        a, b = np.sqrt(1 - u1), np.sqrt(u1)
        w, x, y, z = b * np.cos(2 * np.pi * u3), a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2), b * np.sin(2 * np.pi * u3)
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
    raise ValueError(f"rotate must be 'yaw', 'so3' or None, got {mode!r}")


def _rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(v))
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    K /= th
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle of a rotation matrix through a unit quaternion (Shepperd's method: stable at every angle)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    else:
        i, j, m = (k - 1, k % 3, (k + 1) % 3)
        x = 0.5 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        q = np.empty(4)
        q[0] = (R[m, j] - R[j, m]) / (4 * x)
        q[1 + i] = x
        q[1 + j] = (R[j, i] + R[i, j]) / (4 * x)
        q[1 + m] = (R[m, i] + R[i, m]) / (4 * x)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] / s * 2.0 * np.arctan2(s, q[0])


def rotate_params(R: np.ndarray, global_orient: np.ndarray, transl: np.ndarray, pelvis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SMPL-X ``global_orient`` [3] and ``transl`` [3] after rotating the posed body by R about the origin.

    The root joint is not moved by its own rotation, so with the posed pelvis ``J0`` (joint 0,
    metres): ``orient' = R * orient`` and ``transl' = transl + R J0 - J0``.
    """
    go = _matrix_to_rotvec(R @ _rotvec_to_matrix(global_orient.astype(np.float64)))
    p = pelvis.astype(np.float64)
    return go.astype(np.float32), (transl + R @ p - p).astype(np.float32)


def _subset(rng: np.random.Generator, stored: int, count: int) -> np.ndarray | None:
    """Row ids of a uniform random subset of ``count`` of ``stored`` points (None = all, in stored order).

    The stored clouds are i.i.d. samples, so asking for all of them needs no shuffle; asking for
    more than stored repeats rows (all rows once, plus a random draw for the rest).
    """
    if count == stored:
        return None
    if count < stored:
        return rng.choice(stored, size=count, replace=False)
    return np.concatenate([np.arange(stored), rng.integers(0, stored, count - stored)])


class ShardDataset(Dataset):
    """Map-style dataset over a shard folder.

    Args:
        root: folder with ``manifest.json`` and the shards.
        fields: reader fields to return (keys of :data:`READER_FIELDS`); ``is_partial``,
            ``index`` and ``rotation`` are always returned.
        num_points: points per sample: an int, or ``(lo, hi)`` for a count drawn per batch by
            :class:`ShardBatchSampler` (with plain int indices, per sample; :func:`collate` then
            trims a batch to its smallest count). A count above the stored one samples with replacement.
        partial_ratio: probability that a sample gives its partial (visible-side) cloud; None = the
            manifest's ``reader.partial_ratio`` (set by the data config, e.g. 0.5 in ``mixed.yaml``), else 0.5.
        rotate: ``"yaw"``, ``"so3"`` or None.
        seed: root of all per-sample randomness.
        verify: compare each shard's sha256 with the manifest when it is opened (reads it once per process).
        allow_incomplete: read a folder whose generation has not finished (only the shards listed).
    """

    def __init__(self, root: str | os.PathLike, fields: Sequence[str] = DEFAULT_FIELDS,
                 num_points: int | tuple[int, int] = (5000, 20000), partial_ratio: float | None = None,
                 rotate: str | None = "yaw", seed: int = 0, verify: bool = False, allow_incomplete: bool = False) -> None:
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        if not self.manifest.get("complete", False) and not allow_incomplete:
            raise ValueError(f"{self.root / 'manifest.json'}: generation is not complete "
                             f"({sum(s['count'] for s in self.manifest['shards'])} of {self.manifest['num_samples']} samples); "
                             "finish it with `omnifit data generate` or pass allow_incomplete=True")
        if partial_ratio is None:
            partial_ratio = float((self.manifest.get("reader") or {}).get("partial_ratio", 0.5))
        check_fields(dict.fromkeys(fields), READER_FIELDS, "ShardDataset fields")
        if not 0.0 <= partial_ratio <= 1.0:
            raise ValueError(f"partial_ratio must be in [0, 1], got {partial_ratio}")
        if partial_ratio > 0 and ({"normals", "colors"} & set(fields)):
            raise ValueError("fields 'normals'/'colors' exist for full clouds only; use partial_ratio=0 to read them")
        if isinstance(num_points, int):
            self.points_range = (num_points, num_points)
        else:
            lo, hi = (int(v) for v in num_points)
            if not 0 < lo <= hi:
                raise ValueError(f"num_points must be an int or (lo, hi) with 0 < lo <= hi, got {num_points}")
            self.points_range = (lo, hi)
        random_rotation(np.random.default_rng(0), rotate)  # validates
        self.fields = tuple(fields)
        self.partial_ratio = float(partial_ratio)
        self.rotate = rotate
        self.seed = int(seed)
        self.verify = verify
        self.epoch = 0
        self.shards = list(self.manifest["shards"])
        self._starts = [0]
        for s in self.shards:
            self._starts.append(self._starts[-1] + int(s["count"]))
        needed = {n for f in self.fields for n in READER_FIELDS[f]}
        if rotate is not None and "params" in self.fields:
            needed.add("joints")
        self._needed = sorted(needed | {"index"})
        self._handles: dict[int, Any] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return self._starts[-1]

    def set_epoch(self, epoch: int) -> None:
        """Epoch used for plain int indices (keys from :class:`ShardBatchSampler` carry their own)."""
        self.epoch = int(epoch)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_handles"] = {}
        return state

    def stored_fields(self, index: int, names: Sequence[str]) -> dict[str, np.ndarray]:
        """Sample ``index``'s stored arrays ``names`` as written (no point subset, no rotation, no
        normalisation): for inspecting a sample, not for training."""
        if not 0 <= index < len(self):
            raise IndexError(f"{self.root}: sample {index} is outside 0..{len(self) - 1}")
        k = next(i for i, s in enumerate(self.shards) if s["start"] <= index < s["start"] + s["count"])
        h = self._shard(k)
        j = index - self.shards[k]["start"]
        return {name: h["file"][name][j] for name in names}

    # -- shards
    def _shard(self, k: int) -> dict[str, Any]:
        if self._pid != os.getpid():  # forked: never share HDF5 handles across processes
            self._handles, self._pid = {}, os.getpid()
        h = self._handles.get(k)
        if h is None:
            e = self.shards[k]
            path = self.root / e["file"]
            if self.verify:
                if not path.is_file():
                    raise FileNotFoundError(f"shard file not found: {path}")
                digest = sha256_file(path)
                if digest != e["sha256"]:
                    raise ValueError(f"{path}: sha256 {digest[:12]}... differs from the manifest's {e['sha256'][:12]}... "
                                     "(the file changed or is damaged; run `omnifit data verify`)")
            f = open_shard(path, e["bytes"])
            n, _ = check_shard_schema(f, path, self._needed)
            if n != e["count"] or int(f.attrs["start"]) != e["start"]:
                raise ValueError(f"{path}: holds samples {int(f.attrs['start'])}..+{n}, manifest says {e['start']}..+{e['count']}")
            h = {"file": f, "path": path, "start": e["start"], "ds": {name: f[name] for name in self._needed}}
            idx = self._read(h, "index", slice(None))  # n int64: checked once per shard and process
            if not np.array_equal(idx, np.arange(e["start"], e["start"] + n)):
                raise ValueError(f"{path}: field 'index' is not {e['start']}..{e['start'] + n - 1} "
                                 "(missing or duplicated samples; run `omnifit data verify`)")
            self._handles[k] = h
        return h

    def _read(self, h: dict[str, Any], name: str, j: int) -> np.ndarray:
        try:
            a = h["ds"][name][j]
        except (OSError, RuntimeError) as e:
            where = f"sample {h['start'] + j}" if isinstance(j, int) else "samples"
            raise ValueError(f"{h['path']}: field '{name}' {where}: cannot be read (damaged chunk? {e})") from None
        if FIELD_BY_NAME[name].is_float and not np.isfinite(a).all():
            raise ValueError(f"{h['path']}: field '{name}' sample {h['start'] + j}: NaN or inf values")
        return a

    # -- samples
    def sample_count(self, epoch: int, index: int) -> int:
        """Point count of a sample read by a plain int index."""
        lo, hi = self.points_range
        return lo if lo == hi else int(np.random.default_rng([self.seed, epoch, index, 7]).integers(lo, hi + 1))

    def __getitem__(self, key: int | tuple[int, int, int]) -> dict[str, Any]:
        if isinstance(key, tuple):
            index, count, epoch = (int(v) for v in key)
        else:
            index, epoch = int(key), self.epoch
            count = self.sample_count(epoch, index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples in {self.root}")
        k = bisect.bisect_right(self._starts, index) - 1
        j = index - self._starts[k]
        h = self._shard(k)
        rng = np.random.default_rng([self.seed, epoch, index])
        partial = bool(rng.random() < self.partial_ratio)
        R = random_rotation(rng, self.rotate)
        out: dict[str, Any] = {"index": torch.tensor(h["start"] + j), "is_partial": torch.tensor(partial)}
        Rf = R.astype(np.float32)
        rot = self.rotate is not None
        Rt = torch.from_numpy(np.ascontiguousarray(Rf.T))

        def rotated(a: np.ndarray) -> torch.Tensor:  # rows @ R^T; torch.mm is ~2x numpy's matmul for Nx3
            t = torch.from_numpy(a)
            return torch.mm(t, Rt) if rot else t

        if any(f in self.fields for f in _POINT_FIELDS):
            src = self._read(h, "points_partial" if partial else "points_full", j)
            sel = _subset(rng, len(src), count)
            if "points" in self.fields:  # np.take is ~3x faster than fancy indexing here
                out["points"] = rotated(src if sel is None else np.take(src, sel, axis=0))
            if "normals" in self.fields:
                nrm = self._read(h, "normals_full", j)
                out["normals"] = rotated(nrm if sel is None else np.take(nrm, sel, axis=0))
            if "colors" in self.fields:
                col = self._read(h, "colors_full", j)
                out["colors"] = torch.from_numpy(col if sel is None else np.take(col, sel, axis=0))
        for name in ("landmarks", "joints", "vertices", "view_dir", "norm_center"):
            if name in self.fields:
                a = self._read(h, name, j)
                out[name] = rotated(a.reshape(-1, 3)).reshape(a.shape)
        for name in ("image", "mask"):
            if name in self.fields:
                out[name] = torch.from_numpy(self._read(h, name, j))
        if "norm_scale" in self.fields:
            out["norm_scale"] = torch.tensor(self._read(h, "norm_scale", j))
        if "params" in self.fields:
            p = {key: self._read(h, f"params/{key}", j) for key in PARAM_KEYS}
            if rot:
                p["global_orient"], p["transl"] = rotate_params(R, p["global_orient"], p["transl"], self._read(h, "joints", j)[0])
            out["params"] = {key: torch.from_numpy(v) for key, v in p.items()}
        for name in ("camera", "meta"):
            if name in self.fields:
                out[name] = json.loads(self._read(h, name, j).decode("utf-8"))
        if "views" in self.fields:
            out["views"] = torch.from_numpy(self._read(h, "views", j))
            out["view_masks"] = torch.from_numpy(self._read(h, "view_masks", j))
            out["view_cameras"] = json.loads(self._read(h, "view_cameras", j).decode("utf-8"))["views"]
        out["rotation"] = torch.from_numpy(Rf)
        return out

    def loader(self, batch_size: int, shuffle: bool = True, num_workers: int = 0, drop_last: bool = False,
               **kwargs: Any) -> DataLoader:
        """A DataLoader with :class:`ShardBatchSampler` and :func:`collate` (call ``.batch_sampler.set_epoch``)."""
        sampler = ShardBatchSampler(self, batch_size, shuffle=shuffle, drop_last=drop_last)
        return DataLoader(self, batch_sampler=sampler, num_workers=num_workers, collate_fn=collate, **kwargs)

    def close(self) -> None:
        for h in self._handles.values():
            h["file"].close()
        self._handles = {}


class ShardBatchSampler(Sampler):
    """Batches of keys ``(index, num_points, epoch)``: one point count per batch.

    The order (shuffled or not) and each batch's count come from ``(dataset.seed, epoch)`` and
    ``(dataset.seed, epoch, batch index)`` only; call :meth:`set_epoch` each epoch.
    """

    def __init__(self, dataset: ShardDataset, batch_size: int, shuffle: bool = True, drop_last: bool = False) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.n = len(dataset)
        self.seed = dataset.seed
        self.points_range = dataset.points_range
        self.batch_size, self.shuffle, self.drop_last = batch_size, shuffle, drop_last
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        order = np.random.default_rng([self.seed, self.epoch, 1]).permutation(self.n) if self.shuffle else np.arange(self.n)
        lo, hi = self.points_range
        for b in range(len(self)):
            idx = order[b * self.batch_size:(b + 1) * self.batch_size]
            count = lo if lo == hi else int(np.random.default_rng([self.seed, self.epoch, b, 2]).integers(lo, hi + 1))
            yield [(int(i), count, self.epoch) for i in idx]


def _stack(vals: list[torch.Tensor]) -> torch.Tensor:
    """torch.stack; inside a DataLoader worker straight into shared memory (saves one copy per batch)."""
    if torch.utils.data.get_worker_info() is None:
        return torch.stack(vals)
    shape = (len(vals), *vals[0].shape)
    storage = torch.UntypedStorage._new_shared(int(np.prod(shape)) * vals[0].element_size())
    out = torch.empty(0, dtype=vals[0].dtype).set_(storage, 0, shape)
    return torch.stack(vals, out=out)


def collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack a list of samples; point fields are trimmed to the batch's smallest count.

    A sample's points are a uniform random subset in random order (the stored clouds are i.i.d.
    draws), so their first ``m`` rows are a uniform random subset too. ``camera`` and ``meta``
    stay lists of dicts; ``params`` a dict of stacked tensors.
    """
    out: dict[str, Any] = {}
    m = min((len(s["points"]) for s in batch if "points" in s), default=None)
    for key in batch[0]:
        vals = [s[key] for s in batch]
        if key in ("camera", "meta", "view_cameras"):
            out[key] = vals
        elif key == "params":
            out[key] = {k: _stack([v[k] for v in vals]) for k in vals[0]}
        elif key in _POINT_FIELDS and m is not None:
            out[key] = _stack([v[:m] for v in vals])
        else:
            out[key] = _stack(vals)
    return out
