"""Natural full-body poses without mocap: authored key poses, slerp blends, noise in limits.

Convention (SMPL-X, relative to the T-pose rest): Y up, the body faces +Z, its left is +X;
every joint's local frame equals the world frame at rest, so one authoring rule holds for
all joints:

* flexion of spine / neck / head (bend forward) is ``+X``; a hip's flexion (thigh forward)
  is ``-X``; a knee's flexion (shin back) is ``+X``; plantar flexion of an ankle is ``+X``;
* a left elbow bends with ``-Y``, a right one with ``+Y``; lowering a left arm from the
  T-pose is ``-Z``, a right one ``+Z`` (mirroring negates the Y and Z components);
* finger curl of the left hand is ``-Z`` (the palm faces ``-Y`` at rest).

A sample (:func:`sample_pose`): pick a pose family of the preset, slerp joint by joint between
two of its key poses (in ``diverse`` sometimes across families), mirror left/right half the
time, add Gaussian noise, clip every joint to its anatomical box (:data:`JOINT_LIMITS`), add a
hand pose from :data:`HAND_POSES` blended with noise, small jaw/eye variation, a uniform yaw and
a small pitch/roll. With a body model given, samples whose limbs pass deep into other body
parts are rejected (:class:`SelfIntersectionTest`) and redrawn from the same generator.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from omnifit_data.body.skeleton import JOINT_NAMES, NUM_JOINTS

__all__ = [
    "POSE_PRESETS",
    "KeyPose",
    "KEY_POSES",
    "POSE_FAMILIES",
    "HAND_POSES",
    "JOINT_LIMITS",
    "PoseSample",
    "sample_pose",
    "sample_expression",
    "mirror_pose",
    "within_limits",
    "SelfIntersectionTest",
    "self_intersection_test",
]

POSE_PRESETS: tuple[str, ...] = ("daily", "diverse", "hard")
J = {name: i for i, name in enumerate(JOINT_NAMES)}
NUM_BODY = 22  # pelvis (root tilt) + 21 body joints
_D = np.pi / 180.0


# ---------------------------------------------------------------------------------------------
# authoring helpers (degrees, anatomical terms -> local axis-angle)
# ---------------------------------------------------------------------------------------------
def _rv(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """Axis-angle of extrinsic rotations about X then Y then Z (degrees)."""
    return Rotation.from_euler("xyz", [x, y, z], degrees=True).as_rotvec()


def _hip(flex: float = 0.0, abd: float = 0.0, rot: float = 0.0, side: int = 1) -> np.ndarray:
    """Hip: ``flex`` thigh forward, ``abd`` outward, ``rot`` external (toes out). side +1 left."""
    r = Rotation.from_euler("x", -flex, degrees=True) * Rotation.from_euler("z", side * abd, degrees=True) \
        * Rotation.from_euler("y", side * rot, degrees=True)
    return r.as_rotvec()


def _arm(down: float = 80.0, fwd: float = 0.0, twist: float = 0.0, side: int = 1) -> np.ndarray:
    """Shoulder: upper arm pointing ``down`` degrees below horizontal (negative: above),
    swung ``fwd`` degrees from lateral towards the front (90 = straight ahead), then twisted
    about its own axis (``twist`` > 0 turns the elbow crease up/forward)."""
    rest = np.array([side * 1.0, 0.0, 0.0])
    cd, sd = np.cos(down * _D), np.sin(down * _D)
    d = np.array([side * cd * np.cos(fwd * _D), -sd, cd * np.sin(fwd * _D)])
    axis = np.cross(rest, d)
    s, c = np.linalg.norm(axis), float(rest @ d)
    swing = Rotation.from_rotvec(axis / s * np.arctan2(s, c)) if s > 1e-9 else Rotation.identity()
    tw = Rotation.from_rotvec(d * (side * twist * _D))
    return (tw * swing).as_rotvec()


def _elbow(flex: float = 0.0, twist: float = 0.0, side: int = 1) -> np.ndarray:
    return _rv(x=side * twist, y=-side * flex)


def _collar(up: float = 0.0, fwd: float = 0.0, side: int = 1) -> np.ndarray:
    return _rv(y=-side * fwd, z=side * up)


def _wrist(flex: float = 0.0, dev: float = 0.0, side: int = 1) -> np.ndarray:
    """``flex`` palm-ward (down at rest), ``dev`` towards the thumb (forward at rest)."""
    return _rv(y=-side * dev, z=-side * flex)


def _axial(flex: float = 0.0, lat: float = 0.0, twist: float = 0.0) -> np.ndarray:
    """Spine / neck / head: ``flex`` forward, ``lat`` bend to the left, ``twist`` turn to the left."""
    return _rv(x=flex, y=twist, z=-lat)


@dataclasses.dataclass(frozen=True)
class KeyPose:
    """One authored key pose.

    Attributes:
        family: pose family (e.g. "walking").
        body: 22x3 float64 axis-angle: the root's tilt (index 0; yaw is sampled separately) and
            the 21 body joints, SMPL-X order, relative to the T-pose rest.
        hands: preferred hand pose names (left, right) from :data:`HAND_POSES`.
    """

    family: str
    body: np.ndarray
    hands: tuple[str, str] = ("relaxed", "relaxed")


def _key(family: str, hands=("relaxed", "relaxed"), root=(0.0, 0.0, 0.0), spine=(0.0, 0.0, 0.0),
         neck=(0.0, 0.0, 0.0), head=(0.0, 0.0, 0.0), legs=None, arms=None, **sided) -> KeyPose:
    """Build a key pose. ``spine`` (flex, lat, twist) is spread over spine1-3; ``sided`` holds
    left/right entries ``l_hip=(flex, abd, rot)``, ``l_knee=flex``, ``l_ankle=(plantar, inv)``,
    ``l_collar=(up, fwd)``, ``l_arm=(down, fwd, twist)``, ``l_elbow=(flex, twist)``,
    ``l_wrist=(flex, dev)`` (and ``r_...``). ``legs``/``arms`` give both sides at once."""
    body = np.zeros((NUM_BODY, 3))
    body[0] = _rv(*root)
    sp = np.asarray(spine, dtype=float) / 3.0
    for j in ("spine1", "spine2", "spine3"):
        body[J[j]] = _axial(*sp)
    body[J["neck"]] = _axial(*neck)
    body[J["head"]] = _axial(*head)
    if legs is not None:
        for k, v in legs.items():
            sided.setdefault("l_" + k, v)
            sided.setdefault("r_" + k, v)
    if arms is not None:
        for k, v in arms.items():
            sided.setdefault("l_" + k, v)
            sided.setdefault("r_" + k, v)
    sided.setdefault("l_arm", (75.0, 5.0, 0.0))
    sided.setdefault("r_arm", (75.0, 5.0, 0.0))
    sided.setdefault("l_elbow", (10.0, 0.0))
    sided.setdefault("r_elbow", (10.0, 0.0))
    for key, val in sided.items():
        pre, part = key.split("_", 1)
        side, sname = (1, "left") if pre == "l" else (-1, "right")
        v = tuple(np.atleast_1d(np.asarray(val, dtype=float)))
        if part == "hip":
            body[J[f"{sname}_hip"]] = _hip(*v, side=side)
        elif part == "knee":
            body[J[f"{sname}_knee"]] = _rv(x=v[0])
        elif part == "ankle":
            body[J[f"{sname}_ankle"]] = _rv(x=v[0], z=-side * (v[1] if len(v) > 1 else 0.0))
        elif part == "collar":
            body[J[f"{sname}_collar"]] = _collar(*v, side=side)
        elif part == "arm":
            body[J[f"{sname}_shoulder"]] = _arm(*v, side=side)
        elif part == "elbow":
            body[J[f"{sname}_elbow"]] = _elbow(*v, side=side)
        elif part == "wrist":
            body[J[f"{sname}_wrist"]] = _wrist(*v, side=side)
        else:
            raise ValueError(f"unknown key-pose part '{key}'")
    return KeyPose(family, body, tuple(hands))


# ---------------------------------------------------------------------------------------------
# the key-pose library
# ---------------------------------------------------------------------------------------------
def _library() -> dict[str, KeyPose]:
    k: dict[str, KeyPose] = {}
    # standing
    k["t_pose"] = _key("standing", hands=("flat", "flat"), l_arm=(0, 0, 0), r_arm=(0, 0, 0), l_elbow=(0, 0), r_elbow=(0, 0))
    k["a_pose"] = _key("standing", hands=("flat", "flat"), l_arm=(45, 0, 0), r_arm=(45, 0, 0), l_elbow=(5, 0), r_elbow=(5, 0))
    k["stand_relaxed"] = _key("standing", l_arm=(82, 8, 0), r_arm=(82, 8, 0), legs={"hip": (2, 4, 5)})
    k["stand_weight_left"] = _key("standing", root=(0, 0, -3), spine=(0, 5, 0), l_hip=(0, 2, 5), r_hip=(8, 8, 10),
                                  r_knee=15, r_ankle=(5, 0), l_arm=(80, 5, 0), r_arm=(78, 10, 0))
    k["stand_wide"] = _key("standing", legs={"hip": (0, 12, 8)}, l_arm=(70, 5, 0), r_arm=(70, 5, 0))
    k["stand_look_up"] = _key("standing", neck=(-20, 0, 0), head=(-15, 0, 0), spine=(-6, 0, 0))
    k["stand_look_side"] = _key("standing", neck=(0, 0, 30), head=(5, 0, 25), spine=(0, 0, 15))
    # walking and running phases
    k["walk_contact"] = _key("walking", l_hip=(25, 2, 0), r_hip=(-12, 2, 0), l_knee=5, r_knee=15, l_ankle=(-10, 0),
                             r_ankle=(10, 0), l_arm=(78, -20, 0), r_arm=(78, 25, 0), l_elbow=(10, 0), r_elbow=(25, 0),
                             spine=(4, 0, 6))
    k["walk_passing"] = _key("walking", l_hip=(-5, 2, 0), r_hip=(30, 2, 0), l_knee=8, r_knee=60, r_ankle=(10, 0),
                             l_arm=(82, 5, 0), r_arm=(82, 0, 0), spine=(4, 0, 0))
    k["walk_push"] = _key("walking", l_hip=(-18, 2, 0), r_hip=(20, 2, 0), l_knee=20, r_knee=10, l_ankle=(25, 0),
                          r_ankle=(0, 0), l_arm=(76, 30, 0), r_arm=(78, -20, 0), l_elbow=(25, 0), r_elbow=(12, 0),
                          spine=(4, 0, -6))
    k["run_flight"] = _key("running", hands=("fist", "fist"), root=(10, 0, 0), l_hip=(45, 3, 0), r_hip=(-25, 3, 0),
                           l_knee=50, r_knee=80, l_ankle=(0, 0), r_ankle=(30, 0), l_arm=(65, -30, 0), r_arm=(60, 50, 0),
                           l_elbow=(85, 0), r_elbow=(95, 0), spine=(6, 0, 10))
    k["run_stance"] = _key("running", hands=("fist", "fist"), root=(10, 0, 0), l_hip=(10, 3, 0), r_hip=(60, 3, 0),
                           l_knee=30, r_knee=110, l_ankle=(-5, 0), r_ankle=(25, 0), l_arm=(65, 45, 0), r_arm=(62, -25, 0),
                           l_elbow=(90, 0), r_elbow=(80, 0), spine=(6, 0, -8))
    k["jog"] = _key("running", hands=("relaxed", "relaxed"), root=(6, 0, 0), l_hip=(30, 2, 0), r_hip=(-10, 2, 0),
                    l_knee=35, r_knee=60, r_ankle=(20, 0), l_arm=(70, -15, 0), r_arm=(70, 35, 0), l_elbow=(75, 0),
                    r_elbow=(80, 0))
    # sitting, squatting, kneeling
    k["sit_chair"] = _key("sitting", legs={"hip": (88, 6, 3)}, l_knee=88, r_knee=85, l_ankle=(-5, 0), r_ankle=(-5, 0),
                          l_arm=(75, 30, 0), r_arm=(75, 30, 0), l_elbow=(50, 0), r_elbow=(50, 0), spine=(10, 0, 0))
    k["sit_lean_back"] = _key("sitting", legs={"hip": (75, 10, 8)}, l_knee=70, r_knee=80, spine=(-10, 0, 0),
                              l_arm=(70, -10, 0), r_arm=(70, -10, 0), l_elbow=(20, 0), r_elbow=(20, 0))
    k["sit_cross_legged"] = _key("sitting", l_hip=(80, 35, 40), r_hip=(80, 35, 40), l_knee=130, r_knee=130,
                                 l_arm=(60, 45, 0), r_arm=(60, 45, 0), l_elbow=(10, 0), r_elbow=(10, 0), spine=(15, 0, 0))
    k["sit_floor_legs_out"] = _key("sitting", legs={"hip": (85, 8, 5)}, l_knee=10, r_knee=20, spine=(10, 0, 0),
                                   l_arm=(60, -25, 0), r_arm=(60, -25, 0), l_elbow=(5, 0), r_elbow=(5, 0))
    k["squat"] = _key("squatting", root=(20, 0, 0), legs={"hip": (110, 18, 15), "knee": 125, "ankle": (-25, 0)},
                      l_arm=(30, 80, 0), r_arm=(30, 80, 0), l_elbow=(10, 0), r_elbow=(10, 0), spine=(15, 0, 0))
    k["squat_half"] = _key("squatting", root=(15, 0, 0), legs={"hip": (65, 12, 10), "knee": 75, "ankle": (-15, 0)},
                           l_arm=(20, 85, 0), r_arm=(20, 85, 0), l_elbow=(5, 0), r_elbow=(5, 0), spine=(10, 0, 0))
    k["crouch"] = _key("squatting", root=(30, 0, 0), legs={"hip": (110, 10, 10), "knee": 130, "ankle": (-30, 0)},
                       l_arm=(70, 60, 0), r_arm=(70, 60, 0), l_elbow=(50, 0), r_elbow=(50, 0), spine=(25, 0, 0))
    k["kneel_both"] = _key("kneeling", legs={"hip": (0, 5, 5), "knee": 95, "ankle": (40, 0)}, spine=(5, 0, 0))
    k["kneel_one"] = _key("kneeling", l_hip=(80, 5, 0), l_knee=85, l_ankle=(-5, 0), r_hip=(-5, 5, 0), r_knee=95,
                          r_ankle=(40, 0), l_arm=(70, 45, 0), l_elbow=(40, 0), spine=(8, 0, 0))
    k["kneel_sit_heels"] = _key("kneeling", legs={"hip": (100, 8, 5), "knee": 145, "ankle": (45, 0)}, spine=(10, 0, 0),
                                l_arm=(70, 40, 0), r_arm=(70, 40, 0), l_elbow=(45, 0), r_elbow=(45, 0))
    # bending and reaching
    k["bend_forward"] = _key("bending", root=(55, 0, 0), legs={"hip": (45, 4, 0)}, spine=(30, 0, 0), neck=(-10, 0, 0),
                             l_arm=(40, 80, 0), r_arm=(40, 80, 0), l_elbow=(10, 0), r_elbow=(10, 0))
    k["bend_touch_toes"] = _key("bending", root=(75, 0, 0), legs={"hip": (70, 4, 0)}, spine=(45, 0, 0),
                                neck=(0, 0, 0), l_arm=(0, 90, 0), r_arm=(0, 90, 0), l_elbow=(0, 0), r_elbow=(0, 0))
    k["bend_side"] = _key("bending", spine=(0, 35, 0), neck=(0, 8, 0), r_arm=(-70, 0, 0), l_arm=(80, -5, 0),
                          r_elbow=(15, 0), legs={"hip": (0, 8, 5)})
    k["pick_up"] = _key("bending", hands=("grasp", "relaxed"), root=(45, 0, 0), l_hip=(75, 8, 5), r_hip=(30, 8, 5),
                        l_knee=70, r_knee=20, spine=(25, 0, 0), l_arm=(-10, 80, 0), l_elbow=(10, 0), r_arm=(70, 20, 0))
    k["reach_up"] = _key("reaching", hands=("spread", "relaxed"), l_arm=(-75, 10, 0), l_elbow=(10, 0), r_arm=(80, 5, 0),
                         spine=(-5, -5, 0), neck=(-15, 0, 0), l_ankle=(15, 0), r_ankle=(15, 0))
    k["reach_forward"] = _key("reaching", hands=("grasp", "relaxed"), r_arm=(5, 85, 0), r_elbow=(10, 0), spine=(15, 0, -10),
                              l_arm=(80, 0, 0))
    k["reach_side"] = _key("reaching", hands=("point", "relaxed"), l_arm=(0, -5, 0), l_elbow=(5, 0), spine=(0, 10, 0),
                           r_arm=(80, 10, 0), neck=(0, 0, 25))
    k["point_forward"] = _key("reaching", hands=("point", "relaxed"), r_arm=(10, 75, 0), r_elbow=(5, 0), head=(0, 0, -10))
    # arm gestures while standing
    k["arms_crossed"] = _key("arms_crossed", hands=("flat", "flat"), l_arm=(45, 100, 41), r_arm=(36, 95, 41),
                             l_elbow=(87, 0), r_elbow=(94, 0), l_collar=(0, 8), r_collar=(0, 8))
    k["hands_on_hips"] = _key("hands_on_hips", hands=("flat", "flat"), l_arm=(51, -23, 78), r_arm=(51, -23, 78),
                              l_elbow=(84, 0), r_elbow=(84, 0), l_wrist=(0, 0), r_wrist=(0, 0), legs={"hip": (0, 8, 5)})
    k["hands_behind_back"] = _key("hands_on_hips", l_arm=(52, -89, 77), r_arm=(52, -89, 77), l_elbow=(46, 0),
                                  r_elbow=(46, 0), spine=(-5, 0, 0))
    k["wave_high"] = _key("waving", hands=("spread", "relaxed"), r_arm=(-14, -7, -68), r_elbow=(79, 0), r_wrist=(0, 10),
                          l_arm=(82, 5, 0), head=(0, 0, -5))
    k["wave_low"] = _key("waving", hands=("flat", "relaxed"), r_arm=(45, 6, -35), r_elbow=(118, 0), l_arm=(82, 5, 0))
    k["phone_call"] = _key("phone_call", hands=("grasp", "relaxed"), r_arm=(8, 72, -47), r_elbow=(137, 0),
                           r_wrist=(20, 10), head=(0, -8, -5), l_arm=(80, 5, 0))
    k["phone_look"] = _key("phone_call", hands=("grasp", "grasp"), l_arm=(58, 66, 18), r_arm=(58, 66, 18),
                           l_elbow=(80, 0), r_elbow=(80, 0), neck=(25, 0, 0), head=(15, 0, 0))
    k["think_chin"] = _key("phone_call", hands=("fist", "relaxed"), r_arm=(34, 92, -8), r_elbow=(123, 0), r_wrist=(0, 0),
                           l_arm=(58, 66, 18), l_elbow=(80, 0), head=(5, 0, 0))
    k["carry_bag"] = _key("standing", hands=("grasp", "relaxed"), l_arm=(85, 0, 0), l_elbow=(5, 0), spine=(0, -6, 0),
                          r_arm=(78, 10, 0))
    # dancing and stretching
    k["dance_arms_up"] = _key("dancing", hands=("spread", "spread"), l_arm=(-50, 20, 0), r_arm=(-50, 20, 0),
                              l_elbow=(30, 0), r_elbow=(30, 0), spine=(0, 10, 10), l_hip=(5, 5, 0), r_hip=(15, 15, 10),
                              r_knee=25)
    k["dance_step"] = _key("dancing", l_hip=(40, 10, 10), l_knee=70, r_hip=(0, 5, 0), l_arm=(30, 40, 20), r_arm=(40, -10, 0),
                           l_elbow=(60, 0), r_elbow=(40, 0), spine=(0, -10, 15), head=(0, 5, 10))
    k["dance_twist"] = _key("dancing", spine=(5, 0, 35), l_arm=(20, 60, 0), r_arm=(20, -30, 0), l_elbow=(70, 0),
                            r_elbow=(50, 0), legs={"hip": (15, 8, 10), "knee": 30})
    k["dance_disco"] = _key("dancing", hands=("point", "relaxed"), r_arm=(-60, 30, 0), r_elbow=(5, 0), l_arm=(60, 40, 0),
                            l_elbow=(40, 0), spine=(0, -12, 0), l_hip=(0, 12, 0), r_hip=(10, 5, 0), r_knee=15)
    k["stretch_overhead"] = _key("stretching", hands=("spread", "spread"), l_arm=(-80, 10, 0), r_arm=(-80, 10, 0),
                                 l_elbow=(5, 0), r_elbow=(5, 0), spine=(-8, 0, 0), neck=(-10, 0, 0))
    k["stretch_side"] = _key("stretching", r_arm=(-60, -5, 0), r_elbow=(20, 0), l_arm=(80, 10, 0), spine=(0, 30, 0),
                             legs={"hip": (0, 10, 5)})
    k["stretch_lunge"] = _key("stretching", root=(5, 0, 0), l_hip=(75, 5, 0), l_knee=85, r_hip=(-30, 5, 0), r_knee=15,
                              r_ankle=(20, 0), l_arm=(80, 30, 0), r_arm=(80, 30, 0), l_elbow=(45, 0), r_elbow=(45, 0))
    k["stretch_quad"] = _key("stretching", hands=("grasp", "relaxed"), l_hip=(-10, 2, 0), l_knee=140, l_arm=(80, -30, -40),
                             l_elbow=(40, 0), r_arm=(0, 20, 0), r_elbow=(5, 0))
    k["stretch_arms_forward"] = _key("stretching", hands=("flat", "flat"), l_arm=(0, 85, 0), r_arm=(0, 85, 0),
                                     l_elbow=(0, 0), r_elbow=(0, 0), l_wrist=(-40, 0), r_wrist=(-40, 0), spine=(5, 0, 0))
    # sports-like
    k["jump_tuck"] = _key("jumping", hands=("fist", "fist"), legs={"hip": (70, 10, 5), "knee": 100, "ankle": (30, 0)},
                          l_arm=(30, 70, 0), r_arm=(30, 70, 0), l_elbow=(60, 0), r_elbow=(60, 0))
    k["jump_star"] = _key("jumping", hands=("spread", "spread"), legs={"hip": (0, 30, 0), "ankle": (30, 0)},
                          l_arm=(-45, 0, 0), r_arm=(-45, 0, 0), l_elbow=(0, 0), r_elbow=(0, 0))
    k["throw"] = _key("jumping", hands=("grasp", "relaxed"), r_arm=(-30, -40, 40), r_elbow=(90, 0), l_arm=(10, 80, 0),
                      l_elbow=(20, 0), spine=(0, 0, -25), l_hip=(20, 5, 0), r_hip=(-10, 5, 0), l_knee=15)
    return k


def _hard_library() -> dict[str, KeyPose]:
    """Key poses of the ``hard`` preset's families (the tail of the loose-clothing splits): overhead
    stretches, deep forward bends, floor sits, deep kneels and crossed legs. Kept apart from
    :func:`_library` so that the ``daily`` and ``diverse`` presets draw exactly what they drew before."""
    k: dict[str, KeyPose] = {}
    # overhead stretches: both arms above the head, straight or bent, with lean and tiptoe variants
    k["overhead_straight"] = _key("overhead", hands=("spread", "spread"), l_arm=(-85, 5, 0), r_arm=(-85, 5, 0),
                                  l_elbow=(0, 0), r_elbow=(0, 0), spine=(-10, 0, 0), neck=(-15, 0, 0))
    k["overhead_clasp"] = _key("overhead", hands=("grasp", "grasp"), l_arm=(-75, 25, 0), r_arm=(-75, 25, 0),
                               l_elbow=(45, 0), r_elbow=(45, 0), spine=(-6, 0, 0))
    k["overhead_tiptoe"] = _key("overhead", hands=("flat", "flat"), l_arm=(-80, 10, 0), r_arm=(-80, 10, 0),
                                l_elbow=(10, 0), r_elbow=(10, 0), legs={"ankle": (35, 0)}, spine=(-12, 0, 0),
                                neck=(-20, 0, 0))
    k["overhead_lean"] = _key("overhead", hands=("spread", "spread"), l_arm=(-70, 10, 0), r_arm=(-80, 0, 0),
                              l_elbow=(15, 0), r_elbow=(5, 0), spine=(0, 30, 0), neck=(0, 10, 0), legs={"hip": (0, 8, 5)})
    k["overhead_wide"] = _key("overhead", hands=("spread", "spread"), l_arm=(-45, -10, 0), r_arm=(-45, -10, 0),
                              l_elbow=(5, 0), r_elbow=(5, 0), legs={"hip": (0, 20, 10)}, spine=(-8, 0, 0))
    k["overhead_behind_head"] = _key("overhead", hands=("flat", "flat"), l_arm=(-30, -20, 0), r_arm=(-30, -20, 0),
                                     l_elbow=(135, 0), r_elbow=(135, 0), spine=(-5, 0, 0))
    # deep forward bends: hands to the shins, the toes or hanging, knees straight or soft
    k["fold_hang"] = _key("forward_bend", root=(68, 0, 0), legs={"hip": (62, 4, 0)}, spine=(45, 0, 0), neck=(10, 0, 0),
                          l_arm=(10, 88, 0), r_arm=(10, 88, 0), l_elbow=(5, 0), r_elbow=(5, 0))
    k["fold_soft_knees"] = _key("forward_bend", root=(68, 0, 0), legs={"hip": (75, 6, 0), "knee": 35, "ankle": (-10, 0)},
                                spine=(35, 0, 0), l_arm=(20, 85, 0), r_arm=(20, 85, 0), l_elbow=(10, 0), r_elbow=(10, 0))
    k["bend_hands_knees"] = _key("forward_bend", root=(45, 0, 0), legs={"hip": (50, 6, 0), "knee": 25}, spine=(20, 0, 0),
                                 neck=(-20, 0, 0), l_arm=(35, 80, 0), r_arm=(35, 80, 0), l_elbow=(10, 0), r_elbow=(10, 0))
    k["bend_reach_floor_side"] = _key("forward_bend", root=(65, 0, 0), legs={"hip": (60, 15, 5)}, spine=(30, 15, 15),
                                      l_arm=(5, 80, 0), r_arm=(40, 40, 0), l_elbow=(5, 0), r_elbow=(30, 0))
    k["bend_wide_legs"] = _key("forward_bend", root=(68, 0, 0), legs={"hip": (58, 25, 10)}, spine=(40, 0, 0),
                               l_arm=(0, 90, 0), r_arm=(0, 90, 0), l_elbow=(0, 0), r_elbow=(0, 0))
    # floor sits: legs folded to one side, knees hugged, leaning back on the hands, legs straight and wide
    k["floor_sit_side"] = _key("floor_sit", l_hip=(70, 10, -30), r_hip=(50, 30, 40), l_knee=130, r_knee=120,
                               spine=(5, 10, 0), l_arm=(80, -10, 0), r_arm=(60, 40, 0), l_elbow=(10, 0), r_elbow=(30, 0))
    k["floor_sit_hug_knees"] = _key("floor_sit", hands=("grasp", "grasp"), legs={"hip": (115, 8, 5), "knee": 135},
                                    spine=(25, 0, 0), l_arm=(45, 75, 0), r_arm=(45, 75, 0), l_elbow=(60, 0), r_elbow=(60, 0))
    k["floor_sit_lean_back"] = _key("floor_sit", hands=("flat", "flat"), root=(-15, 0, 0), legs={"hip": (80, 8, 5)},
                                    l_knee=15, r_knee=60, spine=(-10, 0, 0), l_arm=(70, -50, 0), r_arm=(70, -50, 0),
                                    l_elbow=(5, 0), r_elbow=(5, 0))
    k["floor_sit_straddle"] = _key("floor_sit", legs={"hip": (85, 40, 20)}, l_knee=5, r_knee=5, spine=(20, 0, 0),
                                   l_arm=(50, 60, 0), r_arm=(50, 60, 0), l_elbow=(10, 0), r_elbow=(10, 0))
    k["floor_sit_one_knee_up"] = _key("floor_sit", l_hip=(110, 5, 0), l_knee=125, r_hip=(85, 10, 10), r_knee=10,
                                      spine=(10, 0, 0), l_arm=(40, 75, 0), l_elbow=(15, 0), r_arm=(75, -20, 0))
    # deep kneels: sitting on the heels and bent forward, upright with the arms up, one knee down and lunging
    k["kneel_heels_fold"] = _key("kneel_deep", root=(50, 0, 0), legs={"hip": (120, 10, 5), "knee": 145, "ankle": (45, 0)},
                                 spine=(35, 0, 0), l_arm=(-20, 90, 0), r_arm=(-20, 90, 0), l_elbow=(5, 0), r_elbow=(5, 0))
    k["kneel_upright_arms_up"] = _key("kneel_deep", hands=("spread", "spread"), legs={"hip": (0, 6, 5), "knee": 95,
                                                                                      "ankle": (40, 0)},
                                      l_arm=(-75, 10, 0), r_arm=(-75, 10, 0), l_elbow=(10, 0), r_elbow=(10, 0))
    k["kneel_lunge_deep"] = _key("kneel_deep", root=(10, 0, 0), l_hip=(100, 8, 0), l_knee=110, l_ankle=(-15, 0),
                                 r_hip=(-25, 5, 0), r_knee=100, r_ankle=(40, 0), spine=(10, 0, 0), l_arm=(75, 30, 0),
                                 r_arm=(75, 30, 0), l_elbow=(40, 0), r_elbow=(40, 0))
    k["kneel_sit_side"] = _key("kneel_deep", legs={"hip": (90, 10, -20), "knee": 140, "ankle": (40, 0)}, root=(5, 0, 8),
                               spine=(5, -10, 0), l_arm=(80, 10, 0), r_arm=(70, 20, 0), l_elbow=(20, 0), r_elbow=(30, 0))
    # crossed legs: standing, walking a crossover step, sitting with one knee over the other
    k["stand_legs_crossed"] = _key("crossed_legs", l_hip=(20, -30, 0), r_hip=(-8, -8, 0), l_knee=12, r_knee=3,
                                   l_ankle=(10, 0), l_arm=(80, 8, 0), r_arm=(80, 8, 0))
    k["stand_legs_crossed_lean"] = _key("crossed_legs", root=(0, 0, 4), l_hip=(18, -30, 0), r_hip=(-6, -6, 0), l_knee=15,
                                        l_ankle=(20, 0), spine=(0, -8, 0), l_arm=(51, -23, 78), l_elbow=(84, 0),
                                        r_arm=(80, 5, 0))
    k["walk_crossover"] = _key("crossed_legs", l_hip=(25, -30, 0), r_hip=(-12, -6, 0), l_knee=20, r_knee=15,
                               l_ankle=(-5, 0), r_ankle=(15, 0), l_arm=(78, -20, 0), r_arm=(78, 25, 0),
                               l_elbow=(15, 0), r_elbow=(25, 0), spine=(3, 0, 8))
    k["sit_knee_over_knee"] = _key("crossed_legs", l_hip=(100, -20, -5), l_knee=80, l_ankle=(15, 0), r_hip=(85, 5, 3),
                                   r_knee=85, spine=(8, 0, 0), l_arm=(75, 30, 0), r_arm=(75, 30, 0), l_elbow=(60, 0),
                                   r_elbow=(60, 0))
    k["sit_ankle_on_knee"] = _key("crossed_legs", l_hip=(85, 30, 45), l_knee=110, r_hip=(85, 6, 3), r_knee=85,
                                  spine=(5, 0, 0), l_arm=(70, 30, 0), r_arm=(70, 20, 0), l_elbow=(45, 0), r_elbow=(40, 0))
    k["stand_legs_arms_crossed"] = _key("crossed_legs", l_hip=(20, -30, 0), r_hip=(-8, -8, 0), l_knee=12,
                                     l_arm=(45, 100, 41), r_arm=(36, 95, 41), l_elbow=(87, 0), r_elbow=(94, 0),
                                     l_collar=(0, 8), r_collar=(0, 8), hands=("flat", "flat"))
    return k


KEY_POSES: dict[str, KeyPose] = _library()
#: the families of :func:`_library`, in order: the ``diverse`` preset draws from exactly these
_BASE_FAMILIES: tuple[str, ...] = tuple(dict.fromkeys(kp.family for kp in KEY_POSES.values()))
KEY_POSES.update(_hard_library())
POSE_FAMILIES: dict[str, tuple[str, ...]] = {}
for _name, _kp in KEY_POSES.items():
    POSE_FAMILIES.setdefault(_kp.family, ())
    POSE_FAMILIES[_kp.family] += (_name,)

#: family probabilities per preset (``daily`` ~ CAPE motions; ``diverse`` every family of the base library;
#: ``hard`` mostly the tail families: overhead stretches, forward bends, floor sits, kneels, crossed legs)
_PRESET_FAMILIES: dict[str, dict[str, float]] = {
    "daily": {"standing": 3, "walking": 3, "arms_crossed": 1, "hands_on_hips": 1, "waving": 1, "phone_call": 1,
              "reaching": 1, "bending": 0.5, "squatting": 0.5, "stretching": 0.5},
    "diverse": {f: 1.0 for f in _BASE_FAMILIES},
    "hard": {"overhead": 2.0, "forward_bend": 2.0, "floor_sit": 2.0, "kneel_deep": 1.5, "crossed_legs": 2.0,
             **{f: 0.2 for f in _BASE_FAMILIES}},
}
#: per preset, the key poses of each family it draws (default: :data:`POSE_FAMILIES`); ``hard``'s tail
#: families also hold the base library's poses of the same kind
_PRESET_MEMBERS: dict[str, dict[str, tuple[str, ...]]] = {
    "hard": {
        "overhead": POSE_FAMILIES["overhead"] + ("stretch_overhead", "dance_arms_up", "reach_up", "jump_star"),
        "forward_bend": POSE_FAMILIES["forward_bend"] + ("bend_forward", "bend_touch_toes", "pick_up"),
        "floor_sit": POSE_FAMILIES["floor_sit"] + ("sit_cross_legged", "sit_floor_legs_out"),
        "kneel_deep": POSE_FAMILIES["kneel_deep"] + ("kneel_both", "kneel_one", "kneel_sit_heels"),
    },
}
#: per preset: noise scale (fraction of each joint's limit half-range), cross-family blend probability
_PRESET_NOISE = {"daily": (0.04, 0.0), "diverse": (0.07, 0.25), "hard": (0.07, 0.25)}


# ---------------------------------------------------------------------------------------------
# hands
# ---------------------------------------------------------------------------------------------
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")


def _hand(curl: tuple[float, float, float, float] = (0, 0, 0, 0), thumb: float = 0.0, spread: float = 0.0,
          extra: dict[str, float] | None = None, thumb_opp: float = 0.0) -> np.ndarray:
    """Left-hand 15x3 pose: per-finger curl (index, middle, pinky, ring) in degrees spread over the
    three phalanges (40/35/25 %... scaled), thumb curl and opposition, finger spread."""
    out = np.zeros((15, 3))
    spread_sign = {"index": 1.0, "middle": 0.3, "ring": -0.5, "pinky": -1.0}
    curl_of = dict(zip(("index", "middle", "pinky", "ring"), curl))
    if extra:
        curl_of.update(extra)
    for f, name in enumerate(_FINGERS[:4]):
        c = curl_of[name]
        for k, share in enumerate((0.9, 1.1, 0.7)):
            out[3 * f + k] = _rv(y=-(spread * spread_sign[name] if k == 0 else 0.0), z=-c * share)
    axis = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)
    for k, share in enumerate((0.5, 0.8, 1.0)):
        out[12 + k] = axis * (thumb * share * _D) + np.array([0.0, thumb_opp * _D * (1.0 if k == 0 else 0.0), 0.0])
    return out


HAND_POSES: dict[str, np.ndarray] = {
    "flat": _hand(),
    "relaxed": _hand((18, 22, 30, 26), thumb=15, thumb_opp=10),
    "fist": _hand((80, 85, 85, 85), thumb=55, thumb_opp=30),
    "point": _hand((0, 85, 85, 85), thumb=45, thumb_opp=25),
    "grasp": _hand((45, 50, 50, 50), thumb=30, thumb_opp=35),
    "spread": _hand((-5, -5, -5, -5), thumb=-10, spread=18),
}


# ---------------------------------------------------------------------------------------------
# joint limits: per joint a box on the local axis-angle components (degrees, left side;
# right side mirrored). Generous anatomical ranges.
# ---------------------------------------------------------------------------------------------
def _limits() -> np.ndarray:
    lim = np.zeros((NUM_JOINTS, 3, 2))
    left: dict[str, tuple] = {
        "pelvis": ((-20, 90), (-20, 20), (-30, 30)),  # root tilt only (yaw is added on top)
        "spine1": ((-20, 40), (-25, 25), (-20, 20)),
        "spine2": ((-20, 40), (-25, 25), (-20, 20)),
        "spine3": ((-20, 40), (-25, 25), (-20, 20)),
        "neck": ((-45, 50), (-55, 55), (-35, 35)),
        "head": ((-40, 40), (-45, 45), (-30, 30)),
        "left_hip": ((-135, 35), (-45, 60), (-30, 65)),
        "left_knee": ((0, 150), (-8, 8), (-8, 8)),
        "left_ankle": ((-35, 55), (-25, 25), (-25, 25)),
        "left_foot": ((-30, 30), (-10, 10), (-10, 10)),
        "left_collar": ((-20, 20), (-30, 20), (-20, 35)),
        "left_shoulder": ((-110, 110), (-140, 95), (-115, 125)),
        "left_elbow": ((-70, 70), (-155, 5), (-10, 10)),
        "left_wrist": ((-60, 60), (-45, 45), (-75, 75)),
        "jaw": ((0, 25), (-4, 4), (-4, 4)),
        "left_eye_smplhf": ((-20, 20), (-25, 25), (-2, 2)),
    }
    for name, box in left.items():
        j = J[name]
        lim[j] = np.asarray(box, dtype=float)
        if name.startswith("left_"):
            r = J["right_" + name[5:]]
            lim[r, 0] = box[0]
            lim[r, 1] = (-box[1][1], -box[1][0])
            lim[r, 2] = (-box[2][1], -box[2][0])
    finger = ((-25, 25), (-35, 35), (-110, 25))
    thumb = ((-60, 90), (-45, 75), (-60, 45))
    for side, sgn in (("left", 1), ("right", -1)):
        for f in _FINGERS:
            for k in (1, 2, 3):
                box = thumb if f == "thumb" else finger
                j = J[f"{side}_{f}{k}"]
                lim[j, 0] = box[0]
                lim[j, 1] = box[1] if sgn > 0 else (-box[1][1], -box[1][0])
                lim[j, 2] = box[2] if sgn > 0 else (-box[2][1], -box[2][0])
    return lim * _D


#: 55x3x2 radians: (lo, hi) of every local axis-angle component (root: tilt before yaw)
JOINT_LIMITS: np.ndarray = _limits()


def within_limits(full_pose: np.ndarray, tol: float = 1e-9, root: bool = False) -> np.ndarray:
    """55 bools: joints whose axis-angle lies inside :data:`JOINT_LIMITS` (root skipped unless ``root``)."""
    p = np.asarray(full_pose, dtype=float).reshape(NUM_JOINTS, 3)
    ok = np.all((p >= JOINT_LIMITS[..., 0] - tol) & (p <= JOINT_LIMITS[..., 1] + tol), axis=1)
    if not root:
        ok[0] = True
    return ok


# ---------------------------------------------------------------------------------------------
# mirroring and blending
# ---------------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def _mirror_perm() -> np.ndarray:
    perm = np.arange(NUM_JOINTS)
    for i, n in enumerate(JOINT_NAMES):
        for a, b in (("left_", "right_"), ("right_", "left_")):
            if n.startswith(a):
                perm[i] = JOINT_NAMES.index(b + n[len(a):])
    return perm


def mirror_pose(pose: np.ndarray) -> np.ndarray:
    """Left/right mirror of an Nx3 pose in SMPL-X order (N = 22 or 55): swap sides, negate Y and Z."""
    pose = np.asarray(pose, dtype=float)
    n = pose.shape[0]
    perm = _mirror_perm()[:n]
    out = pose[perm].copy()
    out[:, 1:] *= -1.0
    return out


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Joint-wise slerp between Nx3 axis-angle poses."""
    ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    rel = (ra.inv() * rb).as_rotvec()
    return (ra * Rotation.from_rotvec(rel * t)).as_rotvec()


# ---------------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class PoseSample:
    """A sampled pose.

    Attributes:
        full_pose: 55x3 float64 axis-angle (radians), SMPL-X joint order, relative to the T-pose
            rest, including ``global_orient`` (uniform yaw, small pitch/roll, the key poses' tilt).
        family: pose family, e.g. "walking".
        keys: names of the key poses blended (one or two).
        hands: names of the hand poses (left, right) the hands started from.
        attempts: draws needed to pass the self-intersection test (1 without a body model).
    """

    full_pose: np.ndarray
    family: str
    keys: tuple[str, ...]
    hands: tuple[str, str] = ("relaxed", "relaxed")
    attempts: int = 1


def _check_preset(preset: str) -> None:
    if preset not in POSE_PRESETS:
        raise ValueError(f"unknown pose preset '{preset}'; valid: {list(POSE_PRESETS)}")


def _draw(rng: np.random.Generator, preset: str) -> PoseSample:
    fams = _PRESET_FAMILIES[preset]
    names = list(fams)
    p = np.array([fams[n] for n in names], dtype=float)
    fam = names[int(rng.choice(len(names), p=p / p.sum()))]
    noise, cross = _PRESET_NOISE[preset]
    groups = _PRESET_MEMBERS.get(preset, {})
    members = groups.get(fam, POSE_FAMILIES[fam])
    k1 = members[int(rng.integers(len(members)))]
    if rng.random() < cross:
        other = names[int(rng.integers(len(names)))]
        om = groups.get(other, POSE_FAMILIES[other])
        k2 = om[int(rng.integers(len(om)))]
        t = rng.uniform(0.0, 0.4)
    else:
        k2 = members[int(rng.integers(len(members)))]
        t = rng.uniform(0.0, 1.0)
    body = _slerp(KEY_POSES[k1].body, KEY_POSES[k2].body, t)
    full = np.zeros((NUM_JOINTS, 3))
    full[:NUM_BODY] = body
    # hands: the key pose's preference or a random library pose, blended with another + noise
    hand_names = list(HAND_POSES)
    chosen = []
    for side in range(2):
        pref = KEY_POSES[k1].hands[side]
        h = pref if rng.random() < 0.6 else hand_names[int(rng.integers(len(hand_names)))]
        h2 = hand_names[int(rng.integers(len(hand_names)))]
        hp = _slerp(HAND_POSES[h], HAND_POSES[h2], rng.uniform(0.0, 0.3))
        hp = hp + rng.normal(0.0, 6 * _D, size=hp.shape)
        if side == 1:
            hp = mirror_pose(np.concatenate([np.zeros((25, 3)), hp, np.zeros((15, 3))]))[40:55]
            full[40:55] = hp
        else:
            full[25:40] = hp
        chosen.append(h)
    # jaw and eyes
    full[J["jaw"]] = _rv(x=abs(rng.normal(0.0, 4.0)), y=rng.normal(0.0, 1.0), z=rng.normal(0.0, 1.0))
    gaze = _rv(x=rng.normal(0.0, 5.0), y=rng.normal(0.0, 8.0))
    full[J["left_eye_smplhf"]] = gaze
    full[J["right_eye_smplhf"]] = gaze
    if rng.random() < 0.5:
        full = mirror_pose(full)
        chosen = chosen[::-1]
    half = 0.5 * (JOINT_LIMITS[..., 1] - JOINT_LIMITS[..., 0])
    body_noise = rng.normal(0.0, 1.0, size=(NUM_BODY, 3)) * half[:NUM_BODY] * noise
    body_noise[0] *= 0.3
    full[:NUM_BODY] += body_noise
    full = np.clip(full, JOINT_LIMITS[..., 0], JOINT_LIMITS[..., 1])
    # root: uniform yaw, small pitch and roll on top of the key pose's tilt
    yaw = rng.uniform(-np.pi, np.pi)
    pitch, roll = np.clip(rng.normal(0.0, 3.0, size=2), -8, 8)
    root = Rotation.from_euler("y", yaw) * Rotation.from_euler("xz", [pitch, roll], degrees=True) \
        * Rotation.from_rotvec(full[0])
    full[0] = root.as_rotvec()
    keys = (k1,) if k1 == k2 else (k1, k2)
    return PoseSample(full_pose=full, family=fam, keys=keys, hands=(chosen[0], chosen[1]))


def sample_pose(rng: np.random.Generator, preset: str = "daily", body_model=None, max_attempts: int = 20) -> PoseSample:
    """Draw a natural pose (see the module docstring).

    Args:
        rng: the generator (the only randomness).
        preset: "daily" (CAPE-like motions), "diverse" (every base family) or "hard" (mostly overhead
            stretches, forward bends, floor sits, deep kneels and crossed legs).
        body_model: optional :class:`~omnifit_data.body.BodyModel`; when given, poses with strong
            self-intersection are rejected and redrawn from ``rng`` (at most ``max_attempts``).
    Returns:
        a :class:`PoseSample`.
    """
    _check_preset(preset)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    test = None if body_model is None else self_intersection_test(body_model)
    for attempt in range(1, max_attempts + 1):
        s = _draw(rng, preset)
        if test is None:
            return s
        if not test.rejects(s.full_pose):
            s.attempts = attempt
            return s
    s.attempts = max_attempts  # give the last draw back rather than loop forever; rare
    return s


def sample_expression(rng: np.random.Generator, num_expression: int) -> np.ndarray:
    """Small expression variation: ``num_expression`` float64 coefficients, N(0, 0.6^2), clipped to +-2,
    with about a third of the samples neutral-ish (scaled by 0.3). (On the open model a unit
    coefficient moves face vertices by at most 1-6 mm.)"""
    if num_expression < 0:
        raise ValueError(f"num_expression must be >= 0, got {num_expression}")
    e = np.clip(rng.normal(0.0, 0.6, size=int(num_expression)), -2.0, 2.0)
    if rng.random() < 0.33:
        e *= 0.3
    return e


# ---------------------------------------------------------------------------------------------
# self-intersection: limb vertices deep inside capsules of non-adjacent parts
# ---------------------------------------------------------------------------------------------
#: part -> (joint chain start, end) for the capsule axis, joints whose dominant vertices belong to it
_PARTS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "torso": ("pelvis", "neck", ("pelvis", "spine1", "spine2", "spine3")),
    "head": ("head", "head", ("head", "jaw")),
    "l_upper_arm": ("left_shoulder", "left_elbow", ("left_shoulder",)),
    "r_upper_arm": ("right_shoulder", "right_elbow", ("right_shoulder",)),
    "l_forearm": ("left_elbow", "left_wrist", ("left_elbow",)),
    "r_forearm": ("right_elbow", "right_wrist", ("right_elbow",)),
    "l_thigh": ("left_hip", "left_knee", ("left_hip",)),
    "r_thigh": ("right_hip", "right_knee", ("right_hip",)),
    "l_shin": ("left_knee", "left_ankle", ("left_knee",)),
    "r_shin": ("right_knee", "right_ankle", ("right_knee",)),
}
_ADJ = {frozenset(p) for p in [("torso", "head"), ("torso", "l_upper_arm"), ("torso", "r_upper_arm"), ("torso", "l_thigh"),
                               ("torso", "r_thigh"), ("l_upper_arm", "l_forearm"), ("r_upper_arm", "r_forearm"),
                               ("l_thigh", "l_shin"), ("r_thigh", "r_shin"), ("l_thigh", "r_thigh")]}


class SelfIntersectionTest:
    """Cheap self-intersection test for one body model (mean shape).

    Each part (torso, head, upper arms, forearms, thighs, shins) is a capsule around its joint
    segment whose radius is a low percentile of its rest vertices' distances to the axis
    (conservative: the capsule lies inside the part). A pose is rejected when more than
    ``max_count`` probe vertices of some part lie deeper than ``depth`` (metres) inside the capsule
    of a non-adjacent part; probes are <= ``per_part`` vertices per part (forearm probes include the
    hand). Costs one ``forward_subset`` of ~400 vertices.
    """

    def __init__(self, body_model, per_part: int = 40, depth: float = 0.015, max_count: int = 3) -> None:
        import torch

        self.model = body_model
        self.depth, self.max_count = depth, max_count
        w = body_model.weights.detach().cpu().numpy()
        dom = w.argmax(1)
        v = body_model.v_template.detach().cpu().numpy().astype(np.float64)
        jr = body_model.J_template.detach().cpu().numpy().astype(np.float64)
        outer = body_model.extra.get("omnifit_outer_surface")
        outer = np.ones(len(v), bool) if outer is None else np.asarray(outer, bool).reshape(-1)
        names = list(_PARTS)
        ids, labels, radii, axes = [], [], [], []
        head_top = v[:, 1].max()
        for pi, name in enumerate(names):
            a, b, owners = _PARTS[name]
            own = [J[o] for o in owners]
            if name.endswith("forearm"):
                side = name[:1]
                sname = "left" if side == "l" else "right"
                own = own + [J[f"{sname}_wrist"]]
            cand = np.flatnonzero(np.isin(dom, own) & outer)
            if cand.size == 0:
                radii.append(0.0)
                axes.append((J[a], J[b]))
                continue
            pa = jr[J[a]]
            pb = jr[J[b]] if a != b else np.array([pa[0], head_top - 0.08, pa[2]])
            d = _seg_dist(v[cand], pa[None], pb[None])
            own_mask = np.isin(dom[cand], [J[o] for o in owners])
            r = float(np.percentile(d[own_mask], 15)) * 0.85 if own_mask.any() else 0.0
            radii.append(r)
            axes.append((J[a], J[b]))
            pick = cand[np.linspace(0, cand.size - 1, min(per_part, cand.size)).astype(int)]
            ids.append(pick)
            labels.append(np.full(pick.size, pi))
        self.names = names
        self.ids = np.concatenate(ids)
        self.labels = np.concatenate(labels)
        self.radii = np.asarray(radii)
        self.axes = axes
        self._head_offset = head_top - 0.08 - jr[J["head"], 1]
        adj = np.zeros((len(names), len(names)), bool)
        for i, ni in enumerate(names):
            for k, nk in enumerate(names):
                adj[i, k] = i == k or frozenset((ni, nk)) in _ADJ
        self.adjacent = adj
        self._params = body_model.zero_params(1)
        self._torch = torch

    def penetration(self, full_pose: np.ndarray) -> np.ndarray:
        """PxK penetration depths (metres, > 0 inside) of the probe vertices into every part's capsule."""
        torch = self._torch
        m = self.model
        pose = torch.as_tensor(np.asarray(full_pose).reshape(1, NUM_JOINTS, 3), dtype=m.dtype, device=m.device)
        p = self._params
        from omnifit_data.body.params import BodyParams

        prm = BodyParams.from_full_pose(pose, p.betas, p.expression, p.transl)
        with torch.no_grad():
            out = m.forward_subset(prm, self.ids)
        x = out.vertices[0].cpu().numpy().astype(np.float64)
        jt = out.joints[0].cpu().numpy().astype(np.float64)
        A = np.stack([jt[a] for a, _ in self.axes])
        B = []
        for (a, b), _name in zip(self.axes, self.names):
            if a == b:  # head: a segment from the head joint up the head's own axis
                up = (jt[a] - jt[J["neck"]])
                up = up / max(np.linalg.norm(up), 1e-9)
                B.append(jt[a] + up * self._head_offset)
            else:
                B.append(jt[b])
        B = np.stack(B)
        d = _seg_dist(x[:, None, :], A[None], B[None])  # P x K
        return self.radii[None, :] - d

    def rejects(self, full_pose: np.ndarray) -> bool:
        """True when some part has more than ``max_count`` probes deeper than ``depth`` in a non-adjacent capsule."""
        pen = self.penetration(full_pose)
        bad = (pen > self.depth) & ~self.adjacent[self.labels]
        counts = np.zeros((len(self.names), len(self.names)), int)
        np.add.at(counts, self.labels, bad.astype(int))
        return bool(counts.max() > self.max_count)


def _seg_dist(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``x`` to segments ``a``-``b`` (broadcasting over leading dims)."""
    ab = b - a
    t = np.clip(np.sum((x - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[..., None] * ab), axis=-1)


_TESTS: dict[str, SelfIntersectionTest] = {}


def self_intersection_test(body_model) -> SelfIntersectionTest:
    """The cached :class:`SelfIntersectionTest` of a body model (keyed by its checksum)."""
    key = f"{body_model.checksum}:{body_model.dtype}:{body_model.device}"
    t = _TESTS.get(key)
    if t is None:
        if len(_TESTS) > 4:
            _TESTS.clear()
        t = _TESTS[key] = SelfIntersectionTest(body_model)
    return t
