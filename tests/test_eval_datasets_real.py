"""CAPE and 4D-DRESS adapters on fixtures written here in the published layouts and key names."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import trimesh
from scipy.spatial.transform import Rotation

from omnifit_data.body.modelfile import UnsafeModelFileError
from omnifit_eval.datasets import cape as cape_mod
from omnifit_eval.datasets import dress4d, etch, load_split, prepare_split
from omnifit_eval.datasets.real import selection_sha256
from omnifit_eval.datasets.registry import SPLITS, pinned
from omnifit_eval.datasets.selection import selection_digest

TAKES = {"00122_Inner_Take5": range(1, 146), "00122_Inner_Take8": range(11, 161)}
TRANSL = np.array([0.3, 0.9, -0.4])
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned",))


def _dump(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(obj, f)


def _smplx_params(frame: int) -> dict:
    rng = np.random.default_rng(frame)
    return {"global_orient": rng.normal(0, 0.2, 3), "body_pose": rng.normal(0, 0.1, 63),
            "left_hand_pose": np.zeros(45), "right_hand_pose": np.zeros(45), "jaw_pose": np.zeros(3),
            "leye_pose": np.zeros(3), "reye_pose": np.zeros(3), "betas": rng.normal(0, 0.5, 10),
            "expression": np.zeros(10), "transl": TRANSL + [0.001 * frame, 0, 0]}


@pytest.fixture(scope="module")
def dress_root(tmp_path_factory) -> Path:
    """Two 4D-DRESS test takes: basic_info.pkl, Meshes_pkl/mesh-f*.pkl, SMPLX/mesh-f*_smplx.pkl."""
    root = tmp_path_factory.mktemp("4d-dress")
    ico = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    for take, frames in TAKES.items():
        d = etch.take_path(root, take)
        _dump(d / dress4d.BASIC_INFO, {"scan_frames": np.array(list(frames)), "rotation": np.eye(3), "offset": None,
                                       "gender": "male"})
        for fr in frames:
            p = _smplx_params(fr)
            v = np.asarray(ico.vertices) + p["transl"]
            _dump(d / dress4d.MESH_FILE.format(frame=fr), {"vertices": v.astype(np.float32), "faces": np.asarray(ico.faces),
                                                           "colors": np.full((len(v), 3), 128, np.uint8),
                                                           "normals": np.asarray(ico.vertex_normals, np.float32),
                                                           "uvs": np.zeros((len(v), 2), np.float32)})
            _dump(d / dress4d.SMPLX_FILE.format(frame=fr), {k: v.astype(np.float32) for k, v in p.items()})
    return root


def test_etch_lists_and_ratio10_rule(dress_root):
    assert len(etch.dress_test_takes()) == 128 and len(etch.etch_lists()["4d-dress"]["train"]) == 393
    assert len(etch.dress_ratio10_frames()) == 1943 and SPLITS["4ddress-test-ratio10"].num_samples == 1943
    assert etch.cape_test_subjects() == ["00122", "00159", "00215"]
    assert pinned("4ddress-test-ratio10") == selection_sha256(SPLITS["4ddress-test-ratio10"])
    ids = dress4d.selection(dress_root, "ratio10", takes=list(TAKES))
    for take in TAKES:  # ETCH's list is sorted(frames)[::10] of each take
        listed = [etch.split_frame_id(f)[1] for f in ids if f.startswith(take + "_")]
        assert listed == etch.every_nth(dress4d.take_frames(dress_root, take), 10)
    assert ids[:2] == ["00122_Inner_Take5_00001", "00122_Inner_Take5_00011"] and ids[15] == "00122_Inner_Take8_00011"
    assert len(ids) == 30
    assert len(dress4d.selection(dress_root, "all", takes=list(TAKES))) == 145 + 150


def test_dress_frames_load_in_metres_zero_translated(dress_root, tiny_npz):
    from omnifit_data.body import load_body_model
    from omnifit_data.synth.sample import body_forward

    split = load_split("4ddress-test-ratio10", root=dress_root, takes=list(TAKES), body_model=str(tiny_npz), num_points=400)
    assert len(split) == 30 and split.source == "4ddress" and split.ids()[29] == "00122_Inner_Take8_00151"
    assert any("partial selection" in n for n in split.notes)
    s = split[16]  # 00122_Inner_Take8_00021
    assert s.id == "00122_Inner_Take8_00021" and s.meta["gender"] == "male" and s.joints_kind == "smplx55"
    assert s.points.shape == (400, 3) and s.points.dtype == np.float32
    assert np.allclose(np.linalg.norm(s.points, axis=1), 0.3, atol=0.01)  # scan centred on the body: transl removed
    assert np.allclose(s.meta["transl"], TRANSL + [0.021, 0, 0], atol=1e-6) and np.all(s.params["transl"] == 0)
    p = {k: v.astype(np.float32) for k, v in _smplx_params(21).items()}
    p["transl"] = np.zeros(3, np.float32)
    v_ref, j_ref, _ = body_forward(load_body_model(str(tiny_npz)), p)
    assert np.allclose(s.vertices, v_ref, atol=1e-6) and np.allclose(s.joints, j_ref, atol=1e-6)
    assert s.surface is not None and len(s.surface[1]) == 320
    again = split[16]
    assert np.array_equal(again.points, s.points)  # sampling seeded by the frame id
    kept = load_split("4ddress-test", root=dress_root, takes=["00122_Inner_Take5"], body_model=None, num_points=400,
                      zero_transl=False)
    assert len(kept) == 145 and kept[0].vertices is None
    assert np.allclose(kept[0].points.mean(0), TRANSL + [0.001, 0, 0], atol=0.03)


def test_dress_problems_are_listed_at_once(dress_root, monkeypatch):
    monkeypatch.delenv("OMNIFIT_BODY_MODELS", raising=False)
    with pytest.raises(ValueError, match=r"(?s)split 4ddress-test-ratio10 at .*: 126 problem\(s\):.*take 00122_Outer_Take11: .* is missing \(10 frames"):
        load_split("4ddress-test-ratio10", root=dress_root, body_model=None)
    with pytest.raises(ValueError, match=r"no body-model folder: pass body_models=.*OMNIFIT_BODY_MODELS.*body_model=None"):
        load_split("4ddress-test-ratio10", root=dress_root, takes=list(TAKES))
    with pytest.raises(ValueError, match="not 4D-DRESS test takes"):
        load_split("4ddress-test", root=dress_root, takes=["00122_Inner_Take2"], body_model=None)
    with pytest.raises(FileNotFoundError, match="dataset folder .* not found"):
        load_split("4ddress-test", root=dress_root / "nope")
    assert prepare_split("4ddress-test", root=dress_root, progress=False, takes=["00122_Inner_Take8"], body_model=None) == dress_root


def test_dress_malicious_and_malformed_pickles(dress_root, tmp_path, tiny_npz):
    import shutil

    take = "00122_Inner_Take5"
    root = tmp_path / "copy"
    shutil.copytree(etch.take_path(dress_root, take), etch.take_path(root, take))
    d = etch.take_path(root, take)
    _dump(d / dress4d.MESH_FILE.format(frame=11), {"vertices": _Evil(), "faces": np.zeros((1, 3), int)})
    split = load_split("4ddress-test-ratio10", root=root, takes=[take], body_model=str(tiny_npz), num_points=100)
    with pytest.raises(UnsafeModelFileError, match=r"mesh-f00011.pkl: refusing to load 'posix.system'"):
        split[1]
    bad = _smplx_params(21)
    bad["body_pose"] = bad["body_pose"][:60]
    _dump(d / dress4d.SMPLX_FILE.format(frame=21), bad)
    with pytest.raises(ValueError, match=r"mesh-f00021_smplx.pkl: field 'body_pose' has 60 values, expected 63"):
        split[2]
    _dump(d / dress4d.BASIC_INFO, _Evil())
    with pytest.raises(UnsafeModelFileError, match="basic_info.pkl"):
        load_split("4ddress-test-ratio10", root=root, takes=[take], body_model=str(tiny_npz), num_points=100)


# ----------------------------------------------------------------------------- CAPE
CAPE_SEQ = "longshort_ATUsquat"
CAPE_FRAMES = [1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12]  # frame 4 is a gap, as in CAPE's seq_lists


def _smpl_model(path: Path, rng) -> np.ndarray:
    """A SMPL-layout model pickle (the J_regressor a scipy sparse matrix, as in SMPL's files)."""
    V = 6890
    jr = np.zeros((24, V))
    for j in range(24):
        jr[j, rng.choice(V, 8, replace=False)] = 1 / 8
    kin = np.array([[4294967295, *SMPL_PARENTS[1:]], list(range(24))], dtype=np.int64)
    _dump(path, {"v_template": rng.normal(0, 0.3, (V, 3)), "f": rng.integers(0, V, (100, 3)),
                 "shapedirs": np.zeros((V, 3, 10)), "posedirs": np.zeros((V, 3, 207)),
                 "J_regressor": scipy.sparse.csc_matrix(jr), "weights": np.full((V, 24), 1 / 24), "kintree_table": kin})
    return jr


@pytest.fixture(scope="module")
def cape_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("cape")
    rng = np.random.default_rng(0)
    _dump(root / cape_mod.GENDERS_FILE, {"00122": "male", "00159": "female", "00215": "female"})
    minimal = rng.normal(0, 0.3, (6890, 3))
    (root / "minimal_body_shape" / "00122").mkdir(parents=True)
    np.save(root / cape_mod.MINIMAL_FILE.format(subject="00122"), minimal)
    fits = root.parent / (root.name + "_smplx_fits")
    for i in CAPE_FRAMES:
        pose = np.zeros(72)
        if i == 7:
            pose[3:6] = [np.pi / 2, 0, 0]  # left hip 90 degrees about x
        p = root / cape_mod.FRAME_FILE.format(subject="00122", seq=CAPE_SEQ, i=i)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez(p, v_posed=rng.normal(0, 0.3, (6890, 3)) + TRANSL, v_cano=minimal, pose=pose, transl=TRANSL)
        f = fits / "00122" / CAPE_SEQ / f"{CAPE_SEQ}.{i:06d}.npz"
        f.parent.mkdir(parents=True, exist_ok=True)
        np.savez(f, vertices=np.full((10475, 3), 0.01 * i, np.float32))
    ico = trimesh.creation.icosphere(subdivisions=3, radius=300.0)
    for i in CAPE_FRAMES:  # raw scans pair with the frames by sorted order
        scan = root / "raw_scans" / "00122" / CAPE_SEQ / f"{CAPE_SEQ}.{i:06d}.ply"
        scan.parent.mkdir(parents=True, exist_ok=True)
        trimesh.Trimesh(np.asarray(ico.vertices) + TRANSL * 1000.0, ico.faces, process=False).export(scan)  # millimetres
    jr = _smpl_model(root.parent / "smpl" / "SMPL_MALE.pkl", rng)
    return root, root.parent / "smpl", fits, jr, minimal


def test_cape_frames_units_and_smpl_joints(cape_root):
    root, smpl_dir, fits, jr, minimal = cape_root
    split = load_split("cape-test", root=root, subjects=["00122"], smpl_model=smpl_dir, smplx_fits=fits, num_points=500)
    assert split.ids() == [f"00122/{CAPE_SEQ}/000001", f"00122/{CAPE_SEQ}/000007", f"00122/{CAPE_SEQ}/000012"]
    assert len(load_split("cape-test-all", root=root, subjects=["00122"], smpl_model=smpl_dir)) == len(CAPE_FRAMES)
    s0, s7 = split[0], split[1]
    assert s0.joints_kind == "smpl24" and s0.joints.shape == (24, 3) and s0.params is None
    rest = jr @ minimal
    assert np.allclose(s0.joints, rest + TRANSL, atol=1e-5)  # zero pose: regressed rest joints, translated
    R = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()
    want = rest.copy()
    for j in (4, 7, 10):  # the left leg below the hip turns about the hip
        want[j] = rest[1] + R @ (rest[j] - rest[1])
    assert np.allclose(s7.joints, want + TRANSL, atol=1e-5)
    # units: the millimetre raw scan of frame 7 comes out in metres; without raw scans, the registration
    assert "raw scan (mm)" in s7.meta["input"] and s7.surface is not None
    assert np.allclose(np.linalg.norm(s7.points - TRANSL, axis=1), 0.3, atol=0.005)
    reg = load_split("cape-test", root=root, subjects=["00122"], smpl_model=smpl_dir, scans=None, num_points=500)[0]
    assert "v_posed" in reg.meta["input"] and reg.surface is None and reg.points.shape == (500, 3)
    assert np.abs(reg.points - TRANSL).max() < 2.0  # registrations are metres already
    assert s7.vertices.shape == (10475, 3) and np.allclose(s7.vertices, 0.07)
    assert any("V2V from the user's SMPL-X fits" in n for n in split.notes)


def test_cape_without_smpl_or_fits_says_what_is_missing(cape_root, monkeypatch):
    root, *_ = cape_root
    monkeypatch.delenv("OMNIFIT_BODY_MODELS", raising=False)
    split = load_split("cape-test", root=root, subjects=["00122"], num_points=200)
    s = split[0]
    assert s.joints is None and s.vertices is None
    assert any("no SMPL model file found" in n for n in split.notes) and any("no V2V" in n for n in split.notes)
    with pytest.raises(ValueError, match=r"(?s)2 problem\(s\):.*test subject 00159: no frames.*test subject 00215"):
        load_split("cape-test", root=root)  # the other test subjects' files are not in the fixture
    with pytest.raises(ValueError, match=r"split cape-test: unknown option\(s\) \['takes'\]; valid: \['subjects'"):
        load_split("cape-test", root=root, takes=["x"])
    with pytest.raises(ValueError, match="synthetic splits take no options"):
        load_split("synth-cape-v1-mini", root=root, takes=["x"])


def test_cape_malicious_genders_pickle_is_refused(cape_root, tmp_path):
    import shutil

    root, *_ = cape_root
    copy = tmp_path / "cape"
    shutil.copytree(root, copy)
    _dump(copy / cape_mod.GENDERS_FILE, {"00122": _Evil()})
    with pytest.raises(UnsafeModelFileError, match="subj_genders.pkl: refusing to load 'posix.system'"):
        load_split("cape-test", root=copy, subjects=["00122"])


def test_selection_digest_is_order_sensitive():
    assert selection_digest(["a", "b"]) != selection_digest(["b", "a"])
    assert len(selection_digest([])) == 64
