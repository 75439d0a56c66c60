"""Shard generation: config resolution, determinism across executors, resume, SIGKILL crash safety.

The acceptance checks (``--workers 1`` == ``--workers 2`` == Ray, SIGKILL mid-shard) use the real
``make_sample`` with ``configs/data/smoke.yaml``; resume and mixing use the light fake generator.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import yaml

from omnifit_data.generation import generate, load_config, plan_shards, resolve_config
from omnifit_data.seeds import component_of
from omnifit_data.shards.manifest import load_manifest
from omnifit_data.shards.verify import verify_dir
from shards_helpers import ROOT, SMOKE, copy_dir, fake_config, flip_in_chunk, shas, smoke_config


def test_config_resolution_and_errors(tmp_path):
    cfg = fake_config()
    assert cfg["filter"] == "auto" and cfg["samples_per_shard"] == 4
    assert plan_shards(cfg) == [(0, 0, 4), (1, 4, 4), (2, 8, 2)]
    assert load_config(SMOKE)["synth"]["num_points"] == 2000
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


def test_real_smoke_workers_1_and_2_identical(smoke_shards, tmp_path):
    man = load_manifest(smoke_shards)
    assert man["complete"] and [s["count"] for s in man["shards"]] == [2, 2]
    assert man["generator"]["version"].startswith("omnifit-synth")
    assert verify_dir(smoke_shards)[1] == []
    man2 = generate(smoke_config(), tmp_path / "w2", workers=2, progress=False)
    assert man2["complete"] and shas(tmp_path / "w2") == shas(smoke_shards)
    assert (tmp_path / "w2" / "config.yaml").read_text() == (smoke_shards / "config.yaml").read_text()


def test_real_smoke_schema_matches_make_sample(smoke_shards):
    """Stored params reproduce the stored body: the schema keeps exactly what make_sample returned."""
    import torch

    from omnifit_data.body import BodyParams, load_body_model
    from omnifit_data.shards.reader import ShardDataset

    m = load_body_model("open")
    ds = ShardDataset(smoke_shards, fields=("points", "vertices", "joints", "params", "meta", "image", "mask"),
                      num_points=500, partial_ratio=0.5, rotate="so3", seed=1)
    b = next(iter(ds.loader(batch_size=4, shuffle=False)))
    p = BodyParams.from_numpy({k: v.numpy() for k, v in b["params"].items()})
    with torch.no_grad():
        out = m(p.to(dtype=m.dtype))
    np.testing.assert_allclose(out.vertices.numpy(), b["vertices"].numpy(), atol=2e-5)
    np.testing.assert_allclose(out.joints.numpy(), b["joints"].numpy(), atol=2e-5)
    assert b["image"].shape == (4, 64, 64, 3) and b["mask"].dtype == torch.bool and b["mask"].any()
    seeds = []
    for k in range(2):
        with h5py.File(smoke_shards / f"shard-{k:05d}.h5", "r") as f:
            seeds += f["seed"][()].tolist()
    assert [x["seed"] for x in b["meta"]] == seeds


def test_resume_keeps_good_shards_and_redoes_the_rest(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    ref = shas(fake_shards)
    (d / "shard-00001.h5").unlink()
    flip_in_chunk(d / "shard-00002.h5", "points_full", 0)
    (d / ".shard-00003.h5.abc.tmp").write_bytes(b"half a shard")
    mtime0 = (d / "shard-00000.h5").stat().st_mtime_ns
    man = generate(fake_config(), d, workers=0, progress=False)
    assert man["complete"] and shas(d) == ref
    assert (d / "shard-00000.h5").stat().st_mtime_ns == mtime0  # kept, not rewritten
    assert not list(d.glob(".*.tmp")) and verify_dir(d)[1] == []
    with pytest.raises(ValueError, match="different config"):
        generate(fake_config(seed=8), d, workers=0, progress=False)
    man = json.loads((d / "manifest.json").read_text())
    man["generator"]["version"] = "fake-0"
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="field 'generator.version' is 'fake-0' but this run has 'fake-1'"):
        generate(fake_config(), d, workers=0, progress=False)


def test_sigkill_mid_shard_then_rerun(smoke_shards, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), PYOPENGL_PLATFORM="osmesa")
    proc = subprocess.Popen([sys.executable, "-m", "omnifit.cli", "data", "generate", "--config", str(SMOKE), "--out", str(out),
                             "--workers", "1", "--no-progress"], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    killed_mid_shard = False
    while time.time() < deadline and proc.poll() is None:
        man = out / "manifest.json"
        if man.is_file() and json.loads(man.read_text())["shards"] and list(out.glob(".shard-*.tmp")):
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool worker, mid-shard
            killed_mid_shard = True
            break
        time.sleep(0.02)
    proc.wait(timeout=30)
    assert killed_mid_shard, f"never caught it mid-shard: {proc.stderr.read().decode()[-2000:]}"
    before = load_manifest(out)
    assert not before["complete"] and len(before["shards"]) == 1
    assert list(out.glob(".shard-*.tmp")) and not (out / "shard-00001.h5").exists()  # never half a shard under its name
    man = generate(smoke_config(), out, workers=0, progress=False)  # the rerun (in-process: the pool is tested above)
    assert man["complete"] and verify_dir(out)[1] == []
    idx = []
    for s in man["shards"]:
        with h5py.File(out / s["file"], "r") as f:
            idx += f["index"][()].tolist()
    assert sorted(idx) == list(range(4)) and len(idx) == 4  # nothing missing, nothing twice
    assert shas(out) == shas(smoke_shards)  # and the same bytes as an uninterrupted run
    assert not list(out.glob(".shard-*.tmp"))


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
    got = []
    for s in man["shards"]:
        with h5py.File(tmp_path / "m" / s["file"], "r") as f:
            got += [json.loads(b)["preset"] for b in f["meta"][()]]
    assert got == ["AB"[component_of(cfg["seed"], i, [1.0, 1.0])] for i in range(6)]
    with pytest.raises(ValueError, match=r"mix\[0\].weight must be a number > 0"):
        fake_config(mix=[{"weight": 0, "synth": {}}])
