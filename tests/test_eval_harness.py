"""Leaderboard, runner (cache / resume), methods and reports on the toy splits (omnifit_eval.toy)."""

from __future__ import annotations

import json
import multiprocessing as mp
import re
import sqlite3

import numpy as np
import pytest

from omnifit_eval.leaderboard import Leaderboard
from omnifit_eval.metrics import METRICS, summarize
from omnifit_eval.runner import run_eval


def _quiet(*_a, **_k):
    pass


@pytest.fixture(scope="module")
def toy_runs(tmp_path_factory):
    """oracle-landmarks and mean-body on toy-6 and toy-4 in one leaderboard."""
    d = tmp_path_factory.mktemp("evalrun")
    db, work = d / "lb.sqlite", d / "work"
    res = {}
    for split in ("toy-6", "toy-4"):
        for m in ("oracle-landmarks", "mean-body"):
            res[(m, split)] = run_eval(m, split, db=db, work=work, progress=False, log=_quiet)
    return d, db, work, res


def _summary(v2v):
    return {k: summarize([v2v] if k == "v2v_all_cm" else [np.nan]) for k in METRICS}


def test_leaderboard_replaces_same_key_and_keeps_the_rest(tmp_path):
    lb = Leaderboard(tmp_path / "lb.sqlite")
    base = {"method": "m", "split": "s", "split_sha256": "abc", "alignment": "none", "git_commit": "c1"}
    a = lb.record_run(base, [{"sample_id": "0", "v2v_all_cm": 1.0, "seconds": 0.1}], _summary(1.0))
    lb.record_run({**base, "alignment": "root"}, [{"sample_id": "0", "v2v_all_cm": 0.5}], _summary(0.5))
    lb.record_run({**base, "git_commit": "c2"}, [{"sample_id": "0", "v2v_all_cm": 3.0}], _summary(3.0))
    b = lb.record_run(base, [{"sample_id": "0", "v2v_all_cm": 2.0}, {"sample_id": "1", "v2v_all_cm": 2.0}], _summary(2.0),
                      vertex_error=np.arange(5, dtype=np.float32))
    runs = lb.runs()
    assert len(runs) == 3
    assert b != a and {r["run_id"] for r in runs} == {b, a + 1, a + 2}
    mine = next(r for r in runs if r["run_id"] == b)
    assert mine["v2v_all_cm_mean"] == 2.0 and mine["summary"]["v2v_all_cm"]["n"] == 1
    np.testing.assert_array_equal(mine["vertex_error"], np.arange(5, dtype=np.float32))
    assert [s["sample_id"] for s in lb.samples(b)] == ["0", "1"]
    assert lb.samples(a) == []  # the replaced run's samples went with it
    with sqlite3.connect(lb.path) as con:
        assert con.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 4


def _writer(path, k):
    lb = Leaderboard(path)
    for i in range(6):
        lb.record_run({"method": f"w{k}", "split": f"s{i}", "split_sha256": "x", "alignment": "none", "git_commit": "c"},
                      [{"sample_id": str(j), "v2v_all_cm": float(j)} for j in range(50)], _summary(1.0))


def test_two_concurrent_writers_lose_nothing(tmp_path):
    path = tmp_path / "lb.sqlite"
    Leaderboard(path)
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(path, k)) for k in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    lb = Leaderboard(path)
    runs = lb.runs()
    assert len(runs) == 12
    assert all(len(lb.samples(r["run_id"])) == 50 for r in runs)


def test_runs_are_plausible_and_cached(toy_runs):
    d, db, work, res = toy_runs
    o, mb = res[("oracle-landmarks", "toy-6")], res[("mean-body", "toy-6")]
    assert o["status"] == mb["status"] == "done"
    assert o["summary"]["v2v_all_cm"]["mean"] < 0.05  # the fitting floor on exact landmarks
    assert mb["summary"]["v2v_all_cm"]["mean"] > 10.0  # the trivial floor
    assert o["summary"]["v2v_all_cm"]["n"] == 6
    files = sorted((work / "toy-6").glob("mean-body-*/*.npz"))
    assert len(files) == 6
    stamp = [f.stat().st_mtime_ns for f in files]
    again = run_eval("mean-body", "toy-6", db=db, work=work, progress=False, log=_quiet)
    assert [f.stat().st_mtime_ns for f in files] == stamp  # nothing recomputed
    assert again["summary"] == mb["summary"]
    keys = [(r["method"], r["alignment"], r["git_commit"]) for r in Leaderboard(db).runs(split="toy-6")]
    assert len(keys) == len(set(keys))  # same method, split and commit: replaced (the tree may change meanwhile)


def test_alignment_changes_scores_not_predictions(toy_runs):
    d, db, work, res = toy_runs
    r = run_eval("mean-body", "toy-4", alignment="procrustes", db=db, work=work, progress=False, log=_quiet)
    assert r["summary"]["v2v_all_cm"]["mean"] < res[("mean-body", "toy-4")]["summary"]["v2v_all_cm"]["mean"]
    assert len(list((work / "toy-4").glob("mean-body-*"))) == 1
    names = {(x["method"], x["alignment"]) for x in Leaderboard(db).runs(split="toy-4")}
    assert ("mean-body", "procrustes") in names and ("mean-body", "none") in names


def test_missing_pipeline_is_skipped_with_a_note(toy_runs):
    d, db, work, _ = toy_runs
    notes = []
    r = run_eval("omnifit-compact+multiview", "toy-4", db=db, work=work, progress=False, log=notes.append)
    assert r["status"] == "skipped" and "skipped" in notes[0] and r["note"]


def test_unknown_names_raise(toy_runs):
    d, db, work, _ = toy_runs
    with pytest.raises(ValueError, match="unknown method 'icp'"):
        run_eval("icp", "toy-4", db=db, work=work, progress=False, log=_quiet)
    with pytest.raises(ValueError, match="alignment"):
        run_eval("mean-body", "toy-4", alignment="best", db=db, work=work, progress=False, log=_quiet)
    with pytest.raises(ValueError, match="scan-icp: unknown option"):
        run_eval("scan-icp", "toy-4", options={"stepz": 3}, db=db, work=work, progress=False, log=_quiet)


def test_report_files(toy_runs, tmp_path):
    from omnifit_eval.report import build_report, headline_text

    d, db, work, _ = toy_runs
    paths = build_report(db, tmp_path / "rep", images=True)
    md = paths["md"].read_text()
    page = paths["html"].read_text()
    js = json.loads(paths["json"].read_text())
    for split in ("toy-4", "toy-6"):
        assert f"measured here: split {split}, sha256 " in md and split in js["measured"]
    assert "reported, real CAPE / 4D-DRESS" in md and "Δ (best vs second)" in md
    assert "protocol `paper` (SMPL-X ground truth)" in md  # every literature row carries its protocol
    from omnifit_eval.methods.reported import REPORTED

    assert {r["protocol"] for r in REPORTED} == {"paper"}
    assert re.search(r"\| oracle-landmarks \| \*\*0\.00\d\*\*", md)  # the oracle is best, below 0.01 cm
    assert "| ETCH | 1.567 |" in md  # the paper's Table 1, CAPE V2V All
    srcs = [s.split("'")[0] for s in page.split("src='")[1:]]
    assert len(srcs) >= 2 * (1 + 2 + 2)  # per split: bars, 2 heat maps, 2 qualitative sheets
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in page and "https://" not in page
    t = js["measured"]["toy-6"]["table"]
    assert [r["method"] for r in t["rows"]] == ["oracle-landmarks", "mean-body"]
    assert "v2v_all_cm" in t["rows"][0]["best"] and t["delta_percent"]["v2v_all_cm"] > 99
    assert "oracle-landmarks" in headline_text(paths["json"])


def test_omnifit_compact_runs_a_checkpoint(open_model, tmp_path):
    """A tiny random-weight checkpoint: the method runs end to end (its numbers mean nothing)."""
    import torch

    from omnifit_model.net.build import build_landmark_net, provenance
    from omnifit_model.net.landmark_net import LandmarkNetConfig
    from omnifit_model.net.weights import save_weights

    cfg = LandmarkNetConfig(num_landmarks=600, num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1,
                            decoder_depth=1, tokenizer_hidden=16)
    lset = open_model.landmarks(600)
    torch.manual_seed(0)
    net = build_landmark_net(cfg, open_model, lset)
    path = save_weights(tmp_path / "tiny.safetensors", net.state_dict(), provenance(cfg, lset), half=False)
    r = run_eval("omnifit-compact", "toy-3", options={"checkpoint": str(path), "batch_size": 2}, db=tmp_path / "lb.sqlite",
                 work=tmp_path / "work", progress=False, log=_quiet)
    assert r["status"] == "done" and r["summary"]["v2v_all_cm"]["n"] == 3
    assert np.isfinite(r["summary"]["mpjpe_all_cm"]["mean"])
