"""Images through ``OmniFitPipeline(..., images=, cameras=)`` and ``omnifit fit scan --image/--camera``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from omnifit.cli import main
from omnifit_model.net.adapter import AdapterConfig, AdapterNet, save_adapter

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "src/omnifit_model/checkpoints/compact-v1.safetensors"


def _cam(res=128):
    return {"center": [0.0, 0.9, 0.0], "half_extent": 1.0, "direction": [0.0, 0.0, 1.0], "up": [0.0, 1.0, 0.0],
            "resolution": [res, res]}


@pytest.fixture(scope="module")
def pipe(open_model):
    from omnifit_model.infer import OmniFitPipeline
    from omnifit_model.net.build import load_landmark_net

    base, lset, meta = load_landmark_net(SHIPPED, open_model)
    ad = AdapterNet(base, AdapterConfig(cnn_widths=(8, 8, 16, 16)))
    return OmniFitPipeline(base, lset, open_model, meta, num_points=2000, adapter=ad)


@pytest.fixture(scope="module")
def body_cloud(open_model):
    v = open_model.v_template.detach().numpy().astype(np.float64)
    return v[np.random.default_rng(0).choice(len(v), 3000, replace=False)] + np.array([0.0, 1.0, 0.0])


def test_zero_adapter_changes_nothing_then_images_count(pipe, body_cloud):
    img = np.random.default_rng(1).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    lm0, _ = pipe.predict_landmarks(body_cloud)
    with torch.no_grad():
        lm1, _ = pipe._predict(torch.as_tensor(body_cloud[None], dtype=torch.float32)[:, :2000], None, [img], [_cam()])
        lm0b, _ = pipe._predict(torch.as_tensor(body_cloud[None], dtype=torch.float32)[:, :2000])
    assert torch.equal(lm1, lm0b) and lm0.shape == lm1.shape
    with torch.no_grad():
        for b in pipe.adapter.branches:
            b.attn.out.weight.normal_(0, 0.05)
    try:
        res = pipe(body_cloud, images=[img, img[::-1].copy()], cameras=[_cam(), {**_cam(), "direction": [1.0, 0.0, 0.0]}],
                   up=[0.0, 1.0, 0.0], scale=1.0)
        base = pipe(body_cloud)
        assert res.vertices.shape == base.vertices.shape
        assert not torch.allclose(res.landmarks, base.landmarks)
    finally:
        with torch.no_grad():
            for b in pipe.adapter.branches:
                b.attn.out.weight.zero_()


def test_pipeline_view_errors(pipe, body_cloud, open_model):
    from omnifit_model.infer import OmniFitPipeline

    img = np.zeros((128, 128, 3), np.uint8)
    with pytest.raises(ValueError, match="1 image\\(s\\) but 2 camera\\(s\\)"):
        pipe(body_cloud, images=[img], cameras=[_cam(), _cam()])
    with pytest.raises(ValueError, match="give images and cameras together"):
        pipe(body_cloud, images=[img])
    with pytest.raises(ValueError, match="image 0: has shape \\[128, 128, 4\\]"):
        pipe(body_cloud, images=[np.zeros((128, 128, 4), np.uint8)], cameras=[_cam()])
    plain = OmniFitPipeline(pipe.net, pipe.landmarks, open_model, num_points=2000)
    with pytest.raises(ValueError, match="images need an image adapter"):
        plain(body_cloud, images=[img], cameras=[_cam()])


def test_fit_scan_image_options(pipe, body_cloud, tmp_path, capsys):
    from PIL import Image

    np.save(tmp_path / "scan.npy", body_cloud.astype(np.float32))
    Image.fromarray(np.full((128, 128, 3), 90, np.uint8)).save(tmp_path / "front.png")
    Image.fromarray(np.full((128, 128), 90, np.uint8)).save(tmp_path / "grey.png")
    (tmp_path / "cam.json").write_text(json.dumps(_cam()))
    bad = {k: v for k, v in _cam().items() if k != "direction"}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    save_adapter(tmp_path / "ad.safetensors", pipe.adapter, {"name": "test"})
    common = [str(tmp_path / "scan.npy"), "--checkpoint", str(SHIPPED), "--adapter", str(tmp_path / "ad.safetensors"),
              "--points", "2000"]

    def err(*extra):
        assert main(["fit", "scan", *common, "--out", str(tmp_path / "o"), *extra]) == 2
        e = capsys.readouterr().err.strip().splitlines()
        assert len(e) == 1 and e[0].startswith("omnifit: error: "), e
        return e[0]

    assert "1 --image but 2 --camera" in err("--image", str(tmp_path / "front.png"), "--camera", str(tmp_path / "cam.json"),
                                              "--camera", str(tmp_path / "cam.json"))
    assert "grey.png: has 1 channel(s)" in err("--image", str(tmp_path / "grey.png"))
    assert "bad.json: field(s) ['direction'] missing" in err("--image", str(tmp_path / "front.png"),
                                                             "--camera", str(tmp_path / "bad.json"))
    assert "--image needs --method omnifit" in err("--image", str(tmp_path / "front.png"), "--method", "icp")
    assert "--camera given 1 time(s) without --image" in err("--camera", str(tmp_path / "cam.json"))
    assert "2 --image without --camera" in err("--image", str(tmp_path / "front.png"), "--image", str(tmp_path / "front.png"))
    # one front image without its camera: the renderer's front camera framing the scan (the camera-file path: above)
    rc = main(["fit", "scan", *common, "--out", str(tmp_path / "ok"), "--image", str(tmp_path / "front.png")])
    assert rc in (0, 3)
    summary = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert summary["method"] == "omnifit" and summary["images"]["files"] == [str(tmp_path / "front.png")]
    assert summary["images"]["cameras"] == ["default front camera"]


@pytest.mark.slow
def test_views_of_a_pinned_split(synth_cape_mini):
    from omnifit_data.synth.render import project
    from omnifit_eval.datasets import load_split
    from omnifit_eval.datasets.views import load_views, prepare_views

    out = prepare_views("synth-cape-v1-mini", root=synth_cape_mini, count=1, progress=False)
    images, masks, cams = load_views(out, 0)
    assert images.shape == (4, 128, 128, 3) and masks.shape == (4, 128, 128) and len(cams) == 4
    meta = json.loads((out / "views.json").read_text())
    split = load_split("synth-cape-v1-mini", root=synth_cape_mini)
    assert meta["family_sha256"] == split.sha256
    v = split[0].vertices  # the scored body lies on every view's mask
    for k in range(4):
        uv = np.floor(project(v, cams[k])).astype(int)
        assert masks[k][uv[:, 1], uv[:, 0]].mean() > 0.8


def test_shipped_adapter_loads_with_its_own_base(open_model):
    """``adapter="default"`` with ``checkpoint="default"`` loads the adapter's base network, whichever the default is;
    a landmark network other than its base is refused, naming the field."""
    from omnifit_model.infer import (
        ADAPTER_BASES,
        ADAPTER_CHECKPOINTS,
        CHECKPOINTS,
        OmniFitPipeline,
        base_checkpoint,
    )

    name = ADAPTER_CHECKPOINTS["default"]
    assert base_checkpoint("default", "default") == ADAPTER_BASES[name]
    assert base_checkpoint("default", None) == "default" and base_checkpoint("x.safetensors", "default") == "x.safetensors"
    pipe = OmniFitPipeline.from_checkpoint("default", open_model, adapter="default")
    assert pipe.adapter is not None and pipe.meta["adapter"]["step"] > 0
    others = sorted(set(CHECKPOINTS.values()) - {ADAPTER_BASES[name]})
    for other in others:
        with pytest.raises(ValueError, match="base_checksum"):
            OmniFitPipeline.from_checkpoint(other, open_model, adapter="default")


def test_shipped_adapter_reads_the_pixels(open_model):
    """The default adapter (adapter-v3, content values): a black image gives the base's landmarks, the sample's
    own render moves them, and two different renders move them differently."""
    from omnifit_model.infer import OmniFitPipeline

    pipe = OmniFitPipeline.from_checkpoint("default", open_model, adapter="default", num_points=2000)
    assert pipe.adapter.config.values == "content"
    g = np.random.default_rng(0)
    v = open_model.v_template.detach().numpy().astype(np.float64)
    cloud = v[g.choice(len(v), 3000, replace=False)] + np.array([0.0, 1.0, 0.0])
    a = g.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    x = torch.as_tensor(cloud[None], dtype=torch.float32)[:, :2000]
    with torch.no_grad():
        base, _ = pipe._predict(x)
        blank, _ = pipe._predict(x, None, [np.zeros_like(a)], [_cam()])
        lm_a, _ = pipe._predict(x, None, [a], [_cam()])
        lm_b, _ = pipe._predict(x, None, [a[::-1].copy()], [_cam()])
    assert torch.equal(blank, base)
    assert (lm_a - base).norm(dim=-1).max() > 1e-4 and (lm_a - lm_b).norm(dim=-1).max() > 1e-4


@pytest.mark.parametrize("model", ["orthographic", "pinhole"])
def test_cropped_camera_keeps_the_rays(model):
    """The camera of a centred square crop (and its resize) sees along the same rays as the original at the same pixels."""
    from omnifit_model.net.camera import check_camera, cropped_camera, patch_rays

    H, W = 12, 16
    base = {"direction": [0.2, 0.1, 1.0], "up": [0.0, 1.0, 0.1], "resolution": [H, W]}
    if model == "orthographic":
        cam = check_camera({**base, "center": [0.1, 1.0, 0.3], "half_extent": 1.1})
    else:
        cam = check_camera({**base, "model": "pinhole", "position": [0.0, 1.0, 3.0], "focal": [20.0, 22.0], "principal": [7.5, 6.2]})
    old = patch_rays(cam, (H, W), np.zeros(3), 1.0).reshape(H, W, 6)[:, 2:14]  # the pixels of the centred 12x12 crop
    for size in (12, 24):  # the crop alone, and the crop resized 2x (patches of 2x2 new pixels = the old pixels)
        new = patch_rays(check_camera(cropped_camera(cam, 0, 2, 12, size)), (12, 12), np.zeros(3), 1.0).reshape(12, 12, 6)
        np.testing.assert_allclose(new, old, atol=1e-5)


def test_fit_scan_resizes_an_image_of_another_size(pipe, body_cloud, tmp_path, capsys):
    """`fit scan --image` of a 256x200 front image (not the adapter's 128x128): cropped, resized, recorded."""
    from PIL import Image

    np.save(tmp_path / "scan.npy", body_cloud.astype(np.float32))
    Image.fromarray(np.full((200, 256, 3), 90, np.uint8)).save(tmp_path / "front.png")
    save_adapter(tmp_path / "ad.safetensors", pipe.adapter, {"name": "test"})
    rc = main(["fit", "scan", str(tmp_path / "scan.npy"), "--checkpoint", str(SHIPPED), "--adapter", str(tmp_path / "ad.safetensors"),
               "--points", "2000", "--image", str(tmp_path / "front.png"), "--out", str(tmp_path / "o")])
    assert rc in (0, 3), capsys.readouterr().err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["images_resized"] == [f"image 0: 256x200 pixels cropped to the centred 200x200 and resized to "
                                         f"{pipe.adapter.config.image_size}x{pipe.adapter.config.image_size} (the adapter's size; the camera follows)"]
