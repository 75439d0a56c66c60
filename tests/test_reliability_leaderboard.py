"""The leaderboard keeps what it has: --limit >= 1, subset runs beside full ones, damaged and foreign files refused
and left byte-identical, report splits checked, schema-1 files read and upgraded."""

from __future__ import annotations

import hashlib
import json
import sqlite3

import numpy as np
import pytest

from omnifit_eval.leaderboard import SCHEMA_VERSION, Leaderboard
from omnifit_eval.metrics import METRICS, summarize
from omnifit_eval.runner import run_eval


def _quiet(*_a, **_k):
    pass


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def full_and_subset(tmp_path_factory):
    """mean-body on toy-4: a full run, then a --limit 1 smoke run, in one leaderboard."""
    d = tmp_path_factory.mktemp("lbkeep")
    db, work = d / "lb.sqlite", d / "work"
    full = run_eval("mean-body", "toy-4", db=db, work=work, progress=False, log=_quiet)
    sub = run_eval("mean-body", "toy-4", db=db, work=work, progress=False, log=_quiet, limit=1)
    return d, db, work, full, sub


@pytest.mark.parametrize("limit", [0, -3, 1.5])
def test_limit_must_be_at_least_one(tmp_path, limit):
    db = tmp_path / "lb.sqlite"
    with pytest.raises(ValueError, match="--limit must be a whole number >= 1"):
        run_eval("mean-body", "toy-3", db=db, work=tmp_path / "w", progress=False, log=_quiet, limit=limit)
    assert not (tmp_path / "w").exists()


def test_cli_limit_zero_is_one_line_exit_2_and_keeps_the_row(tmp_path, capsys):
    from omnifit.cli import main

    db, work = str(tmp_path / "lb.sqlite"), str(tmp_path / "w")
    assert main(["eval", "run", "--method", "mean-body", "--split", "toy-3", "--db", db, "--work", work]) == 0
    before = _sha(tmp_path / "lb.sqlite")
    capsys.readouterr()
    for bad in ("0", "-3"):
        assert main(["eval", "run", "--method", "mean-body", "--split", "toy-3", "--db", db, "--work", work,
                     "--limit", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--limit must be a whole number >= 1" in err[0]
    assert _sha(tmp_path / "lb.sqlite") == before


def test_subset_run_beside_full_run(full_and_subset):
    d, db, work, full, sub = full_and_subset
    assert full["scope"] == "full" and sub["scope"] == "subset"
    assert full["summary"]["v2v_all_cm"]["n"] == 4 and sub["summary"]["v2v_all_cm"]["n"] == 1
    runs = Leaderboard(db, create=False).latest(split="toy-4")
    by_scope = {r["scope"]: r for r in runs}
    assert set(by_scope) == {"full", "subset"} and len(runs) == 2
    assert by_scope["full"]["num_samples"] == 4 and by_scope["full"]["split_samples"] == 4
    assert by_scope["subset"]["num_samples"] == 1 and by_scope["subset"]["split_samples"] == 4
    assert by_scope["full"]["v2v_all_cm_mean"] == pytest.approx(full["summary"]["v2v_all_cm"]["mean"])
    assert "first 1 of 4 samples" in by_scope["subset"]["notes"]
    # the full run again replaces only the full row; the subset stays
    again = run_eval("mean-body", "toy-4", db=db, work=work, progress=False, log=_quiet)
    runs = Leaderboard(db).runs(split="toy-4")
    assert sorted(r["scope"] for r in runs) == ["full", "subset"]
    assert next(r for r in runs if r["scope"] == "full")["run_id"] == again["run_id"]


def test_report_ranks_the_full_run_and_marks_the_subset(full_and_subset, tmp_path):
    from omnifit_eval.report import build_report

    d, db, work, full, sub = full_and_subset
    oracle = run_eval("oracle-landmarks", "toy-4", db=db, work=work, progress=False, log=_quiet, limit=2)
    paths = build_report(db, tmp_path / "rep", images=False)
    js = json.loads(paths["json"].read_text())["measured"]["toy-4"]
    ranked = js["table"]
    assert [r["method"] for r in ranked["rows"]] == ["mean-body"]  # the oracle ran on a subset only: not ranked
    assert ranked["ranked"] and ranked["rows"][0]["values"]["v2v_all_cm"] == pytest.approx(full["summary"]["v2v_all_cm"]["mean"])
    assert js["num_samples"] == 4
    subs = js["subset_table"]
    assert not subs["ranked"] and all(not r["best"] for r in subs["rows"])
    assert {r["method"] for r in subs["rows"]} == {"oracle-landmarks (subset 2/4)", "mean-body (subset 1/4)"}
    assert subs["rows"][0]["values"]["v2v_all_cm"] == pytest.approx(oracle["summary"]["v2v_all_cm"]["mean"])
    md = paths["md"].read_text()
    assert "Subset runs (fewer samples than the split: shown, not ranked)" in md
    assert "| mean-body (subset 1/4) |" in md and md.count("Δ (best vs second)") == 1


def test_leaderboard_show_marks_scope(full_and_subset, capsys):
    from omnifit.cli import main

    d, db, *_ = full_and_subset
    assert main(["leaderboard", "show", "--db", str(db), "--split", "toy-4"]) == 0
    out = capsys.readouterr().out
    assert "scope" in out and "subset 1/4" in out and " full " in out


def _damaged(tmp_path, full_and_subset):
    src = full_and_subset[1]
    b = bytearray(src.read_bytes())
    b[4096:4104] = b"\xff" * 8  # the second page's b-tree header
    out = tmp_path / "damaged.sqlite"
    out.write_bytes(bytes(b))
    return out


def _foreign(tmp_path):
    p = tmp_path / "foreign.sqlite"
    with sqlite3.connect(p) as con:
        con.execute("CREATE TABLE photos (id INTEGER, name TEXT)")
        con.execute("INSERT INTO photos VALUES (1, 'x')")
    con.close()
    return p


@pytest.mark.parametrize("kind", ["damaged", "foreign", "garbage", "empty", "schema"])
def test_bad_file_is_one_line_exit_2_and_left_byte_identical(kind, tmp_path, full_and_subset, capsys):
    from omnifit.cli import main

    if kind == "damaged":
        db = _damaged(tmp_path, full_and_subset)
    elif kind == "foreign":
        db = _foreign(tmp_path)
    elif kind == "garbage":
        db = tmp_path / "garbage.sqlite"
        db.write_bytes(np.random.default_rng(0).integers(0, 256, 9000, dtype=np.uint8).tobytes())
    elif kind == "empty":
        db = tmp_path / "empty.sqlite"
        db.write_bytes(b"")
    else:  # a leaderboard of a future schema
        db = tmp_path / "future.sqlite"
        db.write_bytes(full_and_subset[1].read_bytes())
        with sqlite3.connect(db) as con:
            con.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
        con.close()
    before = _sha(db)
    capsys.readouterr()
    cmds = [["eval", "report", "--out", str(tmp_path / "rep"), "--db", str(db), "--no-images"],
            ["leaderboard", "show", "--db", str(db)]]
    if kind != "empty":  # a writer fills an empty file (it is an empty SQLite database)
        cmds.append(["eval", "run", "--method", "mean-body", "--split", "toy-3", "--db", str(db),
                     "--work", str(tmp_path / "w")])
    for cmd in cmds:
        assert main(cmd) == 2, cmd
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"omnifit: error: {db}: "), err
        assert "left as it is" in err[0]
        assert _sha(db) == before, cmd
    assert not (tmp_path / "w").exists()  # refused before any prediction was computed
    assert not (tmp_path / "rep").exists()


def test_writer_fills_an_empty_file(tmp_path):
    db = tmp_path / "lb.sqlite"
    db.write_bytes(b"")
    r = run_eval("mean-body", "toy-3", db=db, work=tmp_path / "w", progress=False, log=_quiet)
    assert [x["run_id"] for x in Leaderboard(db, create=False).runs()] == [r["run_id"]]


def test_report_unknown_split_says_did_you_mean(full_and_subset, tmp_path, capsys):
    from omnifit.cli import main

    d, db, *_ = full_and_subset
    before = _sha(db)
    for typo, hint in (("toy-44", "did you mean toy-4?"), ("typo", "splits with runs: toy-4"),
                       ("synth-cape-v1-mni", "no runs on split 'synth-cape-v1-mni'")):
        assert main(["eval", "report", "--out", str(tmp_path / "r"), "--db", str(db), "--split", typo, "--no-images"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and hint in err[0], err
    assert not (tmp_path / "r").exists() and _sha(db) == before


_V1_RUNS = """CREATE TABLE runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    method TEXT NOT NULL, method_version TEXT, split TEXT NOT NULL, split_sha256 TEXT NOT NULL,
    source TEXT, alignment TEXT NOT NULL, num_samples INTEGER, seconds_per_sample REAL,
    machine TEXT, git_commit TEXT NOT NULL, config_hash TEXT, created TEXT, notes TEXT, cache TEXT,
    {metrics}, summary_json TEXT, vertex_error BLOB,
    UNIQUE (method, split, split_sha256, alignment, git_commit))"""


def test_schema_1_file_is_read_then_upgraded_keeping_every_row(tmp_path):
    """A leaderboard written before scopes existed: readers see its rows (a "first N of M" run as a subset);
    the first writer upgrades it in place and nothing is lost."""
    db = tmp_path / "v1.sqlite"
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
        con.execute("INSERT INTO meta VALUES ('schema_version', '1')")
        con.execute(_V1_RUNS.format(metrics=", ".join(f'"{m}_mean" REAL' for m in METRICS)))
        con.execute(f"""CREATE TABLE samples (run_id INTEGER NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
            sample_id TEXT NOT NULL, {", ".join(f'"{m}" REAL' for m in METRICS)}, seconds REAL, PRIMARY KEY (run_id, sample_id))""")
        summ = json.dumps({"v2v_all_cm": summarize([3.0])})
        for rid, (method, notes) in enumerate((("a", "toy"), ("b", "toy; first 2 of 6 samples")), start=1):
            con.execute("INSERT INTO runs (run_id, method, split, split_sha256, alignment, git_commit, notes, num_samples, "
                        "v2v_all_cm_mean, summary_json, created) VALUES (?, ?, 's', 'x', 'none', 'c', ?, 2, 3.0, ?, ?)",
                        (rid, method, notes, summ, f"2024-01-0{rid}"))
            con.execute("INSERT INTO samples (run_id, sample_id, v2v_all_cm) VALUES (?, '0', 3.0)", (rid,))
    con.close()
    before = _sha(db)
    reader = Leaderboard(db, create=False)
    assert {r["method"]: r["scope"] for r in reader.runs()} == {"a": "full", "b": "subset"}
    assert _sha(db) == before  # reading never writes
    lb = Leaderboard(db)
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == str(SCHEMA_VERSION)
    con.close()
    assert {r["method"]: r["scope"] for r in lb.runs()} == {"a": "full", "b": "subset"}
    assert [len(lb.samples(i)) for i in (1, 2)] == [1, 1]
    s = {k: summarize([1.0]) for k in METRICS}
    new = lb.record_run({"method": "b", "split": "s", "split_sha256": "x", "alignment": "none", "git_commit": "c"},
                        [{"sample_id": "0", "v2v_all_cm": 1.0}], s)
    assert new == 3  # run ids go on after the old ones
    assert sorted((r["method"], r["scope"]) for r in lb.runs()) == [("a", "full"), ("b", "full"), ("b", "subset")]
    assert len(lb.samples(2)) == 1  # the subset's samples survived the upgrade and the new full row
