"""The SMPL-X skeleton: 55 joint names and the kinematic tree."""

from __future__ import annotations

__all__ = ["JOINT_NAMES", "PARENTS", "NUM_JOINTS", "HAND_FINGERS"]

HAND_FINGERS = ("index", "middle", "pinky", "ring", "thumb")

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
    "left_eye_smplhf", "right_eye_smplhf",
) + tuple(
    f"{side}_{finger}{k}" for side in ("left", "right") for finger in HAND_FINGERS for k in (1, 2, 3)
)

#: parent of each joint; -1 for the pelvis (SMPL-X's kintree_table[0])
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)
NUM_JOINTS = 55
assert len(JOINT_NAMES) == NUM_JOINTS and len(PARENTS) == NUM_JOINTS
