"""Network configs as plain dicts: ``from_dict`` (unknown fields named) and ``to_dict`` for frozen dataclasses."""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["DictConfig"]


class DictConfig:
    """Mixin of a frozen dataclass config: read from and write to a YAML/JSON-ready dict."""

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "model"):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown field(s) {unknown}; valid: {sorted(known)}")
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
