"""Plausibility of fitting inputs and results: units, extent, counts, residuals, not-a-human (pure functions).

A human's bounding-box diagonal lies in ``EXTENT_RANGE_M`` (a child's hand-less partial view to a
tall adult with arms raised). Coordinates in centimetres or millimetres land far outside it, which
is how :func:`check_extent` recognises them and names the ``--units`` that would fit.

**Not a human** (:func:`not_human_measures`, :func:`not_human_reasons`). A fit can have a small residual
and still be a body put into something that is no human: the landmark network places a body in a
cylinder or a box as confidently as in a person. No single measure tells them apart: the share of the
cloud more than 10 cm from the body is 28-49 % on objects but up to 53 % on people in long, wide garments.
So four measures, each with a limit (:data:`NOT_HUMAN_LIMITS`), and a fit is flagged when any one exceeds it:

- ``convex_share``: the share of the cloud's points within 1 cm of its own convex hull. A person has
  concave places (the neck, under the arms, between the legs); a box or a cylinder lies on its hull.
- ``far_upper_share``: the share of the cloud's points more than 10 cm from the body whose nearest body
  vertex is above the hips. Garments hang far from the legs (a skirt, a coat's hem), not from the chest,
  the arms or the head; a second person, a box's corners or a wide cylinder's wall do.
- ``head_uncovered``: on a full scan (below), the share of the head's vertices with no cloud point within
  5 cm. Every full scan of a person covers the head; a body put into a chair or a cylinder has its head in
  empty space. A single-view (partial) cloud sees only one side of the head, so there it is not judged.
- ``landmark_rms_m``: the landmark fit's residual rms. Landmarks that no body fits (two people at once).

A cloud counts as a full scan when no single viewing direction sees most of it
(:func:`single_view_share` below :data:`SINGLE_VIEW_MAX_FULL`): a single-view or depth-sensor cloud is
almost all visible from its sensor (at least 0.76 on the pinned partial clouds, 0.87 on depth clouds), a
full scan at most 0.68 from any direction. The limits hold on the 400 full pinned clouds with no flag, and on
the 400 partial ones (``benchmarks/bench_upright.py`` measures both, with the objects of
:mod:`omnifit_model.testing.objects`).
"""

from __future__ import annotations

import numpy as np

from omnifit_data.scanprep import (
    UNIT_SCALE,  # metres per unit of the input coordinates (``--units``)
)

__all__ = ["UNIT_SCALE", "EXTENT_RANGE_M", "METRIC_SIDE_RANGE_M", "MIN_LANDMARKS", "MIN_SCAN_POINTS", "RMS_LIMIT_M",
           "extent_m", "longest_side_m", "guess_units", "check_extent", "check_count", "rms_m", "residual_summary", "metric_size_warning",
           "NOT_HUMAN_LIMITS", "SINGLE_VIEW_MAX_FULL", "FAR_M", "HEAD_COVER_M", "HULL_TOL_M", "HEAD_JOINTS", "LOWER_JOINTS",
           "body_part_masks", "convex_share", "single_view_share", "head_uncovered", "not_human_measures", "not_human_reasons"]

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


#: what to check when a fit of that kind is implausible
_IMPLAUSIBLE_HINT = {"landmarks": "check the input's units, ids and coverage",
                     "scan": "check the units and the orientation (pass --up when the world's up axis is known)"}


def residual_summary(fit, kind: str, weights=None) -> tuple[dict, str | None]:
    """(the ``summary.json`` fields of a fit's residuals: ``residual_cm`` (rms, mean, median, max, ...),
    ``rms_limit_cm`` and ``implausible``; the warning line when it is implausible, else None) for a fit of ``kind``
    (``"landmarks"`` or ``"scan"``, :data:`RMS_LIMIT_M`). ``fit``: a batch-of-one
    :class:`~omnifit_model.fitting.FitResult`; ``weights``: the targets' weights (those at 0 do not count)."""
    import torch

    r = fit.residuals.detach().cpu().double().numpy()
    rms = rms_m(r, weights)
    w = None if weights is None else torch.as_tensor(np.broadcast_to(np.asarray(weights, dtype=np.float64), r.shape).copy())
    stats = fit.residual_stats(w)
    limit = RMS_LIMIT_M[kind]
    implausible = not (rms <= limit)
    warning = (f"implausible fit: residual rms {rms * 100:.2f} cm exceeds {limit * 100:.0f} cm; {_IMPLAUSIBLE_HINT[kind]}"
               if implausible else None)
    return {"residual_cm": {"rms": round(rms * 100, 4), **{k.removesuffix("_cm"): round(v, 4) for k, v in stats.items()}},
            "rms_limit_cm": limit * 100, "implausible": implausible}, warning


# ----------------------------------------------------------------------------- not a human

#: the limits of :func:`not_human_measures` (a fit is flagged where any measure exceeds its limit). On the 400 full
#: pinned clouds (``benchmarks/bench_upright.py``, ``up="auto"``) the measures reach at most 0.44 / 0.086 / 0.145 /
#: 0.081 m, and the four acceptance objects are flagged from 1.00 / 0.179 / 0.196 / 0.117; on the 400 partial clouds
#: (an earlier run) 0.70 / 0.095 / (not judged) / 0.097 m
NOT_HUMAN_LIMITS: dict[str, float] = {"convex_share": 0.9, "far_upper_share": 0.13, "head_uncovered": 0.17,
                                      "landmark_rms_m": 0.11}
#: a cloud of which no viewing direction sees more than this share counts as a full scan (``head_uncovered`` is judged)
SINGLE_VIEW_MAX_FULL = 0.72
#: a cloud point this far from the body (metres) is not explained by it
FAR_M = 0.10
#: a head vertex with no cloud point this close (metres) is not covered
HEAD_COVER_M = 0.05
#: a cloud point this close to its convex hull (metres) lies on it
HULL_TOL_M = 0.01
#: joints whose vertices are the head / the hips and legs (by the largest skinning weight; SMPL-X joint names)
HEAD_JOINTS = ("head", "jaw", "left_eye_smplhf", "right_eye_smplhf")
LOWER_JOINTS = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
                "left_foot", "right_foot")


def body_part_masks(weights: np.ndarray, joint_names) -> tuple[np.ndarray, np.ndarray]:
    """(head [V], upper [V]) bools of a body model's vertices from its skinning weights [V,J] and joint names:
    the head (:data:`HEAD_JOINTS`) and everything above the hips (not :data:`LOWER_JOINTS`), each vertex by its
    largest weight."""
    names = np.asarray(list(joint_names))
    dom = names[np.asarray(weights).argmax(1)]
    return np.isin(dom, HEAD_JOINTS), ~np.isin(dom, LOWER_JOINTS)


def convex_share(points: np.ndarray, tol: float = HULL_TOL_M, probe: np.ndarray | None = None) -> float:
    """The share of a cloud's points [N,3] (or of ``probe`` [K,3], some of them) within ``tol`` (metres) of the
    cloud's convex hull's surface: 1.0 for a cloud on a box or a cylinder, and for a flat or degenerate cloud,
    whose hull has no inside."""
    from scipy.spatial import ConvexHull, QhullError

    p = np.asarray(points, dtype=np.float64)
    q = p if probe is None else np.asarray(probe, dtype=np.float64)
    try:
        eq = ConvexHull(p).equations  # [F,4]: unit outward normals and offsets, n.x + d <= 0 inside
    except (QhullError, ValueError):
        return 1.0
    depth = -(q @ eq[:, :3].T + eq[:, 3]).max(1)  # distance to the nearest facet's plane (>= 0 inside)
    return float((depth < tol).mean())


def _directions(count: int) -> np.ndarray:
    """[count,3] unit vectors spread over the sphere (a Fibonacci lattice: deterministic)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    phi = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def single_view_share(points: np.ndarray, directions: int = 42, pixel: float = 0.02, depth_tol: float = 0.03) -> float:
    """The largest share, over ``directions`` viewing directions, of a cloud's points [N,3] that are the nearest
    to the viewer in their ``pixel``-sized cell (within ``depth_tol``, metres) of an orthographic view: about 1
    for a single-view or depth-sensor cloud, about 0.5 for a full scan (its far side is hidden from any view)."""
    p = np.asarray(points, dtype=np.float64)
    d = _directions(directions)
    a = np.cross(d, np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(d, a)
    uv = np.floor(p @ np.concatenate([a, b]).T / pixel).astype(np.int64)  # [N, 2K] pixel coordinates
    uv -= uv.min(0)
    depth = p @ d.T  # [N,K], larger: nearer a viewer far out along +d
    K = len(d)
    best = 0.0
    for k in range(K):
        cell = uv[:, k] * (int(uv[:, K + k].max()) + 1) + uv[:, K + k]
        front = np.full(int(cell.max()) + 1, -np.inf)
        np.maximum.at(front, cell, depth[:, k])
        best = max(best, float((depth[:, k] >= front[cell] - depth_tol).mean()))
    return best


def not_human_measures(points: np.ndarray, vertices: np.ndarray, head: np.ndarray, upper: np.ndarray,
                       landmark_rms_m: float, max_points: int = 2000, seed: int = 0) -> dict[str, float]:
    """The not-a-human measures of one fit (see the module docstring): ``convex_share``, ``far_upper_share``,
    ``head_uncovered`` (NaN where the cloud is not a full scan), ``landmark_rms_m``, and ``single_view_share``
    (the full-scan test).

    Args:
        points: [N,3] the cloud, metres (the fit's frame).
        vertices: [V,3] the fitted body.
        head, upper: [V] bools, :func:`body_part_masks` of the body model.
        landmark_rms_m: the landmark fit's residual rms, metres.
        max_points: the shares of cloud points are counted on a seeded subset of this many (the hull, the
            single-view test and the head's cover use every point).
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    probe = p if len(p) <= max_points else p[np.random.default_rng(seed).choice(len(p), max_points, replace=False)]
    d, nearest = cKDTree(v).query(probe)
    view = single_view_share(p)
    head_open = head_uncovered(p, v[head]) if view < SINGLE_VIEW_MAX_FULL else float("nan")
    return {"convex_share": convex_share(p, probe=probe), "far_upper_share": float(((d > FAR_M) & upper[nearest]).mean()),
            "head_uncovered": head_open, "landmark_rms_m": float(landmark_rms_m), "single_view_share": view}


def head_uncovered(points: np.ndarray, head_vertices: np.ndarray, tree=None) -> float:
    """The share of a fitted body's head vertices [H,3] with no point of the cloud [N,3] within
    :data:`HEAD_COVER_M` (metres); NaN without head vertices. ``tree``: a ``cKDTree`` of ``points`` to reuse."""
    if len(head_vertices) == 0:
        return float("nan")
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(np.asarray(points, dtype=np.float64))
    dh, _ = tree.query(np.asarray(head_vertices, dtype=np.float64), distance_upper_bound=HEAD_COVER_M)
    return float((~np.isfinite(dh)).mean())


#: what each measure says when it exceeds its limit (for warnings)
_SAYS = {"convex_share": "{v:.0%} of the cloud lies on its convex hull (a box or a cylinder, not a person; limit {lim:.0%})",
         "far_upper_share": "{v:.0%} of the cloud is more than 10 cm from the fitted body beside its upper body (the body does "
                            "not explain the cloud: another person or an object; limit {lim:.0%})",
         "head_uncovered": "{v:.0%} of the fitted head has no scan point within 5 cm on a full scan (the head is in empty "
                           "space; limit {lim:.0%})",
         "landmark_rms_m": "the landmarks fit no body (rms {v:.3f} m; limit {lim:.2f} m)"}


def not_human_reasons(measures: dict[str, float], limits: dict[str, float] | None = None) -> list[str]:
    """One line per measure of :func:`not_human_measures` above its limit (empty: a plausible human), each
    naming the measure: ``"convex_share 1.00 > 0.9: ..."``."""
    lim = NOT_HUMAN_LIMITS if limits is None else limits
    out = []
    for name, limit in lim.items():
        v = measures.get(name, float("nan"))
        if v == v and v > limit:  # NaN: not judged
            out.append(f"{name} {v:.3g} > {limit:g}: " + _SAYS[name].format(v=v, lim=limit))
    return out
