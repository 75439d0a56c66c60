"""The up axis of a cloud in an unknown convention: candidates from its principal axes, chosen by the fit.

The landmark network was trained on upright (+Y) bodies under every yaw, so a cloud is turned upright
before it sees it. Scans come Y-up, Z-up (most scanners and CAD tools), X-up, or upside down (-Y-up: a
camera frame). A person's major principal axis lies close to the true up but not on it: on the pinned
splits the median tilt is 4-8 degrees, yet a lunge or a wide skirt tilts it by 30-60 degrees, which would
cost centimetres if it were taken as the up itself. So the candidates are the signed box axes, ranked by
the principal axes (:func:`up_candidates`, per cloud: nothing depends on the other clouds of a batch):

1. **The box axis nearest to the major axis**, its + side first (``+Y``, not ``-Y``), then its opposite.
2. **Ambiguous clouds**: where the second principal variance exceeds :data:`AMBIGUOUS_RATIO` of the first
   (a T-pose, a floor sit, a wide skirt) or the major axis lies more than :data:`TILT_DEG` from every box
   axis, the other four box axes follow (the second principal axis's nearest first), and where the tilt
   exceeds :data:`RAW_AXIS_DEG` (perhaps a scan in no axis-aligned frame) the major axis itself, both signs.

The pipeline (``OmniFitPipeline(..., up="auto")``, :mod:`omnifit_model.infer`) predicts and fits the
first candidate, and keeps it where the cloud is not ambiguous and the fit is clearly good
(:func:`gate_passes`: the landmark fit's residual rms below :data:`GATE_RMS_M` and the cloud's mean
distance to the body below :data:`GATE_DISTANCE_M`): the cheap path of most upright clouds. Otherwise it
predicts and fits every candidate and keeps the smallest :func:`choice_score`: the landmark fit's rms
times the cloud-to-body distance (:func:`~omnifit_model.yaw_retry.cloud_to_body_distance`), and on a full
scan times a factor for the share of the fitted head that no cloud point covers. A wrong axis gives
landmarks that no body fits (rms) and a body that misses the cloud (distance); each alone chose a wrong
axis on some pinned clouds where their product did not, and the product alone chose a body upside down
in a wide dress (its landmarks fit better that way) whose head then hung in empty space
(``benchmarks/bench_upright.py``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["AMBIGUOUS_RATIO", "TILT_DEG", "RAW_AXIS_DEG", "GATE_RMS_M", "GATE_DISTANCE_M", "HEAD_OPEN_SCALE", "UpCandidates",
           "principal_axes", "nearest_box_axes", "up_candidates", "choice_score", "gate_passes", "check_up"]

#: second / first principal variance above which the major axis may not be the up (the pinned full clouds:
#: at most 0.48 in CAPE-like clothing, 20 of 200 above 0.5 in 4D-DRESS-like clothing)
AMBIGUOUS_RATIO = 0.5
#: a major axis farther than this (degrees) from every box axis makes the cloud ambiguous (pinned full
#: clouds: 6 / 12 of 200 beyond 30 degrees)
TILT_DEG = 30.0
#: ... and farther than this, the major axis itself is a candidate too (the farthest any direction lies
#: from every box axis is 54.7 degrees)
RAW_AXIS_DEG = 40.0
#: the first candidate is kept without looking at the others when its landmark fit's residual rms is below
#: this (metres) ...
GATE_RMS_M = 0.025
#: ... and its body lies closer than this to the cloud on average (metres, ``cloud_to_body_distance``).
#: Measured on 67 clouds of each pinned split turned to every box axis: no wrong axis came within 1.69x of
#: both limits; 45 % of the right ones passed (``benchmarks/bench_upright.py`` measures it on other clouds)
GATE_DISTANCE_M = 0.025
#: a full scan covers the fitted head when the up is right (0-1 % of the head's vertices without a cloud point
#: within 5 cm) and leaves it in empty space when the body is upside down (16-82 %): the choice multiplies the
#: score by ``1 + share / HEAD_OPEN_SCALE``, so an open head weighs against a candidate whatever its rms and
#: distance (a wide dress fitted upside down can fit its landmarks better than the right way up)
HEAD_OPEN_SCALE = 0.05


@dataclasses.dataclass(frozen=True)
class UpCandidates:
    """The up candidates of one cloud.

    Attributes:
        axes: [K,3] float64 unit vectors in the cloud's frame, the most likely first (K = 2, 6 or 8).
        ratio: the second / first principal variance.
        tilt: the angle (degrees) between the major axis and the nearest box axis.
        ambiguous: ``ratio`` above :data:`AMBIGUOUS_RATIO` or ``tilt`` above :data:`TILT_DEG`: every box axis
            is a candidate (and the major axis itself where ``tilt`` exceeds :data:`RAW_AXIS_DEG`), and the
            gate is off.
    """

    axes: np.ndarray
    ratio: float
    tilt: float
    ambiguous: bool


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(variances [3] descending, axes [3,3] whose columns are the matching unit directions) of a cloud [N,3]."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"principal_axes: points must be [N, 3] with N >= 3, got {list(p.shape)}")
    c = p - p.mean(0)
    w, v = np.linalg.eigh(c.T @ c / len(p))  # ascending
    return w[::-1].copy(), v[:, ::-1].copy()


def nearest_box_axes(axis: np.ndarray) -> tuple[np.ndarray, float]:
    """(the six signed box axes [6,3] ordered by their alignment with ``axis`` [3], the nearest first and its
    opposite second, each pair's + side first; the angle in degrees between ``axis`` and the nearest)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    order = np.argsort(-np.abs(a), kind="stable")
    axes = []
    for k in order:
        e = np.zeros(3)
        e[k] = 1.0
        axes += [e, -e]
    return np.stack(axes), float(np.degrees(np.arccos(min(1.0, abs(a[order[0]])))))


def up_candidates(points: np.ndarray) -> UpCandidates:
    """The up candidates of one cloud [N,3] (see the module docstring); depends on this cloud alone."""
    w, v = principal_axes(points)
    ratio = float(w[1] / w[0]) if w[0] > 0 else 1.0
    box, tilt = nearest_box_axes(v[:, 0])
    ambiguous = ratio > AMBIGUOUS_RATIO or tilt > TILT_DEG
    if not ambiguous:
        return UpCandidates(box[:2], ratio, tilt, False)
    second, _ = nearest_box_axes(v[:, 1])  # the other box axes, the second principal axis's first
    rest = [a for a in second if not any(np.array_equal(a, b) for b in box[:2])]
    axes = [box[0], box[1], *rest]
    if tilt > RAW_AXIS_DEG:  # a scan in no axis-aligned frame: the major axis itself, + side of its largest coordinate first
        m = v[:, 0] * np.sign(v[np.argmax(np.abs(v[:, 0])), 0])
        axes += [m, -m]
    return UpCandidates(np.stack(axes), ratio, tilt, True)


def choice_score(rms, distance, factor=1.0, head_open=None) -> np.ndarray:
    """The score a candidate is chosen by (smaller is better): the landmark fit's residual rms [m] times the
    cloud's distance to the body [m], divided by ``factor**2`` (the scale factor of that candidate, so that
    candidates of one cloud compare in the input's units when the scale is predicted per candidate), times
    ``1 + head_open / HEAD_OPEN_SCALE`` on a full scan: ``head_open`` is the share of the fitted head with no
    cloud point near it (:func:`omnifit_model.fitting.plausibility.head_uncovered`; NaN on a single-view
    cloud, which sees one side of the head only: no factor)."""
    f = np.asarray(factor, dtype=np.float64)
    score = np.asarray(rms, dtype=np.float64) * np.asarray(distance, dtype=np.float64) / (f * f)
    if head_open is not None:
        h = np.asarray(head_open, dtype=np.float64)
        score = score * np.where(np.isfinite(h), 1.0 + np.nan_to_num(h) / HEAD_OPEN_SCALE, 1.0)
    return score


def gate_passes(rms, distance) -> np.ndarray:
    """Bools: a first candidate whose fit is good enough to keep without looking at the others (metres)."""
    return (np.asarray(rms, dtype=np.float64) < GATE_RMS_M) & (np.asarray(distance, dtype=np.float64) < GATE_DISTANCE_M)


def check_up(up, batch: int) -> np.ndarray | str | None:
    """The validated ``up`` of a pipeline call: None (+Y), ``"auto"``, or a [B,3] float64 array of unit vectors
    (one (3,) vector is repeated for the ``batch`` clouds)."""
    if up is None:
        return None
    if isinstance(up, str):
        if up != "auto":
            raise ValueError(f"up must be None, 'auto', a 3-vector or one 3-vector per cloud, got {up!r}")
        return up
    u = np.asarray(up.detach().cpu() if hasattr(up, "detach") else up, dtype=np.float64)
    if u.shape == (3,):
        u = np.broadcast_to(u, (batch, 3))
    if u.shape != (batch, 3):
        raise ValueError(f"up must be a 3-vector or one per cloud ([{batch}, 3]), got shape {list(u.shape)}")
    n = np.linalg.norm(u, axis=1)
    if not np.isfinite(u).all() or not (n > 0).all():
        bad = int(np.nonzero(~(np.isfinite(u).all(1) & (n > 0)))[0][0])
        raise ValueError(f"up must be finite and non-zero, got {u[bad].tolist()} for cloud {bad}")
    return u / n[:, None]
