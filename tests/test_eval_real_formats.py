"""One test per row of the real-data problems (4D-DRESS and CAPE as they ship): each ends in a correct
result or one clear line naming the file and the fix. Fixtures are written here in the upstream layouts."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

import real_fixtures as rf
from omnifit_eval.datasets import cape as cape_mod
from omnifit_eval.datasets import dress4d, etch, load_split, prepare_split

TAKE = "00122_Inner_Take5"
TAKE_F = "00122_Inner_Take8"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    bm = tmp_path_factory.mktemp("bm")
    return bm, rf.write_smplx_models(bm)


@pytest.fixture(scope="module")
def dress(tmp_path_factory, models):
    bm, m = models
    root = tmp_path_factory.mktemp("4d-dress")
    rf.write_dress_take(root, TAKE, [1, 11], "male", m)
    rf.write_dress_take(root, TAKE_F, [11, 21], "female", m)
    return root


def test_pca12_hands_are_expanded_through_the_model_file(dress, models):
    bm, m = models
    split = load_split("4ddress-test", root=dress, body_models=bm, takes=[TAKE])
    s = split.ground_truth(1)
    raw = rf.smplx_params(11)
    pca = dress4d.hand_pca(m["male"])
    want = raw["left_hand_pose"] @ pca["hands_componentsl"][:12] + pca["hands_meanl"]
    assert np.allclose(s.params["left_hand_pose"], want, atol=1e-5) and s.params["left_hand_pose"].shape == (45,)
    # 45-value hands still read, as the full axis-angle pose
    p45 = rf.smplx_params(3, hands="axis45")
    out = dress4d.expand_hands({k: np.float32(v) for k, v in p45.items()}, pca, "x")
    assert np.array_equal(out["right_hand_pose"], np.float32(p45["right_hand_pose"]))


def test_prepare_is_ready_only_when_every_frame_reads(dress, models, tmp_path, capsys):
    import shutil

    bm, _ = models
    root = tmp_path / "copy"
    shutil.copytree(dress, root)
    assert prepare_split("4ddress-test", root=root, body_models=bm, takes=[TAKE], progress=False) == root
    (etch.take_path(root, TAKE) / dress4d.MESH_FILE.format(frame=11)).write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match=r"(?s)1 of 2 frame\(s\) cannot be read:.*mesh-f00011.pkl: cannot unpickle"):
        prepare_split("4ddress-test", root=root, body_models=bm, takes=[TAKE], progress=False)


def test_gendered_models_come_from_the_body_model_folder(dress, models, tmp_path, monkeypatch):
    bm, m = models
    monkeypatch.setenv("OMNIFIT_BODY_MODELS", str(bm))
    split = load_split("4ddress-test", root=dress, takes=[TAKE, TAKE_F])
    assert split.body_model == str(m["neutral"])
    assert [split.ground_truth(i).meta["gender"] for i in (0, 2)] == ["male", "female"]
    monkeypatch.setenv("OMNIFIT_BODY_MODELS", str(tmp_path / "empty"))
    with pytest.raises(ValueError, match=r"SMPL-X model for gender female not found \(looked in: .*SMPLX_FEMALE.npz.*smpl-x.is.tue.mpg.de"):
        load_split("4ddress-test", root=dress, takes=[TAKE_F])


def test_neutral_stands_in_for_a_gendered_model_only_with_a_warning(dress, tmp_path):
    bm = tmp_path / "bm"
    rf.write_smplx_models(bm, genders=("neutral",))
    split = load_split("4ddress-test", root=dress, body_models=bm, takes=[TAKE])
    assert any(n.startswith("warning: SMPLX_NEUTRAL stands in for the male model") for n in split.notes)


def test_one_model_for_every_take_warns_when_genders_differ(dress, models):
    _, m = models
    split = load_split("4ddress-test", root=dress, body_model=str(m["male"]), takes=[TAKE, TAKE_F])
    assert any("warning: one SMPL-X model" in n and "female, male" in n for n in split.notes)


def test_millimetre_scans_read_as_metres_are_refused(models, tmp_path):
    bm, m = models
    root = tmp_path / "mm"
    rf.write_dress_take(root, TAKE, [1], "male", m, scan_scale=1000.0)
    split = load_split("4ddress-test", root=root, body_models=bm, takes=[TAKE], num_points=200)
    with pytest.raises(ValueError, match=r"mesh-f00001.pkl: the scan spans 1[0-9]{3}(\.[0-9]+)? m read as metres, a person spans "
                                         r"0.4-3.0 m: it looks like millimetres .*pass scan_units="):
        split[0]
    ok = load_split("4ddress-test", root=root, body_models=bm, takes=[TAKE], num_points=200, scan_units="mm")
    assert np.ptp(ok[0].points, axis=0).max() < 2.5


def test_betas_beyond_the_model_warn_in_the_notes(models, tmp_path):
    bm, m = models
    root = tmp_path / "b300"
    rf.write_dress_take(root, TAKE, [1], "male", m, num_betas=300)
    split = load_split("4ddress-test", root=root, body_models=bm, takes=[TAKE])
    assert any("the fits hold 300 betas, the SMPL-X model uses 16 components" in n for n in split.notes)


def test_late_starting_take_and_bytes_gender(models, tmp_path):
    bm, m = models
    root = tmp_path / "late"
    take = "00122_Outer_Take16"
    frames = rf.ratio10_frames(take)
    assert frames[0] == 16
    rf.write_dress_take(root, take, frames[:2], "female", m, gender_bytes=True)
    split = load_split("4ddress-test", root=root, body_models=bm, takes=[take])
    assert split.ids() == [f"{take}_00016", f"{take}_00026"]  # addressed by basic_info's scan_frames ('00016', ...)
    assert split.ground_truth(0).meta["gender"] == "female"


# ----------------------------------------------------------------------------- CAPE
SEQ = "longshort_ATUsquat"
FRAMES = [1, 2, 3, 5, 6]


def _py2_genders(genders: dict[str, str]) -> bytes:
    """A Python-2 pickle (protocol 2, py2 str = SHORT_BINSTRING), as misc/subj_genders.pkl ships."""
    out = b"\x80\x02}q\x00("
    for k, v in genders.items():
        out += b"U" + bytes([len(k)]) + k.encode() + b"U" + bytes([len(v)]) + v.encode()
    return out + b"u."


@pytest.fixture(scope="module")
def cape(tmp_path_factory):
    root = tmp_path_factory.mktemp("cape")
    (root / "misc").mkdir()
    (root / cape_mod.GENDERS_FILE).write_bytes(_py2_genders({"00122": "male", "00159": "female", "00215": "male",
                                                             "00032": "male"}))
    smpl = tmp_path_factory.mktemp("smpl_models")
    rf.write_smpl_model(smpl / "basicmodel_m_lbs_10_207_0_v1.0.0.pkl")
    minimal = rf.open_arrays()["v_template"][rf.smpl_subset_ids()].astype(np.float64)
    (root / "minimal_body_shape" / "00122").mkdir(parents=True)
    np.save(root / cape_mod.MINIMAL_FILE.format(subject="00122"), minimal)
    scans = root / "raw_scans" / "00122" / SEQ
    scans.mkdir(parents=True)
    for k, i in enumerate(FRAMES):
        pose = np.zeros(72)
        pose[3:6] = [0.3 * k, 0, 0]
        p = root / cape_mod.FRAME_FILE.format(subject="00122", seq=SEQ, i=i)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez(p, v_posed=minimal + 0.01, v_cano=minimal, pose=pose, transl=np.array([0.1, 0.2, 0.3]))
        ico = trimesh.creation.icosphere(subdivisions=2, radius=0.4 + 0.01 * k)
        trimesh.Trimesh(ico.vertices * 1000.0, ico.faces, process=False).export(scans / f"scan_{k:03d}.ply")  # mm
    return root, smpl, minimal


def test_cape_smpl_file_names_both_cases_and_ptf_layout(cape, tmp_path):
    root, smpl, minimal = cape
    a = load_split("cape-test-all", root=root, subjects=["00122"], smpl_model=smpl)  # lower-case basicmodel_m_
    ptf = tmp_path / "body_models" / "smpl" / "male"
    ptf.mkdir(parents=True)
    (ptf / "model.pkl").write_bytes((smpl / "basicmodel_m_lbs_10_207_0_v1.0.0.pkl").read_bytes())
    b = load_split("cape-test-all", root=root, subjects=["00122"], body_models=tmp_path / "body_models")
    ja, jb = a.ground_truth(0).joints, b.ground_truth(0).joints
    assert ja is not None and np.array_equal(ja, jb) and "model.pkl" in b.ground_truth(0).meta["smpl_model"]
    assert not any("no SMPL model file found" in n for n in a.notes)
    with pytest.raises(ValueError, match=r"SMPL model for gender male not found under smpl_model=.*basicModel_m_lbs"):
        load_split("cape-test-all", root=root, subjects=["00122"], smpl_model=tmp_path / "nothing")


def test_cape_py2_and_bytes_genders(cape, tmp_path):
    root, *_ = cape
    assert cape_mod.read_genders(root / cape_mod.GENDERS_FILE)["00159"] == "female"
    p = tmp_path / "g.pkl"
    p.write_bytes(pickle.dumps({"00122": b"male", b"00159": b"female"}))
    assert cape_mod.read_genders(p) == {"00122": "male", "00159": "female"}
    p.write_bytes(pickle.dumps({"00122": "robot"}))
    with pytest.raises(ValueError, match=r"g.pkl: field 'gender of subject 00122' must be 'male', 'female'"):
        cape_mod.read_genders(p)


def test_cape_raw_scans_pair_by_sorted_order_and_counts_must_agree(cape, tmp_path):
    import shutil

    root, smpl, _ = cape
    split = load_split("cape-test-all", root=root, subjects=["00122"], smpl_model=smpl, num_points=300)
    s = split[2]
    assert "scan_002.ply" in s.meta["input"] and "raw scan (mm)" in s.meta["input"]
    assert any("paired with the npz frames by sorted order" in n for n in split.notes)
    assert np.abs(np.linalg.norm(s.points, axis=1) - 0.42).max() < 0.01  # millimetres -> metres
    copy = tmp_path / "cape"
    shutil.copytree(root, copy)
    (copy / "raw_scans" / "00122" / SEQ / "scan_004.ply").unlink()
    with pytest.raises(ValueError, match=r"4 raw scans for 5 npz frames of 00122/longshort_ATUsquat; .*sorted order"):
        load_split("cape-test-all", root=copy, subjects=["00122"], smpl_model=smpl)


def test_cape_scans_already_in_metres_are_refused(cape, tmp_path):
    import shutil

    root, smpl, _ = cape
    copy = tmp_path / "cape"
    shutil.copytree(root, copy)
    for f in sorted((copy / "raw_scans" / "00122" / SEQ).glob("*.ply")):
        ico = trimesh.creation.icosphere(subdivisions=2, radius=0.85)
        trimesh.Trimesh(ico.vertices, ico.faces, process=False).export(f)  # metres, though CAPE ships millimetres
    split = load_split("cape-test-all", root=copy, subjects=["00122"], smpl_model=smpl, num_points=300)
    with pytest.raises(ValueError, match=r"scan_000.ply: the raw scan spans 0.001[0-9]* m read as millimetres.*looks like metres"):
        split[0]


def test_cape_neutral_smpl_for_a_male_subject_warns(cape, tmp_path):
    root, smpl, _ = cape
    d = tmp_path / "smpl"
    d.mkdir()
    (d / "SMPL_NEUTRAL.pkl").write_bytes((smpl / "basicmodel_m_lbs_10_207_0_v1.0.0.pkl").read_bytes())
    split = load_split("cape-test", root=root, subjects=["00122"], smpl_model=d)
    assert any(n.startswith("warning: the neutral SMPL model stands in for the male") for n in split.notes)


def test_cape_corrupt_npz_is_one_line_naming_the_file(cape, tmp_path):
    import shutil

    root, smpl, _ = cape
    copy = tmp_path / "cape"
    shutil.copytree(root, copy)
    bad = copy / cape_mod.FRAME_FILE.format(subject="00122", seq=SEQ, i=3)
    bad.write_bytes(b"PK\x03\x04 broken")
    split = load_split("cape-test-all", root=copy, subjects=["00122"], smpl_model=smpl)
    with pytest.raises(ValueError, match=r"^.*longshort_ATUsquat.000003.npz: not a readable npz \(BadZipFile") as e:
        split.ground_truth(2)
    assert "\n" not in str(e.value)


def test_cape_etch_protocol_poses_the_smpl_body(cape):
    from omnifit_data.body.lbs import batch_rodrigues  # noqa: F401 - the forward used by the reader

    root, smpl, minimal = cape
    split = load_split("cape-test-all-etch", root=root, subjects=["00122"], smpl_model=smpl)
    s0 = split.ground_truth(0)
    assert s0.vertices.shape == (6890, 3) and split.protocol == "etch"
    assert np.allclose(s0.vertices, minimal + [0.1, 0.2, 0.3], atol=1e-5)  # zero pose: the minimal body, translated
    assert not np.allclose(split.ground_truth(2).vertices, minimal + [0.1, 0.2, 0.3], atol=1e-3)


def test_cape_run_records_mpjpe22(cape, tmp_path):
    from omnifit_eval.runner import run_eval

    root, smpl, _ = cape
    res = run_eval("mean-body", "cape-test-all", root=root, split_options={"subjects": ["00122"], "smpl_model": str(smpl)},
                   db=tmp_path / "lb.sqlite", work=tmp_path / "w", limit=2, progress=False, log=lambda s: None)
    assert res["status"] == "done" and res["summary"]["mpjpe22_cm"]["n"] == 2
    assert res["summary"]["v2v_all_cm"]["mean"] is None
