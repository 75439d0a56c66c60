"""Read and write SMPL-X-layout model files (``.npz`` and ``.pkl``).

One layout serves the open model and a user's real ``SMPLX_NEUTRAL.npz``/``.pkl``:

=================  ===========  ===============================================
key                shape        meaning
=================  ===========  ===============================================
v_template         V x 3        rest template, metres, Y up, +Z forward
f                  F x 3        triangles
shapedirs          V x 3 x C    300 shape slots then 100 expression slots
                                (older files: 10 + 10)
posedirs           V x 3 x P    pose correctives, P = 9 * 54 (may be all zero)
J_regressor        55 x V       joints from vertices (dense or scipy-sparse)
weights            V x 55       skinning weights
kintree_table      2 x 55       row 0: parents
hands_components*  45 x 45      hand pose PCA (l / r)
hands_mean*        45           hand mean pose (l / r)
lmk_faces_idx      L            facial landmark triangles
lmk_bary_coords    L x 3        their barycentric coordinates
=================  ===========  ===============================================

``.pkl`` files are read with a restricted unpickler: it rebuilds numpy arrays,
turns chumpy objects and scipy sparse matrices into plain arrays without
importing chumpy or scipy classes, and refuses every other global, so a pickle
that tries to run code fails with :class:`UnsafeModelFileError`.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["REQUIRED_KEYS", "UnsafeModelFileError", "ModelFileError", "read_model_file", "read_pickle", "write_model_npz"]

REQUIRED_KEYS = ("v_template", "f", "shapedirs", "J_regressor", "weights", "kintree_table")


class ModelFileError(ValueError):
    """A model file is missing a field or has a field of the wrong shape."""


class UnsafeModelFileError(pickle.UnpicklingError):
    """A ``.pkl`` model file references code other than plain arrays and containers."""


class _Captured:
    """Stand-in for chumpy / scipy-sparse objects: records the pickled state only."""

    kind = "object"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def to_array(self) -> np.ndarray:
        state = self.state
        if self.kind == "sparse":
            data, indices, indptr = state["data"], state["indices"], state["indptr"]
            shape = state.get("_shape", state.get("shape"))
            out = np.zeros(shape, dtype=np.asarray(data).dtype)
            fmt = state.get("format", self.fmt)
            for i in range(len(indptr) - 1):
                sl = slice(indptr[i], indptr[i + 1])
                if fmt == "csc":
                    out[indices[sl], i] = data[sl]
                else:
                    out[i, indices[sl]] = data[sl]
            return out
        if isinstance(state, dict):
            if "x" in state:
                return np.asarray(state["x"])
            for v in state.values():
                if isinstance(v, np.ndarray):
                    return v
        raise ModelFileError("a chumpy object in the pickle holds no array")


def _captured_class(kind: str, fmt: str = "") -> type:
    return type(f"_Captured_{kind}_{fmt}", (_Captured,), {"kind": kind, "fmt": fmt})


_NUMPY_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"),  # arrays in protocol-5 pickles
    ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),  # bytes in protocol-2 pickles written by Python 3
}


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: Any, source: str) -> None:
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS:
            mod = __import__(module, fromlist=[name])
            return getattr(mod, name)
        if module.startswith("chumpy"):
            return _captured_class("chumpy")
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix"):
            return _captured_class("sparse", name[:3])
        if (module, name) == ("copyreg", "_reconstructor"):
            return _safe_reconstructor
        if (module, name) in (("builtins", "object"), ("__builtin__", "object")):
            return object
        raise UnsafeModelFileError(
            f"{self.source}: refusing to load '{module}.{name}' from a model pickle "
            "(only numpy arrays, chumpy arrays, scipy sparse matrices and plain containers are allowed)"
        )


def _safe_reconstructor(cls: type, base: type, state: Any) -> Any:
    if not (isinstance(cls, type) and issubclass(cls, _Captured)) or base is not object:
        raise UnsafeModelFileError(f"refusing to reconstruct {cls!r} from a model pickle")
    return cls()


def _plain(value: Any) -> Any:
    if isinstance(value, _Captured):
        return value.to_array()
    return value


def read_pickle(path: str | os.PathLike) -> Any:
    """Any plain-data pickle (dicts, lists, strings, numbers, numpy arrays) through the restricted
    unpickler; chumpy / sparse objects in a top-level dict become arrays. Dataset files
    (4D-DRESS, CAPE) are read with this.

    Raises:
        FileNotFoundError: the file does not exist.
        UnsafeModelFileError: the pickle references anything but plain data.
        ModelFileError: the file is not a readable pickle.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pickle not found: {path}")
    with open(path, "rb") as fh:
        try:
            raw = _RestrictedUnpickler(fh, str(path)).load()
        except UnsafeModelFileError:
            raise
        except Exception as e:
            raise ModelFileError(f"{path}: cannot unpickle ({type(e).__name__}: {e})") from e
    if isinstance(raw, dict):
        return {k: _plain(v) for k, v in raw.items()}
    return _plain(raw)


def read_model_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read an SMPL-X-layout ``.npz`` or ``.pkl`` into a dict of numpy arrays.

    Raises:
        FileNotFoundError: the file does not exist.
        UnsafeModelFileError: a pickle references anything but plain data.
        ModelFileError: a required field is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"body model file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except ValueError as e:
            raise ModelFileError(f"{path}: the .npz holds pickled objects ({e}); re-save it with plain arrays") from e
    elif suffix == ".pkl":
        raw = read_pickle(path)
        if not isinstance(raw, dict):
            raise ModelFileError(f"{path}: expected a dict of arrays, got {type(raw).__name__}")
        data = {str(k): v for k, v in raw.items()}
    else:
        raise ModelFileError(f"{path}: unknown model file type '{suffix}' (expected .npz or .pkl)")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ModelFileError(f"{path}: missing field(s) {missing} of the SMPL-X layout")
    return data


def write_model_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = True) -> Path:
    """Write an SMPL-X-layout ``.npz`` atomically."""
    from omnifit_data.body.fileio import atomic_write

    path = Path(path)
    with atomic_write(path) as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
    return path
