"""The real datasets (CAPE, 4D-DRESS) behind ``load_split`` / ``prepare_split``.

Real data cannot be regenerated, so a real split's hash is the sha256 of its **frame selection**
(:func:`~omnifit_eval.datasets.selection.selection_digest`, the canonical JSON list of its frame ids). ETCH's fixed ratio-10
4D-DRESS list is pinned in ``pinned.json``; the selections enumerated from a download
(``4ddress-test``, ``cape-test*``) report their digest, and a partial selection (``takes=`` /
``subjects=``) says so in its notes. Loading checks that every selected frame's files exist and
lists every problem at once; :func:`prepare_real` then reads and checks every frame (counts, units,
genders, model files) before it calls a split ready.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from omnifit_eval.datasets.registry import SplitSpec, default_root, pinned
from omnifit_eval.datasets.selection import selection_digest
from omnifit_eval.datasets.types import Split

__all__ = ["selection_sha256", "load_real", "prepare_real"]


def selection_sha256(spec: SplitSpec) -> str:
    """The pin of a fixed selection (only ETCH's ratio-10 4D-DRESS list is fixed without the data)."""
    if spec.name != "4ddress-test-ratio10":
        raise ValueError(f"split {spec.name}: its selection depends on the download; only 4ddress-test-ratio10 is pinned")
    from omnifit_eval.datasets.etch import dress_ratio10_frames

    return selection_digest(dress_ratio10_frames())


def _jsonable(options: dict[str, Any]) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, os.PathLike) else v) for k, v in sorted(options.items())}


def load_real(spec: SplitSpec, root: str | os.PathLike | None = None, **options: Any) -> Split:
    """The verified real split (options: see :mod:`~omnifit_eval.datasets.dress4d` / :mod:`~omnifit_eval.datasets.cape`)."""
    root = Path(root) if root is not None else default_root(spec.source)
    if not root.is_dir():
        raise FileNotFoundError(f"split {spec.name}: dataset folder {root} not found (pass root= / --root or set $OMNIFIT_DATA)")
    import inspect

    partial = bool(options.get("takes") or options.get("subjects"))
    if spec.source == "4ddress":
        from omnifit_eval.datasets.dress4d import make_split
    else:
        from omnifit_eval.datasets.cape import make_split
    valid = [n for n in inspect.signature(make_split).parameters if n not in ("name", "root", "variant", "protocol")]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"split {spec.name}: unknown option(s) {unknown}; valid: {valid}")
    split, problems = make_split(spec.name, root, spec.variant, protocol=spec.protocol or "paper", **options)
    pin = pinned(spec.family)
    if pin is not None and not partial and split.sha256 != pin:
        problems.insert(0, f"its frame selection has sha256 {split.sha256}, the pinned one is {pin} "
                           "(src/omnifit_eval/datasets/etch_splits.json changed?)")
    if problems:
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        raise ValueError(f"split {spec.name} at {root}: {len(problems)} problem(s):\n  " + "\n  ".join(problems[:20]) + more)
    if partial:
        split.notes = (*split.notes, f"partial selection: {len(split)} frames ({options.get('takes') or options.get('subjects')})")
    split.options = _jsonable(options)
    return split


def check_frames(split: Split, progress: bool = True) -> tuple[list[str], list[str]]:
    """Read and check every frame of ``split``: (problems, warnings), one line each, naming the file."""
    from omnifit_data.progress import progress as progress_bar

    problems: list[str] = []
    warnings: list[str] = []
    with progress_bar(len(split), 0, f"checking {split.name}", unit="frames", enabled=progress) as advance:
        for i in range(len(split)):
            try:
                warnings += split.check(i)
            except (ValueError, OSError, KeyError, EOFError) as e:
                problems.append(str(e).splitlines()[0] if str(e) else f"{split.ids()[i]}: {type(e).__name__}")
            except Exception as e:  # noqa: BLE001 - a damaged file may raise anything; say which frame
                problems.append(f"{split.ids()[i]}: {type(e).__name__}: {e}")
            advance(1)
    return problems, warnings


def prepare_real(spec: SplitSpec, root: str | os.PathLike | None = None, progress: bool = True, **options: Any) -> Path:
    """Check a real split's download: every selected frame's files present and read, its units, genders and the
    body-model files (the selection pin too); returns its root. Raises ValueError listing every problem."""
    split = load_real(spec, root, **options)
    problems, warnings = check_frames(split, progress=progress)
    if problems:
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        raise ValueError(f"split {spec.name} at {split.root}: {len(problems)} of {len(split)} frame(s) cannot be read:\n  "
                         + "\n  ".join(problems[:20]) + more)
    if progress:
        print(f"{spec.name}: {len(split)} frames at {split.root} read and checked, selection sha256 {split.sha256}")
        for n in split.notes:
            print(f"  note: {n}")
        for w in warnings[:10]:
            print(f"  warning: {w}")
        if len(warnings) > 10:
            print(f"  ... and {len(warnings) - 10} more warnings")
    return split.root
