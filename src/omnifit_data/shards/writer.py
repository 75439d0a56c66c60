"""Write one HDF5 shard atomically: one dataset per field shaped ``[n, ...]``, one sample per chunk.

Every dataset carries HDF5's Fletcher-32 checksum per chunk, so a flipped byte in stored
data is an error on read (never silently wrong data), plus a fast lossless filter. The
default filter was chosen by ``benchmarks/bench_shards.py`` (numbers in BENCHMARKS.md):
see :data:`DEFAULT_FILTER`.

The file is written into a temporary sibling, flushed, fsync'ed and renamed into place by
:func:`omnifit_data.body.fileio.atomic_write`: a crash leaves at most a stray ``.*.tmp``.
Given the same records in the same order the bytes are identical (no timestamps stored).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import hdf5plugin
import numpy as np

from omnifit_data.body.fileio import atomic_write
from omnifit_data.shards.schema import (
    FIELDS,
    SCHEMA_VERSION,
    SchemaError,
    encode_json,
    present_fields,
    validate_record,
)

__all__ = ["FILTERS", "DEFAULT_FILTER", "ShardInfo", "ShardWriter", "filter_options", "shard_name"]

# name -> create_dataset keyword arguments (Fletcher-32 is added to every one).
FILTERS: dict[str, dict[str, Any]] = {
    "none": {},
    "lzf": {"compression": "lzf"},
    "shuffle-lzf": {"compression": "lzf", "shuffle": True},
    "lz4": dict(hdf5plugin.LZ4()),
    "shuffle-lz4": {**dict(hdf5plugin.LZ4()), "shuffle": True},
    "blosc-lz4": dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE)),
    "blosc-zstd": dict(hdf5plugin.Blosc(cname="zstd", clevel=3, shuffle=hdf5plugin.Blosc.SHUFFLE)),
    "zstd": dict(hdf5plugin.Zstd(clevel=3)),
}
# Chosen by benchmarks/bench_shards.py on real samples (read speed first, then size); see BENCHMARKS.md.
DEFAULT_FILTER = "shuffle-lz4"


def filter_options(name: str) -> dict[str, Any]:
    """``create_dataset`` keywords for a filter name (``"auto"`` = :data:`DEFAULT_FILTER`)."""
    name = DEFAULT_FILTER if name in (None, "auto") else name
    if name not in FILTERS:
        raise ValueError(f"unknown shard filter '{name}'; valid: auto, {', '.join(FILTERS)}")
    return {**FILTERS[name], "fletcher32": True}


def shard_name(shard_id: int) -> str:
    return f"shard-{shard_id:05d}.h5"


@dataclasses.dataclass
class ShardInfo:
    """What the manifest records about one finished shard."""

    file: str
    shard: int
    start: int
    count: int
    sha256: str
    bytes: int
    dims: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class ShardWriter:
    """Stream ``num_samples`` records into ``path``; the file appears only on :meth:`close`.

    Args:
        path: destination ``.h5`` file.
        num_samples: how many records will be added (datasets are allocated ``[n, ...]``).
        start: global index of the first record (records must carry indices start, start+1, ...).
        filter: a name from :data:`FILTERS` or ``"auto"``.
        attrs: extra JSON-serialisable file attributes (stored as one JSON string).

    Use as a context manager: leaving it with an exception removes the temporary file.
    """

    def __init__(self, path: str | os.PathLike, num_samples: int, start: int = 0, filter: str = "auto",
                 attrs: Mapping[str, Any] | None = None) -> None:
        if num_samples < 1:
            raise ValueError(f"{path}: a shard needs at least one sample, got num_samples={num_samples}")
        self.path = Path(path)
        self.num_samples = int(num_samples)
        self.start = int(start)
        self.filter = DEFAULT_FILTER if filter in (None, "auto") else filter
        self._opts = filter_options(self.filter)
        self._attrs = dict(attrs or {})
        self._stack = contextlib.ExitStack()
        self._file = self._stack.enter_context(atomic_write(self.path, "w+b"))
        self._h5 = h5py.File(self._file, "w", libver="earliest")
        self._dims: dict[str, int] | None = None
        self._fields = FIELDS  # the first record's fields (the optional ones it has); every record must match
        self._json: dict[str, list[bytes]] = {}
        self._count = 0
        self.info: ShardInfo | None = None

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            if self.info is None:
                self.close()
        else:
            self.abort(exc_type, exc, tb)

    def _create(self, dims: dict[str, int]) -> None:
        n = self.num_samples
        for f in self._fields:
            if f.is_json:
                continue
            shape = f.concrete_shape(dims)
            kw = dict(self._opts) if shape else {}  # scalars: a filter on 8 bytes only costs
            if not shape:
                kw["fletcher32"] = True
            self._h5.create_dataset(f.name, shape=(n, *shape), dtype=np.dtype(f.dtype), chunks=(1, *shape),
                                    track_times=False, **kw)

    def add(self, record: Mapping[str, Any]) -> None:
        """Validate and write the next record (see :func:`~omnifit_data.shards.schema.validate_record`)."""
        if self._count >= self.num_samples:
            raise ValueError(f"{self.path}: shard is full ({self.num_samples} samples)")
        i = self._count
        where = f"{self.path.name} sample {self.start + i}"
        dims = validate_record(record, self._dims, where=where)
        if int(record["index"]) != self.start + i:
            raise SchemaError(f"{where}: field 'index' is {int(record['index'])}, expected {self.start + i}")
        fields = present_fields(record)
        if self._dims is None:
            self._dims, self._fields = dims, fields
            self._json = {f.name: [] for f in fields if f.is_json}
            self._create(dims)
        elif fields != self._fields:
            names = sorted({f.name for f in fields} ^ {f.name for f in self._fields})
            raise SchemaError(f"{where}: optional field(s) {names} present in some samples of the shard only")
        for f in self._fields:
            if f.is_json:
                self._json[f.name].append(encode_json(record[f.name]))
            else:
                self._h5[f.name][i] = record[f.name]
        self._count += 1

    def close(self) -> ShardInfo:
        """Write the JSON fields and attributes, hash, fsync and rename; return the :class:`ShardInfo`."""
        if self._count != self.num_samples:
            self.abort(None, None, None)
            raise ValueError(f"{self.path}: closed after {self._count} of {self.num_samples} samples")
        assert self._dims is not None
        for name, items in self._json.items():
            width = max(1, max(len(b) for b in items))
            arr = np.array(items, dtype=f"S{width}")
            self._h5.create_dataset(name, data=arr, chunks=(1,), fletcher32=True, track_times=False)
        a = self._h5.attrs
        a["schema_version"] = SCHEMA_VERSION
        a["num_samples"] = self.num_samples
        a["start"] = self.start
        a["dims"] = json.dumps(self._dims, sort_keys=True)
        a["filter"] = self.filter
        a["extra"] = json.dumps(self._attrs, sort_keys=True)
        self._h5.close()
        self._file.flush()
        self._file.seek(0)
        h = hashlib.sha256()
        while block := self._file.read(1 << 20):
            h.update(block)
        size = self._file.tell()
        self._stack.close()  # fsync + rename into place
        self.info = ShardInfo(file=self.path.name, shard=int(self._attrs.get("shard", -1)), start=self.start,
                              count=self.num_samples, sha256=h.hexdigest(), bytes=size, dims=dict(self._dims))
        return self.info

    def abort(self, exc_type=None, exc=None, tb=None) -> None:
        """Drop the temporary file (nothing appears at ``path``)."""
        with contextlib.suppress(Exception):
            self._h5.close()
        err = exc if exc is not None else RuntimeError("shard aborted")
        with contextlib.suppress(BaseException):
            self._stack.__exit__(type(err), err, None)
