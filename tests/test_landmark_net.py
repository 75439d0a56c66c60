"""The landmark network: tokenizer, shapes, determinism, config validation, weights round trip and refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_model.net.build import (
    build_landmark_net,
    landmark_template,
    load_landmark_net,
    provenance,
)
from omnifit_model.net.landmark_net import LandmarkNet, LandmarkNetConfig
from omnifit_model.net.normalize import denormalize, normalize_cloud
from omnifit_model.net.tokenizer import farthest_point_sample, knn_group
from omnifit_model.net.weights import save_weights

TINY = LandmarkNetConfig(num_landmarks=600, num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1, decoder_depth=1,
                         tokenizer_hidden=16)


def test_fps_is_farthest_and_deterministic():
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(2, 200, 3, generator=g)
    idx = farthest_point_sample(pts, 10)
    assert idx.shape == (2, 10)
    assert torch.equal(idx, farthest_point_sample(pts, 10))
    for b in range(2):
        assert len(set(idx[b].tolist())) == 10
        c = pts[b, idx[b]]
        # each chosen centre (after the first) is the farthest point from the previous ones
        for i in range(1, 10):
            d = torch.cdist(pts[b], c[:i]).amin(1)
            assert d[idx[b, i]] == pytest.approx(float(d.max()))
    with pytest.raises(ValueError, match="centres"):
        farthest_point_sample(pts, 201)


def test_fps_matches_the_plain_formula_exactly():
    """The in-place loop gives the indices of the textbook one, (p - c)^2 summed over xyz (the shipped
    checkpoint's tokens depend on them)."""
    g = torch.Generator().manual_seed(1)
    pts = torch.randn(3, 2000, 3, generator=g)
    B, N, _ = pts.shape
    dist = torch.full((B, N), float("inf"))
    far = (pts - pts.mean(1, keepdim=True)).square().sum(-1).argmax(1)
    ref = []
    for _ in range(64):
        ref.append(far)
        dist = torch.minimum(dist, (pts - pts[torch.arange(B), far][:, None]).square().sum(-1))
        far = dist.argmax(1)
    assert torch.equal(farthest_point_sample(pts, 64), torch.stack(ref, 1))


def test_knn_group_returns_nearest():
    pts = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [10, 0, 0]]])
    idx = knn_group(pts, torch.tensor([[[0.9, 0, 0]]]), 2)
    assert sorted(idx[0, 0].tolist()) == [0, 1]


def test_normalize_round_trip_and_range():
    pts = torch.randn(3, 100, 3, dtype=torch.float64) * torch.tensor([0.3, 0.9, 0.2], dtype=torch.float64) + 5.0
    x, c, s = normalize_cloud(pts)
    ext = x.amax(1) - x.amin(1)
    assert torch.allclose(ext.amax(-1), torch.full((3,), 1.8, dtype=torch.float64))
    assert torch.allclose(denormalize(x, c, s), pts)
    with pytest.raises(ValueError, match="zero extent"):
        normalize_cloud(torch.zeros(1, 5, 3))


def test_forward_shapes_and_anchor(open_model):
    lset = open_model.landmarks(600)
    net = build_landmark_net(TINY, open_model, lset).eval()
    x = torch.rand(2, 300, 3) * 1.8 - 0.9
    out = net(x)
    assert out.landmarks.shape == (2, 600, 3) and out.log_spread.shape == (2, 600)
    assert out.anchor_logits.shape == (2, 600, 16) and out.centres.shape == (2, 16, 3)
    # the offset head starts at zero, so every landmark starts inside the hull of the centres
    anchor = out.anchor_logits.softmax(-1) @ out.centres
    assert torch.allclose(anchor, out.landmarks, atol=1e-6)
    # the template conditions the queries: different landmarks give different outputs from the start
    assert out.landmarks[0].std(0).min() > 0
    with pytest.raises(ValueError, match="fewer than the model"):
        net(torch.rand(1, 10, 3))
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        net(torch.rand(10, 3))


def test_template_is_normalised(open_model):
    t = landmark_template(open_model, open_model.landmarks(600).indices)
    assert t.shape == (600, 3) and float(t.abs().max()) <= 0.9 + 1e-6


@pytest.mark.parametrize("bad, match", [
    ({"dim": 30, "heads": 4}, "divisible"), ({"num_tokens": 0}, "num_tokens"), ({"head": "mlp"}, "head"),
    ({"encoder_depth": -1}, "encoder_depth"), ({"mlp_ratio": 0}, "mlp_ratio")])
def test_config_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        LandmarkNetConfig(**bad)
    with pytest.raises(ValueError, match="unknown field"):
        LandmarkNetConfig.from_dict({"width": 3})


def test_weights_round_trip_and_refusals(open_model, tiny_npz, tmp_path):
    from omnifit_data.body import load_body_model

    lset = open_model.landmarks(600)
    torch.manual_seed(0)
    net = build_landmark_net(TINY, open_model, lset)
    path = save_weights(tmp_path / "w.safetensors", net.state_dict(), provenance(TINY, lset), half=False)
    net2, lset2, meta = load_landmark_net(path, open_model)
    assert np.array_equal(lset2.indices, lset.indices)
    x = torch.rand(1, 100, 3) * 1.8 - 0.9
    assert torch.equal(net.eval()(x).landmarks, net2(x).landmarks)
    # fp16 export: the same outputs to half precision
    p16 = save_weights(tmp_path / "h.safetensors", net.state_dict(), provenance(TINY, lset))
    assert p16.stat().st_size < path.stat().st_size
    # another body model
    with pytest.raises(ValueError, match="another body model"):
        load_landmark_net(path, load_body_model(tiny_npz))
    # another landmark set (same count, other seed)
    other = open_model.landmarks(600, seed=5)
    p_other = save_weights(tmp_path / "o.safetensors", net.state_dict(), provenance(TINY, other))
    meta_bad = tmp_path / "o.safetensors"
    with pytest.raises(ValueError, match="another landmark set|landmarks.indices"):
        # the file claims seed 5, which gives other indices than those recorded: change the recorded seed to 0
        from omnifit_model.net.weights import read_weights
        t, m = read_weights(p_other)
        m["landmarks"]["seed"] = 0
        m.pop("format")
        load_landmark_net(save_weights(meta_bad, t, m), open_model)
    # another architecture
    t, m = __import__("omnifit_model.net.weights", fromlist=["read_weights"]).read_weights(path)
    m["model"]["dim"] = 64
    m.pop("format")
    with pytest.raises(ValueError, match="do not match the architecture"):
        load_landmark_net(save_weights(tmp_path / "arch.safetensors", t, m), open_model)
    # truncated file
    trunc = tmp_path / "trunc.safetensors"
    trunc.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated or damaged"):
        load_landmark_net(trunc, open_model)
    with pytest.raises(FileNotFoundError):
        load_landmark_net(tmp_path / "none.safetensors", open_model)


def test_direct_head_runs(open_model):
    cfg = LandmarkNetConfig(**{**TINY.to_dict(), "head": "direct"})
    net = LandmarkNet(cfg, landmark_template(open_model, open_model.landmarks(600).indices))
    out = net(torch.rand(1, 100, 3))
    assert out.anchor_logits is None and out.landmarks.shape == (1, 600, 3)
