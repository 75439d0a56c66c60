"""Landmark files of ``omnifit fit landmarks``: 3D landmark positions and the vertex ids they belong to.

:func:`read_landmarks` reads positions (``.npy``, ``.ply`` or ``.json``; in the file's units, which the caller
converts to metres) with optional per-landmark weights and vertex ids; :func:`read_ids` reads the vertex ids of
a body model from a landmark set (``omnifit body landmarks``), a JSON list or object, or a ``.npy``. A bad file is
one ``ValueError`` line naming the file and the field.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["read_landmarks", "read_ids"]


def read_landmarks(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """BxMx3 float64 landmarks (input units), optional BxM (or M) weights and M vertex ids from .npy / .ply / .json."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"landmark file not found: {path}")
    suffix = path.suffix.lower()
    weights = ids = None
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as e:
            raise ValueError(f"{path}: cannot read as .npy ({e})") from e
    elif suffix == ".ply":
        import trimesh

        try:
            geom = trimesh.load(path, process=False)
        except Exception as e:
            raise ValueError(f"{path}: cannot read as .ply ({e})") from e
        arr = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))))
    elif suffix == ".json":
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        if isinstance(d, dict):
            if "landmarks" not in d:
                raise ValueError(f"{path}: missing field 'landmarks' (a list of [x, y, z])")
            arr = d["landmarks"]
            if "weights" in d:
                weights = _numeric(d["weights"], path, "weights")
            if d.get("ids", d.get("indices")) is not None:
                ids = _int_ids(d.get("ids", d.get("indices")), path, "ids")
        else:
            arr = d
        arr = _numeric(arr, path, "landmarks")
    else:
        raise ValueError(f"{path}: unsupported landmark format '{suffix}' (use .npy, .ply or .json)")
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: landmarks are not numeric (dtype {arr.dtype})")
    arr = arr.astype(np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3 or arr.shape[1] == 0:
        raise ValueError(f"{path}: landmarks must have shape [M, 3] or [B, M, 3], got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: landmarks contain NaN or infinite values")
    return arr, weights, ids


def _numeric(v: Any, path: Path, field: str) -> np.ndarray:
    try:
        return np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: field '{field}' is not a numeric array ({e})") from e


def _int_ids(v: Any, path: Path, field: str) -> np.ndarray:
    a = np.asarray(v)
    if a.ndim != 1 or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        raise ValueError(f"{path}: field '{field}' must be a list of integer vertex ids, got shape {list(a.shape)} "
                         f"dtype {a.dtype}")
    return a.astype(np.int64)


def read_ids(path: str | os.PathLike, model) -> np.ndarray:
    """M vertex ids of ``model`` from a landmark set JSON (``omnifit body landmarks``), a JSON list, a JSON object with
    ``ids`` (or ``indices``, or ``smplx_landmark_indices``: the OmniFit release's ``smplx_600_landmark_253.json``, read
    where the user has it, never shipped) or a .npy of ints; ids outside the model are refused naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--ids file not found: {path}")
    if path.suffix.lower() == ".npy":
        try:
            return _int_ids(np.load(path, allow_pickle=False), path, "ids")
        except (OSError, ValueError, EOFError) as e:
            raise ValueError(f"{path}: cannot read as .npy of vertex ids ({e})") from e
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if isinstance(d, dict) and "schema" in d:
        from omnifit_data.body import LandmarkSet

        return np.asarray(LandmarkSet.load_json(path, model).indices, dtype=np.int64)
    field = "ids"
    if isinstance(d, dict):
        # ours ({"ids": [...]}, {"indices": [...]}) or the OmniFit release's layout ({"smplx_landmark_indices": [600 ids]})
        field = next((k for k in ("ids", "indices", "smplx_landmark_indices") if k in d), None)
        if field is None:
            raise ValueError(f"{path}: missing field 'ids' (a list of vertex ids; 'indices' and the OmniFit release's "
                             "'smplx_landmark_indices' are read too)")
        d = d[field]
    ids = _int_ids(d, path, field)
    if ids.size and (ids.min() < 0 or ids.max() >= model.num_vertices):
        raise ValueError(f"{path}: field '{field}' has ids in [{ids.min()}, {ids.max()}], but the body model "
                         f"({model.source}) has {model.num_vertices} vertices: these ids belong to another model "
                         "(pass it with --model, e.g. --model smplx for SMPL-X's 10,475)")
    return ids
