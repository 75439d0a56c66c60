"""Generation pipeline: config resolution, determinism across executors, resume, SIGKILL crash safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from omnifit_data.pipeline import component_of, generate, load_config, plan_shards, resolve_config
from omnifit_data.shards.manifest import load_manifest
from omnifit_data.shards.verify import verify_dir
from test_shards import FAKE, TINY, _flip_in_chunk, copy_dir, fake_config, fake_dir  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]


def shas(d: Path) -> dict[str, str]:
    return {s["file"]: s["sha256"] for s in load_manifest(d)["shards"]}


def test_config_resolution_and_errors(tmp_path):
    cfg = fake_config()
    assert cfg["filter"] == "auto" and cfg["samples_per_shard"] == 4
    assert plan_shards(cfg) == [(0, 0, 4), (1, 4, 4), (2, 8, 2)]
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"num_samples": 5, "synth": {"a": 1}}))
    c = load_config(p, ["synth.b=2", "seed=9", "samples_per_shard=2"])
    assert c["synth"] == {"a": 1, "b": 2} and c["seed"] == 9 and len(plan_shards(c)) == 3
    with pytest.raises(ValueError, match="unknown field"):
        resolve_config({"num_samples": 3, "num_sample": 4})
    with pytest.raises(ValueError, match="'num_samples' must be an integer >= 1"):
        resolve_config({"num_samples": 0})
    with pytest.raises(ValueError, match="unknown shard filter 'gzip9'"):
        resolve_config({"num_samples": 3, "filter": "gzip9"})
    with pytest.raises(FileNotFoundError, match="data config not found"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize("name", ["cape_like", "4ddress_like", "mixed", "smoke"])
def test_shipped_configs_resolve(name):
    cfg = load_config(ROOT / "configs" / "data" / f"{name}.yaml")
    assert cfg["num_samples"] >= 1 and cfg["generator"] == "omnifit_data.synth.sample:make_sample"


def test_pool_workers_1_and_2_give_identical_shards(fake_dir, tmp_path):  # noqa: F811
    ref = shas(fake_dir)
    for w in (1, 2):
        man = generate(fake_config(), tmp_path / f"w{w}", workers=w, progress=False)
        assert man["complete"] and shas(tmp_path / f"w{w}") == ref, w
    assert (tmp_path / "w2" / "config.yaml").read_text() == (fake_dir / "config.yaml").read_text()


def test_resume_keeps_good_shards_and_redoes_the_rest(fake_dir, tmp_path):  # noqa: F811
    d = copy_dir(fake_dir, tmp_path / "d")
    ref = shas(fake_dir)
    (d / "shard-00001.h5").unlink()
    _flip_in_chunk(d / "shard-00002.h5", "points_full", 0)
    (d / ".shard-00003.h5.abc.tmp").write_bytes(b"half a shard")
    mtime0 = (d / "shard-00000.h5").stat().st_mtime_ns
    man = generate(fake_config(), d, workers=0, progress=False)
    assert man["complete"] and shas(d) == ref
    assert (d / "shard-00000.h5").stat().st_mtime_ns == mtime0  # kept, not rewritten
    assert not list(d.glob(".*.tmp")) and verify_dir(d)[1] == []
    with pytest.raises(ValueError, match="different config"):
        generate(fake_config(seed=8), d, workers=0, progress=False)


def test_sigkill_mid_shard_then_rerun(tmp_path):
    cfg = {"name": "crash", "num_samples": 12, "samples_per_shard": 4, "seed": 11, "body_model": TINY,
           "generator": FAKE, "synth": {"num_points": 300, "num_points_partial": 100, "image_size": 8, "sleep": 0.25}}
    path = tmp_path / "crash.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    proc = subprocess.Popen([sys.executable, "-m", "omnifit.cli", "data", "generate", "--config", str(path), "--out", str(out),
                             "--workers", "1", "--no-progress"], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 90
    killed_mid_shard = False
    while time.time() < deadline and proc.poll() is None:
        man = out / "manifest.json"
        if man.is_file() and json.loads(man.read_text())["shards"] and list(out.glob(".shard-*.tmp")):
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool worker, mid-shard
            killed_mid_shard = True
            break
        time.sleep(0.05)
    proc.wait(timeout=30)
    assert killed_mid_shard, f"never caught it mid-shard: {proc.stderr.read().decode()[-2000:]}"
    before = load_manifest(out)
    assert not before["complete"] and 1 <= len(before["shards"]) < 3
    assert list(out.glob(".shard-*.tmp"))  # the interrupted shard never appeared under its name
    man = generate(load_config(path), out, workers=1, progress=False)
    assert man["complete"] and verify_dir(out)[1] == []
    import h5py

    idx = []
    for s in man["shards"]:
        with h5py.File(out / s["file"], "r") as f:
            idx += f["index"][()].tolist()
    assert sorted(idx) == list(range(12)) and len(idx) == 12  # nothing missing, nothing twice
    clean = generate(load_config(path), tmp_path / "clean", workers=0, progress=False)
    assert shas(out) == {s["file"]: s["sha256"] for s in clean["shards"]}


def test_mix_components_follow_the_seed_rule(tmp_path):
    w = [0.7, 0.2, 0.1]
    comps = [component_of(5, i, w) for i in range(4000)]
    assert comps == [component_of(5, i, w) for i in range(4000)]
    share = [comps.count(c) / 4000 for c in range(3)]
    assert abs(share[0] - 0.7) < 0.03 and abs(share[2] - 0.1) < 0.02
    mix = [{"name": "a", "weight": 1.0, "synth": {"preset": "A"}}, {"name": "b", "weight": 1.0, "synth": {"preset": "B"}}]
    cfg = fake_config(num_samples=6, samples_per_shard=3, mix=mix)
    assert cfg["mix"][1]["synth"] == {**cfg["synth"], "preset": "B"}  # top-level synth is the base
    man = generate(cfg, tmp_path / "m", workers=0, progress=False)
    assert "component_of" in man["seed_rule"]
    import h5py

    got = []
    for s in man["shards"]:
        with h5py.File(tmp_path / "m" / s["file"], "r") as f:
            got += [json.loads(b)["preset"] for b in f["meta"][()]]
    assert got == ["AB"[component_of(cfg["seed"], i, [1.0, 1.0])] for i in range(6)]
    with pytest.raises(ValueError, match=r"mix\[0\].weight must be a number > 0"):
        fake_config(mix=[{"weight": 0, "synth": {}}])
