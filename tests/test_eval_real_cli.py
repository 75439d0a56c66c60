"""`omnifit eval prepare | run | report` on 4D-DRESS fixtures in the shipped layout, both protocols.

Three test takes (one female with its gender stored as bytes, one starting late at frame 00016), the
SMPL-X files as SMPLX_{MALE,FEMALE,NEUTRAL}.npz copies of the open model in a body-model folder, the SMPL
file a decimation of the neutral one, and ETCH's smplh ground truth beside them. The same takes once more
with SMPL-X files that are a stand-in of another topology: omnifit-compact through the body-model bridge.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

import real_fixtures as rf

TAKES = {"00122_Inner_Take5": ("male", [1, 11, 21]), "00122_Inner_Take8": ("female", [11, 21, 31]),
         "00122_Outer_Take16": ("male", [16, 26, 36])}


@pytest.fixture(scope="module")
def dress(tmp_path_factory):
    base = tmp_path_factory.mktemp("real")
    root, bm = base / "4d-dress", base / "body_models"
    models = rf.write_smplx_models(bm)
    ids, faces = rf.smpl_topology(models["neutral"])  # a surface: the bridge's registration checks its normals
    rf.write_smpl_model(bm / "smpl" / "SMPL_NEUTRAL.pkl", smplx_file=models["neutral"], topology=(ids, faces))
    for take, (gender, frames) in TAKES.items():
        rf.write_dress_take(root, take, frames, gender, models, smplh=root / "smplh", smpl_ids=ids, smpl_faces=faces,
                            gender_bytes=take == "00122_Inner_Take8")
    return root, bm, models, ids


def _takes_option() -> str:
    return "takes=[" + ",".join(TAKES) + "]"


def test_gt_equals_an_independent_smplx_forward(dress):
    from omnifit_eval.datasets import load_split

    root, bm, models, _ = dress
    split = load_split("4ddress-test", root=root, body_models=bm, takes=list(TAKES), num_points=300)
    assert len(split) == 9 and split.protocol == "paper" and split.body_model == str(models["neutral"])
    assert split.ids()[6] == "00122_Outer_Take16_00016"  # a take starting late is read from its scan_frames
    for i in (0, 4, 6):
        s = split.ground_truth(i)
        take, frame = s.meta["take"], s.meta["frame"]
        p = rf.smplx_params(frame)
        assert p["left_hand_pose"].shape == (12,) and s.meta["hands"] == "pca"
        p["transl"] = np.zeros(3)  # zero-translated, as ETCH
        v, j = rf.forward_smplx(models[TAKES[take][0]], {k: np.float32(x).astype(np.float64) for k, x in p.items()})
        assert s.meta["gender"] == TAKES[take][0]
        assert np.abs(s.vertices - v).max() < 1e-6 and np.abs(s.joints - j).max() < 1e-6
    # the other gender's model gives another body: the per-take choice matters
    s = split.ground_truth(4)
    p = rf.smplx_params(21)
    p["transl"] = np.zeros(3)
    v_male, _ = rf.forward_smplx(models["male"], p)
    assert np.abs(s.vertices - v_male).max() > 0.01


def _rows(db):
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    return [dict(r) for r in con.execute("SELECT method, split, notes, v2v_all_cm_mean, mpjpe22_cm_mean, num_samples FROM runs")]


@pytest.mark.slow
def test_cli_prepare_run_report_both_protocols(dress, tmp_path, capsys, monkeypatch):
    from omnifit.cli import main

    root, bm, _, _ = dress
    db, work, out = str(tmp_path / "lb.sqlite"), str(tmp_path / "work"), tmp_path / "report"
    common = ["--root", str(root), "--split-option", _takes_option()]
    assert main(["eval", "prepare", "4ddress-test", *common, "--body-models", str(bm)]) == 0
    text = capsys.readouterr().out
    assert "9 frames at" in text and "read and checked" in text and "ready and verified" in text
    monkeypatch.setenv("OMNIFIT_BODY_MODELS", str(bm))  # the default body-model folder
    icp = ["--option", "steps=[2,3,3,2]", "--option", "yaw_candidates=1", "--option", "cloud_points=400",
           "--option", "batch_size=1", "--no-plausibility"]
    for protocol in ("paper", "etch"):
        run = ["eval", "run", "--split", "4ddress-test", "--protocol", protocol, "--db", db, "--work", work, *common]
        assert main([*run, "--method", "mean-body", "--limit", "3"]) == 0
        assert main([*run, "--method", "scan-icp", "--limit", "1", *icp]) == 0
    rows = {(r["split"], r["method"]): r for r in _rows(db)}
    assert set(rows) == {(s, m) for s in ("4ddress-test", "4ddress-test-etch") for m in ("mean-body", "scan-icp")}
    paper, etch_row = rows[("4ddress-test", "mean-body")], rows[("4ddress-test-etch", "mean-body")]
    assert paper["notes"].startswith("protocol paper") and etch_row["notes"].startswith("protocol etch")
    assert paper["num_samples"] == 3 and paper["v2v_all_cm_mean"] > 0.5 and paper["mpjpe22_cm_mean"] > 0.5
    assert etch_row["mpjpe22_cm_mean"] > 0.5
    from omnifit_eval.datasets.protocols import bridge_available

    if bridge_available() is None:
        assert etch_row["v2v_all_cm_mean"] is not None
    else:
        assert etch_row["v2v_all_cm_mean"] is None and "no V2V: the body-model bridge is not available" in etch_row["notes"]
    assert main(["eval", "report", "--out", str(out), "--db", db, "--no-images"]) == 0
    md = (out / "report.md").read_text()
    assert "### 4ddress-test-etch" in md and "### 4ddress-test\n" in md
    assert "note: protocol etch" in md and "note: protocol paper" in md
    js = json.loads((out / "report.json").read_text())
    assert js["measured"]["4ddress-test-etch"]["notes"][0].startswith("protocol etch")


def test_resume_uses_the_per_sample_cache_and_options_key_it(dress, tmp_path):
    from omnifit_eval.runner import run_eval

    root, bm, _, _ = dress
    kw = {"root": root, "db": tmp_path / "lb.sqlite", "work": tmp_path / "work", "progress": False, "log": lambda s: None}
    opts = {"body_models": str(bm), "takes": list(TAKES)}
    a = run_eval("mean-body", "4ddress-test", split_options=opts, limit=2, **kw)
    files = sorted(p.name for p in (tmp_path / "work").rglob("*.npz"))
    assert files == ["000000.npz", "000001.npz"]
    b = run_eval("mean-body", "4ddress-test", split_options=opts, limit=3, **kw)
    assert a["cache"] == b["cache"] and len(list((tmp_path / "work").rglob("*.npz"))) == 3
    assert b["summary"]["v2v_all_cm"]["n"] == 3
    c = run_eval("mean-body", "4ddress-test", split_options={**opts, "num_points": 800}, limit=1, **kw)
    assert c["cache"] != a["cache"]  # other reader options, other inputs: another cache


def test_pool_workers_give_the_rows_of_one_process(dress, tmp_path):
    from omnifit_eval.runner import run_eval

    root, bm, _, _ = dress
    opts = {"body_models": str(bm), "takes": list(TAKES)}
    res = []
    for w in (1, 2):
        res.append(run_eval("mean-body", "4ddress-test-etch", split_options=opts, limit=4, workers=w, root=root,
                            db=tmp_path / f"lb{w}.sqlite", work=tmp_path / f"work{w}", progress=False, log=lambda s: None))
    assert res[0]["summary"]["mpjpe22_cm"] == res[1]["summary"]["mpjpe22_cm"]


def test_etch_protocol_inputs_follow_etch(dress):
    import trimesh

    from omnifit_eval.datasets import dress4d, etch, load_split

    root, bm, _, _ = dress
    split = load_split("4ddress-test-etch", root=root, body_models=bm, takes=["00122_Inner_Take5"])
    s = split[1]
    assert s.joints_kind == "smpl24" and s.vertices.shape == (6890, 3) and s.points.shape == (5000, 3)
    fid = "00122_Inner_Take5_00011"
    obj = trimesh.load_mesh(root / "smplh" / fid / f"mesh_smpl_{fid}.obj", process=False, maintain_order=True)
    assert np.allclose(s.vertices, obj.vertices, atol=1e-6)
    # ETCH's points: trimesh.sample.sample_surface on the uncleaned, zero-translated scan, seed + 15
    from omnifit_data.body.modelfile import read_pickle

    mesh = read_pickle(etch.take_path(root, "00122_Inner_Take5") / dress4d.MESH_FILE.format(frame=11))
    t = rf.smplx_params(11)["transl"]
    scan = trimesh.Trimesh(np.asarray(mesh["vertices"], np.float64) - t, mesh["faces"], process=False)
    want, _ = trimesh.sample.sample_surface(scan, 5000, seed=15)
    assert np.allclose(s.points, want, atol=1e-5)


@pytest.mark.skipif(__import__("omnifit_eval.datasets.protocols", fromlist=["x"]).bridge_available() is not None,
                    reason="V2V under protocol etch needs omnifit_data.body.correspond.bridge_to_template (the body-model bridge)")
def test_etch_v2v_through_the_bridge(dress):
    from omnifit_data.body import load_body_model
    from omnifit_eval.datasets import load_split

    root, bm, models, ids = dress
    split = load_split("4ddress-test-etch", root=root, body_models=bm, takes=["00122_Inner_Take5"])
    assert split.carries_to_gt
    from omnifit_data.synth.sample import body_forward

    neutral = load_body_model(str(models["neutral"]))  # the SMPL fixture is a decimation of this model's surface
    p = {k: np.float32(v) for k, v in rf.smplx_params(1).items()}
    from omnifit_eval.datasets import dress4d

    v, _, _ = body_forward(neutral, dress4d.expand_hands(p, dress4d.hand_pca(models["neutral"]), "x"))
    carried = split.to_gt_topology(v[None], neutral)[0]
    assert carried.shape == (6890, 3)
    err = np.linalg.norm(carried - v[ids], axis=1)
    # the SMPL fixture's vertices lie on this model's surface: the carried body is its own, to millimetres (a wrong
    # frame, unit or vertex order is tens of cm off)
    assert np.isfinite(err).all() and np.median(err) < 2e-3 and np.percentile(err, 95) < 1e-2, err.mean()


# -- SMPL-X files that are not the open model: omnifit-compact through the body-model bridge -----------------------
@pytest.fixture(scope="module")
def dress_standin(tmp_path_factory):
    """The same takes, with SMPLX_{MALE,FEMALE,NEUTRAL}.npz a stand-in (another topology, mean shape and shape
    basis) and the SMPL fixture a decimation of its neutral file (a surface of 6,890 of its vertices)."""
    base = tmp_path_factory.mktemp("real_standin")
    root, bm = base / "4d-dress", base / "body_models"
    models = rf.write_smplx_models(bm, standin=True)
    ids, faces = rf.smpl_topology(models["neutral"])
    rf.write_smpl_model(bm / "smpl" / "SMPL_NEUTRAL.pkl", smplx_file=models["neutral"], topology=(ids, faces))
    for take, (gender, frames) in TAKES.items():
        rf.write_dress_take(root, take, frames, gender, models, smplh=root / "smplh", smpl_ids=ids, smpl_faces=faces,
                            gender_bytes=take == "00122_Inner_Take8")
    return root, bm, models


def _runs(db):
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    return {(r["split"], r["method"]): dict(r) for r in con.execute(
        "SELECT method, split, notes, cache, num_samples, v2v_all_cm_mean, mpjpe22_cm_mean, vertex_error FROM runs")}


@pytest.mark.slow
@pytest.mark.skipif(__import__("omnifit_eval.datasets.protocols", fromlist=["x"]).bridge_available() is not None,
                    reason="needs the body-model bridge (omnifit_data.body.correspond)")
def test_cli_compact_through_the_bridge_on_standin_smplx_files(dress_standin, tmp_path, capsys, monkeypatch):
    """Gendered SMPL-X files of another topology: the ground truth is still the smplx package's forward of each pkl;
    from the CLI, omnifit-compact runs on both protocols through the bridge (computed once, cached in
    $OMNIFIT_CACHE), records it in its config, and scores V2V on the stand-in (paper) or the SMPL mesh (etch)."""
    from omnifit.cli import main
    from omnifit_data.body import load_body_model
    from omnifit_eval.datasets import load_split

    root, bm, models = dress_standin
    monkeypatch.setenv("OMNIFIT_CACHE", str(tmp_path / "cache"))
    neutral = load_body_model(str(models["neutral"]))
    assert neutral.num_vertices != load_body_model("open").num_vertices  # another topology than the open model

    # ground truth: an independent forward of the pkl through the take's gendered stand-in file
    split = load_split("4ddress-test", root=root, body_models=bm, takes=list(TAKES), num_points=300)
    assert split.body_model == str(models["neutral"])
    for i in (0, 4, 6):
        s = split.ground_truth(i)
        take, frame = s.meta["take"], s.meta["frame"]
        p = rf.smplx_params(frame)
        p["transl"] = np.zeros(3)
        v, j = rf.forward_smplx(models[TAKES[take][0]], {k: np.float32(x).astype(np.float64) for k, x in p.items()})
        assert s.vertices.shape == (neutral.num_vertices, 3) and s.meta["gender"] == TAKES[take][0]
        assert np.abs(s.vertices - v).max() < 1e-6 and np.abs(s.joints - j).max() < 1e-6

    db, work, out = str(tmp_path / "lb.sqlite"), str(tmp_path / "work"), tmp_path / "report"
    common = ["--root", str(root), "--body-models", str(bm), "--split-option", _takes_option()]
    assert main(["eval", "prepare", "4ddress-test", *common]) == 0
    assert "ready and verified" in capsys.readouterr().out
    icp = ["--option", "steps=[2,3,3,2]", "--option", "yaw_candidates=1", "--option", "cloud_points=400",
           "--option", "batch_size=1", "--no-plausibility"]
    bridges = tmp_path / "cache" / "bridges"
    stamps = {}
    for protocol in ("paper", "etch"):
        run = ["eval", "run", "--split", "4ddress-test", "--protocol", protocol, "--db", db, "--work", work, *common]
        assert main([*run, "--method", "mean-body", "--limit", "4"]) == 0
        assert main([*run, "--method", "scan-icp", "--limit", "1", *icp]) == 0
        assert main([*run, "--method", "omnifit-compact", "--limit", "4", "--no-plausibility"]) == 0
        text = capsys.readouterr().out
        assert "skipped" not in text, text
        stamps[protocol] = {f.name: f.stat().st_mtime_ns for f in bridges.glob("bridge-*.npz")}
    # open -> stand-in (the network's landmarks) and SMPL template -> stand-in (etch), each computed once
    assert len(stamps["etch"]) == 2 and set(stamps["paper"]) < set(stamps["etch"])
    assert all(stamps["etch"][k] == t for k, t in stamps["paper"].items())

    rows = _runs(db)
    assert set(rows) == {(s, m) for s in ("4ddress-test", "4ddress-test-etch")
                         for m in ("mean-body", "scan-icp", "omnifit-compact")}
    for (sp, method), r in sorted(rows.items()):
        print(f"{sp:18s} {method:16s} n={r['num_samples']} V2V {r['v2v_all_cm_mean']:.2f} cm  "
              f"MPJPE-22 {r['mpjpe22_cm_mean']:.2f} cm")
    for sp, nv in (("4ddress-test", neutral.num_vertices), ("4ddress-test-etch", 6890)):
        r = rows[(sp, "omnifit-compact")]
        cfg = json.loads((Path(r["cache"]) / "config.json").read_text())["method"]
        assert cfg["bridge"]["target_checksum"] == neutral.checksum  # the landmarks went over the bridge
        assert cfg["bridge"]["source_checksum"] == load_body_model("open").checksum
        assert r["num_samples"] == 4 and np.isfinite(r["v2v_all_cm_mean"]) and np.isfinite(r["mpjpe22_cm_mean"])
        # the network on naked fixture bodies: a few cm (4 samples: 3-11 cm each, the spread of the network on these
        # random poses), far below the mean body's error
        assert 0.3 < r["v2v_all_cm_mean"] < 8.0, r["v2v_all_cm_mean"]
        assert r["v2v_all_cm_mean"] < 0.5 * rows[(sp, "mean-body")]["v2v_all_cm_mean"]
        # the per-vertex error has the ground truth's topology: the stand-in's (paper) or SMPL's (etch)
        for m in ("mean-body", "scan-icp", "omnifit-compact"):
            assert len(rows[(sp, m)]["vertex_error"]) == 4 * nv, (sp, m)
    etch_notes = rows[("4ddress-test-etch", "omnifit-compact")]["notes"]
    assert etch_notes.startswith("protocol etch") and "V2V against the SMPL mesh" in etch_notes
    # the route of the etch scores: a take's exact SMPL-X body, carried to SMPL topology, lands on its SMPL mesh
    etch_split = load_split("4ddress-test-etch", root=root, body_models=bm, takes=list(TAKES))
    s = split.ground_truth(4)
    carried = etch_split.to_gt_topology(s.vertices[None], neutral)[0]
    d = np.linalg.norm(carried - etch_split.ground_truth(4).vertices, axis=1)
    print(f"exact body carried to SMPL topology: median {np.median(d) * 1e3:.2f} mm, p95 {np.percentile(d, 95) * 1e3:.2f} mm")
    assert np.median(d) < 2e-3 and np.percentile(d, 95) < 1e-2, (np.median(d), np.percentile(d, 95))

    assert main(["eval", "report", "--out", str(out), "--db", db, "--no-images"]) == 0
    js = json.loads((out / "report.json").read_text())
    for sp in ("4ddress-test", "4ddress-test-etch"):
        assert sp in js["measured"]
    md = (out / "report.md").read_text()
    assert md.count("omnifit-compact") >= 2
