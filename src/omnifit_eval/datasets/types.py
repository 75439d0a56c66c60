"""What an evaluation split hands a method and a metric: :class:`EvalSample` and :class:`Split`.

Every split source (the pinned synthetic splits, the CAPE and 4D-DRESS adapters) produces
these two types, so methods, metrics and reports never look at a dataset's own layout.
Units are metres everywhere; ``EvalSample.scale`` / ``center`` restore metres for the
``-scaled`` splits, whose input cloud is renormalised to [-0.9, 0.9].
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["JOINTS_KINDS", "SOURCES", "EvalSample", "Split"]

#: joints_kind values: the 55 SMPL-X joints, or the 24 SMPL joints (CAPE ships SMPL registrations only)
JOINTS_KINDS = ("smplx55", "smpl24")
SOURCES = ("synthetic", "cape", "4ddress")


@dataclasses.dataclass
class EvalSample:
    """One evaluation example. Metres, float32.

    Attributes:
        id: unique within the split and stable across runs (``"000017"``, ``"00122/longshort_ATUsquat/000123"``).
        points: Nx3 the method's input cloud (full, partial, depth, renormalised, ... as the split says).
        vertices: Vx3 ground-truth body in the split's body model, or None (not available).
        joints: Jx3 ground-truth joints: [55,3] SMPL-X joints or [24,3] SMPL joints, see ``joints_kind``; or None.
        joints_kind: ``"smplx55"`` or ``"smpl24"``.
        landmarks: Mx3 ground-truth landmarks at ``Split.landmark_ids`` (synthetic splits only), or None.
        params: ground-truth SMPL-X parameters, flat float32 arrays by SMPL-X name
            (``betas [S]``, ``global_orient [3]``, ``body_pose [63]``, ...), or None.
        surface: the clothed surface ``(vertices [Vc,3] f32 m, faces [Fc,3] int64)`` for the
            plausibility metric, or None.
        scale: the factor that restores metres for ``-scaled`` splits
            (``X_m = X_norm * scale + center``); 1.0 otherwise.
        center: 3 float32, zeros unless ``-scaled``.
        meta: JSON-serialisable facts: preset, seed, garments, source file, ...
    """

    id: str
    points: np.ndarray
    vertices: np.ndarray | None
    joints: np.ndarray | None
    joints_kind: str
    landmarks: np.ndarray | None
    params: dict[str, np.ndarray] | None
    surface: tuple[np.ndarray, np.ndarray] | None
    scale: float = 1.0
    center: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3, np.float32))
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.joints_kind not in JOINTS_KINDS:
            raise ValueError(f"EvalSample {self.id}: field 'joints_kind' must be one of {JOINTS_KINDS}, got {self.joints_kind!r}")
        p = np.asarray(self.points)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"EvalSample {self.id}: field 'points' must be [N,3], got {list(p.shape)}")


@dataclasses.dataclass
class Split:
    """A named, pinned list of evaluation samples, read lazily.

    Attributes:
        name: e.g. ``"synth-cape-v1-mini-partial"``.
        sha256: the split's identity, as pinned in the repository: for a synthetic split the sha256 of its
            pin file (spec and per-sample fingerprints, the same on every machine); for a real dataset of
            its frame selection (see :mod:`omnifit_eval.datasets.registry`).
        source: ``"synthetic"``, ``"cape"`` or ``"4ddress"``.
        body_model: the ground truth's body model spec (``"open"`` or a path); ``body_model_checksum`` its checksum.
        landmark_ids: M int64 vertex ids of ``EvalSample.landmarks``, or None.
        root: the folder the split's files are in.
        notes: what the split does and does not score (e.g. CAPE: "SMPL joints only"), for reports.
        protocol: ``"paper"`` or ``"etch"`` for the real splits (see :mod:`~omnifit_eval.datasets.protocols`),
            ``""`` for synthetic ones.
        options: the reader options the split was made with (JSON-able; part of a run's cache key).
        gt_regions: the ground truth's vertex regions where its topology is not the body model's
            (protocol ``etch``: SMPL), else None.
    """

    name: str
    sha256: str
    source: str
    body_model: str
    body_model_checksum: str
    landmark_ids: np.ndarray | None
    root: Path
    notes: tuple[str, ...] = ()
    protocol: str = ""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    gt_regions: Any = dataclasses.field(default=None, repr=False)
    _ids: list[str] = dataclasses.field(default_factory=list, repr=False)
    _load: Callable[[int], EvalSample] | None = dataclasses.field(default=None, repr=False)
    _load_gt: Callable[[int], EvalSample] | None = dataclasses.field(default=None, repr=False)
    _check: Callable[[int], list[str]] | None = dataclasses.field(default=None, repr=False)
    _to_gt_topology: Callable[[np.ndarray, Any], np.ndarray] | None = dataclasses.field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, i: int) -> EvalSample:
        if isinstance(i, bool) or not isinstance(i, int | np.integer):
            raise TypeError(f"split {self.name}: index must be an integer, got {type(i).__name__}")
        n = len(self._ids)
        if not -n <= i < n:
            raise IndexError(f"split {self.name}: index {i} out of range (0..{n - 1})")
        if self._load is None:
            raise ValueError(f"split {self.name} has no sample reader")
        return self._load(int(i) % n)

    def __iter__(self) -> Iterator[EvalSample]:
        for i in range(len(self)):
            yield self[i]

    def ids(self) -> list[str]:
        """Sample ids in split order."""
        return list(self._ids)

    def _index(self, i: int) -> int:
        n = len(self._ids)
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not -n <= i < n:
            raise IndexError(f"split {self.name}: index {i!r} out of range (0..{n - 1})")
        return int(i) % n

    def ground_truth(self, i: int) -> EvalSample:
        """Sample ``i`` for scoring: ground truth and meta, without the (costly) input cloud where the
        split can skip it (``points`` is then empty); else the full sample."""
        if self._load_gt is None:
            return self[i]
        return self._load_gt(self._index(i))

    def check(self, i: int) -> list[str]:
        """Read and check every file of sample ``i`` (raises on a problem); returns warnings. Splits without
        a checker load the sample."""
        if self._check is None:
            self[i]
            return []
        return list(self._check(self._index(i)))

    @property
    def carries_to_gt(self) -> bool:
        """True when predictions must be carried to the ground truth's topology before V2V (protocol ``etch``)."""
        return self._to_gt_topology is not None

    def to_gt_topology(self, pred_vertices: np.ndarray, model) -> np.ndarray:
        """BxVx3 predicted vertices of ``model`` in the ground truth's topology (the identity unless ``etch``)."""
        if self._to_gt_topology is None:
            return pred_vertices
        return self._to_gt_topology(pred_vertices, model)
