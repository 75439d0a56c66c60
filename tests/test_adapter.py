"""The image adapter: bitwise zero-init on compact-v1, shapes, cameras, bad inputs, local DINOv2 weights, training."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from omnifit_model.net.adapter import (
    AdapterConfig,
    AdapterNet,
    load_adapter,
    prepare_views,
    save_adapter,
    weights_checksum,
)
from omnifit_model.net.camera import check_camera, patch_rays, view_vector
from omnifit_model.net.image_encoder import DinoViT, DinoViTConfig, load_dinov2

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "src/omnifit_model/checkpoints/compact-v1.safetensors"


def _cam(res=128, direction=(0.0, 0.0, 1.0), **kw):
    return {"center": [0.0, 0.9, 0.0], "half_extent": 1.0, "direction": list(direction), "up": [0.0, 1.0, 0.0],
            "resolution": [res, res], **kw}


def _img(res=128, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (res, res, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def shipped(open_model):
    from omnifit_model.net.build import load_landmark_net

    base, lset, _ = load_landmark_net(SHIPPED, open_model)
    return base, lset


@pytest.fixture(scope="module")
def cloud():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 512, 3, generator=g) * 1.8 - 0.9
    return x, torch.zeros(2, 3), torch.ones(2)


def test_zero_init_is_bitwise_the_base(shipped, cloud):
    base, _ = shipped
    keys = list(base.state_dict())
    x, c, s = cloud
    with torch.no_grad():
        ref = base(x)
        net = AdapterNet(base, AdapterConfig())
        assert list(base.state_dict()) == keys  # the base's keys do not change
        for k in (1, 3):
            v = prepare_views([[_img(seed=i + j) for j in range(k)] for i in range(2)], [[_cam()] * k] * 2, c, s)
            out = net(x, v)
            assert torch.equal(out.landmarks, ref.landmarks) and torch.equal(out.log_spread, ref.log_spread)
            assert torch.equal(out.votes, ref.votes)
        assert torch.equal(net(x).landmarks, ref.landmarks)  # no views: the base's path
    # the base is frozen; the branches train
    assert not any(p.requires_grad for p in base.parameters())
    assert all(not k.startswith("base.") for k in net.state_dict())
    # once the output projections move, the images change the landmarks
    with torch.no_grad():
        for b in net.branches:
            b.attn.out.weight.normal_(0, 0.05)
        v = prepare_views([[_img()]] * 2, [[_cam()]] * 2, c, s)
        assert not torch.allclose(net(x, v).landmarks, ref.landmarks)
        v2 = prepare_views([[_img(seed=5)]] * 2, [[_cam()]] * 2, c, s)
        assert not torch.allclose(net(x, v2).landmarks, net(x, v).landmarks)


def _perturbed(net: AdapterNet, seed: int = 0) -> AdapterNet:
    """``net`` with every zero-initialised output weight (and bias) drawn at random, as after training."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for b in net.branches:
            b.attn.out.weight.copy_(torch.randn(b.attn.out.weight.shape, generator=g) * 0.05)
            b.attn.out.bias.copy_(torch.randn(b.attn.out.bias.shape, generator=g) * 0.05)
        net.offset.weight.copy_(torch.randn(net.offset.weight.shape, generator=g) * 0.05)
        net.offset.bias.copy_(torch.randn(net.offset.bias.shape, generator=g) * 0.05)
    return net


def test_content_values_read_the_image_only(shipped, cloud):
    """values="content": whatever the weights, a blank view gives the base's landmarks and two images differ;
    values="tokens" (adapter-v1/v2) can move the landmarks with no image content at all."""
    base, _ = shipped
    x, c, s = cloud
    blank = [[np.zeros((128, 128, 3), np.uint8)]] * 2
    with torch.no_grad():
        ref = base(x).landmarks
        net = _perturbed(AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16))))
        vb = prepare_views(blank, [[_cam()]] * 2, c, s)
        assert torch.equal(net(x, vb).landmarks, ref)  # blank content is exactly zero: the base, bitwise
        vi = prepare_views([[_img(seed=3)]] * 2, [[_cam()]] * 2, c, s)
        assert (net(x, vi).landmarks - ref).abs().max() > 1e-3
        legacy = _perturbed(AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16), values="tokens")))
        assert (legacy(x, vb).landmarks - ref).abs().max() > 1e-3


def test_legacy_files_read_as_tokens(shipped, tmp_path):
    """A file written before AdapterConfig.values existed (adapter-v1/v2: no 'values' in its config) loads as
    "tokens"; an unknown mode is a one-line error."""
    from omnifit_model.net.adapter import ADAPTER_FORMAT, base_provenance
    from omnifit_model.net.weights import save_weights

    base, _ = shipped
    net = AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16), values="tokens"))
    cfg = net.config.to_dict()
    del cfg["values"]
    path = save_weights(tmp_path / "legacy.safetensors", net.state_dict(), {"adapter": cfg, **base_provenance(base)},
                        half=True, format=ADAPTER_FORMAT)
    assert load_adapter(path, base)[0].config.values == "tokens"
    assert load_adapter(save_adapter(tmp_path / "new.safetensors", AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16))), {}),
                        base)[0].config.values == "content"
    with pytest.raises(ValueError, match="adapter.values must be one of"):
        AdapterConfig(values="pixels")


def test_shapes_and_view_tokens(shipped, cloud):
    base, _ = shipped
    net = AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16)))
    x, c, s = cloud
    v = prepare_views([[_img(), _img(seed=1)]] * 2, [[_cam(), _cam(direction=(1.0, 0.0, 0.0))]] * 2, c, s)
    keys, content = net.encode_views(v)
    assert keys.shape == content.shape == (2, 2 * 64, base.config.dim)  # 128 px / 16 = 8 x 8 tokens per view
    legacy = AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16), values="tokens"))
    assert legacy.encode_views(v).shape == (2, 2 * 64, base.config.dim)
    out = net(x, v)
    assert out.landmarks.shape == (2, base.config.num_landmarks, 3)
    out.landmarks.sum().backward()
    assert net.branches[0].attn.out.weight.grad is not None and base.query.grad is None


def test_rays_match_the_renderer():
    from omnifit_data.synth.render import project

    cam = check_camera(_cam(res=64, direction=(0.6, 0.0, 0.8), half_extent=1.1))
    c, s = np.array([0.1, 0.8, -0.2]), 0.9
    a = 0.7
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rays = patch_rays(cam, (4, 4), c, s, R)
    world = (rays[:, :3].astype(np.float64) * s + c) @ R  # undo normalisation and rotation
    uv = project(world, {**cam, "center": cam["center"].tolist()})
    ctr = (np.arange(4) + 0.5) * 16
    np.testing.assert_allclose(uv, np.stack(np.meshgrid(ctr, ctr), -1).reshape(-1, 2), atol=1e-4)
    np.testing.assert_allclose(rays[:, 3:], np.tile(R @ -cam["direction"], (16, 1)), atol=1e-6)
    assert view_vector(cam, s, R)[7] == pytest.approx(1.1 / 0.9)
    # pinhole: a point along each ray projects back onto its patch centre
    pin = check_camera({"model": "pinhole", "position": [0.0, 1.0, 3.0], "direction": [0, 0, 1], "up": [0, 1, 0],
                        "focal": [80.0, 80.0], "principal": [32.0, 32.0], "resolution": [64, 64]})
    r = patch_rays(pin, (4, 4), np.zeros(3), 1.0)
    p = r[:, :3] + 2.5 * r[:, 3:] - np.array([0.0, 1.0, 3.0])
    u, w = 32 + 80 * p[:, 0] / -p[:, 2], 32 - 80 * p[:, 1] / -p[:, 2]
    np.testing.assert_allclose(np.stack([u, w], 1), np.stack(np.meshgrid(ctr, ctr), -1).reshape(-1, 2), atol=1e-3)
    assert view_vector(pin, 1.0)[6] == 1.0


@pytest.mark.parametrize("images, cameras, match", [
    ([_img()], [_cam(), _cam()], r"1 image\(s\) but 2 camera\(s\)"),
    ([_img(), _img()], [_cam()], r"2 image\(s\) but 1 camera\(s\)"),
    ([_img()[..., :1].repeat(4, -1)], [_cam()], r"image 0: has shape \[128, 128, 4\] \(4 channel\(s\)\)"),
    ([_img()[..., 0]], [_cam()], r"image 0: has shape \[128, 128\] \(1 channel"),
    ([_img(64)], [_cam()], "image 0: is 64x64 pixels but its camera's resolution is 128x128"),
    ([_img(64)], [_cam(64)], "image 0: is 64x64 pixels; the adapter takes 128x128"),
    ([_img()], [{k: v for k, v in _cam().items() if k != "half_extent"}], r"camera of image 0: field\(s\) \['half_extent'\] missing"),
    ([_img()], [_cam(half_extent=-1.0)], "field 'half_extent' must be a positive number"),
    ([_img()], [_cam(model="fisheye")], "field 'model' must be 'orthographic' or 'pinhole'"),
    ([_img()], [{"model": "pinhole", **_cam()}], r"field\(s\) \['position', 'focal', 'principal'\] missing"),
    ([], [], "no image given"),
])
def test_bad_views_are_one_line_errors(images, cameras, match):
    with pytest.raises(ValueError, match=match) as e:
        prepare_views(images, cameras, np.zeros(3), 1.0, image_size=128)
    assert "\n" not in str(e.value)


def test_too_many_views(shipped, cloud):
    net = AdapterNet(shipped[0], AdapterConfig(max_views=2, cnn_widths=(4, 4, 4, 4)))
    v = prepare_views([[_img()] * 3] * 2, [[_cam()] * 3] * 2, cloud[1], cloud[2])
    with pytest.raises(ValueError, match="3 views, more than the adapter's max_views"):
        net(cloud[0], v)


def test_dinov2_local_weights(shipped, tmp_path, cloud):
    tiny = DinoViTConfig(embed_dim=32, depth=2, heads=2, patch=14, pos_grid=4, input_size=56)
    torch.manual_seed(1)
    vit = DinoViT(tiny)
    sd = vit.state_dict()
    for k in ("cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "blocks.0.norm1.weight",
              "blocks.0.attn.qkv.weight", "blocks.0.attn.proj.bias", "blocks.0.ls1.gamma", "blocks.1.mlp.fc1.weight",
              "blocks.1.mlp.fc2.bias", "blocks.1.ls2.gamma", "norm.weight"):  # DINOv2's own key names
        assert k in sd, k
    torch.save(sd, tmp_path / "tiny_dinov2.pth")
    loaded = load_dinov2(tmp_path / "tiny_dinov2.pth", tiny)
    for k, v in loaded.state_dict().items():
        assert torch.equal(v, sd[k]), k
    img = torch.rand(1, 3, 64, 64)
    assert loaded(img).shape == (1, 16, 32)
    # the adapter on the local ViT: frozen encoder, zero init still bitwise
    cfg = AdapterConfig(encoder="dinov2", dinov2={"embed_dim": 32, "depth": 2, "heads": 2, "patch": 14, "pos_grid": 4,
                                                  "input_size": 56}, image_size=128)
    net = AdapterNet(shipped[0], cfg, encoder_weights=tmp_path / "tiny_dinov2.pth")
    assert not any(p.requires_grad for p in net.encoder.parameters()) and net.proj.weight.requires_grad
    x, c, s = cloud
    v = prepare_views([[_img()]] * 2, [[_cam()]] * 2, c, s)
    with torch.no_grad():
        assert torch.equal(net(x, v).landmarks, shipped[0](x).landmarks)
        assert all(t.shape == (2, 16, shipped[0].config.dim) for t in net.encode_views(v))
    # another architecture's file, or no state dict at all: one-line errors naming the file
    torch.save(DinoViT(DinoViTConfig(embed_dim=48, depth=2, heads=2, patch=14, pos_grid=4, input_size=56)).state_dict(),
               tmp_path / "wide.pth")
    with pytest.raises(ValueError, match=r"wide.pth: not a DINOv2 ViT of the configured architecture \(embed_dim 32.*shape mismatch"):
        load_dinov2(tmp_path / "wide.pth", tiny)
    torch.save({"conv.weight": torch.zeros(3)}, tmp_path / "resnet.pth")
    with pytest.raises(ValueError, match=r"resnet.pth: not a DINOv2 ViT .*missing \['cls_token'.*unexpected \['conv.weight'\]"):
        load_dinov2(tmp_path / "resnet.pth", tiny)
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pth: not a readable weights file"):
        load_dinov2(tmp_path / "junk.pth", tiny)
    with pytest.raises(ValueError, match="unknown architecture 'vitz14'"):
        AdapterConfig(encoder="dinov2", dinov2="vitz14")


def test_save_load_refuses_another_base(shipped, tmp_path, cloud):
    base, _ = shipped
    net = AdapterNet(base, AdapterConfig(cnn_widths=(4, 4, 4, 8)))
    with torch.no_grad():
        net.branches[0].attn.out.weight.normal_(0, 0.05)
    save_adapter(tmp_path / "a.safetensors", net, {"step": 0}, half=False)
    back, meta = load_adapter(tmp_path / "a.safetensors", base)
    assert meta["base_checksum"] == weights_checksum(base.state_dict())
    x, c, s = cloud
    v = prepare_views([[_img()]] * 2, [[_cam()]] * 2, c, s)
    with torch.no_grad():
        assert torch.equal(back(x, v).landmarks, net(x, v).landmarks)
    other = type(base)(base.config, base.template.clone())
    with pytest.raises(ValueError, match="field 'base_checksum' is .* trained on another base model"):
        load_adapter(tmp_path / "a.safetensors", other)
    from omnifit_model.net.weights import read_weights

    with pytest.raises(ValueError, match="metadata field 'format' is 'omnifit-image-adapter/1'"):
        read_weights(tmp_path / "a.safetensors")  # not a landmark network


# ----------------------------------------------------------------------------- training


@pytest.fixture(scope="module")
def tiny_base(tmp_path_factory, open_model):
    """A tiny random landmark network saved like a trained one (the adapter trains on any base)."""
    from omnifit_model.net.build import build_landmark_net, provenance
    from omnifit_model.net.landmark_net import LandmarkNetConfig
    from omnifit_model.net.weights import save_weights

    cfg = LandmarkNetConfig(num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1, decoder_depth=1, tokenizer_hidden=16)
    lset = open_model.landmarks(600)
    torch.manual_seed(0)
    net = build_landmark_net(cfg, open_model, lset)
    path = tmp_path_factory.mktemp("tinybase") / "tiny.safetensors"
    save_weights(path, net.state_dict(), provenance(cfg, lset), half=False)
    return path


TINY_ADAPTER = ["adapter.cnn_widths=[8, 8, 8, 16]", "adapter.image_size=32", "data.num_points=256", "optim.batch_size=2",
                "optim.warmup_steps=1", "schedule.log_every=1", "schedule.checkpoint_every=2", "schedule.val_every=3",
                "data.val_samples=1", "data.val_points=256"]


def test_adapter_training_resumes_bitwise(view_shards, tiny_base, tmp_path):
    from omnifit_model.train.adapter_task import load_adapter_config
    from omnifit_model.train.checkpoint import load_state
    from omnifit_model.train.loop import train

    cfg = load_adapter_config(ROOT / "configs/model/adapter.yaml", [*TINY_ADAPTER, f"base={tiny_base}", "schedule.steps=3"])
    full = train(cfg, view_shards, tmp_path / "full", val=view_shards, progress=False)
    part = train(cfg, view_shards, tmp_path / "part", stop_after=1, progress=False)
    assert part.stopped and part.step == 1
    res = train(cfg, view_shards, tmp_path / "part", val=view_shards, progress=False)
    assert res.step == 3 and full.step == 3
    a, b = load_state(tmp_path / "full/ckpt-last.pt"), load_state(tmp_path / "part/ckpt-last.pt")
    assert a["format"] == "omnifit-image-adapter/1" and not any(k.startswith("base.") for k in a["model"])
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    moved = a["model"]["branches.0.attn.out.weight"]
    assert moved.abs().sum() > 0  # the zero-initialised projection trained
    rows = list(csv.DictReader(open(tmp_path / "part/val.csv")))
    assert [int(r["step"]) for r in rows] == [3] and float(rows[0]["views_all"]) > 0 and float(rows[0]["base_all"]) > 0
    # the exported weights load on their base only
    from omnifit_data.body import load_body_model
    from omnifit_model.net.build import load_landmark_net

    base, _, _ = load_landmark_net(tiny_base, load_body_model("open"))
    net, meta = load_adapter(tmp_path / "full/final.safetensors", base)
    assert meta["step"] == 3 and meta["base_file"]["path"] == str(tiny_base)
    assert "offset.weight" in net.state_dict() and net.state_dict()["offset.weight"].abs().sum() > 0


def test_adapter_config_errors(tiny_base):
    from omnifit_model.train.adapter_task import load_adapter_config

    with pytest.raises(ValueError, match=r"views: need 1 <= min_views <= max_views <= adapter.max_views \(8\)"):
        load_adapter_config(ROOT / "configs/model/adapter.yaml", ["views.max_views=9"])
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['colour'\]"):
        load_adapter_config(ROOT / "configs/model/adapter.yaml", ["adapter.colour=1"])
    with pytest.raises(ValueError, match="adapter.encoder must be 'cnn' or 'dinov2'"):
        load_adapter_config(ROOT / "configs/model/adapter.yaml", ["adapter.encoder=resnet"])
