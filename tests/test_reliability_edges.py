"""Small edges: a garbage .npz is "not a valid .npz"; duplicated landmark ids of an eval split warn; verify says
what it found (not a guess) and exits 0 / 1 / 2."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from omnifit.cli import main


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1 and lines[0].startswith("omnifit: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture()
def garbage(tmp_path):
    p = tmp_path / "garbage.npz"
    p.write_bytes(np.random.default_rng(3).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return p


def test_garbage_npz_is_not_a_valid_npz(garbage, tmp_path, capsys):
    assert main(["fit", "scan", str(garbage), "--out", str(tmp_path / "fit")]) == 2
    line = _one_error_line(capsys, str(garbage), "not a valid .npz")
    assert "pickled" not in line
    npy = tmp_path / "garbage.npy"
    npy.write_bytes(garbage.read_bytes())
    assert main(["fit", "scan", str(npy), "--out", str(tmp_path / "fit")]) == 2
    _one_error_line(capsys, str(npy), "not a valid .npy")
    # readers outside this module (body parameters): numpy's "pickled (object) data" is reworded
    assert main(["body", "export", "--params", str(garbage), "--out", str(tmp_path / "b.obj")]) == 2
    line = _one_error_line(capsys, str(garbage), "not a valid .npz or .npy")
    assert "pickled (object) data" not in line and "allow_pickle" not in line


def test_npz_readers_name_each_kind_of_bad_file(tmp_path):
    from omnifit_data.npz import read_npy, read_npz

    cases = {"empty.npz": (b"", "an empty file"), "zipstart.npz": (b"PK\x03\x04garbage", "damaged or truncated zip"),
             "array.npz": (None, "a single .npy array")}
    for name, (data, needle) in cases.items():
        p = tmp_path / name
        if data is None:
            np.save(open(p, "wb"), np.zeros(3))
        else:
            p.write_bytes(data)
        with pytest.raises(ValueError, match="not a valid .npz") as e:
            read_npz(p)
        assert needle in str(e.value) and str(p) in str(e.value)
    np.savez(tmp_path / "obj.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ValueError, match="object .pickled. arrays, which are refused"):
        read_npz(tmp_path / "obj.npz")
    np.savez(tmp_path / "ok.npz", a=np.arange(3))
    assert read_npz(tmp_path / "ok.npz")["a"].tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="not a valid .npy .a zip archive"):
        read_npy(tmp_path / "ok.npz")


def test_garbage_submission_file_is_listed_as_not_a_valid_npz(garbage, tmp_path, capsys):
    from omnifit_eval.runner import open_split

    sp = open_split("toy-3")
    preds = tmp_path / "preds"
    preds.mkdir()
    for i, sid in enumerate(sp.ids()):
        np.savez(preds / f"{sid}.npz", vertices=sp[i].vertices)
    shutil.copy(garbage, preds / f"{sp.ids()[1]}.npz")
    assert main(["eval", "submit", str(preds), "--split", "toy-3", "--name", "g", "--db", str(tmp_path / "lb.sqlite"),
                 "--work", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert "1 problem(s)" in err and f"{sp.ids()[1]}: {preds / sp.ids()[1]}.npz: not a valid .npz" in err
    assert "pickled" not in err


def test_duplicated_landmark_ids_of_a_split_warn(tmp_path, monkeypatch):
    import omnifit_eval.runner as R

    real = R.open_split

    def with_duplicates(name, root=None, verify="full", split_options=None):
        sp = real(name, root, verify=verify, split_options=split_options)
        ids = np.asarray(sp.landmark_ids).copy()
        ids[1:4] = ids[0]
        return dataclasses.replace(sp, landmark_ids=ids)

    monkeypatch.setattr(R, "open_split", with_duplicates)
    notes = []
    r = R.run_eval("oracle-landmarks", "toy-3", db=tmp_path / "lb.sqlite", work=tmp_path / "w", progress=False,
                   log=notes.append)
    warn = [n for n in notes if "warning:" in n]
    assert len(warn) == 1 and "field 'landmark_ids' names 3 id(s) more than once" in warn[0], notes
    from omnifit_eval.leaderboard import Leaderboard

    row = Leaderboard(tmp_path / "lb.sqlite", create=False).runs()[0]
    assert r["status"] == "done" and "more than once" in row["notes"]
    assert R.duplicate_ids(np.arange(10), "x") is None and R.duplicate_ids(None, "x") is None


def test_verify_says_what_it_found_and_its_exit_codes(tmp_path, capsys, fake_shards):
    d = tmp_path / "d"
    shutil.copytree(fake_shards, d)
    assert main(["data", "verify", str(d), "--no-progress"]) == 0
    assert "OK" in capsys.readouterr().out
    man = json.loads((d / "manifest.json").read_text())
    man["shards"][1]["sha256"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(man))
    assert main(["data", "verify", str(d), "--no-progress"]) == 1
    fails = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("FAIL")]
    assert len(fails) == 1 and "reads back intact" in fails[0]
    assert "or the record was edited; the checks cannot tell which" in fails[0]
    assert "likely" not in fails[0] and "an edited manifest" not in fails[0]
    man["shards"][1]["sha256"] = "not-a-hash"
    (d / "manifest.json").write_text(json.dumps(man))
    assert main(["data", "verify", str(d), "--no-progress"]) == 1
    assert "the record is not a sha256 (64 hex digits)" in capsys.readouterr().out
    assert main(["data", "verify", str(tmp_path / "nothing-here"), "--no-progress"]) == 2
    _one_error_line(capsys, "nothing-here")
