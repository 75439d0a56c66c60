"""Poses: key-pose library, limits, determinism, SMPL-X sign conventions, self-intersection rejection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_data.body import JOINT_NAMES, BodyParams
from omnifit_data.synth.poses import (
    HAND_POSES,
    JOINT_LIMITS,
    KEY_POSES,
    POSE_FAMILIES,
    POSE_PRESETS,
    _arm,
    _elbow,
    mirror_pose,
    sample_expression,
    sample_pose,
    self_intersection_test,
    within_limits,
)

J = {n: i for i, n in enumerate(JOINT_NAMES)}


def _full(name: str) -> np.ndarray:
    p = np.zeros((55, 3))
    p[:22] = KEY_POSES[name].body
    return p


def _joints(model, full_pose: np.ndarray) -> np.ndarray:
    z = model.zero_params(1)
    prm = BodyParams.from_full_pose(torch.as_tensor(full_pose[None], dtype=model.dtype), z.betas, z.expression, z.transl)
    with torch.no_grad():
        return model(prm).joints[0].numpy().astype(np.float64)


def test_library_size_and_families():
    assert len(KEY_POSES) >= 40
    needed = {"standing", "walking", "running", "sitting", "squatting", "kneeling", "bending", "reaching", "arms_crossed",
              "hands_on_hips", "waving", "phone_call", "dancing", "stretching"}
    assert needed <= set(POSE_FAMILIES)
    assert {"a_pose", "t_pose"} <= set(KEY_POSES)
    assert set(HAND_POSES) == {"flat", "relaxed", "fist", "point", "grasp", "spread"}
    for kp in KEY_POSES.values():
        assert kp.body.shape == (22, 3) and np.all(np.isfinite(kp.body))
        assert set(kp.hands) <= set(HAND_POSES)


def test_key_and_hand_poses_within_limits():
    for name in KEY_POSES:
        ok = within_limits(_full(name), root=True)
        assert ok.all(), (name, [JOINT_NAMES[j] for j in np.flatnonzero(~ok)])
    for name, h in HAND_POSES.items():
        p = np.zeros((55, 3))
        p[25:40] = h
        p = p + mirror_pose(p)
        assert within_limits(p).all(), name
    assert np.all(JOINT_LIMITS[..., 0] <= JOINT_LIMITS[..., 1])


@pytest.mark.parametrize("preset", POSE_PRESETS)
def test_samples_deterministic_and_within_limits(preset):
    a = [sample_pose(np.random.default_rng(s), preset) for s in range(150)]
    b = [sample_pose(np.random.default_rng(s), preset) for s in range(150)]
    for x, y in zip(a, b):
        assert x.full_pose.dtype == np.float64 and x.full_pose.shape == (55, 3)
        assert np.array_equal(x.full_pose, y.full_pose) and x.keys == y.keys and x.family == y.family
        assert within_limits(x.full_pose).all()
        assert x.family in POSE_FAMILIES and all(k in KEY_POSES for k in x.keys)
    # uniform yaw: the body's forward direction covers all azimuths
    from scipy.spatial.transform import Rotation

    fwd = Rotation.from_rotvec(np.stack([s.full_pose[0] for s in a])).apply([0.0, 0.0, 1.0])
    az = np.arctan2(fwd[:, 0], fwd[:, 2])
    hist, _ = np.histogram(az, bins=4, range=(-np.pi, np.pi))
    assert hist.min() >= 15
    assert np.all(fwd[:, 1] > -0.99)  # pitch stays moderate
    assert len({s.family for s in a}) >= 8
    # poses differ from each other
    assert np.std(np.stack([s.full_pose for s in a]), axis=0).max() > 0.3


def test_bad_inputs():
    with pytest.raises(ValueError, match="daily"):
        sample_pose(np.random.default_rng(0), "yoga")
    with pytest.raises(TypeError):
        sample_pose(0, "daily")
    with pytest.raises(ValueError):
        sample_expression(np.random.default_rng(0), -1)


def test_mirror_is_an_involution():
    p = sample_pose(np.random.default_rng(3), "diverse").full_pose
    assert np.allclose(mirror_pose(mirror_pose(p)), p)
    m = mirror_pose(p)
    assert np.allclose(m[J["left_knee"], 0], p[J["right_knee"], 0])


def test_expression_small_and_deterministic():
    e1 = sample_expression(np.random.default_rng(5), 10)
    e2 = sample_expression(np.random.default_rng(5), 10)
    assert e1.shape == (10,) and np.array_equal(e1, e2) and np.abs(e1).max() <= 2.0


def test_sign_conventions_on_open_model(open_model):
    """T-pose rest, Y up, +Z forward, left = +X: check authored poses do what their names say."""
    j0 = _joints(open_model, np.zeros((55, 3)))
    lw, rw, ls = J["left_wrist"], J["right_wrist"], J["left_shoulder"]
    ja = _joints(open_model, _full("a_pose"))
    drop = j0[lw, 1] - ja[lw, 1]
    assert 0.25 < drop < 0.45 and abs(ja[lw, 1] - ja[rw, 1]) < 1e-4  # 45 degrees down, both sides
    jr = _joints(open_model, _full("stand_relaxed"))
    assert jr[lw, 1] < jr[ls, 1] - 0.4  # arms hang
    jw = _joints(open_model, _full("walk_contact"))
    assert jw[J["left_ankle"], 2] > jw[J["right_ankle"], 2] + 0.2  # left foot forward
    js = _joints(open_model, _full("sit_chair"))
    assert js[J["left_knee"], 2] > js[J["left_hip"], 2] + 0.3  # thighs forward
    assert js[J["left_ankle"], 1] < js[J["left_knee"], 1] - 0.3  # shins down
    jb = _joints(open_model, _full("bend_forward"))
    assert jb[J["head"], 2] > 0.3 and jb[J["head"], 1] < j0[J["head"], 1] - 0.2
    assert abs(jb[J["left_ankle"], 2] - jb[J["pelvis"], 2]) < 0.25  # legs stay under the body
    jh = _joints(open_model, _full("hands_on_hips"))
    assert abs(jh[lw, 1] - j0[J["pelvis"], 1]) < 0.2 and abs(jh[lw, 0]) < 0.3
    jp = _joints(open_model, _full("phone_call"))
    assert np.linalg.norm(jp[rw] - jp[J["head"]]) < 0.2  # right hand at the head
    jc = _joints(open_model, _full("arms_crossed"))
    assert jc[lw, 0] < 0.0 < jc[rw, 0] and jc[lw, 2] > 0.1  # wrists crossed in front
    ju = _joints(open_model, _full("reach_up"))
    assert ju[lw, 1] > ju[J["head"], 1] + 0.2


def test_self_intersection_rejection(open_model):
    test = self_intersection_test(open_model)
    through = np.zeros((55, 3))
    for side, s in (("left", 1), ("right", -1)):  # upper arms back-down, forearms folded into the chest
        through[J[f"{side}_shoulder"]] = _arm(96, -83, 96, side=s)
        through[J[f"{side}_elbow"]] = _elbow(112, 0, side=s)
    assert within_limits(through).all()
    assert test.rejects(through)
    for name in ("arms_crossed", "stand_relaxed", "hands_on_hips", "sit_chair", "t_pose", "phone_call"):
        assert not test.rejects(_full(name)), name
    # with a body model, sampled poses pass the test; the draw stays deterministic
    rng1, rng2 = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(10):
        a, b = sample_pose(rng1, "diverse", open_model), sample_pose(rng2, "diverse", open_model)
        assert np.array_equal(a.full_pose, b.full_pose) and a.attempts == b.attempts
        assert not test.rejects(a.full_pose)


def test_hard_preset_oversamples_the_tail_families(open_model):
    """``hard``: mostly overhead stretches, forward bends, floor sits, deep kneels and crossed legs; the
    ``daily`` and ``diverse`` presets never draw those new families (their draws are unchanged)."""
    from omnifit_data.synth.poses import _BASE_FAMILIES

    tail = {"overhead", "forward_bend", "floor_sit", "kneel_deep", "crossed_legs"}
    assert not tail & set(_BASE_FAMILIES) and tail <= set(POSE_FAMILIES)
    hard = [sample_pose(np.random.default_rng(s), "hard") for s in range(400)]
    fams = [x.family for x in hard]
    assert sum(f in tail for f in fams) / len(fams) > 0.65
    assert all(sum(f == t for f in fams) >= 40 for t in tail)
    for preset in ("daily", "diverse"):
        drawn = {sample_pose(np.random.default_rng(s), preset).family for s in range(300)}
        assert not drawn & tail and drawn <= set(_BASE_FAMILIES)
        keys = {k for s in range(300) for k in sample_pose(np.random.default_rng(s), preset).keys}
        assert all(KEY_POSES[k].family in _BASE_FAMILIES for k in keys)
    # with the body model, the hard poses pass the self-intersection test in few draws
    att = [sample_pose(np.random.default_rng(s), "hard", body_model=open_model).attempts for s in range(60)]
    assert np.mean(att) < 1.5 and max(att) < 20


def test_hard_key_poses_do_what_their_names_say(open_model):
    test = self_intersection_test(open_model)
    for name in ("stand_legs_crossed", "walk_crossover", "stand_legs_arms_crossed"):
        j = _joints(open_model, _full(name))
        assert j[J["left_ankle"], 0] < j[J["right_ankle"], 0] - 0.05, name  # the left foot lands right of the right one
        assert not test.rejects(_full(name)), name
    for name in ("overhead_straight", "overhead_clasp", "overhead_tiptoe", "kneel_upright_arms_up"):
        j = _joints(open_model, _full(name))
        assert min(j[J["left_wrist"], 1], j[J["right_wrist"], 1]) > j[J["head"], 1] + 0.15, name
    j0 = _joints(open_model, np.zeros((55, 3)))
    for name in ("fold_hang", "fold_soft_knees", "bend_wide_legs"):
        j = _joints(open_model, _full(name))
        assert j[J["head"], 1] < j0[J["pelvis"], 1], name  # the head below the hips
    for name in ("floor_sit_hug_knees", "floor_sit_straddle", "kneel_heels_fold"):
        j = _joints(open_model, _full(name))
        assert min(j[J["left_ankle"], 1], j[J["right_ankle"], 1]) > j0[J["left_ankle"], 1] + 0.3, name  # legs folded up
