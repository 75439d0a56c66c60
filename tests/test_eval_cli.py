"""omnifit eval run / report and omnifit leaderboard show on a toy split."""

from __future__ import annotations


def test_cli_run_show_report(tmp_path, capsys):
    from omnifit.cli import main

    db, work = str(tmp_path / "lb.sqlite"), str(tmp_path / "work")
    assert main(["eval", "run", "--method", "mean-body", "--split", "toy-3", "--db", db, "--work", work,
                 "--alignment", "root"]) == 0
    assert main(["leaderboard", "show", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "mean-body" in out and "toy-3" in out and "root" in out
    assert main(["leaderboard", "show", "--db", str(tmp_path / "nope.sqlite")]) == 2
    assert "leaderboard not found" in capsys.readouterr().err
    assert main(["eval", "report", "--out", str(tmp_path / "r"), "--db", db, "--alignment", "root", "--no-images"]) == 0
    assert (tmp_path / "r" / "report.html").is_file()


def test_cli_submit_lists_problems(tmp_path, capsys):
    import numpy as np

    from omnifit.cli import main
    from omnifit_eval.runner import open_split

    sp = open_split("toy-3")
    for i, sid in enumerate(sp.ids()):
        np.savez(tmp_path / f"{sid}.npz", vertices=sp[i].vertices)
    db, work = str(tmp_path / "lb.sqlite"), str(tmp_path / "work")
    assert main(["eval", "submit", str(tmp_path), "--split", "toy-3", "--name", "gt", "--db", db, "--work", work]) == 0
    assert "external:gt" in capsys.readouterr().out
    (tmp_path / f"{sp.ids()[1]}.npz").unlink()
    np.savez(tmp_path / f"{sp.ids()[2]}.npz", vertices=sp[2].vertices * 1000)
    assert main(["eval", "submit", str(tmp_path), "--split", "toy-3", "--name", "bad", "--db", db, "--work", work]) == 2
    err = capsys.readouterr().err
    assert "omnifit: error:" in err and "2 problem(s)" in err and "missing" in err and "millimetres" in err
