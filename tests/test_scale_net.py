"""The scale predictor: network shapes and gradients, the shared encoder (compact-v1 unchanged), weights
round trip and refusals, the scale trainer (3 steps, bitwise resume, CLI), overfitting (slow)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from omnifit_model.net.normalize import normalize_cloud
from omnifit_model.net.scale_build import load_scale_net, scale_provenance
from omnifit_model.net.scale_net import ScaleNet, ScaleNetConfig
from omnifit_model.net.weights import SCALE_FORMAT, save_weights
from omnifit_model.train.checkpoint import load_state
from omnifit_model.train.config import load_scale_config
from omnifit_model.train.loop import train

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"
TINY_NET = ScaleNetConfig(num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1, mlp_ratio=2.0, tokenizer_hidden=16)
TINY = ["model.num_tokens=16", "model.group_size=8", "model.dim=32", "model.heads=2", "model.encoder_depth=1",
        "model.tokenizer_hidden=16", "data.num_points=[96, 128]", "optim.batch_size=4", "optim.warmup_steps=2",
        "schedule.log_every=1", "schedule.checkpoint_every=2", "schedule.val_every=2", "data.val_samples=4",
        "data.val_points=128"]


@pytest.fixture(scope="module")
def tiny_shards(tmp_path_factory):
    """8 real samples (4ddress_like: varied sizes; small clouds, no render), one shard (the slow overfit test;
    the fast ones train on the light ``fake_shards``: ellipsoids of random size)."""
    from omnifit_data.generation import generate, resolve_config

    out = tmp_path_factory.mktemp("scaleshards") / "tiny8"
    cfg = resolve_config({"name": "tiny8s", "num_samples": 8, "samples_per_shard": 8, "seed": 7, "body_model": "open",
                          "generator": "omnifit_data.synth.sample:make_sample",
                          "synth": {"preset": "4ddress_like", "num_points": 1024, "num_partial": 512, "image_size": 16,
                                    "render": False, "num_landmarks": 600}})
    generate(cfg, out, workers=0, progress=False)
    return out


def test_forward_shapes_and_gradients():
    torch.manual_seed(0)
    net = ScaleNet(TINY_NET)
    x = torch.rand(3, 200, 3) * 1.8 - 0.9
    out = net(x)
    assert out.log_scale.shape == (3,) and bool((out.scale > 0).all())
    # starts at init_scale (zero-mean head output is not guaranteed, but the bias is log(init_scale))
    assert float(net.head[-1].bias.detach()) == pytest.approx(np.log(TINY_NET.init_scale))
    out.log_scale.sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert float(net.scale_token.grad.abs().sum()) > 0
    # the prediction depends on the cloud
    assert not torch.allclose(net(x[:1]).log_scale, net(x[1:2]).log_scale)
    with pytest.raises(ValueError, match="fewer than the model's"):
        net(torch.rand(1, 10, 3))


def test_config_validation():
    for bad, match in [({"dim": 30, "heads": 4}, "divisible"), ({"init_scale": 0.0}, "init_scale"),
                       ({"num_tokens": 0}, "num_tokens"), ({"mlp_ratio": float("nan")}, "mlp_ratio")]:
        with pytest.raises(ValueError, match=match):
            ScaleNetConfig(**bad)
    with pytest.raises(ValueError, match="unknown field"):
        ScaleNetConfig.from_dict({"depth": 3})


def test_compact_v1_is_unchanged_by_the_shared_encoder(open_model):
    """The landmark network's encoder moved into PointEncoderNet: same keys, same outputs as before (golden)."""
    from omnifit_model.net.build import load_landmark_net

    net, _, _ = load_landmark_net(ROOT / "src/omnifit_model/checkpoints/compact-v1.safetensors", open_model)
    from omnifit_model.net.weights import read_weights

    keys = list(net.state_dict())
    assert sorted(keys) == sorted(read_weights(ROOT / "src/omnifit_model/checkpoints/compact-v1.safetensors")[0])
    assert "tokenizer.first.0.weight" in keys and "encoder.0.attn.q.weight" in keys and "enc_norm.weight" in keys
    g = torch.Generator().manual_seed(0)
    v = open_model(open_model.zero_params(1)).vertices[0]
    x, _, _ = normalize_cloud(v[torch.randperm(v.shape[0], generator=g)[:3000]][None])
    gold = np.load(FIXTURES / "compact_v1_golden.npz")
    with torch.no_grad():
        out = net(x)
    np.testing.assert_allclose(out.landmarks[0].numpy(), gold["landmarks"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.log_spread[0].numpy(), gold["log_spread"], rtol=0, atol=1e-6)


def test_weights_round_trip_and_refusals(tmp_path, open_model):
    torch.manual_seed(1)
    net = ScaleNet(TINY_NET).eval()
    path = save_weights(tmp_path / "s.safetensors", net.state_dict(), scale_provenance(TINY_NET, input_points=512),
                        half=False, format=SCALE_FORMAT)
    back, meta = load_scale_net(path)
    x = torch.rand(2, 100, 3) * 1.8 - 0.9
    assert torch.equal(back(x).log_scale, net(x).log_scale) and meta["input_points"] == 512
    # a landmark checkpoint is not a scale predictor, and vice versa
    with pytest.raises(ValueError, match="format"):
        load_scale_net(ROOT / "src/omnifit_model/checkpoints/compact-v1.safetensors")
    from omnifit_model.net.build import load_landmark_net

    with pytest.raises(ValueError, match="format"):
        load_landmark_net(path, open_model)
    # weights of another architecture than the metadata says
    other = ScaleNet(ScaleNetConfig(**{**TINY_NET.to_dict(), "dim": 48, "heads": 2}))
    bad = save_weights(tmp_path / "bad.safetensors", other.state_dict(), scale_provenance(TINY_NET), format=SCALE_FORMAT)
    with pytest.raises(ValueError, match="do not match the architecture"):
        load_scale_net(bad)


def test_scale_config_errors_name_the_field():
    assert load_scale_config(ROOT / "configs/model/scale.yaml").model.num_tokens <= 64
    for override, match in [("augment.metric_scale=[1.2, 0.8]", "augment.metric_scale"), ("loss.huber_delta=-1", "huber_delta"),
                            ("model.landmarks=3", "unknown field"), ("data.num_points=8", "fewer than model.num_tokens")]:
        with pytest.raises(ValueError, match=match):
            load_scale_config(ROOT / "configs/model/scale.yaml", [override])


def _cfg(*extra: str):
    return load_scale_config(ROOT / "configs/model/scale.yaml", [*TINY, *extra])


def test_trainer_runs_and_resumes_bitwise(fake_shards, tmp_path):
    cfg = _cfg("schedule.steps=3")
    full = train(cfg, fake_shards, tmp_path / "full", val=fake_shards, progress=False)
    assert full.step == 3 and set(full.val_cm) == {"median_pct", "mean_pct", "p95_pct"}
    part = train(cfg, fake_shards, tmp_path / "part", val=fake_shards, stop_after=1, progress=False)
    assert part.stopped and part.step == 1
    train(cfg, fake_shards, tmp_path / "part", val=fake_shards, progress=False)
    a, b = load_state(tmp_path / "full" / "ckpt-last.pt"), load_state(tmp_path / "part" / "ckpt-last.pt")
    assert a["format"] == SCALE_FORMAT and a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    rows = list(csv.DictReader(open(tmp_path / "part" / "log.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and all(float(r["log_l1"]) > 0 for r in rows)
    val = list(csv.DictReader(open(tmp_path / "part" / "val.csv")))
    assert [int(r["step"]) for r in val] == [2, 3] and all(float(r["p95_pct"]) >= float(r["median_pct"]) for r in val)
    net, meta = load_scale_net(tmp_path / "full" / "final.safetensors")
    assert meta["task"] == "scale" and meta["input_points"] == 128 and net.config == cfg.model
    assert (tmp_path / "full" / "best.safetensors").is_file()
    # a run folder of another task (here: a landmark run's state) is not resumed
    from omnifit_model.net.weights import FORMAT
    from omnifit_model.train.checkpoint import save_state

    (tmp_path / "other").mkdir()
    save_state(tmp_path / "other" / "ckpt-last.pt", {**a, "format": FORMAT})
    with pytest.raises(ValueError, match="another task"):
        train(cfg, fake_shards, tmp_path / "other", progress=False)


def test_augment_scales_the_targets(fake_shards):
    from omnifit_data.shards.reader import ShardDataset, collate
    from omnifit_model.train.tasks import ScaleTask

    batch = collate([ShardDataset(fake_shards, fields=("points",), num_points=128, seed=0)[i] for i in range(4)])
    _, y0 = ScaleTask(_cfg()).batch(batch, torch.device("cpu"))
    torch.manual_seed(0)
    x, y1 = ScaleTask(_cfg("augment.metric_scale=[0.8, 1.2]")).batch(batch, torch.device("cpu"))
    _, s = normalize_cloud(batch["points"].float())[1:]
    assert torch.allclose(y0, s.log())
    d = (y1 - y0).exp()
    assert bool(((d >= 0.8) & (d <= 1.2)).all()) and not torch.allclose(d, torch.ones(4))
    # the draw is the batch's own (resumable), not the global RNG's: the same batch draws the same factors
    torch.manual_seed(123)
    assert torch.equal(ScaleTask(_cfg("augment.metric_scale=[0.8, 1.2]")).batch(batch, torch.device("cpu"))[1], y1)


def test_cli_train_scale_and_export(fake_shards, tmp_path, capsys):
    from omnifit.cli import main

    args = ["train", "scale", "--config", str(ROOT / "configs/model/scale.yaml"), "--data", str(fake_shards), "--val",
            str(fake_shards), "--out", str(tmp_path / "run"), *sum((["--set", o] for o in [*TINY, "schedule.steps=2"]), [])]
    assert main(args) == 0
    assert main(["train", "curve", str(tmp_path / "run"), "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 1000
    assert main(["train", "export", str(tmp_path / "run"), "--out", str(tmp_path / "s.safetensors")]) == 0
    net, meta = load_scale_net(tmp_path / "s.safetensors")
    assert meta["step"] == 2 and net.config.dim == 32
    assert main(["train", "scale", "--data", str(fake_shards), "--out", str(tmp_path / "r2"), "--set", "augment.metric_scale=0"]) == 2
    assert "augment.metric_scale" in capsys.readouterr().err


@pytest.mark.slow
def test_overfits_eight_samples(tiny_shards, tmp_path):
    """On 8 samples (no rotation; full and partial clouds at the manifest's ratio, as validation reads them) the
    predictor learns each cloud's size to within 2 % on average."""
    # 1,000 steps: 600 reached 2.6 % on an AMD EPYC (AVX2), under 2 % on an Intel Xeon (other last bits, another path)
    cfg = _cfg("schedule.steps=1000", "optim.lr=2e-3", "optim.warmup_steps=10", "data.rotate=null",
               "schedule.val_every=1000", "schedule.checkpoint_every=1000", "schedule.log_every=50", "data.val_samples=8",
               "data.num_points=384", "data.val_points=384", "optim.weight_decay=0", "loss.huber_delta=0")
    res = train(cfg, tiny_shards, tmp_path / "o", val=tiny_shards, progress=False)
    first = float(next(csv.DictReader(open(tmp_path / "o" / "log.csv")))["log_l1"])
    assert res.val_cm["mean_pct"] < 2.0 and res.val_cm["mean_pct"] < 0.3 * first * 100, (res.val_cm, first)
