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
