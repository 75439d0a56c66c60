"""A real split's identity: the sha256 of its frame selection.

Real data cannot be regenerated, so a real split (CAPE, 4D-DRESS) is named by the sha256 of the
canonical JSON list of its frame ids; the readers (:mod:`~omnifit_eval.datasets.cape`,
:mod:`~omnifit_eval.datasets.dress4d`) compute it and :mod:`~omnifit_eval.datasets.real` checks it
against the pins.
"""

from __future__ import annotations

import hashlib

from omnifit_eval.datasets.store import canonical_json

__all__ = ["selection_digest"]


def selection_digest(ids: list[str]) -> str:
    """sha256 of the canonical JSON list of frame ids."""
    return hashlib.sha256(canonical_json(list(ids))).hexdigest()
