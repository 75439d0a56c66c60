"""The bad inputs of the CLI-hardening table, each through the real entry point (``omnifit.cli.main``).

Every expected failure is one line ``omnifit: error: ...`` with exit code 2 (no traceback); a
fitted but implausible result exits with 3 and says so in ``summary.json``.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil

import numpy as np
import pytest
import torch
import yaml

from omnifit.cli import main
from shards_helpers import FAKE, SMOKE, TINY

GOLDEN_V2V_CM = 0.05  # the fast fitter on exact landmarks of the open model: far below 1 mm


def one_error_line(capsys, *needles: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("omnifit: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("OMNIFIT_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def posed(open_model):
    """One posed open-model body: its default landmarks [600, 3] in metres and its vertices."""
    g = torch.Generator().manual_seed(3)
    p = open_model.zero_params(1)
    p.body_pose = 0.25 * torch.randn(p.body_pose.shape, generator=g, dtype=p.body_pose.dtype)
    p.betas = 0.8 * torch.randn(p.betas.shape, generator=g, dtype=p.betas.dtype)
    p.transl = torch.tensor([[0.3, 0.9, -0.2]], dtype=p.transl.dtype)
    with torch.no_grad():
        v = open_model(p).vertices[0].double().numpy()
    ids = np.asarray(open_model.landmarks().indices)
    return v[ids], v, ids


def _fit_v2v_cm(out, open_model, v_true) -> float:
    from omnifit_data.body import BodyParams

    p = BodyParams.load_npz(out / "params.npz", num_betas=open_model.num_betas, num_expression=open_model.num_expression)
    with torch.no_grad():
        v = open_model(p.to(dtype=open_model.dtype)).vertices[0].double().numpy()
    return float(np.linalg.norm(v - v_true, axis=-1).mean() * 100)


@pytest.mark.parametrize("unit,scale", [("mm", 1000.0), ("cm", 100.0)])
def test_landmarks_in_mm_or_cm_are_refused_then_fit_with_units(tmp_path, capsys, posed, open_model, unit, scale):
    lm, v_true, _ = posed
    f = tmp_path / f"lm_{unit}.npy"
    np.save(f, lm * scale)
    assert main(["fit", "landmarks", str(f), "--out", str(tmp_path / "a")]) == 2
    one_error_line(capsys, f"--units {unit}", "--skip-extent-check", str(f))
    assert not (tmp_path / "a").exists()
    assert main(["fit", "landmarks", str(f), "--units", unit, "--out", str(tmp_path / "b")]) == 0
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["units"] == unit and not s["implausible"] and s["warnings"] == []
    assert 1.0 < s["extent_m"] < 3.0
    assert _fit_v2v_cm(tmp_path / "b", open_model, v_true) < GOLDEN_V2V_CM


def test_scan_in_mm_is_refused_before_fitting(tmp_path, capsys, posed):
    import trimesh

    _, v, _ = posed
    f = tmp_path / "scan_mm.ply"
    trimesh.PointCloud(v[::5] * 1000.0).export(f)
    assert main(["fit", "scan", str(f), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "--units mm", "millimetres")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("count", [599, 601, 1000])
def test_landmark_count_other_than_the_default_needs_ids(tmp_path, capsys, posed, open_model, count):
    lm, _, ids = posed
    rng = np.random.default_rng(count)
    lm = np.concatenate([lm, lm[rng.integers(0, 600, max(0, count - 600))]])[:count]
    f = tmp_path / "lm.npy"
    np.save(f, lm)
    assert main(["fit", "landmarks", str(f), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, f"{count} landmarks", "600", "--ids")
    # ids of the wrong length are named too
    np.save(tmp_path / "ids.npy", ids)
    assert main(["fit", "landmarks", str(f), "--ids", str(tmp_path / "ids.npy"), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, f"{count} landmarks", "600 ids")


def test_landmarks_with_their_own_ids(tmp_path, capsys, posed, open_model):
    _, v_true, _ = posed
    lset = open_model.landmarks(count=200, seed=1)
    ids = np.asarray(lset.indices)
    f = tmp_path / "lm.json"
    f.write_text(json.dumps({"landmarks": v_true[ids].tolist(), "ids": ids.tolist()}))
    assert main(["fit", "landmarks", str(f), "--out", str(tmp_path / "a")]) == 0
    assert "ids from" in capsys.readouterr().out
    assert _fit_v2v_cm(tmp_path / "a", open_model, v_true) < 0.5
    lset.save_json(tmp_path / "set.json")
    np.save(tmp_path / "lm.npy", v_true[ids])
    assert main(["fit", "landmarks", str(tmp_path / "lm.npy"), "--ids", str(tmp_path / "set.json"), "--out", str(tmp_path / "b")]) == 0


def test_duplicated_landmark_ids_warn(tmp_path, capsys, posed, open_model):
    """A landmark file whose ids repeat fits, and says so on stderr and in summary.json's warnings."""
    _, v_true, _ = posed
    ids = np.asarray(open_model.landmarks(count=200, seed=1).indices)
    ids[10:13] = ids[0]
    f = tmp_path / "lm.json"
    f.write_text(json.dumps({"landmarks": v_true[ids].tolist(), "ids": ids.tolist()}))
    assert main(["fit", "landmarks", str(f), "--out", str(tmp_path / "a")]) == 0
    assert "appear more than once" in capsys.readouterr().err
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert any(f"({ids[0]})" in w and "more than once" in w for w in summary["warnings"])


def test_too_few_points(tmp_path, capsys, posed):
    import trimesh

    lm, v, ids = posed
    np.save(tmp_path / "one.npy", lm[:1])
    assert main(["fit", "landmarks", str(tmp_path / "one.npy"), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "1 landmarks", "at least 20")
    trimesh.PointCloud(v[:20]).export(tmp_path / "twenty.ply")
    assert main(["fit", "scan", str(tmp_path / "twenty.ply"), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "20 points", "at least 500")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("option", [["--yaw-retry", "off"], ["--refine", "cloud"], ["--refine", "off"]])
def test_network_options_need_the_landmark_network(tmp_path, capsys, posed, option):
    _, v, _ = posed
    np.save(tmp_path / "cloud.npy", v)
    assert main(["fit", "scan", str(tmp_path / "cloud.npy"), "--out", str(tmp_path / "o"), "--method", "icp", *option]) == 2
    one_error_line(capsys, f"{option[0]} needs --method omnifit")
    assert not (tmp_path / "o").exists()


def test_an_implausible_fit_is_flagged(tmp_path, capsys, posed):
    """Landmarks no body can match (upside down, half of them shifted): written, flagged, exit 3."""
    lm, _, _ = posed
    bad = lm.copy()
    bad[:, 1] *= -1.0
    bad[:300] += 0.4
    f = tmp_path / "lm.npy"
    np.save(f, bad)
    assert main(["fit", "landmarks", str(f), "--out", str(tmp_path / "q")]) == 3
    s = json.loads((tmp_path / "q" / "summary.json").read_text())
    assert s["implausible"] and s["residual_cm"]["rms"] > s["rms_limit_cm"] == 5.0
    assert "implausible fit" in s["warnings"][0] and (tmp_path / "q" / "params.npz").is_file()
    assert "implausible fit" in capsys.readouterr().err


@pytest.mark.slow
def test_paper_method_is_labelled(tmp_path, capsys, posed):
    lm, _, _ = posed
    f = tmp_path / "lm.npy"
    np.save(f, lm)
    rc = main(["fit", "landmarks", str(f), "--method", "paper", "--out", str(tmp_path / "p")])
    cap = capsys.readouterr()
    s = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert any("reference, not a fitter to use" in w and "15 cm" in w for w in s["warnings"])
    assert "reference, not a fitter to use" in cap.err
    assert s["implausible"] == (s["residual_cm"]["rms"] > s["rms_limit_cm"])
    assert rc == (3 if s["implausible"] else 0)


def test_out_is_a_regular_file(tmp_path, capsys, posed):
    lm, _, _ = posed
    np.save(tmp_path / "lm.npy", lm)
    afile = tmp_path / "afile"
    afile.write_text("x")
    for argv in (["data", "generate", "--config", str(SMOKE), "--out", str(afile)],
                 ["data", "sample", "--out", str(afile)],
                 ["fit", "landmarks", str(tmp_path / "lm.npy"), "--out", str(afile)],
                 ["fit", "scan", str(tmp_path / "lm.npy"), "--out", str(afile)]):
        assert main(argv) == 2, argv
        one_error_line(capsys, str(afile), "not a folder")
    assert afile.read_text() == "x"


def test_unsafe_and_truncated_model_files(tmp_path, capsys, tiny_npz, tiny_pkl):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo unsafe",))

    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"v_template": Evil()}))
    trunc_npz = tmp_path / "trunc.npz"
    trunc_npz.write_bytes(tiny_npz.read_bytes()[:20000])
    trunc_pkl = tmp_path / "trunc.pkl"
    trunc_pkl.write_bytes(tiny_pkl.read_bytes()[:100])
    for f, needle in ((evil, "refusing"), (trunc_npz, "truncated"), (trunc_pkl, "cannot unpickle"),
                      (tmp_path / "missing.npz", "not found")):
        assert main(["body", "info", str(f)]) == 2
        one_error_line(capsys, str(f), needle)
    with pytest.raises(pickle.UnpicklingError):
        main(["--debug", "body", "info", str(evil)])


def test_bad_yaml_and_bad_values(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nnum_samples: [1\n")
    assert main(["data", "generate", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, str(bad), "invalid YAML")
    assert main(["data", "sample", "--config", str(bad), "--out", str(tmp_path / "s")]) == 2
    one_error_line(capsys, str(bad), "invalid YAML")
    assert main(["body", "landmarks", "--count", "0", "--out", str(tmp_path / "l.json")]) == 2
    one_error_line(capsys, "--count must be >= 1")
    assert main(["data", "generate", "--config", str(SMOKE), "--out", str(tmp_path / "w"), "--workers", "-1"]) == 2
    one_error_line(capsys, "--workers must be >= 0")
    assert not (tmp_path / "o").exists() and not (tmp_path / "w").exists()


def _fake_yaml(tmp_path, **synth) -> str:
    cfg = {"name": "fake", "num_samples": 4, "samples_per_shard": 2, "seed": 7, "body_model": TINY, "generator": FAKE,
           "synth": {"num_points": 600, "num_points_partial": 300, "image_size": 16, "num_landmarks": 20, **synth}}
    p = tmp_path / "fake.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return str(p)


def test_failed_validation_leaves_nothing_and_a_stub_folder_takes_the_new_config(tmp_path, capsys):
    out = tmp_path / "out"
    # the real generator's synth block is checked in the driver: nothing is written
    assert main(["data", "generate", "--config", str(SMOKE), "--out", str(out), "--workers", "0", "--no-progress",
                 "--set", "synth.num_points=-1"]) == 2
    one_error_line(capsys, str(SMOKE), "num_points")
    assert not out.exists()
    assert main(["data", "generate", "--config", str(SMOKE), "--out", str(out), "--no-progress",
                 "--set", "synth.bogus=1"]) == 2
    one_error_line(capsys, "bogus")
    assert not out.exists()
    # a folder left by a run that made no shard (here: one whose generator failed) takes a corrected config
    cfg = _fake_yaml(tmp_path, num_landmarks="oops")  # fails in the generator, after the manifest
    assert main(["data", "generate", "--config", cfg, "--out", str(out), "--workers", "0", "--no-progress"]) == 2
    capsys.readouterr()
    assert (out / "manifest.json").is_file() and not list(out.glob("shard-*.h5"))
    assert main(["data", "generate", "--config", _fake_yaml(tmp_path), "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] and len(man["shards"]) == 2


def test_verify_blames_an_edited_sha256_record_not_the_shard(tmp_path, capsys, fake_shards):
    d = tmp_path / "d"
    shutil.copytree(fake_shards, d)
    man = json.loads((d / "manifest.json").read_text())
    man["shards"][1]["sha256"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(man))
    assert main(["data", "verify", str(d), "--no-progress"]) == 1
    out = capsys.readouterr().out
    fails = [ln for ln in out.splitlines() if ln.startswith("FAIL")]
    assert len(fails) == 1 and "manifest.json" in fails[0] and "reads back intact" in fails[0]
    assert "structure" not in out


def test_help_texts(capsys):
    import argparse

    from omnifit.cli import build_parser

    missing = []

    def walk(p, path):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, [*path, name])
            elif not isinstance(a, argparse._HelpAction) and not a.help:
                missing.append(" ".join([*path, a.dest]))

    walk(build_parser([], full=True), ["omnifit"])
    assert missing == []
    with pytest.raises(SystemExit):
        main(["data", "sample", "--help"])
    text = capsys.readouterr().out
    assert "``" not in text and ":func:" not in text and "clothed.ply" in text
    with pytest.raises(SystemExit):
        main(["fit", "landmarks", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "15 cm V2V" in text and "--units" in text and "--ids" in text
    with pytest.raises(SystemExit):
        main(["data", "generate", "--help"])
    assert "0 = no pool" in " ".join(capsys.readouterr().out.split())


def test_info_table_keeps_checksum_and_path(capsys, open_model):
    assert main(["body", "info"]) == 0
    out = capsys.readouterr().out
    assert open_model.checksum in out and str(open_model.source) in out
    assert main(["body", "info"]) == 0  # the second run is served from the cache: same text
    assert capsys.readouterr().out == out
