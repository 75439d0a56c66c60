"""Folders of fits in the batch command's layout (``fits.json`` + per scan ``params.npz``, ``body.obj``,
``summary.json``, ``review.npz``), made from the real open body model, for the review page's tests.

Each fitted scan is a posed, turned and shifted open-model body; its "scan" is a cloud sampled from that body
(a good fit) or from a perturbed copy: the body turned 180° about its up axis (``flipped``), mirrored left/right
(``swapped``) or displaced (``shifted``). ``review.npz`` holds the cloud and each point's distance to the
fitted body's surface, as the contract says; the row's cloud measures are computed from them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

KINDS = ("good", "flipped", "swapped", "shifted")
FAR_M = 0.05


def _rotvec_matrix(r):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(r, np.float64)).as_matrix()


def posed_body(model, seed: int, z_up: bool = False):
    """(params dict of flat float32 arrays, vertices [V,3] float64): a seeded pose, yaw and shift of the open model."""
    import torch

    from omnifit_data.body.params import BodyParams

    rng = np.random.default_rng(seed)
    p = model.zero_params(1)
    arrays = {k: v.copy() for k, v in p.to_numpy().items()}
    arrays["body_pose"] = rng.normal(0, 0.15, arrays["body_pose"].shape).astype(np.float32)
    arrays["body_pose"][0, 45:48] = [0, 0, -0.9 + rng.normal(0, 0.3)]  # left shoulder down (an asymmetric pose)
    arrays["betas"][0, :4] = rng.normal(0, 1.0, 4)
    yaw = _rotvec_matrix([0, rng.uniform(-np.pi, np.pi), 0])
    R = (_rotvec_matrix([-np.pi / 2, 0, 0]) if z_up else np.eye(3)) @ yaw  # a Z-up scan: the body lies in its frame
    from scipy.spatial.transform import Rotation

    arrays["global_orient"] = Rotation.from_matrix(R).as_rotvec()[None].astype(np.float32)
    arrays["transl"] = rng.uniform(-1.0, 1.0, (1, 3)).astype(np.float32)
    params = BodyParams.from_numpy(arrays, num_betas=p.betas.shape[1], num_expression=p.expression.shape[1])
    with torch.no_grad():
        verts = model(params).vertices[0].double().numpy()
    return params, verts


def perturbed(verts: np.ndarray, kind: str, up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """The body the scan is sampled from: ``verts`` as is, turned 180° about ``up``, mirrored along ``left``, or shifted."""
    c = verts.mean(0)
    if kind == "good":
        return verts
    if kind == "flipped":
        R = _rotvec_matrix(np.pi * up)
        return (verts - c) @ R.T + c
    if kind == "swapped":
        x = (verts - c) @ left
        return verts - 2 * x[:, None] * left[None]
    if kind == "shifted":
        return verts + 0.12 * left
    raise ValueError(kind)


def write_folder(out: Path, specs: list[dict], model, points: int = 2048, exact: bool = True) -> dict:
    """Write ``out`` in the contract's layout. ``specs``: per scan {"input", "kind"} (one of :data:`KINDS`, or
    "failed" with an "error"), optional "seed", "z_up", "spread_median_cm", "residual_rms_cm". Returns fits.json."""
    import trimesh

    from omnifit_data.body.fileio import write_json
    from omnifit_data.body.surface import closest_points

    faces = np.asarray(model.faces, np.int64)
    rows = []
    for k, s in enumerate(specs):
        rel = s["input"].replace(".", "_")
        base = {"input": s["input"], "output": rel, "status": "ok", "error": "", "units": "m", "extent_m": None,
                "points": None, "points_from": None, "spread_median_cm": None, "residual_rms_cm": None,
                "residual_median_cm": None, "cloud_far_share": None, "cloud_distance_median_cm": None, "retried": None,
                "refined": None, "implausible": None, "warnings": [], "seconds": None, "input_sha256": None,
                "options_hash": "0" * 64, "reused": False}
        if s["kind"] == "failed":
            rows.append({**base, "output": "", "status": "failed", "error": s["error"]})
            continue
        params, verts = posed_body(model, s.get("seed", k), s.get("z_up", False))
        R = _rotvec_matrix(params.global_orient.reshape(3).double().numpy())
        src = perturbed(verts, s["kind"], R[:, 1], R[:, 0])
        cloud, _ = trimesh.sample.sample_surface(trimesh.Trimesh(src, faces, process=False), points, seed=k)
        cloud = cloud + np.random.default_rng(k).normal(0, 0.003, cloud.shape)
        if exact:
            _, dist = closest_points(cloud, verts, faces)
        else:  # the nearest vertex: close enough where only the page's speed is measured
            from scipy.spatial import cKDTree

            dist = cKDTree(verts).query(cloud)[0]
        folder = out / rel
        folder.mkdir(parents=True, exist_ok=True)
        params.save_npz(folder / "params.npz")
        (folder / "body.obj").write_text(trimesh.exchange.obj.export_obj(
            trimesh.Trimesh(verts.astype(np.float32), faces, process=False), include_normals=False, include_texture=False))
        np.savez(folder / "review.npz", points=cloud.astype(np.float32), distance=dist.astype(np.float32))
        rms = s.get("residual_rms_cm", float(np.sqrt(np.mean(np.minimum(dist, 0.3) ** 2)) * 100))
        row = {**base, "extent_m": round(float(np.linalg.norm(np.ptp(cloud, 0))), 4), "points": points,
               "points_from": "mesh", "spread_median_cm": s.get("spread_median_cm", 1.0 + 0.01 * k),
               "residual_rms_cm": rms, "residual_median_cm": rms * 0.8, "cloud_far_share": float((dist > FAR_M).mean()),
               "cloud_distance_median_cm": float(np.median(dist) * 100), "retried": False, "refined": False,
               "implausible": bool(rms > 6.0), "seconds": 0.05, "input_sha256": f"{k:064x}"}
        write_json(folder / "summary.json", {"input": s["input"], "kind": "scan", "residual_cm": {"rms": rms}})
        rows.append(row)
    fits = {"schema": 1, "command": "omnifit fit scan scans --out " + str(out), "options": {}, "options_hash": "0" * 64,
            "rows": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "fits.json").write_text(json.dumps(fits, indent=2))
    return fits
