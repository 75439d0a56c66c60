"""Resolve a body-model spec to a loaded :class:`BodyModel`.

Specs:

* ``"open"`` (default): the open SMPL-X-layout model shipped in this package;
* ``"smplx"`` (or ``"smplx-male"``, ``"smplx-female"``): a real SMPL-X file at
  ``$OMNIFIT_BODY_MODELS/smplx/SMPLX_NEUTRAL.npz`` (or ``.pkl``; the smplx package's layout);
* a path to any SMPL-X-layout ``.npz`` / ``.pkl`` file (or a folder holding ``SMPLX_NEUTRAL.*``).

For the commands: :func:`load_model` (a damaged file is one line naming it) and :func:`model_info`
(``BodyModel.info()`` cached by the file's sha256, so a repeated ``omnifit body info`` needs no torch).
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where a model is built: resolving a path needs no torch
    from omnifit_data.body.model import BodyModel

__all__ = ["OPEN_MODEL_PATH", "resolve_model_path", "load_body_model", "load_model", "model_info"]

OPEN_MODEL_PATH = Path(__file__).parent / "open_model" / "omnifit_open_smplx.npz"
ENV_VAR = "OMNIFIT_BODY_MODELS"
_HOW_TO_GET = (
    "SMPL-X is licence-restricted: register at https://smpl-x.is.tue.mpg.de, download the model files "
    f"and place them as $${ENV_VAR}/smplx/SMPLX_NEUTRAL.npz (the layout of the smplx package), "
    "or pass the file's path. The open model ('open') needs no download."
)


def resolve_model_path(spec: str | os.PathLike = "open") -> Path:
    """The model file a spec names; FileNotFoundError says where it looked."""
    s = str(spec)
    if s == "open":
        if not OPEN_MODEL_PATH.is_file():
            raise FileNotFoundError(
                f"the open body model is missing from the package ({OPEN_MODEL_PATH}); "
                "rebuild it with `omnifit body build-open` (needs the 'build' extra)"
            )
        return OPEN_MODEL_PATH
    if s.lower().startswith("smplx"):
        gender = {"smplx": "NEUTRAL", "smplx-neutral": "NEUTRAL", "smplx-male": "MALE", "smplx-female": "FEMALE"}.get(s.lower())
        if gender is None:
            raise ValueError(f"unknown body model spec '{s}'; valid: open, smplx, smplx-male, smplx-female, or a file path")
        root = os.environ.get(ENV_VAR)
        tried = []
        if root:
            for ext in ("npz", "pkl"):
                p = Path(root) / "smplx" / f"SMPLX_{gender}.{ext}"
                tried.append(str(p))
                if p.is_file():
                    return p
        where = ", ".join(tried) if tried else f"${ENV_VAR} is not set"
        raise FileNotFoundError(f"SMPL-X model '{s}' not found (looked in: {where}). {_HOW_TO_GET.replace('$$', '$')}")
    p = Path(s).expanduser()
    if p.is_dir():
        for ext in ("npz", "pkl"):
            for cand in (p / f"SMPLX_NEUTRAL.{ext}", p / "smplx" / f"SMPLX_NEUTRAL.{ext}"):
                if cand.is_file():
                    return cand
        raise FileNotFoundError(f"no SMPLX_NEUTRAL.npz/.pkl in folder {p}. {_HOW_TO_GET.replace('$$', '$')}")
    if not p.is_file():
        raise FileNotFoundError(f"body model file not found: {p}. {_HOW_TO_GET.replace('$$', '$')}")
    return p


@lru_cache(maxsize=8)
def _load_cached(path: str, mtime: float, kwargs: tuple) -> BodyModel:
    from omnifit_data.body.model import BodyModel

    return BodyModel.from_file(path, **dict(kwargs))


def load_body_model(spec: str | os.PathLike = "open", cache: bool = True, **kwargs: Any) -> BodyModel:
    """Load a body model by spec (see module doc). Keyword arguments go to :class:`BodyModel`.

    With ``cache=True`` repeated loads of the same file and options share one instance
    (do not modify it in place; ``.to()`` returns the same module, so copy first).
    """
    path = resolve_model_path(spec)
    if not cache:
        from omnifit_data.body.model import BodyModel

        return BodyModel.from_file(path, **kwargs)
    return _load_cached(str(path), path.stat().st_mtime, tuple(sorted(kwargs.items())))


INFO_VERSION = 1  # bump when BodyModel.info() changes what it reports


def _cache_dir() -> Path:
    """Where ``body info`` keeps its per-file results: $OMNIFIT_CACHE_DIR, else $XDG_CACHE_HOME/omnifit."""
    root = os.environ.get("OMNIFIT_CACHE_DIR")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "omnifit"


def model_info(spec: str) -> dict:
    """``BodyModel.info()`` of a spec, cached by the model file's sha256 (a hit needs no torch).

    Loading a model imports torch (seconds); the cache makes a repeated ``body info`` of the
    same file start in a fraction of a second. The key is the file's content, so an edited file
    is a miss; the cache is best effort (an unwritable cache folder only costs the speed-up).
    """
    from omnifit_data.body.fileio import sha256_file, write_json

    path = resolve_model_path(spec)
    cached = _cache_dir() / "body_info" / f"{sha256_file(path)}-v{INFO_VERSION}.json"
    try:
        info = json.loads(cached.read_text())
        if isinstance(info, dict) and "checksum" in info:
            info["source"] = str(path)
            return info
    except (OSError, ValueError):
        pass
    info = load_model(spec).info()
    try:
        write_json(cached, info)
    except OSError:
        pass
    return info


def load_model(spec: str) -> BodyModel:
    """``load_body_model(spec)`` for a command: a truncated or damaged archive is a ``ValueError`` naming its file."""
    import zipfile

    try:
        return load_body_model(spec)
    except (zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"{resolve_model_path(spec)}: not a readable model file (truncated or damaged: {e})") from e
