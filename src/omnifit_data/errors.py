"""What the ``omnifit`` command treats as an expected failure, and its one-line description
(the lowest layer, so that the command and the library code that records failures, such as a batch of
scan fits, share one rule).

An expected failure is bad input or a bad environment, not a bug: the command prints
``omnifit: error: <describe(e)>`` and exits with 2. Anything else is a bug and keeps its
traceback. Code raises ``ValueError`` / ``FileNotFoundError`` whose message names the file and
the field; the other types below come from libraries (a refused or broken pickle, a truncated
``.npz`` archive, bad YAML, an OS error such as a file where a folder should be).
"""

from __future__ import annotations

import pickle
import re
import zipfile

__all__ = ["EXPECTED", "describe"]


def _yaml_error() -> tuple[type[BaseException], ...]:
    try:
        import yaml
    except ImportError:  # pragma: no cover - a dependency
        return ()
    return (yaml.YAMLError,)


#: exception types that mean bad input, not a bug
EXPECTED: tuple[type[BaseException], ...] = (
    ValueError,  # our own checks (file + field), JSON / Unicode decoding, ModelFileError
    KeyError,
    OSError,  # FileNotFoundError, FileExistsError, NotADirectoryError, PermissionError, h5py's errors
    EOFError,  # a truncated pickle or .npy
    pickle.UnpicklingError,  # a pickle refused by the restricted unpickler
    zipfile.BadZipFile,  # a truncated or damaged .npz
    *_yaml_error(),
)


def describe(e: BaseException) -> str:
    """One line for an expected failure: the message, with the file named where the library named it."""
    if isinstance(e, OSError) and e.strerror and e.filename is not None:
        where = f"{e.filename}" + (f" -> {e.filename2}" if e.filename2 is not None else "")
        hint = {
            FileExistsError: "exists and is not a folder (choose another --out)",
            NotADirectoryError: "is a file where a folder is needed (choose another --out)",
            IsADirectoryError: "is a folder where a file is needed",
        }
        for cls, text in hint.items():
            if isinstance(e, cls):
                return f"{where}: {text}"
        return f"{where}: {e.strerror}"
    if isinstance(e, KeyError) and len(e.args) == 1 and isinstance(e.args[0], str):
        msg = e.args[0]
        return msg if " " in msg else f"missing field '{msg}'"
    msg = " ".join(str(e).split()) or type(e).__name__
    # numpy.load's words for any file that is neither a zip archive nor an .npy (garbage, a truncated start)
    msg = re.sub(r"This file contains pickled \(object\) data\..*?pickle\.load\(\)`\.",
                 "not a valid .npz or .npy: neither a zip archive nor a NumPy array file (a pickle would be refused)", msg)
    if isinstance(e, pickle.UnpicklingError) and "pickle" not in msg.lower():
        msg = f"refused pickle: {msg}"
    elif isinstance(e, zipfile.BadZipFile):
        msg = f"not a readable .npz (truncated or damaged zip archive: {msg})"
    elif isinstance(e, EOFError):
        msg = f"a file ended early (truncated?): {msg}"
    return msg
