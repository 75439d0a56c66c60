"""Network configs as plain dicts: ``from_dict`` (unknown fields named) and ``to_dict`` for frozen dataclasses."""

from __future__ import annotations

import dataclasses
from typing import Any

from omnifit_data.configio import dataclass_from_dict

__all__ = ["DictConfig"]


class DictConfig:
    """Mixin of a frozen dataclass config: read from and write to a YAML/JSON-ready dict."""

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "model"):
        return dataclass_from_dict(cls, d, source)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
