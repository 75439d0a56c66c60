"""Reading YAML config files, checking their fields and applying dotted ``key.sub=value`` overrides (shared by
every config kind: data, synthesis, network, training).

:func:`check_fields` is the one "unknown field(s)" check; :func:`dataclass_from_dict` builds a config dataclass
from a mapping through it. Errors are one line that starts with the ``source`` the caller names (a file, a
file and a section).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Collection, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["read_yaml_mapping", "set_dotted", "parse_value", "apply_overrides", "check_fields", "dataclass_from_dict"]

T = TypeVar("T")


def _field_names(cls: type) -> list[str]:
    """The field names of dataclass ``cls``, in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


def check_fields(d: Mapping[str, Any] | None, known: Collection[str] | type, source: str) -> dict[str, Any]:
    """``d`` as a new dict (None: ``{}``) whose keys all lie in ``known`` (names, or a dataclass: its fields).

    Raises ValueError ``"{source}: must be a mapping, got list"`` or
    ``"{source}: unknown field(s) ['colour']; valid: [...]"`` (both lists sorted).
    """
    names = _field_names(known) if isinstance(known, type) and dataclasses.is_dataclass(known) else list(known)
    if d is None:
        return {}
    if not isinstance(d, Mapping):
        raise ValueError(f"{source}: must be a mapping, got {type(d).__name__}")
    unknown = sorted((k for k in d if k not in names), key=str)
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {unknown}; valid: {sorted(names)}")
    return dict(d)


def dataclass_from_dict(cls: type[T], d: Mapping[str, Any] | None, source: str, tuples: Iterable[str] = ()) -> T:
    """``cls(**d)`` for a config dataclass: fields checked by :func:`check_fields`, the list values of the fields
    named in ``tuples`` turned into tuples (YAML has no tuples); a TypeError or ValueError of the constructor (its
    own validation) becomes one ValueError that starts with ``source``."""
    vals = check_fields(d, cls, source)
    for k in tuples:
        if isinstance(vals.get(k), list):
            vals[k] = tuple(vals[k])
    try:
        return cls(**vals)
    except (TypeError, ValueError) as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith(source) else f"{source}: {msg}") from None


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


def apply_overrides(d: Mapping[str, Any], overrides: Iterable[str], example: str = "model.dim=192") -> dict[str, Any]:
    """``["model.dim=192", "optim.lr=3e-4"]`` (``--set`` items) applied to a copy of nested dict ``d``, values
    parsed by :func:`parse_value`; an item without ``=`` is an error that shows ``example``."""
    out = json.loads(json.dumps(d))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. {example}")
        key, text = item.split("=", 1)
        set_dotted(out, key, parse_value(text))
    return out
