"""The landmark trainer: exact resume, DDP equivalence, config handling, logs, overfitting (slow)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from omnifit_data.configio import apply_overrides
from omnifit_model.train.checkpoint import load_state
from omnifit_model.train.config import TrainConfig, load_config
from omnifit_model.train.loop import lr_at, train

ROOT = Path(__file__).resolve().parents[1]
TINY = ["model.num_tokens=16", "model.group_size=8", "model.dim=32", "model.heads=2", "model.encoder_depth=1",
        "model.decoder_depth=1", "model.tokenizer_hidden=16", "data.num_points=[256, 384]", "optim.batch_size=4",
        "optim.warmup_steps=2", "schedule.log_every=1", "schedule.checkpoint_every=2", "schedule.val_every=3",
        "data.val_samples=4", "data.val_points=256"]


def _tiny8(out: Path, **extra) -> Path:
    """8 real samples (cape_like, small clouds, no render), one shard."""
    from omnifit_data.generation import generate, resolve_config

    cfg = resolve_config({"name": "tiny8", "num_samples": 8, "samples_per_shard": 8, "seed": 99, "body_model": "open",
                          "generator": "omnifit_data.synth.sample:make_sample",
                          "synth": {"preset": "cape_like", "num_points": 1024, "num_partial": 512, "image_size": 16,
                                    "render": False, "num_landmarks": 600}, **extra})
    generate(cfg, out, workers=0, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_shards(tmp_path_factory):
    return _tiny8(tmp_path_factory.mktemp("lmshards") / "tiny8")


def _cfg(*extra: str) -> TrainConfig:
    return load_config(ROOT / "configs/model/compact.yaml", [*TINY, *extra])


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_state(run / "ckpt-last.pt")["model"]


def test_shipped_configs_load():
    c = load_config(ROOT / "configs/model/compact.yaml")
    p = load_config(ROOT / "configs/model/paper.yaml")
    assert c.model.num_landmarks == 600 and p.model.dim > c.model.dim
    assert load_config(None).model == TrainConfig().model


@pytest.mark.parametrize("override, match", [
    ("optim.lr=-1", "optim.lr"), ("model.num_landmarks=500", "landmarks.count"), ("data.num_points=[10, 5]", "num_points"),
    ("data.rotate=sideways", "rotate"), ("optim.amp=fp8", "amp"), ("model.head=direct", "loss.anchor"),
    ("data.num_points=8", "fewer than model.num_tokens"), ("schedule.bogus=1", "unknown field")])
def test_config_errors_name_the_field(override, match):
    with pytest.raises(ValueError, match=match):
        load_config(ROOT / "configs/model/compact.yaml", [override])


def test_overrides_and_bad_yaml(tmp_path):
    d = apply_overrides({"optim": {"lr": 1.0}}, ["optim.lr=3e-4", "model.dim=64"])
    assert d == {"optim": {"lr": 3e-4}, "model": {"dim": 64}}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        apply_overrides({}, ["optim.lr"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [unclosed\n")
    with pytest.raises(ValueError, match="invalid YAML"):
        load_config(bad)
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "missing.yaml")


def test_lr_schedule():
    c = _cfg("schedule.steps=100", "optim.warmup_steps=10", "optim.min_lr_ratio=0.1")
    assert lr_at(0, c) == pytest.approx(0.1) and lr_at(9, c) == pytest.approx(1.0)
    assert lr_at(10, c) == pytest.approx(1.0) and lr_at(100, c) == pytest.approx(0.1)
    assert lr_at(55, c) == pytest.approx(0.1 + 0.9 * 0.5)


def test_exact_resume_is_bitwise(tiny_shards, tmp_path):
    cfg = _cfg("schedule.steps=5")
    full = train(cfg, tiny_shards, tmp_path / "full", val=tiny_shards, progress=False)
    assert full.step == 5 and not full.stopped
    part = train(cfg, tiny_shards, tmp_path / "part", val=tiny_shards, stop_after=2, progress=False)
    assert part.step == 2 and part.stopped and not part.interrupted
    res = train(cfg, tiny_shards, tmp_path / "part", val=tiny_shards, progress=False)
    assert res.step == 5
    a, b = _weights(tmp_path / "full"), _weights(tmp_path / "part")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # the logs of the resumed run have each step once, like the uninterrupted one
    rows = list(csv.DictReader(open(tmp_path / "part" / "log.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5]
    full_rows = list(csv.DictReader(open(tmp_path / "full" / "log.csv")))
    assert [r["loss"] for r in rows] == [r["loss"] for r in full_rows]
    assert (tmp_path / "part" / "final.safetensors").is_file() and (tmp_path / "part" / "config.yaml").is_file()
    val = list(csv.DictReader(open(tmp_path / "part" / "val.csv")))
    assert [int(r["step"]) for r in val] == [3, 5] and all(float(r["hands"]) > 0 for r in val)


def test_resume_refuses_another_config(tiny_shards, tmp_path):
    train(_cfg("schedule.steps=3"), tiny_shards, tmp_path / "r", stop_after=1, progress=False)
    with pytest.raises(ValueError, match="another config"):
        train(_cfg("schedule.steps=3", "optim.lr=0.01"), tiny_shards, tmp_path / "r", progress=False)
    # schedule.steps alone may change (extend or shorten a run); the change is recorded
    res = train(_cfg("schedule.steps=4"), tiny_shards, tmp_path / "r", progress=False)
    assert res.step == 4
    assert load_state(tmp_path / "r" / "ckpt-last.pt")["meta"]["schedule_changes"] == [{"at_step": 1, "from": 3, "to": 4}]


def test_ddp_two_processes_match_one_with_double_batch(tiny_shards, tmp_path):
    cfg_one = _cfg("schedule.steps=3", "optim.batch_size=8", "schedule.val_every=100")
    train(cfg_one, tiny_shards, tmp_path / "one", progress=False)
    cfg_two = apply_overrides(cfg_one.to_dict(), ["optim.batch_size=4"])
    (tmp_path / "two.yaml").write_text(yaml.safe_dump(cfg_two))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_"))}
    env["OMP_NUM_THREADS"] = "1"
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
                        "-m", "omnifit", "train", "landmarks", "--config", str(tmp_path / "two.yaml"),
                        "--data", str(tiny_shards), "--out", str(tmp_path / "two")],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    a, b = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    # Tolerance: the gradients agree to float32 summation order (gloo all-reduce), but Adam divides by
    # sqrt(v), so an element with a near-zero gradient may move by a fraction of one lr step (lr 1e-3):
    # every weight within 1e-4 (a tenth of a step) and the mean difference within 1e-6.
    diff = torch.cat([(a[k] - b[k]).abs().flatten() for k in a])
    assert float(diff.max()) < 1e-4 and float(diff.mean()) < 1e-6, (float(diff.max()), float(diff.mean()))
    # and the runs did train: the weights moved away from the seeded initialisation
    from omnifit_data.body import load_body_model
    from omnifit_model.net.build import build_landmark_net

    body = load_body_model("open")
    torch.manual_seed(cfg_one.schedule.seed)
    init = build_landmark_net(cfg_one.model, body, body.landmarks(600)).state_dict()
    assert max(float((a[k] - init[k]).abs().max()) for k in a) > 1e-4


@pytest.mark.slow
def test_overfits_eight_samples(tmp_path):
    """Network, loss and normalisation agree: 8 samples are learnt to < 0.5 cm mean landmark error."""
    cfg = _cfg("schedule.steps=1500", "optim.batch_size=8", "optim.lr=2e-3", "optim.weight_decay=0", "optim.warmup_steps=50",
               "data.partial_ratio=0", "data.rotate=null", "data.num_points=1024", "data.val_points=1024", "data.val_samples=8",
               "model.num_tokens=64", "model.group_size=16", "model.dim=64", "model.encoder_depth=2",
               "schedule.val_every=250", "schedule.checkpoint_every=500", "schedule.log_every=50")
    # validation reads the manifest's partial ratio: these shards say 0, so it sees the 8 full clouds trained on
    full = _tiny8(tmp_path / "tiny8-full", reader={"partial_ratio": 0.0})
    res = train(cfg, full, tmp_path / "fit", val=full, progress=False)
    assert res.val_cm["all"] < 0.5, res.val_cm


def test_cli_train_export_curve(tiny_shards, tmp_path):
    from omnifit.cli import main
    from omnifit_model.infer import OmniFitPipeline

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(_cfg("schedule.steps=3").to_dict()))
    run = tmp_path / "run"
    assert main(["train", "landmarks", "--config", str(cfg), "--data", str(tiny_shards), "--val", str(tiny_shards),
                 "--out", str(run)]) == 0
    assert main(["train", "export", str(run), "--out", str(tmp_path / "w.safetensors")]) == 0
    pipe = OmniFitPipeline.from_checkpoint(tmp_path / "w.safetensors")
    assert pipe.meta["step"] == 3 and pipe.meta["data_manifest_sha256"]
    assert main(["train", "curve", str(run), "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    # a shipped-style copy of the log (<name>.val.csv) reads as its run folder does
    from omnifit_model.train.curves import read_curve

    (tmp_path / "copy.val.csv").write_bytes((run / "val.csv").read_bytes())
    assert read_curve(tmp_path / "copy.val.csv") == read_curve(run) and read_curve(run)[-1]["step"] == 3
    # bad input: one line, exit 2
    assert main(["train", "export", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.safetensors")]) == 2
    assert main(["train", "landmarks", "--config", str(cfg), "--data", str(tiny_shards), "--out", str(run),
                 "--set", "optim.lr"]) == 2


def test_init_from_weights(tiny_shards, tmp_path):
    """A new run can start from exported weights (fresh optimizer); another architecture is refused."""
    from omnifit_model.net.weights import save_weights

    cfg = _cfg("schedule.steps=3", "optim.lr=1e-6", "optim.warmup_steps=0")
    train(cfg, tiny_shards, tmp_path / "a", progress=False)
    a = _weights(tmp_path / "a")
    st = load_state(tmp_path / "a" / "ckpt-last.pt")
    w = save_weights(tmp_path / "a.safetensors", a, {**st["meta"], "step": 3}, half=False)
    other = _cfg("schedule.steps=1", "optim.lr=1e-6", "optim.warmup_steps=0", "schedule.seed=1")  # another initialisation seed
    train(other, tiny_shards, tmp_path / "b", progress=False, init=w)
    train(other, tiny_shards, tmp_path / "b0", progress=False)
    b, b0 = _weights(tmp_path / "b"), _weights(tmp_path / "b0")
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 1e-4  # one tiny step away from the init
    assert max(float((a[k] - b0[k]).abs().max()) for k in a) > 1e-2  # without --init: another start
    assert load_state(tmp_path / "b" / "ckpt-last.pt")["meta"]["init_from"]["step"] == 3
    with pytest.raises(ValueError, match="architecture"):
        train(_cfg("schedule.steps=1", "model.dim=64"), tiny_shards, tmp_path / "c", progress=False, init=w)


# -- compact-v3: augmentations, init_from, recipe changes and growing data on resume ------------------
AUG = ["augment.tilt_prob=0.5", "augment.drop_prob=0.5", "augment.hole_prob=0.5", "augment.noise_prob=0.5"]


def test_shipped_v3_config_and_hash_stability():
    v3 = load_config(ROOT / "configs/model/compact_v3.yaml")
    c = load_config(ROOT / "configs/model/compact.yaml")
    assert v3.model == c.model and v3.augment.enabled and v3.init_from.endswith("compact-v2.safetensors")
    assert (ROOT / v3.init_from).is_file()
    # the new sections stay out of a config's dict (and hash) at their defaults
    assert "augment" not in c.to_dict() and "init_from" not in c.to_dict()
    assert v3.to_dict()["augment"]["holes"] == [1, 3]
    assert TrainConfig.from_dict(v3.to_dict()) == v3
    with pytest.raises(ValueError, match="augment.noise_prob"):
        load_config(ROOT / "configs/model/compact.yaml", ["augment.noise_prob=2"])
    with pytest.raises(ValueError, match="augment.hole_radius"):
        load_config(ROOT / "configs/model/compact.yaml", ["augment.hole_radius=[0.2, 0.1]"])


def test_augmentations_do_what_they_say(open_model):
    from omnifit_model.train.augment import (
        LandmarkAugmentConfig,
        augment_batch,
        extremity_landmarks,
    )

    lset = open_model.landmarks(600)
    ext = extremity_landmarks(open_model, lset.indices)
    assert all(ext[k].numel() >= 5 for k in ext) and ext["left_hand"].numel() > 50
    z = open_model.zero_params(2)
    with torch.no_grad():
        v = open_model(z).vertices.float()
    g = torch.Generator().manual_seed(0)
    pts = v[:, torch.randint(0, v.shape[1], (4000,), generator=g)]
    lm = v[:, torch.as_tensor(lset.indices)]
    off = LandmarkAugmentConfig()
    assert augment_batch(pts, lm, off, torch.Generator().manual_seed(1), ext)[0] is pts
    # tilt alone: a rigid motion of points and landmarks together, about the cloud's centre
    tilt = LandmarkAugmentConfig(tilt_prob=1.0, tilt_deg=12.0)
    p2, l2 = augment_batch(pts, lm, tilt, torch.Generator().manual_seed(1), ext)
    exact = dict(compute_mode="donot_use_mm_for_euclid_dist")
    assert torch.allclose(torch.cdist(p2[0], l2[0], **exact), torch.cdist(pts[0], lm[0], **exact), atol=1e-5)
    ang = [float(torch.rad2deg(torch.acos(torch.clamp(
        torch.nn.functional.normalize(l2[b, -1] - l2[b, 0], dim=0) @ torch.nn.functional.normalize(lm[b, -1] - lm[b, 0], dim=0), -1, 1))))
        for b in range(2)]
    assert all(0.0 <= a <= 12.5 for a in ang) and max(ang) > 0.5
    # a dropped extremity: no point near its landmarks, the count kept, the targets untouched
    drop = LandmarkAugmentConfig(drop_prob=1.0, drop_radius=0.04)
    p3, l3 = augment_batch(pts, lm, drop, torch.Generator().manual_seed(2), ext)
    assert p3.shape == pts.shape and torch.equal(l3, lm)
    for b in range(2):  # some extremity of each cloud has no point within the radius; before, every one had
        gaps = [float(torch.cdist(p3[b], lm[b, ext[k]]).min()) for k in ext]
        assert max(gaps) > 0.039 and max(float(torch.cdist(pts[b], lm[b, ext[k]]).min()) for k in ext) < 0.03
    # holes: fewer distinct points, all of them from the cloud; noise: the points move by about sigma
    holes = LandmarkAugmentConfig(hole_prob=1.0, holes=(3, 3), hole_radius=(0.1, 0.1))
    p4, _ = augment_batch(pts, lm, holes, torch.Generator().manual_seed(3), ext)
    assert torch.unique(p4[0], dim=0).shape[0] < torch.unique(pts[0], dim=0).shape[0] - 100
    noise = LandmarkAugmentConfig(noise_prob=1.0, noise_sigma=(0.004, 0.004))
    p5, _ = augment_batch(pts, lm, noise, torch.Generator().manual_seed(4), ext)
    assert abs(float((p5 - pts).std()) - 0.004) < 0.0005
    # the batch's generator is the only randomness
    every = LandmarkAugmentConfig(tilt_prob=0.5, drop_prob=0.5, hole_prob=0.5, noise_prob=0.5)
    a = augment_batch(pts, lm, every, torch.Generator().manual_seed(5), ext)
    b = augment_batch(pts, lm, every, torch.Generator().manual_seed(5), ext)
    c = augment_batch(pts, lm, every, torch.Generator().manual_seed(6), ext)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and not torch.equal(a[0], c[0])


def test_exact_resume_with_augmentations_and_recipe_change(tiny_shards, tmp_path):
    cfg = _cfg("schedule.steps=4", *AUG)
    full = train(cfg, tiny_shards, tmp_path / "full", progress=False)
    train(cfg, tiny_shards, tmp_path / "part", stop_after=2, progress=False)
    train(cfg, tiny_shards, tmp_path / "part", progress=False)
    a, b = _weights(tmp_path / "full"), _weights(tmp_path / "part")
    assert full.step == 4 and all(torch.equal(a[k], b[k]) for k in a)
    plain = train(_cfg("schedule.steps=4"), tiny_shards, tmp_path / "plain", progress=False)
    assert plain.step == 4 and not all(torch.equal(a[k], v) for k, v in _weights(tmp_path / "plain").items())
    # augment (and schedule.steps) may change on resume; both are recorded
    train(_cfg("schedule.steps=4"), tiny_shards, tmp_path / "r", stop_after=2, progress=False)
    res = train(_cfg("schedule.steps=6", *AUG), tiny_shards, tmp_path / "r", progress=False)
    meta = load_state(tmp_path / "r" / "ckpt-last.pt")["meta"]
    assert res.step == 6 and meta["schedule_changes"] == [{"at_step": 2, "from": 4, "to": 6}]
    rc = meta["recipe_changes"]
    assert len(rc) == 1 and rc[0]["at_step"] == 2 and rc[0]["augment_from"] is None and rc[0]["augment_to"]["tilt_prob"] == 0.5
    # so may the intervals (validation, checkpoints, logs); the earlier changes stay recorded
    res = train(_cfg("schedule.steps=7", "schedule.val_every=2", *AUG), tiny_shards, tmp_path / "r", progress=False)
    rc = load_state(tmp_path / "r" / "ckpt-last.pt")["meta"]["recipe_changes"]
    assert res.step == 7 and len(rc) == 2 and rc[1]["intervals_from"]["val_every"] == 3 and rc[1]["intervals_to"]["val_every"] == 2
    with pytest.raises(ValueError, match="another config"):
        train(_cfg("schedule.steps=8", "schedule.seed=4", *AUG), tiny_shards, tmp_path / "r", progress=False)


def test_init_from_in_the_config(tiny_shards, tmp_path):
    from omnifit_model.net.weights import save_weights

    train(_cfg("schedule.steps=2"), tiny_shards, tmp_path / "a", progress=False)
    st = load_state(tmp_path / "a" / "ckpt-last.pt")
    w = save_weights(tmp_path / "a.safetensors", st["model"], {**st["meta"], "step": 2}, half=False)
    cfg = _cfg("schedule.steps=2", "optim.lr=1e-7", "optim.warmup_steps=0", "schedule.seed=5", f"init_from={w}")
    assert cfg.init_from == str(w)
    train(cfg, tiny_shards, tmp_path / "b", stop_after=1, progress=False)
    b = _weights(tmp_path / "b")
    assert max(float((st["model"][k] - b[k]).abs().max()) for k in b) < 1e-4
    train(cfg, tiny_shards, tmp_path / "b", progress=False)  # resumes; keeps the record of the start
    assert load_state(tmp_path / "b" / "ckpt-last.pt")["meta"]["init_from"]["step"] == 2


def test_growing_data_resumes_on_the_larger_set(tmp_path):
    """A run may start on the shards listed so far and resume on more (a new epoch), only with allow_incomplete."""
    import json

    data = _tiny8(tmp_path / "grow", samples_per_shard=4)
    man_path = data / "manifest.json"
    full = json.loads(man_path.read_text())
    assert len(full["shards"]) == 2
    half = {**full, "shards": full["shards"][:1], "complete": False}
    man_path.write_text(json.dumps(half))
    cfg = _cfg("schedule.steps=6", "optim.batch_size=2")
    with pytest.raises(ValueError, match="not complete"):
        train(cfg, data, tmp_path / "r", progress=False)
    train(cfg, data, tmp_path / "r", stop_after=1, progress=False, allow_incomplete=True)
    st = load_state(tmp_path / "r" / "ckpt-last.pt")
    assert st["data_samples"] == 4 and (st["epoch"], st["batch_in_epoch"]) == (0, 1)
    man_path.write_text(json.dumps(full))
    with pytest.raises(ValueError, match="allow_incomplete"):
        train(cfg, data, tmp_path / "r", progress=False)
    res = train(cfg, data, tmp_path / "r", progress=False, allow_incomplete=True)
    st = load_state(tmp_path / "r" / "ckpt-last.pt")
    assert res.step == 6 and st["data_samples"] == 8
    assert st["meta"]["data_changes"] == [{"at_step": 1, "from_samples": 4, "to_samples": 8}]
    # another folder's shards are refused even with allow_incomplete
    other = _tiny8(tmp_path / "other", seed=98)
    with pytest.raises(ValueError, match="other data"):
        train(_cfg("schedule.steps=8", "optim.batch_size=2"), other, tmp_path / "r", progress=False, allow_incomplete=True)


def test_logs_count_cpu_seconds_over_resumes(tiny_shards, tmp_path):
    cfg = _cfg("schedule.steps=4")
    train(cfg, tiny_shards, tmp_path / "r", val=tiny_shards, stop_after=2, progress=False)
    # a log written by an older trainer (no cpu_s column) is rewritten once with the column
    log = tmp_path / "r" / "log.csv"
    rows = list(csv.DictReader(open(log)))
    old = [{k: v for k, v in r.items() if k != "cpu_s"} for r in rows]
    with open(log, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(old[0]))
        w.writeheader()
        w.writerows(old)
    st = load_state(tmp_path / "r" / "ckpt-last.pt")
    assert st["cpu_s"] > 0
    train(cfg, tiny_shards, tmp_path / "r", val=tiny_shards, progress=False)
    rows = list(csv.DictReader(open(log)))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4] and rows[0]["cpu_s"] == ""
    assert float(rows[2]["cpu_s"]) > st["cpu_s"] - 1e-6 and float(rows[3]["cpu_s"]) >= float(rows[2]["cpu_s"])
    val = list(csv.DictReader(open(tmp_path / "r" / "val.csv")))
    assert float(val[-1]["cpu_s"]) >= float(rows[2]["cpu_s"])
    assert load_state(tmp_path / "r" / "ckpt-last.pt")["cpu_s"] >= float(rows[3]["cpu_s"])


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_signal_checkpoints_and_exits_with_128_plus_the_signal(tiny_shards, tmp_path, sig, code):
    """`omnifit train landmarks` stopped by SIGTERM / Ctrl-C finishes its step, checkpoints and exits 143 / 130, as
    every command does (README)."""
    import signal
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "omnifit.cli", "train", "landmarks", "--config", str(ROOT / "configs/model/compact.yaml"),
           "--data", str(tiny_shards), "--out", str(out)]
    for o in [*TINY, "schedule.steps=100000"]:
        cmd += ["--set", o]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (out / "ckpt-last.pt").exists():  # training has begun
            time.sleep(0.2)
        assert (out / "ckpt-last.pt").exists(), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else "no checkpoint"
        proc.send_signal(getattr(signal, sig))
        assert proc.wait(60) == code
    finally:
        if proc.poll() is None:
            proc.kill()
    step = load_state(out / "ckpt-last.pt")["step"]
    assert step >= 2


def test_damaged_shard_is_found_before_step_1(tmp_path):
    """The trainer checks every shard's sha256 before it trains: a flipped byte stops it at once, naming the file, and
    writes nothing."""
    shards = _tiny8(tmp_path / "tiny8")
    (f,) = sorted(shards.glob("shard-*.h5"))
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"tiny8: 1 shard\(s\) fail their checksum before training: shard-00000\.h5"):
        train(_cfg("schedule.steps=4"), shards, tmp_path / "run")
    assert not (tmp_path / "run" / "ckpt-last.pt").exists()


def test_read_error_checkpoints_first():
    """A batch that cannot be read (a shard damaged during the run) checkpoints the last finished step, then stops
    with one line naming the data folder."""
    from omnifit_model.train.loop import _checkpoint_on_read_error

    def loader():
        yield "batch 1"
        raise OSError("Can't read data (file read failed)")

    saved = []
    got = []
    with pytest.raises(ValueError, match=r"data/x: reading a training batch failed \(OSError: Can't read data.*"
                                         r"`omnifit data verify data/x`"):
        for b in _checkpoint_on_read_error(loader(), lambda: saved.append(len(got)), [Path("data/x")]):
            got.append(b)
    assert got == ["batch 1"] and saved == [1]
    with pytest.raises(ValueError, match=r"^data/x and data/y: reading .*`omnifit data verify data/x` and "
                                         r"`omnifit data verify data/y`"):
        list(_checkpoint_on_read_error(loader(), lambda: None, [Path("data/x"), Path("data/y")]))


def test_a_second_folder_joins_a_run(tmp_path):
    """Two folders train as one set; a run on the first resumes on both (a new epoch, recorded) only with
    allow_incomplete, and only with its own folder first."""
    a = _tiny8(tmp_path / "a")
    b = _tiny8(tmp_path / "b", seed=97, num_samples=4, samples_per_shard=4)
    cfg = _cfg("schedule.steps=6", "optim.batch_size=2")
    train(cfg, a, tmp_path / "r", stop_after=2, progress=False)
    with pytest.raises(ValueError, match="allow_incomplete"):
        train(cfg, [a, b], tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="other data"):  # the run's own folder must come first
        train(cfg, [b, a], tmp_path / "r", progress=False, allow_incomplete=True)
    with pytest.raises(ValueError, match="given twice"):
        train(cfg, [a, a], tmp_path / "r", progress=False)
    res = train(cfg, [a, b], tmp_path / "r", progress=False, allow_incomplete=True)
    st = load_state(tmp_path / "r" / "ckpt-last.pt")
    assert res.step == 6 and st["data_samples"] == 12 and st["epoch"] == 1
    assert st["meta"]["data_changes"] == [{"at_step": 2, "from_samples": 8, "to_samples": 12, "folders": [str(a), str(b)]}]
    assert len(st["meta"]["data_config_hash"]) == 2 and len(st["meta"]["data_manifest_sha256"]) == 2
    # the same two folders from the start: one data id, and an exact resume
    train(cfg, [a, b], tmp_path / "r2", stop_after=3, progress=False)
    res2 = train(cfg, [a, b], tmp_path / "r2", progress=False)
    assert res2.step == 6
    assert load_state(tmp_path / "r2" / "ckpt-last.pt")["meta"]["data_id"] == st["meta"]["data_id"]
    # the command line takes --data twice; the exported weights carry both folders' provenance
    from omnifit.cli import main
    from omnifit_model.infer import OmniFitPipeline

    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump(_cfg("schedule.steps=1", "optim.batch_size=2").to_dict()))
    assert main(["train", "landmarks", "--config", str(cfg_file), "--data", str(a), "--data", str(b),
                 "--out", str(tmp_path / "r3")]) == 0
    assert main(["train", "export", str(tmp_path / "r3"), "--out", str(tmp_path / "w.safetensors")]) == 0
    meta = OmniFitPipeline.from_checkpoint(tmp_path / "w.safetensors").meta
    assert len(meta["data_config_hash"]) == 2 and meta["data_id"] == st["meta"]["data_id"]
