"""Verify a shard folder: checksums, schema, NaN/inf, value ranges, indices and counts.

Every problem is a :class:`Problem` that names the shard file and, where it can be
pinned down, the field. A flipped byte in a data chunk is found twice: the file's
sha256 differs from the manifest, and the chunk's Fletcher-32 checksum fails when the
field is read, which names the field. A file whose sha256 differs while everything in it
reads back intact is reported as exactly that (changed bytes outside the stored data, or an
edited record: the checks cannot tell which), never as a guess at one of them.

``omnifit data verify`` exits with 0 when there is no problem and 1 when there is one or
more (each printed as a ``FAIL`` line); a folder it cannot read at all (no manifest) is 2.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import h5py
import hdf5plugin  # noqa: F401  (registers the compression filters)
import numpy as np

from omnifit_data.body.fileio import sha256_file
from omnifit_data.seeds import sample_seed
from omnifit_data.shards.manifest import MANIFEST, load_manifest
from omnifit_data.shards.schema import check_shard_schema, present_fields

__all__ = ["Problem", "verify_checksums", "verify_shard", "verify_dir", "open_shard"]


@dataclasses.dataclass
class Problem:
    file: str
    field: str | None
    message: str

    def __str__(self) -> str:
        where = self.file + (f" field '{self.field}'" if self.field else "")
        return f"{where}: {self.message}"


def open_shard(path: str | os.PathLike, expected_bytes: int | None = None) -> h5py.File:
    """Open a shard read-only with clear errors for a missing, truncated or non-HDF5 file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"shard file not found: {path}")
    size = path.stat().st_size
    if expected_bytes is not None and size != expected_bytes:
        kind = "truncated" if size < expected_bytes else "longer than recorded"
        raise ValueError(f"{path}: {kind} shard ({size} bytes, manifest records {expected_bytes})")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        msg = str(e)
        if "truncated" in msg or "eof" in msg.lower():
            raise ValueError(f"{path}: truncated HDF5 file ({size} bytes): {msg}") from None
        raise ValueError(f"{path}: cannot be opened as an HDF5 shard ({msg})") from None


def _check_values(name: str, a: np.ndarray, check: Any) -> str | None:
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a).reshape(len(a), -1).all(axis=1)).ravel()
        return f"NaN or inf values (samples at local positions {bad[:5].tolist()})"
    if check is None:
        return None
    if check == "unit":
        norms = np.linalg.norm(a.reshape(-1, 3).astype(np.float64), axis=1)
        if norms.size and np.abs(norms - 1).max() > 1e-3:
            return f"rows must have unit norm, worst is {norms[np.abs(norms - 1).argmax()]:.4g}"
    elif check == "positive":
        if (a <= 0).any():
            return f"values must be > 0, min is {a.min():.4g}"
    elif check[0] == "range":
        lo, hi = check[1], check[2]
        if a.size and (a.min() < lo or a.max() > hi):
            return f"values outside [{lo}, {hi}]: min {a.min():.4g}, max {a.max():.4g}"
    return None


def verify_shard(path: str | os.PathLike, entry: dict[str, Any] | None = None, root_seed: int | None = None,
                 checksum: bool = True) -> list[Problem]:
    """All problems of one shard file (empty list = good).

    Args:
        path: the shard.
        entry: its manifest entry (``start, count, sha256, bytes``) to compare against.
        root_seed: when given, every stored seed must follow the seed rule.
        checksum: compare the file's sha256 with ``entry`` (the slow part: reads the whole file once).
    """
    path = Path(path)
    name = path.name
    probs: list[Problem] = []
    try:
        h5 = open_shard(path, entry["bytes"] if entry else None)
    except (ValueError, FileNotFoundError) as e:
        return [Problem(name, None, str(e))]
    if entry is not None and checksum:
        digest = sha256_file(path)
        sha_msg = f"sha256 {digest[:12]}... differs from the manifest's {entry['sha256'][:12]}..."
        if digest != entry["sha256"]:
            probs.append(Problem(name, None, sha_msg))
    with h5:
        try:
            n, _ = check_shard_schema(h5, path)
        except ValueError as e:
            return probs + [Problem(name, getattr(e, "field", None), str(e).replace(f"{path}: ", ""))]
        start = int(h5.attrs.get("start", -1))
        if entry is not None:
            if n != entry["count"]:
                probs.append(Problem(name, None, f"holds {n} samples, manifest says {entry['count']}"))
            if start != entry["start"]:
                probs.append(Problem(name, None, f"starts at sample {start}, manifest says {entry['start']}"))
        for f in present_fields(h5.keys()):
            try:
                a = h5[f.name][()]
            except (OSError, RuntimeError) as e:
                probs.append(Problem(name, f.name, f"cannot be read (data corrupted: {e})"))
                continue
            if f.is_json:
                for j, b in enumerate(a):
                    try:
                        if not isinstance(json.loads(b.decode("utf-8")), dict):
                            raise ValueError("not a JSON object")
                    except (ValueError, UnicodeDecodeError) as e:
                        probs.append(Problem(name, f.name, f"sample {start + j}: invalid JSON ({e})"))
                        break
                continue
            msg = _check_values(f.name, a, f.check)
            if msg:
                probs.append(Problem(name, f.name, msg))
            if f.name == "index" and not np.array_equal(a, np.arange(start, start + n)):
                probs.append(Problem(name, f.name, f"indices are not {start}..{start + n - 1} (missing or duplicated samples)"))
            if f.name == "seed" and root_seed is not None and "index" in h5:
                idx = h5["index"][()]
                want = np.array([sample_seed(root_seed, int(i)) for i in idx], dtype=np.uint64)
                if not np.array_equal(a, want):
                    probs.append(Problem(name, f.name, "seeds do not follow the manifest's seed rule"))
    if entry is not None and checksum and len(probs) == 1 and probs[0].message == sha_msg:
        # the file hashes differently but is intact as far as it can be checked (every field reads back,
        # every chunk's Fletcher-32 checksum holds; schema, values, indices, seeds are right): say so, and no more
        rec = entry["sha256"]
        well_formed = isinstance(rec, str) and len(rec) == 64 and all(c in "0123456789abcdef" for c in rec)
        found = ("the record is not a sha256 (64 hex digits)" if not well_formed else
                 "either bytes outside the stored data changed (unused space, metadata) or the record was edited; "
                 "the checks cannot tell which")
        probs = [Problem(MANIFEST, f"sha256 of {name}",
                         f"records {str(rec)[:12]}... but the file hashes to {digest[:12]}...; the shard reads back "
                         f"intact (every field and chunk checksum, schema, values, indices, seeds): {found}")]
    return probs


def verify_checksums(root: str | os.PathLike, manifest: dict[str, Any] | None = None) -> list[Problem]:
    """The sha256 of every shard the manifest lists against its record, and nothing else (the quick check a consumer
    such as the trainer makes before it starts; ``omnifit data verify`` tells what is wrong inside a file)."""
    root = Path(root)
    man = manifest if manifest is not None else load_manifest(root)
    probs = []
    for s in man["shards"]:
        path = root / s["file"]
        if not path.is_file():
            probs.append(Problem(s["file"], None, "is missing"))
        elif sha256_file(path) != s.get("sha256"):
            probs.append(Problem(s["file"], None, f"its sha256 differs from {MANIFEST}'s record"))
    return probs


def verify_dir(root: str | os.PathLike, checksum: bool = True, progress: bool = False) -> tuple[dict[str, Any], list[Problem]]:
    """Verify a whole shard folder against its manifest: ``(manifest, problems)``.

    Checks every listed shard (see :func:`verify_shard`), that the shards cover samples
    ``0 .. num_samples-1`` exactly once, and reports shard files the manifest does not list.
    """
    root = Path(root)
    man = load_manifest(root)
    probs: list[Problem] = []
    shards = man["shards"]
    from omnifit_data.progress import progress as show_progress

    with show_progress(len(shards), 0, f"verifying {root}", "shards", enabled=progress) as advance:
        for s in shards:
            probs += verify_shard(root / s["file"], s, man["root_seed"], checksum=checksum)
            advance(1)
    covered = np.zeros(int(man["num_samples"]), dtype=np.int64)
    for s in shards:
        lo, hi = int(s["start"]), int(s["start"]) + int(s["count"])
        if lo < 0 or hi > len(covered):
            probs.append(Problem(s["file"], None, f"samples {lo}..{hi - 1} are outside 0..{len(covered) - 1}"))
            continue
        covered[lo:hi] += 1
    if (covered > 1).any():
        probs.append(Problem("manifest.json", "shards", f"{int((covered > 1).sum())} samples are listed more than once"))
    if (covered == 0).any():
        first = int(np.argmax(covered == 0))
        probs.append(Problem("manifest.json", "shards", f"{int((covered == 0).sum())} samples are missing (first: {first}); "
                             "rerun `omnifit data generate` with the same config and folder to finish"))
    listed = {s["file"] for s in shards}
    for p in sorted(root.glob("shard-*.h5")):
        if p.name not in listed:
            probs.append(Problem(p.name, None, "not listed in the manifest (an unfinished run? rerun generate to adopt or redo it)"))
    return man, probs
