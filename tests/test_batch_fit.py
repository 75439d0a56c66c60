"""Fitting many scans in one command (omnifit_model.batch): inputs, rows, equality with one scan, resuming."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from omnifit.cli import main
from omnifit_model.batch import EXIT_FAILED, ROW_FIELDS, BatchOptions, find_scans, fit_files

POINTS = ["--points", "3000"]


def _body(model, seed: int) -> np.ndarray:
    """A posed, shaped open-model body [V,3] metres (a naked "scan")."""
    import torch

    rng = np.random.default_rng(seed)
    p = model.zero_params(1)
    p.betas = torch.as_tensor(rng.normal(0, 0.8, (1, p.betas.shape[1])), dtype=p.betas.dtype)
    pose = p.body_pose.clone()
    pose += torch.as_tensor(rng.normal(0, 0.08, pose.shape), dtype=pose.dtype)
    p.body_pose = pose
    p.transl = torch.as_tensor(rng.normal(0, 0.3, (1, 3)), dtype=p.transl.dtype)
    return model(p).vertices[0].double().numpy()


def _write_scans(model, root: Path, n: int = 5) -> dict[str, Path]:
    """n meshes (PLY, one OBJ in a subfolder), one cloud in centimetres, one unreadable file, one of 20 points."""
    import trimesh

    root.mkdir(parents=True, exist_ok=True)
    (root / "sub").mkdir(exist_ok=True)
    files = {}
    for k in range(n):
        path = root / ("sub" if k == 0 else ".") / (f"s{k}.obj" if k == 0 else f"s{k}.ply")
        trimesh.Trimesh(_body(model, k), model.faces, process=False).export(path)
        files[f"s{k}"] = path
    v = _body(model, 99)
    np.save(root / "cm.npy", (v[np.random.default_rng(0).choice(len(v), 4000, replace=False)] * 100).astype(np.float32))
    files["cm"] = root / "cm.npy"
    (root / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0")
    files["broken"] = root / "broken.ply"
    np.save(root / "few.npy", v[:20].astype(np.float32))
    files["few"] = root / "few.npy"
    return files


@pytest.fixture(scope="module")
def scans(open_model, tmp_path_factory) -> tuple[Path, dict[str, Path]]:
    root = tmp_path_factory.mktemp("scans")
    return root, _write_scans(open_model, root)


def _rows(out: Path) -> dict[str, dict]:
    doc = json.loads((out / "fits.json").read_text())
    return {Path(r["input"]).name: r for r in doc["rows"]}


def test_find_scans_names_folders_globs_and_clashes(tmp_path):
    for rel in ("a/x.ply", "a/x.obj", "a/b/y.npz", "a/notes.txt", "c.npy"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    found = find_scans([tmp_path / "a", str(tmp_path / "*.npy"), tmp_path / "a" / "x.ply"])
    assert [(f.path.relative_to(tmp_path).as_posix(), f.name) for f in found] == [
        ("a/b/y.npz", "b/y"), ("a/x.obj", "x_obj"), ("a/x.ply", "x_ply"), ("c.npy", "c")]  # x.ply once; txt skipped
    assert [f.name for f in find_scans([str(tmp_path / "**" / "*.ply")])] == ["a/x"]
    with pytest.raises(ValueError, match="matches no scan files"):
        find_scans([str(tmp_path / "*.stl")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty: no scan files"):
        find_scans([tmp_path / "empty"])


def test_batch_rows_units_and_bad_files(scans, tmp_path, capsys):
    root, files = scans
    out = tmp_path / "out"
    assert main(["fit", "scan", str(root), "--out", str(out), *POINTS, "--batch-size", "3"]) == EXIT_FAILED
    rows = _rows(out)
    assert set(rows) == {"s0.obj", "s1.ply", "s2.ply", "s3.ply", "s4.ply", "cm.npy", "broken.ply", "few.npy"}
    for name in ("s0.obj", "s1.ply", "s2.ply", "s3.ply", "s4.ply"):
        r = rows[name]
        assert r["status"] == "ok" and r["error"] == "" and not r["implausible"], r
        assert r["residual_rms_cm"] < 3 and r["cloud_far_share"] < 0.15 and r["points_from"] == "mesh"
        folder = out / r["output"]
        assert sorted(p.name for p in folder.iterdir()) == ["body.obj", "params.npz", "review.npz", "summary.json"]
        with np.load(folder / "review.npz") as z:
            assert z["points"].shape == (2048, 3) and np.median(z["distance"]) < 0.02
    assert rows["s0.obj"]["output"] == "sub/s0"
    assert rows["cm.npy"]["status"] == "failed" and "--units cm" in rows["cm.npy"]["error"]
    assert rows["broken.ply"]["status"] == "failed" and "broken.ply" in rows["broken.ply"]["error"]
    assert rows["few.npy"]["status"] == "failed" and "20 points" in rows["few.npy"]["error"]
    header = (out / "fits.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == ROW_FIELDS and len((out / "fits.csv").read_text().splitlines()) == 9
    err = capsys.readouterr().err
    assert "broken.ply" in err and "cm.npy" in err


def test_batch_equals_one_scan_in_any_order(scans, tmp_path, open_model):
    """Every scan's fit is its own: the single-file command, a batch of 3 and a shuffled batch of 4 agree."""
    root, files = scans
    names = ["s1", "s2", "s3", "s4", "s0"]
    assert main(["fit", "scan", str(files["s3"]), "--out", str(tmp_path / "one"), *POINTS]) == 0
    from omnifit_model.infer import OmniFitPipeline

    opts = BatchOptions(points=3000)
    pipe = OmniFitPipeline.from_options(opts)
    a = {f.input.path.stem: f for f in fit_files([files[n] for n in names], opts, pipeline=pipe, batch_size=3)}
    b = {f.input.path.stem: f for f in fit_files([files[n] for n in reversed(names)], opts, pipeline=pipe, batch_size=4)}
    for n in names:
        va, vb = a[n].fit.vertices.double().numpy(), b[n].fit.vertices.double().numpy()
        assert np.abs(va - vb).max() < 1e-4, n  # metres: a tenth of a millimetre
    with np.load(tmp_path / "one" / "params.npz") as z:
        one = {k: z[k] for k in z.files}
    for k, v in a["s3"].fit.params.to_numpy().items():
        assert np.allclose(one[k].reshape(v.shape), v, atol=1e-4), k
    assert a["s3"].summary["residual_cm"]["rms"] == pytest.approx(
        json.loads((tmp_path / "one" / "summary.json").read_text())["residual_cm"]["rms"], abs=1e-3)


def test_pipeline_fit_files_is_a_generator_equal_to_the_batch(scans):
    """OmniFitPipeline.fit_files: results one by one in input order, bad files as errors, the same fits as fit_files."""
    import types

    from omnifit_model.infer import OmniFitPipeline

    root, files = scans
    pipe = OmniFitPipeline.from_checkpoint("default")
    names = ["s2", "broken", "s1", "cm"]
    gen = pipe.fit_files([files[n] for n in names], points=3000, batch_size=2)
    assert isinstance(gen, types.GeneratorType)
    got = list(gen)
    assert [f.input.path.stem for f in got] == ["s2", "broken", "s1", "cm"]
    assert got[0].ok and got[2].ok and not got[1].ok and "broken.ply" in got[1].error
    assert not got[3].ok and "cm" in got[3].error  # a cloud in centimetres read as metres: refused, not fitted
    ref = {f.input.path.stem: f for f in fit_files([files["s1"], files["s2"]], BatchOptions(points=3000), pipeline=pipe,
                                                   batch_size=2)}
    with pytest.raises(ValueError, match="needs pipeline="):
        next(fit_files([files["s1"]], BatchOptions(points=3000)))
    for f in (got[0], got[2]):
        d = np.abs(f.fit.vertices.double().numpy() - ref[f.input.path.stem].fit.vertices.double().numpy()).max()
        assert d < 1e-4, (f.input.path.stem, d)
    cm = next(pipe.fit_files([files["cm"]], units="cm", points=3000))
    assert cm.ok and cm.summary["units"] == "cm", cm.error


def test_rerun_reuses_only_what_matches(scans, tmp_path, capsys):
    root, files = scans
    out = tmp_path / "out"
    args = ["fit", "scan", str(files["s1"]), str(files["s2"]), "--out", str(out), *POINTS]
    assert main(args) == 0
    first = (out / "s1" / "params.npz").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0
    assert "(2 already fitted under the same options: reused)" in capsys.readouterr().out
    assert all(r["reused"] for r in _rows(out).values())
    assert (out / "s1" / "params.npz").stat().st_mtime_ns == first
    assert main([*args, "--refine", "off"]) == 0  # other options: fitted again
    assert not any(r["reused"] for r in _rows(out).values()) and (out / "s1" / "params.npz").stat().st_mtime_ns != first


def _complete(folder: Path) -> bool:
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "params.npz") as z, np.load(folder / "review.npz") as r:
        ok = len(z.files) > 5 and r["points"].shape[0] == r["distance"].shape[0]
    return ok and (folder / "body.obj").read_text().count("\nf ") > 1000 and summary["options_hash"]


@pytest.mark.parametrize("sig", [signal.SIGKILL, pytest.param(signal.SIGINT, marks=pytest.mark.slow),
                                 pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_killed_run_resumes_to_every_output_once(open_model, tmp_path, sig):
    import trimesh

    root = tmp_path / "many"
    root.mkdir()
    body = _body(open_model, 1)
    for k in range(24):  # the same body shifted: cheap to write, each its own file and fit
        trimesh.Trimesh(body + [0.01 * k, 0, 0], open_model.faces, process=False).export(root / f"b{k:02d}.ply")
    out = tmp_path / "out"
    cmd = [str(Path(sys.executable).parent / "omnifit"), "fit", "scan", str(root), "--out", str(out), *POINTS, "--batch-size", "4"]
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob("*/summary.json"))) < 4:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == {signal.SIGKILL: -9, signal.SIGINT: 130, signal.SIGTERM: 143}[sig], err
    done = len(list(out.glob("*/summary.json")))
    assert 4 <= done < 24, done
    if sig != signal.SIGKILL:
        assert "run the same command again" in err
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    rows = json.loads((out / "fits.json").read_text())["rows"]
    assert len(rows) == 24 and len({r["output"] for r in rows}) == 24
    assert sum(r["reused"] for r in rows) >= done - 1  # at most the scan being written when killed is redone
    assert sorted(p.name for p in out.iterdir()) == sorted([*(f"b{k:02d}" for k in range(24)), "fits.csv", "fits.json"])
    for k in range(24):
        assert _complete(out / f"b{k:02d}")
        assert not list((out / f"b{k:02d}").glob("*.tmp*")) and not list((out / f"b{k:02d}").glob(".*"))
