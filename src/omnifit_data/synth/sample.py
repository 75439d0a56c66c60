"""One synthetic sample from one integer seed (DESIGN.md §3).

``make_sample(seed, config, body_model) -> Sample`` is a pure function of the seed
and the config: the same inputs give bitwise-identical arrays in any process.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["Sample", "make_sample"]


@dataclasses.dataclass
class Sample:
    """Everything one training or evaluation example needs. Metres, world frame.

    Attributes:
        points_full: Nx3 float32 points on the clothed surface.
        normals_full: Nx3 float32 unit normals of those points.
        colors_full: Nx3 uint8 RGB colours of those points.
        points_partial: Npx3 float32 points on the surfaces visible from ``view_dir``.
        view_dir: 3 float32 unit direction from the body towards the partial-view viewer.
        image: HxWx3 uint8 orthographic front render of the clothed human.
        mask: HxW bool foreground mask of ``image``.
        camera: orthographic camera: ``center`` [3], ``half_extent`` (metres), ``direction`` [3], ``up`` [3],
            ``resolution`` [2].
        landmarks: Mx3 float32 ground-truth landmark positions (body vertices at the landmark ids).
        joints: 55x3 float32 posed joints.
        vertices: Vx3 float32 posed body vertices.
        params: SMPL-X parameters, flat float32 arrays keyed by SMPL-X names (``betas [S]``,
            ``global_orient [3]``, ``body_pose [63]``, ``left_hand_pose [45]``, ``right_hand_pose [45]``,
            ``jaw_pose [3]``, ``leye_pose [3]``, ``reye_pose [3]``, ``expression [E]``, ``transl [3]``).
        norm_center: 3 float32 centre of the [-0.9, 0.9] normalisation.
        norm_scale: float32 factor S that restores metric size, ``X = X_norm * S + norm_center``.
        meta: JSON-serialisable dict: id, seed, preset, garments, generator version, ...
        clothed_mesh: optional ``(vertices [Vc,3] f32, faces [Fc,3] i64, colors [Vc,3] u8)``, on request only.
    """

    points_full: np.ndarray
    normals_full: np.ndarray
    colors_full: np.ndarray
    points_partial: np.ndarray
    view_dir: np.ndarray
    image: np.ndarray
    mask: np.ndarray
    camera: dict[str, Any]
    landmarks: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray
    params: dict[str, np.ndarray]
    norm_center: np.ndarray
    norm_scale: np.float32
    meta: dict[str, Any]
    clothed_mesh: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def make_sample(seed: int, config: Any, body_model: Any) -> Sample:  # pragma: no cover - filled in by the synthesis issue
    raise NotImplementedError("synthesis is being built (issue: synthetic clothed humans)")
