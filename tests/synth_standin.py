"""Shared helpers of the synthesis tests: the body model to test on and a naked-body stand-in
for a clothed mesh (the sampling stages accept any :class:`ClothedMesh`)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from omnifit_data.body import OPEN_MODEL_PATH, load_body_model
from omnifit_data.synth.mesh import ClothedMesh

TINY = Path(__file__).parent / "fixtures" / "tiny_smplx.npz"


@functools.cache
def model():
    """The open model when it is built, else the tiny fixture."""
    return load_body_model("open") if Path(OPEN_MODEL_PATH).exists() else load_body_model(TINY)


def posed_params(m, yaw: float = 0.7, seed: int = 0):
    """Some non-trivial float32 parameters: a yaw, arms lowered, a bent knee."""
    import torch

    p = m.zero_params(1)
    g = torch.Generator().manual_seed(seed)
    p.global_orient[0, 0] = torch.tensor([0.0, yaw, 0.0])
    p.body_pose[0, 15, 2] = -1.1  # left shoulder down
    p.body_pose[0, 16, 2] = 1.1  # right shoulder down
    p.body_pose[0, 3, 0] = 0.6  # left knee
    p.betas[0] = 0.5 * torch.randn(m.num_betas, generator=g)
    return p


def naked(m, params) -> ClothedMesh:
    """The posed body as a 'clothed' mesh with skin colour and a darker head."""
    import torch

    with torch.no_grad():
        v = m(params).vertices[0].numpy().astype(np.float32)
    col = np.tile(np.array([[205, 160, 130]], np.uint8), (len(v), 1))
    col[m.regions.vertex == 1] = [90, 60, 40]
    return ClothedMesh(vertices=v, faces=m.faces.astype(np.int64), vertex_colors=col,
                       face_part=np.zeros(len(m.faces), np.int16), parts=(), meta={"standin": "naked body"})
