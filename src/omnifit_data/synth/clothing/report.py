"""Clothing statistics: is the body under the clothes, how thick are the garments.

Definitions (used in tests, benchmarks and reports):

* **covered body vertices**: body vertices under a body-topology garment (final offset
  >= :data:`COVERED_MIN_OFFSET_M`) plus those hidden inside a skirt / dress / coat tube.
  Uncovered skin *is* the clothed surface, so it is neither inside nor outside and is not counted.
* **outside share**: the fraction of covered body vertices that lie outside the clothed surface:
  an Embree inside test (through trimesh) against the closed refined clothed surface, and, for
  tube-covered vertices, against the tube closed by a cap at the waist and at the hem. The test
  is the winding number (:func:`winding_inside`): where the posed body presses into itself
  (armpits, crossed legs) two closed pieces of cloth overlap, and plain ray parity
  (:func:`contains`, trimesh ``contains_points``) calls the doubly covered body points outside;
  the parity share is reported too (``outside_share_parity``).
* **body-to-cloth distance**: for each covered body vertex, the distance to the nearest vertex of
  the clothed mesh (the refined mesh has ~1 cm edges, so this is within a few mm of the
  point-to-surface distance).
* **offset per garment**: the final outward offset of the refined vertices a garment owns (for a
  tube: the body-to-cloth distance of the vertices it hides).
"""

from __future__ import annotations

import numpy as np

__all__ = ["COVERED_MIN_OFFSET_M", "contains", "winding_inside", "dressing_stats", "clothing_report", "measure_preset"]

COVERED_MIN_OFFSET_M = 0.002


def contains(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bools: points inside the closed mesh by ray parity (Embree via trimesh + embreex)."""
    import trimesh

    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    return trimesh.ray.ray_pyembree.RayMeshIntersector(mesh).contains_points(np.asarray(points, np.float64))


_DIRS = np.array([[0.4395064455, 0.617598629942, 0.652231566745], [-0.58, 0.31, -0.75], [0.21, -0.93, 0.30]])


def winding_inside(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bools: points whose winding number w.r.t. the outward-oriented mesh is >= 1.

    The winding number along a ray is the count of exits minus entries (the sign of the ray
    direction against each hit face's normal); it is the median over three ray directions
    (Embree via trimesh, all hits). Unlike ray parity it stays right where closed pieces overlap
    (e.g. a sleeve pressed into the torso's cloth): such points are inside the union.
    """
    import trimesh

    points = np.asarray(points, np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    rays = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    fn = mesh.face_normals
    w = np.zeros((len(_DIRS), len(points)))
    for k, d in enumerate(_DIRS):
        d = d / np.linalg.norm(d)
        tri, ray, _ = rays.intersects_id(points, np.tile(d, (len(points), 1)), multiple_hits=True, return_locations=True)
        np.add.at(w[k], ray, np.sign(fn[tri] @ d))
    return np.median(w, axis=0) >= 0.5


def dressing_stats(layers) -> dict:
    """Statistics of one :class:`~omnifit_data.synth.clothing.dressing.DressLayers` (see the module docstring)."""
    from scipy.spatial import cKDTree

    V = len(layers.body_vertices)
    off = layers.offset[:V]
    cov = (off >= COVERED_MIN_OFFSET_M) & ~layers.tube_covered
    body = layers.body_vertices
    inside_off = winding_inside(layers.surface_vertices, layers.surface_faces, body[cov])
    n_out = int((~inside_off).sum())
    n_out_parity = int((~contains(layers.surface_vertices, layers.surface_faces, body[cov])).sum())
    tube_ids = np.flatnonzero(layers.tube_covered)
    if layers.tube is not None and tube_ids.size:
        tv, tf = layers.tube.closed()
        inside_t = winding_inside(tv, tf, body[tube_ids])
        n_out_t = int((~inside_t).sum())
    else:
        n_out_t = 0
    n_cov = int(cov.sum()) + int(tube_ids.size)
    tree = cKDTree(layers.mesh.vertices.astype(np.float64))
    all_cov = np.flatnonzero(cov | layers.tube_covered)
    dist = tree.query(body[all_cov])[0] if all_cov.size else np.zeros(0)
    garments = {}
    for gi, g in enumerate(layers.parts, start=1):
        sel = layers.owner == gi
        vals = layers.offset[sel]
        if layers.tube is not None and layers.mesh.meta.get("tube") == g and tube_ids.size:
            d_t = cKDTree(layers.tube.vertices).query(body[tube_ids])[0]
            vals = np.concatenate([vals, d_t])
        garments[g] = {"mean_offset_m": float(vals.mean()) if vals.size else None,
                       "max_offset_m": float(vals.max()) if vals.size else None, "n": int(vals.size)}
    return {
        "covered": n_cov,
        "outside": n_out + n_out_t,
        "outside_share": (n_out + n_out_t) / max(n_cov, 1),
        "outside_offset": n_out,
        "outside_share_parity": (n_out_parity + n_out_t) / max(n_cov, 1),
        "outside_tube": n_out_t,
        "mean_body_to_cloth_m": float(dist.mean()) if dist.size else 0.0,
        "garments": garments,
        "clothed_vertices": int(len(layers.mesh.vertices)),
        "clothed_faces": int(len(layers.mesh.faces)),
    }


def clothing_report(items, preset: str | None = None, num_samples: int = 8, seeds=None, pose_preset: str = "daily") -> dict:
    """Aggregate :func:`dressing_stats` dicts (or ``DressLayers``) over samples.

    ``clothing_report(body_model, preset, num_samples=8)`` (a body model first) dresses
    ``num_samples`` random people (seeds 0..n-1 or ``seeds``) with :func:`measure_preset` instead.

    Returns:
        {"samples", "outside_share" (pooled over all covered vertices), "outside_share_max"
        (worst sample), "mean_body_to_cloth_m", "garments": {name: {"mean_offset_m",
        "max_offset_m", "samples"}}}; offsets in metres (reports print them in cm).
    """
    if hasattr(items, "checksum"):
        if preset is None:
            raise ValueError("clothing_report(body_model, preset): preset is required")
        return measure_preset(items, preset, range(int(num_samples)) if seeds is None else seeds, pose_preset)
    stats = [s if isinstance(s, dict) else dressing_stats(s) for s in items]
    if not stats:
        raise ValueError("clothing_report: no samples")
    cov = sum(s["covered"] for s in stats)
    out = sum(s["outside"] for s in stats)
    out_par = sum(s["outside_share_parity"] * s["covered"] for s in stats)
    g: dict[str, dict] = {}
    for s in stats:
        for name, d in s["garments"].items():
            if d["mean_offset_m"] is None:
                continue
            e = g.setdefault(name, {"sum": 0.0, "n": 0, "max": 0.0, "samples": 0})
            e["sum"] += d["mean_offset_m"] * d["n"]
            e["n"] += d["n"]
            e["max"] = max(e["max"], d["max_offset_m"])
            e["samples"] += 1
    return {
        "samples": len(stats),
        "outside_share": out / max(cov, 1),
        "outside_share_max": max(s["outside_share"] for s in stats),
        "outside_share_parity": out_par / max(cov, 1),
        "mean_body_to_cloth_m": float(np.mean([s["mean_body_to_cloth_m"] for s in stats])),
        "garments": {k: {"mean_offset_m": v["sum"] / max(v["n"], 1), "max_offset_m": v["max"], "samples": v["samples"]}
                     for k, v in sorted(g.items())},
    }


def measure_preset(body_model, preset: str, seeds, pose_preset: str = "daily", per_sample: bool = False) -> dict:
    """Dress ``len(seeds)`` random people of a clothing preset and return :func:`clothing_report`
    (shapes from :func:`~omnifit_data.synth.shapes.sample_betas`, poses from
    :func:`~omnifit_data.synth.poses.sample_pose` with the self-intersection test)."""
    import torch

    from omnifit_data.body.params import BodyParams
    from omnifit_data.synth.clothing.dressing import dress_layers
    from omnifit_data.synth.clothing.garments import sample_outfit
    from omnifit_data.synth.poses import sample_expression, sample_pose
    from omnifit_data.synth.shapes import sample_betas

    stats = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        betas = sample_betas(rng, body_model)
        pose = sample_pose(rng, pose_preset, body_model)
        expr = sample_expression(rng, body_model.num_expression)
        outfit = sample_outfit(rng, preset)
        t = lambda a: torch.as_tensor(np.asarray(a)[None], dtype=body_model.dtype)  # noqa: E731
        params = BodyParams.from_full_pose(t(pose.full_pose), t(betas), t(expr), torch.zeros(1, 3, dtype=body_model.dtype))
        st = dressing_stats(dress_layers(rng, outfit, body_model, params))
        st.update(seed=int(seed), family=pose.family, outfit=list(outfit.garments))
        stats.append(st)
    rep = clothing_report(stats)
    if per_sample:
        rep["per_sample"] = stats
    return rep
