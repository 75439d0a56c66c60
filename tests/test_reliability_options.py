"""Method options are checked by each method (one line, exit 2, the valid keys listed); what the user named
explicitly and cannot be used is an error, not a skip; skips (what the default configuration lacks) are listed
at the end of the run."""

from __future__ import annotations

import pytest

from omnifit_eval.runner import run_eval


def _run(tmp_path, *extra):
    from omnifit.cli import main

    return main(["eval", "run", "--split", "toy-3", "--db", str(tmp_path / "lb.sqlite"), "--work", str(tmp_path / "w"), *extra])


@pytest.mark.parametrize("method, valid", [("oracle-landmarks", "['fit']"), ("mean-body", "none (it takes no options)"),
                                           ("omnifit-compact", "'checkpoint'"), ("omnifit-compact+refine", "'yaw_retry'"),
                                           ("scan-icp", "'cloud_points'")])
def test_a_typo_in_an_option_is_one_line_exit_2(method, valid, tmp_path, capsys):
    assert _run(tmp_path, "--method", method, "--option", "chekpoint=x") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"omnifit: error: {method}: unknown option(s) ['chekpoint']") and valid in err[0]
    if method.startswith("omnifit-compact"):
        assert "did you mean checkpoint?" in err[0]
    assert not (tmp_path / "lb.sqlite").exists() and not (tmp_path / "w").exists()


def test_a_typo_in_the_configs_method_block_is_an_error(tmp_path, capsys):
    cfg = tmp_path / "eval.yaml"
    cfg.write_text("methods:\n  oracle-landmarks: {fit: fast, fitt: paper}\n")
    assert _run(tmp_path, "--method", "oracle-landmarks", "--config", str(cfg)) == 2
    assert "unknown option(s) ['fitt'] (did you mean fit?)" in capsys.readouterr().err
    assert _run(tmp_path, "--method", "oracle-landmarks", "--option", "fit=slow") == 2
    assert "option 'fit' must be fast or paper, got 'slow'" in capsys.readouterr().err


@pytest.mark.parametrize("method, option", [("omnifit-compact", "checkpoint=missing.safetensors"),
                                            ("omnifit-compact+scale", "scale_checkpoint=missing-scale.safetensors"),
                                            ("omnifit-compact+adapter", "adapter=missing-adapter.safetensors")])
def test_an_explicit_unusable_file_is_an_error_not_a_skip(method, option, tmp_path, capsys):
    assert _run(tmp_path, "--method", method, "--option", option) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and f"{method}: cannot run with {option}" in err[0], err
    assert "missing" in err[0].split(": cannot run with ", 1)[1]
    assert "skipped" not in cap.out
    assert not (tmp_path / "lb.sqlite").exists()  # nothing recorded


def test_what_the_default_configuration_lacks_is_a_skip_listed_last(tmp_path, capsys):
    assert _run(tmp_path, "--method", "omnifit-compact+multiview") == 0  # toy splits have no rendered views
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("skipped: omnifit-compact+multiview on toy-3 (") and "no rendered views" in out[-1]
    assert "nothing recorded" in out[-1]
    assert not (tmp_path / "lb.sqlite").exists()


def test_external_checks_its_options(tmp_path):
    with pytest.raises(ValueError, match=r"external:x: unknown option\(s\) \['fodler'\]"):
        run_eval("external:x", "toy-3", options={"folder": str(tmp_path), "fodler": "y"}, db=tmp_path / "lb.sqlite",
                 work=tmp_path / "w", progress=False, log=lambda s: None)
