"""The real datasets (CAPE, 4D-DRESS) behind ``load_split`` / ``prepare_split``.

Real data cannot be regenerated, so a real split's hash is the sha256 of its **frame selection**
(:func:`selection_digest`, the canonical JSON list of its frame ids). ETCH's fixed ratio-10
4D-DRESS list is pinned in ``pinned.json``; the selections enumerated from a download
(``4ddress-test``, ``cape-test*``) report their digest, and a partial selection (``takes=`` /
``subjects=``) says so in its notes. Loading checks that every selected frame's files exist and
lists every problem at once.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from omnifit_eval.datasets.registry import SplitSpec, default_root, pinned
from omnifit_eval.datasets.store import canonical_json
from omnifit_eval.datasets.types import Split

__all__ = ["selection_digest", "selection_sha256", "load_real", "prepare_real"]


def selection_digest(ids: list[str]) -> str:
    """sha256 of the canonical JSON list of frame ids."""
    return hashlib.sha256(canonical_json(list(ids))).hexdigest()


def selection_sha256(spec: SplitSpec) -> str:
    """The pin of a fixed selection (only ETCH's ratio-10 4D-DRESS list is fixed without the data)."""
    if spec.name != "4ddress-test-ratio10":
        raise ValueError(f"split {spec.name}: its selection depends on the download; only 4ddress-test-ratio10 is pinned")
    from omnifit_eval.datasets.etch import dress_ratio10_frames

    return selection_digest(dress_ratio10_frames())


def load_real(spec: SplitSpec, root: str | os.PathLike | None = None, **options: Any) -> Split:
    """The verified real split (options: see :mod:`~omnifit_eval.datasets.dress4d` / :mod:`~omnifit_eval.datasets.cape`)."""
    root = Path(root) if root is not None else default_root(spec.source)
    if not root.is_dir():
        raise FileNotFoundError(f"split {spec.name}: dataset folder {root} not found (pass root= or set $OMNIFIT_DATA)")
    import inspect

    partial = bool(options.get("takes") or options.get("subjects"))
    if spec.source == "4ddress":
        from omnifit_eval.datasets.dress4d import make_split
    else:
        from omnifit_eval.datasets.cape import make_split
    valid = [n for n in inspect.signature(make_split).parameters if n not in ("name", "root", "variant")]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"split {spec.name}: unknown option(s) {unknown}; valid: {valid}")
    split, problems = make_split(spec.name, root, spec.variant, **options)
    pin = pinned(spec.family)
    if pin is not None and not partial and split.sha256 != pin:
        problems.insert(0, f"its frame selection has sha256 {split.sha256}, the pinned one is {pin} "
                           "(src/omnifit_eval/datasets/etch_splits.json changed?)")
    if problems:
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        raise ValueError(f"split {spec.name} at {root}: {len(problems)} problem(s):\n  " + "\n  ".join(problems[:20]) + more)
    if partial:
        split.notes = (*split.notes, f"partial selection: {len(split)} frames ({options.get('takes') or options.get('subjects')})")
    return split


def prepare_real(spec: SplitSpec, root: str | os.PathLike | None = None, progress: bool = True, **options: Any) -> Path:
    """Check a real split's download (every selected frame present, selection pin); returns its root.

    The ground-truth body model is not needed for that: 4D-DRESS is checked with ``body_model=None``
    unless one is given."""
    if spec.source == "4ddress":
        options.setdefault("body_model", None)
    split = load_real(spec, root, **options)
    if progress:
        print(f"{spec.name}: {len(split)} frames at {split.root}, selection sha256 {split.sha256}")
    return split.root
