"""Checks of output paths, made before a command starts its work (not after minutes of it)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["output_folder"]


def output_folder(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a folder to write into: it may exist (as a folder) or not; a file there is an error."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p}: exists and is not a folder; {option} must name a folder (new or existing)")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{parent}: is a file, so {option} {p} cannot be created")
            break
    return p
