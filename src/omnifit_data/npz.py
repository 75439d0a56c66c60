"""Reading ``.npz`` / ``.npy`` files of plain arrays, with one clear line for a file that is not one.

``numpy.load`` decides a file's kind from its first bytes: a zip archive is an ``.npz``, ``\\x93NUMPY`` an
``.npy``, and anything else is taken for a pickle, which ``allow_pickle=False`` refuses with "This file
contains pickled (object) data". For a garbage or truncated-at-the-start file that message is wrong: the
readers here check the first bytes themselves and say "not a valid .npz".
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["read_npz", "read_npy", "check_npz_header", "NUMPY_PICKLE_MESSAGE"]

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or an empty archive's end record
_NPY_MAGIC = b"\x93NUMPY"
_PICKLE_MAGIC = (b"\x80",)  # pickle protocol 2+ starts with PROTO
#: the start of numpy's message for a file it takes for a pickle
NUMPY_PICKLE_MESSAGE = "This file contains pickled (object) data"


def _head(path: Path, n: int = 8) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


def _what(head: bytes, expected: str = "a zip archive") -> str:
    if not head:
        return "an empty file"
    if head.startswith(_NPY_MAGIC):
        return "a single .npy array"
    if head.startswith(_PICKLE_MAGIC):
        return "a pickle, which is refused"
    return f"not {expected}: it starts with {head!r}"


def check_npz_header(path: str | os.PathLike) -> None:
    """Raise ValueError ``<path>: not a valid .npz (...)`` unless the file starts like a zip archive."""
    head = _head(Path(path))
    if not head.startswith(_ZIP_MAGIC):
        raise ValueError(f"{path}: not a valid .npz ({_what(head)})")


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every array of a plain-array ``.npz`` (no pickles); one ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    check_npz_header(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise ValueError(f"{path}: not a valid .npz (a damaged or truncated zip archive: {e})") from None
    except ValueError as e:
        if "allow_pickle" in str(e) or "Object arrays" in str(e):
            raise ValueError(f"{path}: the .npz holds object (pickled) arrays, which are refused; re-save it "
                             "with plain numeric arrays") from None
        raise ValueError(f"{path}: not a valid .npz ({e})") from None


def read_npy(path: str | os.PathLike) -> np.ndarray:
    """A plain ``.npy`` array; one ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    head = _head(path)
    if not head.startswith(_NPY_MAGIC):
        raise ValueError(f"{path}: not a valid .npy ({'a zip archive (.npz)' if head.startswith(_ZIP_MAGIC) else _what(head, 'a NumPy array file')})")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, EOFError, OSError) as e:
        raise ValueError(f"{path}: not a valid .npy ({e})") from None
