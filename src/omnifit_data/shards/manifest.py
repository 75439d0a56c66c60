"""``manifest.json``: what a shard folder holds and how it was made.

Keys: ``format``, ``schema_version``, ``config`` (the resolved config) and ``config_hash``,
``body_model`` (spec and checksum), ``generator`` (function and version), ``seed_rule`` (text)
and ``root_seed``, ``num_samples``, ``samples_per_shard``, ``filter``, and ``shards``: one entry
per finished shard (``file, shard, start, count, sha256, bytes, dims``), sorted by shard.

The seed rule (:mod:`omnifit_data.seeds`) makes sample *i* depend on (root seed, *i*) only, so any
number of workers, in any order, on any machine, produce the same samples.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from omnifit_data.body.fileio import write_json
from omnifit_data.shards.schema import SUPPORTED_VERSIONS, SchemaError, encode_json

__all__ = ["MANIFEST", "FORMAT", "config_hash", "load_manifest", "write_manifest", "recorded_samples"]

MANIFEST = "manifest.json"
FORMAT = "omnifit-shards"


def config_hash(config: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a resolved config."""
    return hashlib.sha256(encode_json(config)).hexdigest()


_REQUIRED = ("format", "schema_version", "config", "config_hash", "root_seed", "num_samples", "samples_per_shard", "shards")


def load_manifest(root: str | os.PathLike) -> dict[str, Any]:
    """Read and check ``root/manifest.json`` (format, schema version, required keys, shard entries)."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no shard manifest at {path} (is {root} a folder made by `omnifit data generate`?)")
    try:
        man = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise ValueError(f"{path}: field 'format' must be '{FORMAT}'")
    if man.get("schema_version") not in SUPPORTED_VERSIONS:
        raise SchemaError(f"{path}: schema_version {man.get('schema_version')} is not supported "
                          f"(this OmniFit reads {list(SUPPORTED_VERSIONS)}); regenerate or use the matching version")
    lack = [k for k in _REQUIRED if k not in man]
    if lack:
        raise ValueError(f"{path}: missing field(s) {lack}")
    for j, s in enumerate(man["shards"]):
        miss = [k for k in ("file", "start", "count", "sha256", "bytes") if k not in s]
        if miss:
            raise ValueError(f"{path}: shards[{j}] lacks {miss}")
    return man


def write_manifest(root: str | os.PathLike, man: dict[str, Any]) -> Path:
    """Write the manifest atomically (shards sorted by start index)."""
    man = dict(man)
    man["shards"] = sorted(man["shards"], key=lambda s: s["start"])
    return write_json(Path(root) / MANIFEST, man)


def recorded_samples(root: str | os.PathLike) -> int:
    """The samples of the finished shards that ``root/manifest.json`` records (0 where it is missing or unreadable,
    e.g. for a message after an interrupted run)."""
    try:
        return sum(int(s["count"]) for s in json.loads((Path(root) / MANIFEST).read_text())["shards"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0
