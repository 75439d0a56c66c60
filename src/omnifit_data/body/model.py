"""``BodyModel``: one forward for every SMPL-X-layout model file.

The open model and a real ``SMPLX_NEUTRAL.npz``/``.pkl`` go through the same
code. Two things make it fast:

* joints are regressed from precomputed joint blend shapes
  (``J_regressor @ shapedirs``), so no full-resolution vertex pass is needed
  to find them, and forward kinematics runs one batched step per tree level;
* :meth:`BodyModel.forward_subset` skins only the vertices asked for (e.g. 600
  landmarks), which is what fitting calls thousands of times. All-zero pose
  correctives (the open model has none) are skipped.
"""

from __future__ import annotations

import dataclasses
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from omnifit_data.body import lbs
from omnifit_data.body.fileio import sha256_arrays
from omnifit_data.body.modelfile import ModelFileError, read_model_file
from omnifit_data.body.params import BodyOutput, BodyParams
from omnifit_data.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

__all__ = ["BodyModel"]

SHAPE_SLOTS = 300  # SMPL-X: shapedirs holds 300 shape then 100 expression slots
EXPRESSION_SLOTS = 100
DEFAULT_MAX_BETAS = 16
DEFAULT_MAX_EXPRESSION = 10


@dataclasses.dataclass
class _Subset:
    """Buffers of a vertex subset (``ids is None`` for all vertices)."""

    ids: torch.Tensor | None
    v_template_t: torch.Tensor  # 3xM
    dirs_t: torch.Tensor  # Kx(3M), coordinate-major (all x, then all y, then all z)
    posedirs_t: torch.Tensor | None  # Px(3M), coordinate-major
    weights_t: torch.Tensor  # JxM


def _nonzero_columns(dirs: np.ndarray) -> int:
    """Number of leading columns of a Vx3xK array up to the last non-zero one."""
    if dirs.shape[-1] == 0:
        return 0
    nz = np.flatnonzero(np.abs(dirs).reshape(-1, dirs.shape[-1]).max(0) > 0)
    return int(nz[-1]) + 1 if nz.size else 0


class BodyModel(torch.nn.Module):
    """An SMPL-X-layout body model.

    Args:
        arrays: the model file's fields (see :mod:`omnifit_data.body.modelfile`).
        source: where they came from (used in error messages and ``info``).
        num_betas: shape components to use; default: the non-zero ones, at most 16.
        num_expression: expression components; default: the non-zero ones, at most 10.
        dtype: float32 (default) or float64.

    Attributes:
        faces: Fx3 int64 numpy triangles.
        joint_names: the 55 SMPL-X joint names.
        parents: 55 parent indices (LongTensor, -1 for the pelvis).
        num_betas, num_expression, num_vertices: sizes.
        checksum: sha256 of the model's arrays (format independent: .npz and .pkl agree).
    """

    def __init__(
        self,
        arrays: dict[str, Any],
        source: str = "<arrays>",
        num_betas: int | None = None,
        num_expression: int | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.source = source
        a = {k: np.asarray(v) for k, v in arrays.items() if isinstance(v, np.ndarray | list | tuple) or np.isscalar(v)}
        v_template = self._field(a, "v_template", ndim=2, last=3).astype(np.float64)
        V = v_template.shape[0]
        faces = self._field(a, "f", ndim=2, last=3).astype(np.int64)
        if faces.min() < 0 or faces.max() >= V:
            raise ModelFileError(f"{source}: field 'f' indexes vertices outside [0, {V})")
        shapedirs = self._field(a, "shapedirs", ndim=3, first=V)  # cast only the slots used, below
        if shapedirs.shape[1] != 3:
            raise ModelFileError(f"{source}: field 'shapedirs' must be [V,3,C], got {list(shapedirs.shape)}")
        J_reg = self._field(a, "J_regressor", ndim=2).astype(np.float64)
        if J_reg.shape[1] != V or J_reg.shape[0] < NUM_JOINTS:
            raise ModelFileError(f"{source}: field 'J_regressor' must be [55,{V}], got {list(J_reg.shape)} (an SMPL-X-layout "
                                 "model has 55 joints; SMPL's 24 serve as a target topology only: "
                                 "omnifit_data.body.correspond.Template.from_smpl_file)")
        J_reg = J_reg[:NUM_JOINTS]
        weights = self._field(a, "weights", ndim=2, first=V).astype(np.float64)
        if weights.shape[1] < NUM_JOINTS:
            raise ModelFileError(f"{source}: field 'weights' must be [{V},55], got {list(weights.shape)}")
        weights = weights[:, :NUM_JOINTS]
        kintree = self._field(a, "kintree_table", ndim=2)
        parents = kintree[0, :NUM_JOINTS].astype(np.int64)
        parents[0] = -1
        if tuple(parents.tolist()) != PARENTS:
            raise ModelFileError(f"{source}: field 'kintree_table' is not the SMPL-X kinematic tree: an SMPL-X-layout "
                                 "model is needed (SMPLX_NEUTRAL/MALE/FEMALE.npz or .pkl of the smplx package; an SMPL file "
                                 "serves as a target topology only: omnifit_data.body.correspond.Template.from_smpl_file)")

        # SMPL-X lays out 300 shape then 100 expression slots; older files 10 + 10.
        C = shapedirs.shape[2]
        if C >= SHAPE_SLOTS + EXPRESSION_SLOTS:
            shape_part, expr_part = shapedirs[:, :, :SHAPE_SLOTS], shapedirs[:, :, SHAPE_SLOTS:]
        elif C >= 20:
            shape_part, expr_part = shapedirs[:, :, :10], shapedirs[:, :, 10:20]
        else:
            shape_part, expr_part = shapedirs, shapedirs[:, :, :0]
        avail_b, avail_e = _nonzero_columns(shape_part), _nonzero_columns(expr_part)
        nb = min(avail_b, DEFAULT_MAX_BETAS) if num_betas is None else int(num_betas)
        ne = min(avail_e, DEFAULT_MAX_EXPRESSION) if num_expression is None else int(num_expression)
        if not 0 <= nb <= shape_part.shape[2]:
            raise ValueError(f"{source}: num_betas={nb}, the file has {shape_part.shape[2]} shape slots")
        if not 0 <= ne <= expr_part.shape[2]:
            raise ValueError(f"{source}: num_expression={ne}, the file has {expr_part.shape[2]} expression slots")
        dirs = np.concatenate([shape_part[:, :, :nb], expr_part[:, :, :ne]], axis=2).astype(np.float64)

        posedirs = a.get("posedirs")
        if posedirs is not None:
            P = 9 * (NUM_JOINTS - 1)
            if posedirs.ndim == 2 and posedirs.shape == (P, 3 * V):  # already flattened (smplx's in-memory layout)
                posedirs = posedirs.T.reshape(V, 3, P)
            if posedirs.shape != (V, 3, P):
                raise ModelFileError(f"{source}: field 'posedirs' must be [{V},3,{P}], got {list(posedirs.shape)}")
            posedirs = posedirs.astype(np.float64) if np.any(posedirs) else None

        self.num_betas, self.num_expression, self.num_vertices = nb, ne, V
        self.faces = faces
        self.joint_names = JOINT_NAMES
        self._extra = {k: v for k, v in a.items() if k.startswith("omnifit_")}  # keep no copy of the big arrays
        self.checksum = sha256_arrays(
            {
                "v_template": v_template.astype(np.float32),
                "f": faces,
                "shapedirs": np.ascontiguousarray(shapedirs, dtype=np.float32),
                "J_regressor": J_reg.astype(np.float32),
                "weights": weights.astype(np.float32),
                "kintree_table": parents,
                **({"posedirs": posedirs.astype(np.float32)} if posedirs is not None else {}),
            }
        )

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, dtype=dtype)

        self.register_buffer("v_template", t(v_template), persistent=False)
        self.register_buffer("dirs", t(dirs), persistent=False)
        self.register_buffer("J_regressor", t(J_reg), persistent=False)
        self.register_buffer("weights", t(weights), persistent=False)
        self.register_buffer("J_template", t(J_reg @ v_template), persistent=False)
        self.register_buffer("J_dirs", t(np.einsum("jv,vck->jck", J_reg, dirs)), persistent=False)
        self.register_buffer("posedirs", None if posedirs is None else t(posedirs), persistent=False)
        self.register_buffer("parents", torch.as_tensor(parents), persistent=False)
        self.register_buffer("faces_tensor", torch.as_tensor(faces), persistent=False)
        self._levels = lbs.kinematic_levels(self.parents)
        self._subsets: dict[bytes, _Subset] = {}

    # -- construction helpers -----------------------------------------------------------------
    def _field(self, a: dict[str, np.ndarray], name: str, ndim: int, last: int | None = None, first: int | None = None) -> np.ndarray:
        if name not in a:
            raise ModelFileError(f"{self.source}: missing field '{name}'")
        x = a[name]
        if x.ndim != ndim or (last is not None and x.shape[-1] != last) or (first is not None and x.shape[0] != first):
            want = "x".join(["?"] * ndim)
            raise ModelFileError(f"{self.source}: field '{name}' has shape {list(x.shape)}, expected {want}"
                                 + (f" with last dim {last}" if last else "") + (f" and first dim {first}" if first else ""))
        if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
            raise ModelFileError(f"{self.source}: field '{name}' contains NaN or infinite values")
        return x

    @classmethod
    def from_file(cls, path: str | os.PathLike, **kwargs: Any) -> BodyModel:
        """Load an SMPL-X-layout ``.npz`` or ``.pkl`` file."""
        return cls(read_model_file(path), source=str(Path(path)), **kwargs)

    def _apply(self, fn, recurse=True):  # dtype/device moves invalidate cached subsets
        self._subsets = {}
        out = super()._apply(fn, recurse)
        self._levels = [lv.to(self.parents.device) for lv in self._levels]
        return out

    # -- properties -----------------------------------------------------------------------------
    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def device(self) -> torch.device:
        return self.v_template.device

    @property
    def has_pose_correctives(self) -> bool:
        return self.posedirs is not None

    @property
    def extra(self) -> dict[str, np.ndarray]:
        """Fields of the file beyond the SMPL-X layout (e.g. ``omnifit_*`` metadata of the open model)."""
        return self._extra

    @cached_property
    def regions(self):
        """Body / head / hands labels of every vertex and joint (see :mod:`omnifit_data.body.regions`)."""
        from omnifit_data.body.regions import compute_regions

        return compute_regions(self.weights.detach().cpu().numpy())

    def zero_params(self, batch_size: int = 1) -> BodyParams:
        """Zero parameters of this model's sizes, dtype and device."""
        return BodyParams.zeros(batch_size, self.num_betas, self.num_expression, self.dtype, self.device)

    def landmarks(self, count: int = 600, allocation: dict[str, int] | None = None, seed: int = 0):
        """Dense landmark set (see :func:`omnifit_data.body.landmarks.select_landmarks`)."""
        from omnifit_data.body.landmarks import select_landmarks

        return select_landmarks(self, count=count, allocation=allocation, seed=seed)

    # -- forward --------------------------------------------------------------------------------
    def _subset(self, vertex_ids: torch.Tensor | np.ndarray | list[int] | None) -> _Subset:
        if vertex_ids is None:
            key = b"all"
        else:
            ids = torch.as_tensor(vertex_ids, dtype=torch.long).reshape(-1).cpu()
            key = ids.numpy().tobytes()
        sub = self._subsets.get(key)
        if sub is not None:
            return sub
        if vertex_ids is None:
            idx = None
            vt, dirs, w, pd = self.v_template, self.dirs, self.weights, self.posedirs
        else:
            if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_vertices):
                raise IndexError(f"vertex ids must lie in [0, {self.num_vertices}), got range [{int(ids.min())}, {int(ids.max())}]")
            idx = ids.to(self.device)
            vt, dirs, w = self.v_template[idx], self.dirs[idx], self.weights[idx]
            pd = None if self.posedirs is None else self.posedirs[idx]
        # coordinate-major copies (see lbs.skin_vertices_cm)
        cm = lambda a: a.permute(2, 1, 0).reshape(a.shape[-1], -1).contiguous()  # noqa: E731 - Mx3xK -> Kx(3M)
        sub = _Subset(idx, vt.T.contiguous(), cm(dirs), None if pd is None else cm(pd), w.T.contiguous())
        if len(self._subsets) > 16:
            self._subsets.clear()
        self._subsets[key] = sub
        return sub

    def _coeffs(self, params: BodyParams) -> torch.Tensor:
        nb, ne = params.betas.shape[1], params.expression.shape[1]
        if nb > self.num_betas or ne > self.num_expression:
            raise ValueError(
                f"params have {nb} betas / {ne} expression coefficients; this model uses "
                f"{self.num_betas} / {self.num_expression} (load it with num_betas=..., num_expression=...)"
            )
        B = params.batch_size
        z = params.betas.new_zeros
        parts = [params.betas, z(B, self.num_betas - nb), params.expression, z(B, self.num_expression - ne)]
        return torch.cat(parts, dim=1)

    def rest_joints(self, coeffs: torch.Tensor) -> torch.Tensor:
        """Bx55x3 rest-pose joints for BxK shape+expression coefficients."""
        return self.J_template + torch.einsum("bk,jck->bjc", coeffs, self.J_dirs)

    def rest_vertices(self, params: BodyParams) -> torch.Tensor:
        """BxVx3 shaped vertices in the rest pose (no pose, no translation)."""
        return self.v_template + lbs.blend_shapes(self._coeffs(params), self.dirs)

    def _forward(self, params: BodyParams, sub: _Subset) -> BodyOutput:
        if params.betas.dtype != self.dtype:
            params = params.to(self.dtype)
        coeffs = self._coeffs(params)
        rot = lbs.batch_rodrigues(params.full_pose())
        joints, _, rel = lbs.batch_rigid_transform(rot, self.rest_joints(coeffs), self.parents, self._levels)
        return self._skin(sub, coeffs, rot, joints, rel, params.transl)

    def _skin(self, sub: _Subset, coeffs, rot, joints, rel, transl) -> BodyOutput:
        B = coeffs.shape[0]
        vt = sub.v_template_t + (coeffs @ sub.dirs_t).view(B, 3, -1)  # Bx3xM
        if sub.posedirs_t is not None:
            vt = vt + (lbs.pose_features(rot) @ sub.posedirs_t).view(vt.shape)
        verts = (lbs.skin_vertices_cm(vt, sub.weights_t, rel) + transl.unsqueeze(-1)).transpose(1, 2).contiguous()
        return BodyOutput(vertices=verts, joints=joints + transl.unsqueeze(1))

    def forward_with_transforms(
        self, params: BodyParams, rot_mats: torch.Tensor, joints: torch.Tensor, rel_transforms: torch.Tensor
    ) -> BodyOutput:
        """:meth:`forward` for a caller that already has the forward kinematics of ``params``
        (e.g. a solver's last iterate): local rotations Bx55x3x3, posed joints Bx55x3 without
        translation and rest-to-posed transforms Bx55x3x4, as :func:`lbs.batch_rigid_transform`
        gives them. Only the shape blend and the skinning are evaluated."""
        if params.betas.dtype != self.dtype:
            params = params.to(self.dtype)
        cast = {"dtype": self.dtype, "device": self.device}
        return self._skin(self._subset(None), self._coeffs(params), rot_mats.to(**cast), joints.to(**cast),
                          rel_transforms.to(**cast), params.transl)

    def forward(self, params: BodyParams) -> BodyOutput:
        """Pose the full body: vertices BxVx3 and joints Bx55x3, metres."""
        return self._forward(params, self._subset(None))

    def forward_subset(self, params: BodyParams, vertex_ids: torch.Tensor | np.ndarray | list[int]) -> BodyOutput:
        """Pose only ``vertex_ids`` (M ids): vertices BxMx3 equal ``forward(params).vertices[:, ids]``;
        joints are the full Bx55x3. The subset's buffers are cached per id set."""
        return self._forward(params, self._subset(vertex_ids))

    # -- export ---------------------------------------------------------------------------------
    def stature(self, params: BodyParams | None = None) -> torch.Tensor:
        """B statures (rest-pose extent along Y, metres); zero shape if ``params`` is None."""
        params = params if params is not None else self.zero_params(1)
        v = self.rest_vertices(params)
        return v[..., 1].amax(1) - v[..., 1].amin(1)

    def info(self) -> dict[str, Any]:
        """Summary for ``omnifit body info``."""
        regions = self.regions
        counts = {name: int((regions.vertex == i).sum()) for i, name in enumerate(regions.names)}
        side = regions.hand_side_counts()
        return {
            "source": self.source,
            "vertices": self.num_vertices,
            "faces": int(self.faces.shape[0]),
            "joints": NUM_JOINTS,
            "num_betas": self.num_betas,
            "num_expression": self.num_expression,
            "pose_correctives": self.has_pose_correctives,
            "region_vertices": counts,
            "hand_vertices": side,
            "stature_zero_shape_m": round(float(self.stature()[0]), 4),
            "checksum": self.checksum,
        }
