"""Plausibility of fitting inputs and results: units, extent, counts, residuals (pure functions).

A human's bounding-box diagonal lies in ``EXTENT_RANGE_M`` (a child's hand-less partial view to a
tall adult with arms raised). Coordinates in centimetres or millimetres land far outside it, which
is how :func:`check_extent` recognises them and names the ``--units`` that would fit.
"""

from __future__ import annotations

import numpy as np

from omnifit_data.scan import UNIT_SCALE  # metres per unit of the input coordinates (``--units``)

__all__ = ["UNIT_SCALE", "EXTENT_RANGE_M", "METRIC_SIDE_RANGE_M", "MIN_LANDMARKS", "MIN_SCAN_POINTS", "RMS_LIMIT_M",
           "extent_m", "longest_side_m", "guess_units", "check_extent", "check_count", "rms_m", "metric_size_warning"]

#: plausible bounding-box diagonal of one human, metres
EXTENT_RANGE_M: tuple[float, float] = (0.3, 4.0)
#: plausible longest bounding-box side of one metric human (a crouching child to a tall adult, arms raised), metres
METRIC_SIDE_RANGE_M: tuple[float, float] = (0.5, 3.0)
#: fewer landmarks than this do not constrain pose and shape (1 landmark "fits" any body exactly)
MIN_LANDMARKS = 20
#: fewer scan points than this give a small residual on a wrong body (20 points: 2.5 cm residual, 20 cm V2V)
MIN_SCAN_POINTS = 500
#: root-mean-square residual above which a fit is flagged implausible, metres
RMS_LIMIT_M: dict[str, float] = {"landmarks": 0.05, "scan": 0.06}  # scan: a cape_like fit upside down gave 7.9 cm, the right way up 2.6 cm


def extent_m(points: np.ndarray) -> float:
    """Largest bounding-box diagonal over a batch of clouds ``[B, N, 3]`` (or ``[N, 3]``), input units."""
    p = np.asarray(points, dtype=np.float64)
    p = p[None] if p.ndim == 2 else p
    return float(np.linalg.norm(p.max(1) - p.min(1), axis=-1).max())


def longest_side_m(points: np.ndarray) -> float:
    """Largest bounding-box side over a batch of clouds ``[B, N, 3]`` (or ``[N, 3]``), input units."""
    p = np.asarray(points, dtype=np.float64)
    p = p[None] if p.ndim == 2 else p
    return float((p.max(1) - p.min(1)).max())


def metric_size_warning(points_m: np.ndarray, source: str) -> str | None:
    """A warning (or None) when clouds taken as metric have a longest box side outside :data:`METRIC_SIDE_RANGE_M`."""
    side = longest_side_m(points_m)
    lo, hi = METRIC_SIDE_RANGE_M
    if lo <= side <= hi:
        return None
    return (f"{source}: the cloud's longest bounding-box side is {side:.3g} m, implausible for a metric human "
            f"({lo}-{hi} m); if its size or units are unknown, pass `--scale predict` (or `--scale FACTOR`)")


def guess_units(diagonal_m: float) -> str | None:
    """The unit whose reading of a diagonal (measured as if in metres) is a plausible human, if any."""
    lo, hi = EXTENT_RANGE_M
    for unit in ("cm", "mm"):
        if lo <= diagonal_m * UNIT_SCALE[unit] <= hi:
            return unit
    return None


def check_extent(points_m: np.ndarray, source: str, units: str, what: str = "points", hint: str = "") -> float:
    """Raise ``ValueError`` when the clouds (already in metres) cannot be one human; returns the diagonal [m].
    ``hint``: appended to the message (another way out, e.g. ``--scale predict``)."""
    diag = extent_m(points_m)
    lo, hi = EXTENT_RANGE_M
    if lo <= diag <= hi:
        return diag
    as_given = diag / UNIT_SCALE[units]
    guess = guess_units(as_given)
    extra = hint
    hint = (f"looks like {dict(cm='centimetres', mm='millimetres')[guess]}: pass `--units {guess}`" if guess
            else "not a human in metres, centimetres or millimetres")
    raise ValueError(f"{source}: the {what} span {diag:.3g} m (bounding-box diagonal, read as {units}), outside the "
                     f"{lo}-{hi} m of a human; {hint}{extra}, or `--skip-extent-check` to fit anyway")


def check_count(n: int, minimum: int, source: str, what: str) -> None:
    """Raise ``ValueError`` when fewer than ``minimum`` landmarks / points are given."""
    if n < minimum:
        raise ValueError(f"{source}: {n} {what}, but a meaningful fit needs at least {minimum}")


def rms_m(residuals: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Root-mean-square of the residuals [m] (targets with weight > 0 only)."""
    r = np.asarray(residuals, dtype=np.float64)
    if weights is not None:
        r = r[np.broadcast_to(np.asarray(weights), r.shape) > 0]
    return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")
