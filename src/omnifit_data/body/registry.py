"""Resolve a body-model spec to a loaded :class:`BodyModel`.

Specs:

* ``"open"`` (default): the open SMPL-X-layout model shipped in this package;
* ``"smplx"`` (or ``"smplx-male"``, ``"smplx-female"``): a real SMPL-X file at
  ``$OMNIFIT_BODY_MODELS/smplx/SMPLX_NEUTRAL.npz`` (or ``.pkl``; the smplx package's layout);
* a path to any SMPL-X-layout ``.npz`` / ``.pkl`` file (or a folder holding ``SMPLX_NEUTRAL.*``).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where a model is built: resolving a path needs no torch
    from omnifit_data.body.model import BodyModel

__all__ = ["OPEN_MODEL_PATH", "resolve_model_path", "load_body_model"]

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
