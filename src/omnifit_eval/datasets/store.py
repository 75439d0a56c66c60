"""On-disk form of a prepared synthetic split family: one safetensors file per sample plus ``split.json``.

Layout of a family folder (e.g. ``data/eval/synth-cape-v1/``)::

    split.json                   the manifest: how the family was made, and every sample file's sha256
    samples/000000.safetensors   one sample: float32 arrays (int32 faces) and ``metadata_json``

Why this form: safetensors writes a byte-stable file for a given set of arrays (tensors ordered
by alignment and name, raw little-endian data, no timestamps, no compression library whose output
could differ between machines), so a file's sha256 identifies its content. Its own string
metadata is *not* byte-stable (it is a hash map whose order changes from process to process), so
the metadata travels as canonical JSON in a uint8 tensor ``metadata_json`` instead. The
manifest is canonical JSON (sorted keys, no times, no host names) and lists each sample file's
sha256 and its arrays' numeric fingerprint (:mod:`~omnifit_eval.datasets.fingerprint`), so the
sha256 of ``split.json`` identifies these bytes on this machine (it changes when any byte of any
sample file changes). What ``pinned.json`` pins is machine-independent: the spec and the
fingerprints (see :mod:`~omnifit_eval.datasets.synthetic`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.body.fileio import atomic_write, sha256_file

__all__ = ["MANIFEST", "FORMAT", "SCHEMA", "sample_file", "write_sample", "read_sample", "write_manifest",
           "read_manifest", "canonical_json"]

MANIFEST = "split.json"
FORMAT = "omnifit-eval-split"
SCHEMA = 2  # 2: every sample line carries its arrays' fingerprint
SAMPLES_DIR = "samples"
META_KEY = "metadata_json"


def canonical_json(obj: Any) -> bytes:
    """Byte-stable JSON: sorted keys, fixed separators, ASCII, trailing newline."""
    return (json.dumps(obj, sort_keys=True, indent=1, ensure_ascii=True, allow_nan=False) + "\n").encode()


def sample_file(index: int) -> str:
    """Relative path of sample ``index``'s file."""
    return f"{SAMPLES_DIR}/{index:06d}.safetensors"


def write_sample(path: str | os.PathLike, arrays: dict[str, np.ndarray], metadata: dict[str, str]) -> dict[str, Any]:
    """Write one sample file atomically; returns ``{"sha256", "bytes"}`` of what was written."""
    from safetensors.numpy import save

    if META_KEY in arrays:
        raise ValueError(f"{path}: '{META_KEY}' is reserved for the metadata")
    tensors = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    tensors[META_KEY] = np.frombuffer(canonical_json(metadata), dtype=np.uint8)
    data = save(tensors)
    with atomic_write(path) as f:
        f.write(data)
    import hashlib

    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def read_sample(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Arrays and metadata of one sample file."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"split sample file missing: {path}")
    try:
        with safe_open(str(path), framework="numpy") as f:
            arrays = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open has no __iter__
        meta = json.loads(arrays.pop(META_KEY).tobytes())
    except Exception as e:  # safetensors raises its own error types for a damaged header
        raise ValueError(f"{path}: not a readable split sample file ({type(e).__name__}: {e})") from None
    return arrays, meta


def write_manifest(root: str | os.PathLike, manifest: dict[str, Any]) -> str:
    """Write ``root/split.json`` canonically and atomically; returns its sha256 (the family's hash)."""
    data = canonical_json(manifest)
    with atomic_write(Path(root) / MANIFEST) as f:
        f.write(data)
    return sha256_file(Path(root) / MANIFEST)


def read_manifest(root: str | os.PathLike, split: str) -> dict[str, Any]:
    """Read and check ``root/split.json`` (``split`` names the split in every error)."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"split {split} is not prepared: {path} does not exist "
                                f"(run `omnifit eval prepare {split}`)")
    try:
        man = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"split {split}: {path} is not valid JSON ({e}); run `omnifit eval prepare {split}` again") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise ValueError(f"split {split}: {path}: field 'format' must be '{FORMAT}'")
    if man.get("schema") != SCHEMA:
        raise ValueError(f"split {split}: {path}: field 'schema' is {man.get('schema')!r}, this OmniFit reads {SCHEMA} "
                         f"(run `omnifit eval prepare {split}`: it keeps the sample files and rewrites split.json)")
    for key in ("family", "samples", "landmark_ids", "body_model", "body_model_checksum"):
        if key not in man:
            raise ValueError(f"split {split}: {path}: missing field '{key}'")
    for j, s in enumerate(man["samples"]):
        miss = [k for k in ("id", "file", "sha256", "bytes", "fingerprint") if k not in s]
        if miss:
            raise ValueError(f"split {split}: {path}: samples[{j}] lacks field(s) {miss}")
    return man
