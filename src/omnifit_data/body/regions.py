"""Body / head / hands labels for vertices and joints.

The rule, the same for the open model and for real SMPL-X:

* joints: **head** = {head, jaw, left eye, right eye}; **hands** = the 30 finger
  joints; **body** = the other 21 (pelvis to neck, collars, shoulders, elbows,
  wrists);
* vertices: the region of the joint with the largest skinning weight, except
  that a vertex dominated by a wrist counts as **hands** (the palm).

Reports state this rule next to every per-region metric.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from omnifit_data.body.skeleton import JOINT_NAMES

__all__ = ["REGION_NAMES", "REGION_RULE", "Regions", "joint_regions", "compute_regions"]

REGION_NAMES: tuple[str, ...] = ("body", "head", "hands")
BODY, HEAD, HANDS = 0, 1, 2
REGION_RULE = (
    "joints: head = head, jaw, eyes; hands = 30 finger joints; body = the other 21. "
    "vertices: region of the joint with the largest skinning weight; wrist-dominated vertices count as hands."
)
_HEAD_JOINTS = {"head", "jaw", "left_eye_smplhf", "right_eye_smplhf"}
_WRISTS = {"left_wrist", "right_wrist"}


@dataclasses.dataclass(frozen=True)
class Regions:
    """Region codes (index into ``names``).

    Attributes:
        vertex: V int64 region code per vertex.
        joint: 55 int64 region code per joint.
        vertex_side: V int8, +1 left / -1 right / 0 centre for hand vertices' side (0 elsewhere).
        names: ("body", "head", "hands").
    """

    vertex: np.ndarray
    joint: np.ndarray
    vertex_side: np.ndarray
    names: tuple[str, ...] = REGION_NAMES

    def vertex_mask(self, name: str) -> np.ndarray:
        return self.vertex == self.code(name)

    def joint_mask(self, name: str) -> np.ndarray:
        return self.joint == self.code(name)

    def code(self, name: str) -> int:
        if name not in self.names:
            raise KeyError(f"unknown region '{name}'; valid: {list(self.names)}")
        return self.names.index(name)

    def hand_side_counts(self) -> dict[str, int]:
        hands = self.vertex == HANDS
        return {"left": int((hands & (self.vertex_side > 0)).sum()), "right": int((hands & (self.vertex_side < 0)).sum())}


def joint_regions() -> np.ndarray:
    """55 region codes of the SMPL-X joints."""
    codes = np.full(len(JOINT_NAMES), BODY, dtype=np.int64)
    for j, name in enumerate(JOINT_NAMES):
        if name in _HEAD_JOINTS:
            codes[j] = HEAD
        elif j >= 25:
            codes[j] = HANDS
    return codes


def compute_regions(weights: np.ndarray) -> Regions:
    """Regions from VxJ skinning weights by the rule above."""
    jr = joint_regions()
    dominant = np.asarray(weights)[:, : len(JOINT_NAMES)].argmax(axis=1)
    vertex = jr[dominant].copy()
    wrist_ids = [JOINT_NAMES.index(w) for w in sorted(_WRISTS)]
    vertex[np.isin(dominant, wrist_ids)] = HANDS
    side = np.zeros(len(dominant), dtype=np.int8)
    names = np.asarray(JOINT_NAMES)[dominant]
    side[np.char.startswith(names, "left_")] = 1
    side[np.char.startswith(names, "right_")] = -1
    side[vertex != HANDS] = 0
    return Regions(vertex=vertex, joint=jr, vertex_side=side)
