"""Evaluation metrics: V2V and MPJPE per region under a named alignment, and plausibility.

Pure, batched numpy functions; **metres in, centimetres out** (every key ends in ``_cm``),
except shares (``outside_share``, a fraction in [0, 1]).

* **V2V [cm]**: mean Euclidean distance between predicted and ground-truth vertices of the same
  topology, over all vertices (``v2v_all_cm``) and per vertex region (``v2v_hands_cm``,
  ``v2v_head_cm``, ``v2v_body_cm``; the regions of ``model.regions``, see
  :data:`omnifit_data.body.REGION_RULE`). ``All`` is the vertex-count weighted mean of the regions.
* **MPJPE [cm]**: mean joint position error over the 55 SMPL-X joints and per joint region;
  ``mpjpe22_cm`` is the mean over the first 22 joints (pelvis to wrists), as ETCH reports it.
  Where the ground truth has SMPL joints only (``joints_kind="smpl24"``, CAPE) only ``mpjpe22_cm``
  is defined: SMPL's first 22 joints are SMPL-X's first 22.
* **Alignment**, always named (:data:`ALIGNMENTS`):

  - ``none`` (default, what ETCH and OmniFit report): the prediction as it is;
  - ``root`` (AGORA-style): each part is translated onto the ground truth at its root joint:
    body vertices and body joints on the pelvis, each hand (vertices and finger joints of that
    side) on its wrist, the head (vertices and head joints) on the neck;
  - ``procrustes``: the similarity transform (scale, rotation, translation) that best maps the
    predicted vertices onto the ground truth (least squares, Umeyama), applied to vertices and
    joints (joints alone where there are no vertices).
* **Plausibility** (``outside_share``): the share of predicted body vertices that lie outside the
  clothed surface by the winding-number test of
  :func:`omnifit_data.synth.clothing.report.winding_inside` and are more than
  :data:`OUTSIDE_TOLERANCE_M` from the surface's nearest vertex (uncovered skin *is* the surface).
  A body "fitted" by inflating it through the clothing scores high here even where its V2V looks
  acceptable.

Per-sample values are kept; :func:`summarize` gives mean, median, std and p90 over samples
(each sample's mean first, then over samples).
"""

from __future__ import annotations

import numpy as np

from omnifit_data.body.regions import BODY, HANDS, HEAD, REGION_RULE

__all__ = [
    "ALIGNMENTS",
    "METRICS",
    "METRIC_LABELS",
    "OUTSIDE_TOLERANCE_M",
    "PART_ROOTS",
    "REGION_RULE",
    "align",
    "outside_share",
    "per_vertex_errors",
    "procrustes_transform",
    "score_batch",
    "summarize",
]

ALIGNMENTS: tuple[str, ...] = ("none", "root", "procrustes")
REGIONS: tuple[str, ...] = ("all", "hands", "head", "body")
_CODES = {"hands": HANDS, "head": HEAD, "body": BODY}
#: SMPL-X joint ids: pelvis, neck, left wrist, right wrist (the ``root`` alignment's anchors)
PELVIS, NECK, LEFT_WRIST, RIGHT_WRIST = 0, 12, 20, 21
PART_ROOTS = {"body": "pelvis (joint 0)", "head": "neck (joint 12)", "left hand": "left wrist (joint 20)",
              "right hand": "right wrist (joint 21)"}
NUM_JOINTS = 55
OUTSIDE_TOLERANCE_M = 0.01

#: every per-sample metric key, in report order
METRICS: tuple[str, ...] = (
    *(f"v2v_{r}_cm" for r in REGIONS), *(f"mpjpe_{r}_cm" for r in REGIONS), "mpjpe22_cm", "outside_share")
METRIC_LABELS: dict[str, str] = {
    **{f"v2v_{r}_cm": f"V2V {r.capitalize()} [cm]" for r in REGIONS},
    **{f"mpjpe_{r}_cm": f"MPJPE {r.capitalize()} [cm]" for r in REGIONS},
    "mpjpe22_cm": "MPJPE-22 [cm]",
    "outside_share": "outside clothing [share]",
}


def _batch(a, name: str, last: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [B, N, 3] (or [N, 3]), got {list(a.shape)}")
    if last is not None and a.shape[1] != last:
        raise ValueError(f"{name} must have {last} points, got {a.shape[1]}")
    return a


def procrustes_transform(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Similarity transforms mapping ``source`` onto ``target`` (Umeyama, least squares).

    Args:
        source, target: BxNx3 corresponding points, metres.
    Returns:
        scale [B], rotation [B,3,3] (proper, det +1), translation [B,3] with
        ``target ≈ scale * source @ R.T + t``.
    """
    w = np.full(source.shape[1], 1.0 / source.shape[1])
    mu_s, mu_t = np.matmul(w, source)[:, None], np.matmul(w, target)[:, None]  # GEMV: faster than a strided mean
    xs, xt = source - mu_s, target - mu_t
    cov = np.matmul(xt.transpose(0, 2, 1), xs) / source.shape[1]  # BLAS, not einsum
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones_like(S)
    D[:, 2] = d
    R = (U * D[:, None, :]) @ Vt
    var_s = (xs * xs).sum((1, 2)) / source.shape[1]
    scale = (S * D).sum(1) / np.maximum(var_s, 1e-30)
    t = mu_t[:, 0] - scale[:, None] * np.matmul(R, mu_s[:, 0, :, None])[..., 0]
    return scale, R, t


def _joint_parts(num_joints: int) -> np.ndarray:
    """Per joint, the index of its root-alignment anchor: 0 pelvis, 1 neck, 2 left wrist, 3 right wrist."""
    from omnifit_data.body.regions import joint_regions

    jr = joint_regions()[:num_joints]
    part = np.zeros(num_joints, np.int64)
    part[jr == HEAD] = 1
    ids = np.arange(num_joints)
    part[(jr == HANDS) & (ids < 40)] = 2
    part[(jr == HANDS) & (ids >= 40)] = 3
    return part


def _vertex_parts(regions) -> np.ndarray:
    part = np.zeros(len(regions.vertex), np.int64)
    part[regions.vertex == HEAD] = 1
    hands = regions.vertex == HANDS
    part[hands & (regions.vertex_side >= 0)] = 2
    part[hands & (regions.vertex_side < 0)] = 3
    return part


def align(alignment: str, pred_vertices, gt_vertices, pred_joints, gt_joints, regions=None):
    """The prediction under an alignment (see the module docstring).

    Args:
        alignment: one of :data:`ALIGNMENTS`.
        pred_vertices, gt_vertices: BxVx3 metres, or None (joints only).
        pred_joints: Bx55x3 metres (or None); gt_joints: BxJx3 with J = 55 (SMPL-X) or 24 (SMPL:
            only the first 22 are used to anchor / align).
        regions: the body model's :class:`~omnifit_data.body.Regions` (``root`` with vertices).
    Returns:
        (pred_vertices, pred_joints) aligned, float64 (None where not given).
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment must be one of {list(ALIGNMENTS)}, got {alignment!r}")
    if alignment == "none":
        return pred_vertices, pred_joints
    if alignment == "root":
        if pred_joints is None or gt_joints is None:
            raise ValueError("alignment 'root' needs predicted and ground-truth joints")
        if gt_joints.shape[1] < NUM_JOINTS:  # SMPL joints: everything on the pelvis
            off = (gt_joints[:, PELVIS] - pred_joints[:, PELVIS])[:, None]
            return (None if pred_vertices is None else pred_vertices + off), pred_joints + off
        anchors = np.stack([gt_joints[:, k] - pred_joints[:, k] for k in (PELVIS, NECK, LEFT_WRIST, RIGHT_WRIST)], 1)
        pj = pred_joints + anchors[:, _joint_parts(pred_joints.shape[1])]
        pv = None
        if pred_vertices is not None:
            if regions is None:
                raise ValueError("alignment 'root' needs the body model's regions for vertices")
            pv = pred_vertices + anchors[:, _vertex_parts(regions)]
        return pv, pj
    # procrustes
    if pred_vertices is not None and gt_vertices is not None:
        s, R, t = procrustes_transform(pred_vertices, gt_vertices)
    else:
        n = min(22, gt_joints.shape[1])
        s, R, t = procrustes_transform(pred_joints[:, :n], gt_joints[:, :n])

    def apply(x):
        return None if x is None else s[:, None, None] * np.einsum("bvj,bij->bvi", x, R, optimize=True) + t[:, None]

    return apply(pred_vertices), apply(pred_joints)


def per_vertex_errors(pred_vertices, gt_vertices, pred_joints=None, gt_joints=None, regions=None,
                      alignment: str = "none") -> np.ndarray:
    """BxV per-vertex distances (metres) after ``alignment`` (for heat maps)."""
    pv, gv = _batch(pred_vertices, "pred_vertices"), _batch(gt_vertices, "gt_vertices")
    pj = None if pred_joints is None else _batch(pred_joints, "pred_joints")
    gj = None if gt_joints is None else _batch(gt_joints, "gt_joints")
    pv, _ = align(alignment, pv, gv, pj, gj, regions)
    return _dist(pv, gv)


def score_batch(pred_vertices, gt_vertices, pred_joints, gt_joints, regions, alignment: str = "none",
                joints_kind: str = "smplx55", per_vertex: bool = False):
    """Per-sample metrics of a batch, centimetres (see the module docstring).

    Args:
        pred_vertices: BxVx3 metres or None; gt_vertices: BxVx3 metres or None (V2V is NaN where
            either is missing).
        pred_joints: Bx55x3 metres or None; gt_joints: Bx55x3 (``smplx55``) or Bx24x3 (``smpl24``).
        regions: the body model's Regions (vertex and joint region codes).
        alignment: ``none`` | ``root`` | ``procrustes``.
        per_vertex: also return the BxV per-vertex distances (metres; None without vertices).
    Returns:
        {key: [B] float64} for every key of :data:`METRICS` except ``outside_share``; NaN where not
        defined. With ``per_vertex``: (that dict, BxV errors or None).
    """
    if joints_kind not in ("smplx55", "smpl24"):
        raise ValueError(f"joints_kind must be 'smplx55' or 'smpl24', got {joints_kind!r}")
    pv = None if pred_vertices is None else _batch(pred_vertices, "pred_vertices")
    gv = None if gt_vertices is None else _batch(gt_vertices, "gt_vertices")
    pj = None if pred_joints is None else _batch(pred_joints, "pred_joints")
    gj = None if gt_joints is None else _batch(gt_joints, "gt_joints", 55 if joints_kind == "smplx55" else 24)
    B = next(a.shape[0] for a in (pv, pj, gv, gj) if a is not None)
    if pv is not None and gv is not None and pv.shape != gv.shape:
        raise ValueError(f"pred_vertices {list(pv.shape)} and gt_vertices {list(gv.shape)} differ in shape")
    if pj is not None and pj.shape[1] != NUM_JOINTS:
        raise ValueError(f"pred_joints must have {NUM_JOINTS} joints, got {pj.shape[1]}")
    if alignment == "procrustes" and (pv is None or gv is None) and (pj is None or gj is None):
        alignment = "none"  # nothing to align on; every metric is NaN anyway
    if alignment != "none" and pj is None and pv is not None:
        raise ValueError(f"alignment {alignment!r} needs predicted joints")
    pv, pj = align(alignment, pv, gv if gv is not None else None, pj, gj, regions)
    nan = np.full(B, np.nan)
    out = {k: nan.copy() for k in METRICS if k != "outside_share"}
    e_m = None
    if pv is not None and gv is not None:
        e_m = _dist(pv, gv)
        out["v2v_all_cm"] = e_m.mean(1) * 100.0
        means = (e_m @ _region_weights(regions.vertex)) * 100.0  # B x 3 region means in one GEMM
        for k, (r, code) in enumerate(_CODES.items()):
            if (regions.vertex == code).any():
                out[f"v2v_{r}_cm"] = means[:, k]
    if pj is not None and gj is not None:
        if joints_kind == "smplx55":
            e = _dist(pj, gj) * 100.0
            out["mpjpe_all_cm"] = e.mean(1)
            for r, code in _CODES.items():
                out[f"mpjpe_{r}_cm"] = e[:, regions.joint == code].mean(1)
            out["mpjpe22_cm"] = e[:, :22].mean(1)
        else:
            out["mpjpe22_cm"] = _dist(pj[:, :22], gj[:, :22]).mean(1) * 100.0
    return (out, e_m) if per_vertex else out


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """...xN Euclidean distances of ...xNx3 arrays (einsum: several times faster than a norm over the last axis of 3)."""
    d = a - b
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def _region_weights(codes: np.ndarray) -> np.ndarray:
    """Vx3 columns averaging over each region of ``_CODES`` (zero columns for empty regions)."""
    w = np.zeros((len(codes), len(_CODES)))
    for k, code in enumerate(_CODES.values()):
        m = codes == code
        if m.any():
            w[m, k] = 1.0 / m.sum()
    return w


def outside_share(body_vertices, surface_vertices, surface_faces, tolerance: float = OUTSIDE_TOLERANCE_M,
                  vertex_ids=None) -> float:
    """Share of body vertices outside the clothed surface (winding number, see the module docstring).

    Args:
        body_vertices: Vx3 predicted body, metres.
        surface_vertices, surface_faces: the clothed surface (Vc x 3 metres, Fc x 3).
        tolerance: vertices within this distance (metres) of the surface's nearest vertex are
            never counted (uncovered skin lies on the surface).
        vertex_ids: optional subset of body vertices to test (e.g. a fixed, evenly spread subset
            for speed); the share is over the subset.
    Returns:
        fraction in [0, 1].
    """
    from scipy.spatial import cKDTree

    from omnifit_data.synth.clothing.report import winding_inside

    v = np.asarray(body_vertices, np.float64)
    if vertex_ids is not None:
        v = v[np.asarray(vertex_ids)]
    if len(v) == 0:
        raise ValueError("outside_share: no body vertices")
    sv = np.asarray(surface_vertices, np.float64)
    far = cKDTree(sv).query(v)[0] > tolerance
    if not far.any():
        return 0.0
    inside = winding_inside(sv, np.asarray(surface_faces), v[far])
    return float((~inside).sum() / len(v))


def summarize(values) -> dict[str, float | int | None]:
    """mean, median, std, p90 and n over the finite per-sample values (None when there are none)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": None, "median": None, "std": None, "p90": None, "n": 0}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "std": float(a.std()),
            "p90": float(np.percentile(a, 90)), "n": int(a.size)}
