"""SMPL-X parameters and body outputs, with ``.npz`` (de)serialisation.

Parameter names are SMPL-X's. On disk they are flat float32 arrays, the layout
AGORA and BEDLAM users already read: ``body_pose [B,63]``, ``left_hand_pose
[B,45]``, ``global_orient [B,3]`` and so on. In memory poses keep a joint axis
(``body_pose [B,21,3]``), so that per-joint code never reshapes by hand.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

__all__ = ["POSE_JOINTS", "PARAM_NAMES", "BodyParams", "BodyOutput"]

#: number of joints of each pose parameter, in SMPL-X order of the full pose
POSE_JOINTS: dict[str, int] = {
    "global_orient": 1,
    "body_pose": 21,
    "jaw_pose": 1,
    "leye_pose": 1,
    "reye_pose": 1,
    "left_hand_pose": 15,
    "right_hand_pose": 15,
}
PARAM_NAMES: tuple[str, ...] = (
    "betas",
    "global_orient",
    "body_pose",
    "left_hand_pose",
    "right_hand_pose",
    "jaw_pose",
    "leye_pose",
    "reye_pose",
    "expression",
    "transl",
)


@dataclasses.dataclass
class BodyParams:
    """A batch of SMPL-X parameters (axis-angle, radians; translation in metres).

    Attributes:
        betas: BxS shape coefficients.
        global_orient: Bx1x3 root orientation.
        body_pose: Bx21x3 body joints.
        left_hand_pose, right_hand_pose: Bx15x3 finger joints (full axis-angle, no PCA).
        jaw_pose, leye_pose, reye_pose: Bx1x3.
        expression: BxE expression coefficients.
        transl: Bx3 translation, metres.
    """

    betas: torch.Tensor
    global_orient: torch.Tensor
    body_pose: torch.Tensor
    left_hand_pose: torch.Tensor
    right_hand_pose: torch.Tensor
    jaw_pose: torch.Tensor
    leye_pose: torch.Tensor
    reye_pose: torch.Tensor
    expression: torch.Tensor
    transl: torch.Tensor

    def __post_init__(self) -> None:
        b = self.betas.shape[0]
        for name in PARAM_NAMES:
            t = getattr(self, name)
            if not isinstance(t, torch.Tensor):
                raise TypeError(f"BodyParams.{name} must be a torch.Tensor, got {type(t).__name__}")
            if name in POSE_JOINTS:
                want = (b, POSE_JOINTS[name], 3)
                if t.ndim == 2 and t.shape[1] == POSE_JOINTS[name] * 3:
                    t = t.reshape(want)
                    setattr(self, name, t)
                if tuple(t.shape) != want:
                    raise ValueError(f"BodyParams.{name} must have shape {list(want)}, got {list(t.shape)}")
            elif name == "transl":
                if tuple(t.shape) != (b, 3):
                    raise ValueError(f"BodyParams.transl must have shape [{b}, 3], got {list(t.shape)}")
            elif t.ndim != 2 or t.shape[0] != b:
                raise ValueError(f"BodyParams.{name} must have shape [{b}, K], got {list(t.shape)}")

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def zeros(
        cls,
        batch_size: int,
        num_betas: int,
        num_expression: int,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> BodyParams:
        """All-zero parameters: mean shape, neutral expression, rest pose at the origin."""
        kw = {"dtype": dtype, "device": device}
        fields = {
            "betas": torch.zeros(batch_size, num_betas, **kw),
            "expression": torch.zeros(batch_size, num_expression, **kw),
            "transl": torch.zeros(batch_size, 3, **kw),
        }
        for name, nj in POSE_JOINTS.items():
            fields[name] = torch.zeros(batch_size, nj, 3, **kw)
        return cls(**fields)

    @classmethod
    def from_full_pose(
        cls, full_pose: torch.Tensor, betas: torch.Tensor, expression: torch.Tensor, transl: torch.Tensor
    ) -> BodyParams:
        """Split a Bx55x3 full pose (SMPL-X joint order) into named parameters."""
        fields: dict[str, torch.Tensor] = {"betas": betas, "expression": expression, "transl": transl}
        start = 0
        for name, nj in POSE_JOINTS.items():
            fields[name] = full_pose[:, start : start + nj]
            start += nj
        return cls(**fields)

    # -- views ------------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.betas.shape[0]

    def full_pose(self) -> torch.Tensor:
        """Bx55x3 axis-angle pose in SMPL-X joint order."""
        return torch.cat([getattr(self, name) for name in POSE_JOINTS], dim=1)

    def map(self, fn) -> BodyParams:
        """Apply ``fn`` to every tensor (e.g. ``lambda t: t.to(device)``)."""
        return BodyParams(**{name: fn(getattr(self, name)) for name in PARAM_NAMES})

    def to(self, *args, **kwargs) -> BodyParams:
        return self.map(lambda t: t.to(*args, **kwargs))

    def detach(self) -> BodyParams:
        return self.map(lambda t: t.detach())

    def __getitem__(self, index) -> BodyParams:
        """Select batch entries; an int keeps a batch of one."""
        if isinstance(index, int):
            index = slice(index, index + 1) if index != -1 else slice(-1, None)
        return self.map(lambda t: t[index])

    @staticmethod
    def cat(items: list[BodyParams]) -> BodyParams:
        return BodyParams(**{n: torch.cat([getattr(p, n) for p in items]) for n in PARAM_NAMES})

    # -- files ------------------------------------------------------------------------------
    def to_numpy(self) -> dict[str, np.ndarray]:
        """Flat float32 arrays keyed by SMPL-X names (``body_pose`` as [B,63], ...)."""
        out = {}
        for name in PARAM_NAMES:
            t = getattr(self, name).detach().cpu().to(torch.float32)
            out[name] = t.reshape(t.shape[0], -1).numpy()
        return out

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` with flat SMPL-X keys, atomically."""
        from omnifit_data.body.fileio import atomic_write

        path = Path(path)
        arrays = self.to_numpy()
        with atomic_write(path) as f:
            np.savez(f, **arrays)
        return path

    @classmethod
    def from_numpy(
        cls,
        arrays: dict[str, np.ndarray],
        num_betas: int | None = None,
        num_expression: int | None = None,
        source: str = "<arrays>",
        dtype: torch.dtype = torch.float32,
    ) -> BodyParams:
        """Build from flat arrays. Missing keys are zero; betas/expression are cut or
        zero-padded to ``num_betas`` / ``num_expression`` when those are given."""
        def get(name: str) -> np.ndarray | None:
            if name not in arrays:
                return None
            a = np.asarray(arrays[name])
            if not np.issubdtype(a.dtype, np.number):
                raise ValueError(f"{source}: field '{name}' is not numeric (dtype {a.dtype})")
            if a.ndim == 1:
                a = a[None]
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{source}: field '{name}' contains NaN or infinite values")
            return a

        present = [get(n) for n in PARAM_NAMES]
        batch = next((a.shape[0] for a in present if a is not None), None)
        if batch is None:
            raise ValueError(f"{source}: no SMPL-X parameter found (expected some of {list(PARAM_NAMES)})")
        fields: dict[str, torch.Tensor] = {}
        for name, a in zip(PARAM_NAMES, present):
            if a is not None and a.shape[0] != batch:
                raise ValueError(f"{source}: field '{name}' has batch {a.shape[0]}, expected {batch}")
            if name in POSE_JOINTS:
                n = POSE_JOINTS[name] * 3
                if a is None:
                    a = np.zeros((batch, n))
                a = a.reshape(batch, -1)
                if a.shape[1] != n:
                    hint = " (PCA hand poses must be converted to full axis-angle first)" if "hand" in name else ""
                    raise ValueError(f"{source}: field '{name}' has {a.shape[1]} values per sample, expected {n}{hint}")
                fields[name] = torch.as_tensor(a.reshape(batch, -1, 3), dtype=dtype)
            elif name == "transl":
                a = np.zeros((batch, 3)) if a is None else a.reshape(batch, -1)
                if a.shape[1] != 3:
                    raise ValueError(f"{source}: field 'transl' has {a.shape[1]} values, expected 3")
                fields[name] = torch.as_tensor(a, dtype=dtype)
            else:
                want = num_betas if name == "betas" else num_expression
                a = np.zeros((batch, want or 0)) if a is None else a.reshape(batch, -1)
                if want is not None:
                    if a.shape[1] > want:
                        a = a[:, :want]
                    elif a.shape[1] < want:
                        a = np.concatenate([a, np.zeros((batch, want - a.shape[1]))], axis=1)
                fields[name] = torch.as_tensor(a, dtype=dtype)
        return cls(**fields)

    @classmethod
    def load_npz(
        cls,
        path: str | os.PathLike,
        num_betas: int | None = None,
        num_expression: int | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> BodyParams:
        """Read an ``.npz`` of flat SMPL-X keys (extra keys are ignored)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"parameter file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except ValueError as e:
            raise ValueError(f"{path}: not a plain-array .npz ({e})") from e
        except Exception as e:  # zipfile.BadZipFile, OSError, ...
            raise ValueError(f"{path}: cannot read as .npz ({e})") from e
        return cls.from_numpy(arrays, num_betas, num_expression, source=str(path), dtype=dtype)


@dataclasses.dataclass
class BodyOutput:
    """A posed batch of bodies.

    Attributes:
        vertices: BxVx3 posed vertices, metres (V may be a subset, see ``forward_subset``).
        joints: Bx55x3 posed joints, metres.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
