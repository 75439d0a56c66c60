"""Lazy package fronts (PEP 562): a package's public names load from their modules on first use.

A package whose front should not import torch (or anything heavy) at ``import package`` time lists
where each name lives and lets this build its module ``__getattr__`` and ``__dir__``::

    _LAZY = {"BodyModel": "model", "load_body_model": "registry"}   # name -> submodule
    __getattr__, __dir__ = lazy_front(__name__, _LAZY)

The first ``package.BodyModel`` imports ``package.model`` and caches the value on the package, so
later lookups are plain attributes. This module imports nothing of OmniFit (the body package, which
depends on nothing else of the project, uses it too).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_front"]


def lazy_front(package: str, names: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for package ``package`` (its ``__name__``): ``names`` maps each lazy name to the
    submodule (relative to the package) that defines it. An unknown name raises AttributeError as Python does."""
    table = dict(names)

    def __getattr__(name: str) -> Any:
        sub = table.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{sub}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
