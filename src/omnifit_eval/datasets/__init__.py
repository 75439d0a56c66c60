"""Evaluation splits: the pinned synthetic splits and the CAPE / 4D-DRESS adapters.

::

    from omnifit_eval.datasets import load_split, prepare_split, SPLITS
    prepare_split("synth-cape-v1-mini")          # regenerate, verify against the pin
    split = load_split("synth-cape-v1-mini-partial")
    sample = split[0]                            # EvalSample: points, vertices, joints, landmarks, surface, ...

See :mod:`~omnifit_eval.datasets.registry` for the names and
:mod:`~omnifit_eval.datasets.synthetic` for how the synthetic splits are made and pinned.
"""

from __future__ import annotations

import os
from pathlib import Path

from omnifit_eval.datasets.registry import SPLITS, SplitSpec, default_root, get_spec, pinned
from omnifit_eval.datasets.types import EvalSample, Split

__all__ = ["EvalSample", "Split", "SplitSpec", "SPLITS", "load_split", "prepare_split"]


def prepare_split(name: str, root: str | os.PathLike | None = None, progress: bool = True, workers: int | None = None,
                  **options) -> Path:
    """Make split ``name`` ready to load and verify it; returns the folder its files are in.

    Synthetic splits are regenerated (only what is missing; a folder that verifies is kept) and
    checked against their pin (the spec, and every sample's fingerprint within the tolerances of
    :mod:`~omnifit_eval.datasets.fingerprint`); a mismatch raises ValueError naming the split.
    Real datasets cannot be regenerated: their frame selection is checked against its pin and every
    selected frame's files must exist under ``root``.

    Args:
        workers: generation processes (default: up to 2, one for <= 16 samples).
        options: adapter options of the real datasets (see :func:`load_split`).
    """
    spec = get_spec(name)
    if spec.source == "synthetic":
        if options:
            raise ValueError(f"split {name}: synthetic splits take no options, got {sorted(options)}")
        from omnifit_eval.datasets.synthetic import FAMILIES, prepare_family

        fam = FAMILIES[spec.family]
        if workers is None:
            workers = 1 if fam.num_samples <= 16 else min(2, os.cpu_count() or 1)
        folder, _ = prepare_family(fam, Path(root) if root is not None else default_root("synthetic"),
                                   pinned(spec.family), split_name=name, workers=workers, progress=progress)
        return folder
    from omnifit_eval.datasets.real import prepare_real

    return prepare_real(spec, root, progress=progress, **options)


def load_split(name: str, root: str | os.PathLike | None = None, verify: str = "full", **options) -> Split:
    """The verified :class:`Split` ``name``; a clear error when it is absent or does not match its pin.

    Args:
        root: the folder holding the split (default: see :func:`~omnifit_eval.datasets.registry.default_root`).
        verify: ``"full"`` (hash every file) or ``"manifest"`` (hash the manifest, check sizes).
        options: adapter options of the real datasets (e.g. ``smplx_fits=`` for CAPE, see
            :mod:`~omnifit_eval.datasets.cape`).
    """
    spec = get_spec(name)
    if spec.source == "synthetic":
        from omnifit_eval.datasets.synthetic import FAMILIES, VARIANTS, family_split

        if options:
            raise ValueError(f"split {name}: synthetic splits take no options, got {sorted(options)}")
        return family_split(name, FAMILIES[spec.family], VARIANTS[spec.variant],
                            Path(root) if root is not None else default_root("synthetic"), pinned(spec.family), verify=verify)
    from omnifit_eval.datasets.real import load_real

    return load_real(spec, root, **options)
