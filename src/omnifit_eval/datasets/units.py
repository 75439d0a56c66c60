"""Unit guards of the real readers: a scan or a body whose size says it was read in the wrong unit is refused.

A person, standing or crouching, spans :data:`PERSON_EXTENT_M` metres along their largest axis-aligned
extent. A file read in the wrong unit is off by a factor of 10, 100 or 1000, so the measured extent
tells which unit the file most likely holds; the error names the file, the measured number and that unit.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PERSON_EXTENT_M", "UNIT_SCALE", "extent", "likely_unit", "check_person_extent"]

#: the largest axis-aligned extent of a scanned person or a body model, metres (children to tall adults, arms out)
PERSON_EXTENT_M = (0.4, 3.0)
#: metres per unit
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}


def extent(points: np.ndarray) -> float:
    """The largest axis-aligned extent of Nx3 points (their units)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return float(np.ptp(p, axis=0).max()) if len(p) else 0.0


def likely_unit(extent_m: float, assumed: str) -> str | None:
    """The unit the file most likely holds, given its extent ``extent_m`` when read as ``assumed``; None if none fits."""
    raw = extent_m / UNIT_SCALE[assumed]  # the number in the file
    lo, hi = PERSON_EXTENT_M
    fits = [u for u, s in UNIT_SCALE.items() if lo <= raw * s <= hi]
    return fits[0] if fits else None


def check_person_extent(points: np.ndarray, path, what: str, assumed: str, fix: str) -> float:
    """Raise ValueError naming ``path`` when ``points`` (already converted to metres from ``assumed``) are not
    person-sized; returns the extent in metres.

    Args:
        what: "the scan", "the body", ... (for the message). fix: how the user tells the reader the right unit.
    """
    e = extent(points)
    lo, hi = PERSON_EXTENT_M
    if lo <= e <= hi:
        return e
    guess = likely_unit(e, assumed)
    hint = (f"it looks like {_NAMES[guess]} ({e / UNIT_SCALE[assumed]:.4g} {guess} in the file); {fix}" if guess and guess != assumed
            else "no unit makes it person-sized: check the file")
    raise ValueError(f"{path}: {what} spans {e:.4g} m read as {_NAMES[assumed]}, a person spans {lo}-{hi} m: {hint}")
