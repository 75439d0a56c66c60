"""A light, deterministic stand-in for ``make_sample`` used by the shard/pipeline tests.

It returns a :class:`~omnifit_data.synth.sample.Sample` with the declared shapes and dtypes,
drawn from ``numpy.random.default_rng(seed)`` (points on a seeded ellipsoid, so normals are
true unit normals). It exercises the storage layer and the executors without the cost of
real synthesis; the acceptance tests that need real samples use the real generator.
Config keys (all optional): ``num_points``, ``num_points_partial``, ``image_size``,
``num_landmarks``, ``sleep`` (seconds per sample, to give crash tests time to strike), ``preset`` (copied into meta).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from omnifit_data.synth.sample import Sample

GENERATOR_VERSION = "fake-1"


def make_sample(seed: int, config: Any, body_model: Any) -> Sample:
    cfg = dict(config or {})
    N = int(cfg.get("num_points", 256))
    Np = int(cfg.get("num_points_partial", 128))
    R = int(cfg.get("image_size", 16))
    M = int(cfg.get("num_landmarks", 24))
    if cfg.get("sleep"):
        time.sleep(float(cfg["sleep"]))
    rng = np.random.default_rng(seed)
    V = int(body_model.num_vertices)
    S, E = int(body_model.num_betas), int(body_model.num_expression)
    axes = np.array([0.25, 0.85, 0.15]) * rng.uniform(0.9, 1.1)
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = u * axes
    nrm = u / axes**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    view = rng.normal(size=3)
    view /= np.linalg.norm(view)
    vis = pts[(nrm @ view) > 0]
    partial = vis[rng.integers(0, len(vis), Np)]
    verts = rng.normal(scale=0.3, size=(V, 3)).astype(np.float32)
    params = {
        "betas": rng.normal(size=S), "global_orient": rng.normal(scale=0.2, size=3),
        "body_pose": rng.normal(scale=0.2, size=63), "left_hand_pose": rng.normal(scale=0.2, size=45),
        "right_hand_pose": rng.normal(scale=0.2, size=45), "jaw_pose": rng.normal(scale=0.1, size=3),
        "leye_pose": np.zeros(3), "reye_pose": np.zeros(3), "expression": rng.normal(size=E),
        "transl": rng.normal(scale=0.1, size=3),
    }
    joints = rng.normal(scale=0.3, size=(55, 3)).astype(np.float32)
    joints[0] = params["transl"] + np.array([0.0, 0.9, 0.0])
    img = rng.integers(0, 256, size=(R, R, 3), dtype=np.uint8)
    mask = rng.random((R, R)) > 0.5
    garments = [str(g) for g in rng.choice(["tshirt", "trousers", "dress", "jacket", "shorts"], size=2, replace=False)]
    return Sample(
        points_full=pts.astype(np.float32), normals_full=nrm.astype(np.float32),
        colors_full=rng.integers(0, 256, size=(N, 3), dtype=np.uint8), points_partial=partial.astype(np.float32),
        view_dir=view.astype(np.float32), image=img, mask=mask,
        camera={"center": [0.0, 0.0, 0.0], "half_extent": 1.0, "direction": [0.0, 0.0, -1.0], "up": [0.0, 1.0, 0.0],
                "resolution": [R, R]},
        landmarks=verts[rng.integers(0, V, M)], joints=joints, vertices=verts,
        params={k: v.astype(np.float32) for k, v in params.items()},
        norm_center=np.zeros(3, np.float32), norm_scale=np.float32(1.0),
        meta={"id": f"fake-{seed}", "seed": int(seed), "preset": str(cfg.get("preset", "fake")), "garments": garments,
              "stature": float(1.5 + 0.4 * rng.random()), "pose_family": str(rng.choice(["standing", "walking", "sitting"])),
              "visible_share": float(len(vis) / N), "generator_version": GENERATOR_VERSION},
    )
