"""Scale handling: the global-scale fit, OmniFitPipeline(scale=...), `omnifit fit scan --scale`, bad inputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from omnifit_model.infer import OmniFitPipeline, parse_scale, predict_scale_factor
from omnifit_model.net.build import build_landmark_net, provenance
from omnifit_model.net.landmark_net import LandmarkNetConfig
from omnifit_model.net.scale_build import scale_provenance
from omnifit_model.net.scale_net import ScaleNet, ScaleNetConfig
from omnifit_model.net.weights import SCALE_FORMAT, save_weights

TINY_LM = LandmarkNetConfig(num_landmarks=600, num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1, decoder_depth=1,
                            tokenizer_hidden=16)
TINY_SCALE = ScaleNetConfig(num_tokens=16, group_size=8, dim=32, heads=2, encoder_depth=1, mlp_ratio=2.0, tokenizer_hidden=16)


@pytest.fixture(scope="module")
def ckpts(open_model, tmp_path_factory):
    """(landmark checkpoint, scale checkpoint) of tiny random networks."""
    d = tmp_path_factory.mktemp("scaleck")
    torch.manual_seed(0)
    lset = open_model.landmarks(600)
    lm = save_weights(d / "lm.safetensors", build_landmark_net(TINY_LM, open_model, lset).state_dict(), provenance(TINY_LM, lset),
                      half=False)
    sc = save_weights(d / "scale.safetensors", ScaleNet(TINY_SCALE).state_dict(), scale_provenance(TINY_SCALE, input_points=300),
                      half=False, format=SCALE_FORMAT)
    return lm, sc


def _body(open_model, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = open_model.zero_params(1)
    p.body_pose = 0.2 * torch.randn(p.body_pose.shape, generator=g, dtype=p.body_pose.dtype)
    p.betas = 0.7 * torch.randn(p.betas.shape, generator=g, dtype=p.betas.dtype)
    with torch.no_grad():
        return open_model(p).vertices[0].double()


# ----------------------------------------------------------------------------- global-scale fit


def test_global_scale_fit_recovers_a_scaled_body(open_model):
    from omnifit_model.fitting import fit_to_landmarks

    v = _body(open_model, 1)
    ids = torch.as_tensor(open_model.landmarks(600).indices)
    k = torch.tensor([1.1], dtype=torch.float64)
    res = fit_to_landmarks(open_model, v[ids][None] * k[:, None, None], ids, solve_scale=True)
    assert abs(float(res.scale[0]) / 1.1 - 1) < 0.005, res.scale
    v2v_cm = float((res.vertices[0].double() - v).norm(dim=-1).mean()) * 100
    assert v2v_cm < 0.3, v2v_cm
    plain = fit_to_landmarks(open_model, v[ids][None] * k[:1, None, None], ids)
    assert plain.scale is None
    assert float((plain.vertices[0].double() - v).norm(dim=-1).mean()) * 100 > 5 * v2v_cm


def test_global_scale_grid_moves_to_a_far_minimum(open_model, monkeypatch):
    """A start 30 % off (as for a crouching body, whose spread is small for its size) and a grid of +-4 %:
    the grid is re-centred on its best edge point until it holds the minimum."""
    from omnifit_model.fitting import global_scale

    true_start = global_scale.spread_scale
    monkeypatch.setattr(global_scale, "spread_scale", lambda *a: true_start(*a) * 1.3)
    v = _body(open_model, 2)
    ids = torch.as_tensor(open_model.landmarks(600).indices)
    opt = global_scale.GlobalScaleOptions(coarse_step=0.04, coarse_points=3, fine_step=0.01, fine_points=3, max_shifts=12)
    res = global_scale.fit_with_global_scale(open_model, v[ids][None] * 0.75, ids, options=opt)
    assert abs(float(res.scale[0]) / 0.75 - 1) < 0.005, res.scale
    no_shift = global_scale.fit_with_global_scale(open_model, v[ids][None] * 0.75, ids,
                                                  options=dataclasses.replace(opt, max_shifts=0))
    assert abs(float(no_shift.scale[0]) / 0.75 - 1) > 0.1  # the test needs the moves


def test_parabola_vertex_and_options():
    from omnifit_model.fitting.global_scale import GlobalScaleOptions, parabola_vertex

    u = np.array([[-0.2, -0.1, 0.0, 0.1, 0.2], [-0.2, -0.1, 0.0, 0.1, 0.2]])
    j = np.stack([(u[0] - 0.033) ** 2 + 1.0, -u[1]])  # a parabola; a monotone row (minimum on the edge)
    out = parabola_vertex(u, j)
    assert out[0] == pytest.approx(0.033) and out[1] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="coarse_points"):
        GlobalScaleOptions(coarse_points=4)
    with pytest.raises(ValueError, match="fine_step"):
        GlobalScaleOptions(fine_step=0.0)


# ----------------------------------------------------------------------------- pipeline


@pytest.mark.parametrize("value, expected", [("metric", "metric"), ("PREDICT", "predict"), ("0.01", 0.01), (2, 2.0)])
def test_parse_scale(value, expected):
    assert parse_scale(value) == expected


@pytest.mark.parametrize("value, match", [(0, "> 0"), (-1.0, "> 0"), (float("nan"), "> 0"), ("inf", "> 0"),
                                          ("big", "'predict', 'metric'"), (True, "'predict', 'metric'"), (None, "'predict'")])
def test_parse_scale_refuses(value, match):
    with pytest.raises(ValueError, match=match):
        parse_scale(value, "--scale")


def test_pipeline_scale_modes(ckpts, open_model):
    lm, sc = ckpts
    v = _body(open_model).numpy()
    cloud = v[np.random.default_rng(0).choice(len(v), 500, replace=False)]
    metric = OmniFitPipeline.from_checkpoint(lm, open_model, num_points=400)
    assert metric.scale == "metric" and metric.scale_net is None
    r1 = metric(cloud)
    assert r1.scale.tolist() == [1.0] and set(r1.timings) == {"prepare", "scale", "network", "fit", "up", "retry", "refine", "human"}
    # a factor: the input in centimetres times 0.01 is the metric cloud, and gives the same fit
    r2 = metric(cloud * 100.0, scale=0.01)
    assert r2.scale.tolist() == [0.01]
    assert torch.allclose(r2.landmarks, r1.landmarks, atol=1e-4)
    with pytest.raises(ValueError, match="scale predictor"):
        metric(cloud, scale="predict")
    with pytest.raises(ValueError, match="scale must be a finite factor > 0"):
        metric(cloud, scale=-2)
    with pytest.raises(ValueError, match="scale must be a finite factor > 0"):
        OmniFitPipeline.from_checkpoint(lm, open_model, scale=0)
    # predict: the factor is the predictor's box size over the input's; the same for any input units
    pred = OmniFitPipeline.from_checkpoint(lm, open_model, num_points=400, scale="predict", scale_checkpoint=sc)
    assert pred.scale_points == 300 and pred.meta["scale_predictor"] is not None
    r3, r4 = pred(cloud), pred(cloud * 100.0)
    assert r3.scale.shape == (1,) and float(r3.scale[0]) > 0
    assert float(r4.scale[0]) == pytest.approx(float(r3.scale[0]) / 100.0, rel=1e-5)
    assert torch.allclose(r4.landmarks, r3.landmarks, atol=1e-4)
    # the factor maps the cloud's box onto the predicted metric size S
    from omnifit_model.net.normalize import normalize_cloud
    from omnifit_model.net.scale_build import load_scale_net

    net, _ = load_scale_net(sc)
    x = torch.from_numpy(cloud)[None]
    f = predict_scale_factor(net, x, max_points=300)
    xs = x[:, torch.randperm(500, generator=torch.Generator().manual_seed(1))[:300]]
    xn, _, s_box = normalize_cloud(xs)
    assert float(f[0]) == pytest.approx(float(net(xn.float()).scale[0].detach()) / float(s_box[0]), rel=1e-6)
    # per call, "metric" overrides the pipeline's "predict"
    assert pred(cloud, scale="metric").scale.tolist() == [1.0]


# ----------------------------------------------------------------------------- CLI


def _scan_file(tmp_path, open_model, factor=1.0):
    import trimesh

    v = _body(open_model).numpy() * factor
    f = tmp_path / f"scan_{factor:g}.ply"
    trimesh.PointCloud(v[::4]).export(f)
    return f


def test_cli_scale_factor_predict_and_warning(tmp_path, open_model, ckpts, capsys, monkeypatch):
    from omnifit.cli import main

    monkeypatch.setenv("OMNIFIT_CACHE_DIR", str(tmp_path / "cache"))
    lm, sc = ckpts
    common = ["--method", "omnifit", "--checkpoint", str(lm), "--points", "1000"]
    f = _scan_file(tmp_path, open_model, 0.25)  # a quarter-size human: passes the unit check, implausible as metric
    assert main(["fit", "scan", str(f), "--out", str(tmp_path / "m"), *common]) in (0, 3)
    err = capsys.readouterr().err
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert s["scale"]["mode"] == "metric" and s["scale"]["factor"] == 1.0
    assert any("--scale predict" in w for w in s["warnings"]) and "--scale predict" in err
    assert main(["fit", "scan", str(f), "--scale", "4", "--out", str(tmp_path / "f"), *common]) in (0, 3)
    s = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert s["scale"] == {"mode": "factor", "factor": 4.0, "note": s["scale"]["note"]}
    assert not any("--scale predict" in w for w in s["warnings"])
    assert 1.0 < s["extent_m"] < 3.0
    assert main(["fit", "scan", str(f), "--scale", "predict", "--scale-checkpoint", str(sc), "--out", str(tmp_path / "p"),
                 *common]) in (0, 3)
    s = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert s["scale"]["mode"] == "predict" and s["scale"]["factor"] > 0


@pytest.mark.parametrize("value", ["0", "-1", "nan", "huge"])
def test_cli_bad_scale_is_one_error_line(tmp_path, open_model, capsys, value):
    from omnifit.cli import main

    f = _scan_file(tmp_path, open_model)
    assert main(["fit", "scan", str(f), "--scale", value, "--out", str(tmp_path / "o")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--scale" in lines[0] and lines[0].startswith("omnifit: error:")


def test_cli_mm_scan_error_suggests_scale_predict(tmp_path, open_model, capsys):
    from omnifit.cli import main

    f = _scan_file(tmp_path, open_model, 1000.0)
    assert main(["fit", "scan", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--units mm" in err and "--scale predict" in err


def test_eval_method_compact_plus_scale(ckpts, open_model):
    """``omnifit-compact+scale`` reads the normalised cloud, predicts the scale and places the fit at the sample's centre."""
    from omnifit_eval.datasets.types import EvalSample
    from omnifit_eval.methods.compact import OmniFitCompact

    lm, sc = ckpts
    v = _body(open_model).numpy().astype(np.float32)
    pts = v[np.random.default_rng(0).choice(len(v), 500, replace=False)]
    centre = np.array([0.5, 1.0, -2.0], np.float32)
    xs = EvalSample("s0", (pts - centre) / 0.9, v, None, "smplx55", None, None, None, scale=0.9, center=centre)
    m = OmniFitCompact(open_model, variants=("scale",), checkpoint=str(lm), scale_checkpoint=str(sc), batch_size=1)
    assert m.unavailable() is None and m.name == "omnifit-compact+scale"
    assert "scale_checkpoint_sha256" in m.config()
    pred = m.predict([xs], None)[0]
    pipe = m._pipeline()
    res = pipe([xs.points], scale="predict")
    np.testing.assert_allclose(pred.vertices, res.vertices[0].numpy() + centre, atol=1e-5)
    # the vertices of the predicted params are the predicted vertices (transl carries the centre too)
    from omnifit_data.body import BodyParams

    p = BodyParams(**{k: torch.as_tensor(np.asarray(a))[None].to(open_model.dtype) for k, a in pred.params.items()})
    with torch.no_grad():
        again = open_model(p).vertices[0].numpy()
    np.testing.assert_allclose(again, pred.vertices, atol=1e-4)


def test_shipped_scale_predictor(open_model):
    """The default scale predictor (scale-v2; scale-v1 kept) is installed, loads through from_checkpoint(scale="predict") and sizes the metric mean body
    (a rest-pose cloud of the template vertices, not the clothed training distribution) within 10 %, in any units."""
    from omnifit_model.infer import SCALE_CHECKPOINTS, scale_checkpoint_path
    from omnifit_model.net.scale_build import load_scale_net

    assert scale_checkpoint_path("default").name == f"{SCALE_CHECKPOINTS['default']}.safetensors" == "scale-v2.safetensors"
    assert scale_checkpoint_path("scale-v1").is_file()
    assert scale_checkpoint_path("default").stat().st_size < 10 * 2**20
    net, meta = load_scale_net(scale_checkpoint_path("default"))
    assert meta["task"] == "scale" and meta["input_points"] > 0
    v = open_model(open_model.zero_params(1)).vertices[0].double()
    x = v[torch.randperm(len(v), generator=torch.Generator().manual_seed(0))[:3000]][None]
    f_m, f_cm = predict_scale_factor(net, x), predict_scale_factor(net, x * 100.0)
    assert abs(float(f_m[0]) - 1.0) < 0.1, f_m
    assert float(f_cm[0]) == pytest.approx(float(f_m[0]) / 100.0, rel=1e-5)
