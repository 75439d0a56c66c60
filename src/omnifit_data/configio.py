"""Reading YAML config files and applying dotted ``key.sub=value`` overrides (shared by every config kind)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["read_yaml_mapping", "set_dotted", "parse_value"]


def read_yaml_mapping(path: str | os.PathLike, what: str = "config") -> dict[str, Any]:
    """The mapping in YAML file ``path`` (an empty file is ``{}``); one-line errors naming the file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        d = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: invalid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: a {what} must be a mapping, got {type(d).__name__}")
    return d


def parse_value(text: str) -> Any:
    """An override's value as YAML, with ``3e-4`` read as a number (YAML 1.1 reads it as a string)."""
    import yaml

    v = yaml.safe_load(text)
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            pass
    return v


def set_dotted(cfg: dict[str, Any], key: str, value: Any) -> None:
    """``cfg["a"]["b"] = value`` for ``key = "a.b"``, creating sections; an error where a section is not a mapping."""
    parts = key.strip().split(".")
    d = cfg
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ValueError(f"override '{key}': '{p}' is not a section")
    d[parts[-1]] = value
