"""OmniFitPipeline: input handling, frames and units, batching, confidence weights, refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omnifit_model.infer import OmniFitPipeline, checkpoint_path, confidence_from_spread


@pytest.fixture(scope="module")
def tiny_pipe(open_model, tiny_landmark_checkpoint):
    return OmniFitPipeline.from_checkpoint(tiny_landmark_checkpoint, open_model, num_points=400), tiny_landmark_checkpoint


def _cloud(open_model, n=600, seed=0):
    v = open_model(open_model.zero_params(1)).vertices[0].numpy()
    return v[np.random.default_rng(seed).choice(len(v), n, replace=False)]


def test_landmarks_follow_the_input_frame(tiny_pipe, open_model):
    """The network sees the normalised cloud: translating and scaling the input moves its landmarks the same way."""
    pipe, _ = tiny_pipe
    pts = _cloud(open_model)
    lm, spread = pipe.predict_landmarks(pts)
    lm2, spread2 = pipe.predict_landmarks(pts * 1.5 + np.array([1.0, -2.0, 0.5]))
    assert lm.shape == (1, 600, 3) and spread.shape == (1, 600)
    assert torch.allclose(lm2, lm * 1.5 + torch.tensor([1.0, -2.0, 0.5]), atol=1e-4)
    assert torch.allclose(spread2, spread * 1.5, rtol=1e-4)


def test_up_direction(tiny_pipe, open_model):
    """A Z-up copy of a Y-up cloud gives the same landmarks, rotated: the network always sees it upright."""
    pipe, _ = tiny_pipe
    pts = _cloud(open_model)
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # +Y -> +Z
    lm, _ = pipe.predict_landmarks(pts)
    lm_z, _ = pipe.predict_landmarks(pts @ R.T, up=(0, 0, 1))
    assert torch.allclose(lm_z, lm @ torch.tensor(R.T, dtype=torch.float32), atol=1e-4)
    with pytest.raises(ValueError, match="up must be"):
        pipe.predict_landmarks(pts, up=(0, 0, 0))


def test_call_batches_and_fits(tiny_pipe, open_model):
    pipe, _ = tiny_pipe
    a, b = _cloud(open_model, seed=1), _cloud(open_model, seed=2)
    res = pipe(np.stack([a, b]))
    assert res.vertices.shape == (2, open_model.num_vertices, 3) and res.joints.shape == (2, 55, 3)
    assert res.landmarks.shape == (2, 600, 3) and res.confidence.shape == (2, 600)
    assert float(res.confidence.max()) <= 1.0 and float(res.confidence.min()) > 0
    single = pipe(a)
    assert torch.allclose(single.landmarks[0], res.landmarks[0], atol=1e-5)
    # a list of clouds of different sizes is one batch too
    lst = pipe.predict_landmarks([a, b[:500]])[0]
    assert lst.shape == (2, 600, 3)
    assert set(res.timings) == {"prepare", "scale", "network", "fit", "up", "retry", "refine", "human"} and res.scale.tolist() == [1.0, 1.0]


def test_subsampling_is_seeded(tiny_pipe, open_model):
    pipe, _ = tiny_pipe
    pts = _cloud(open_model, n=2000)
    assert torch.equal(pipe.predict_landmarks(pts)[0], pipe.predict_landmarks(pts)[0])
    # a cloud's subset is its own: the same landmarks alone, second in a batch, or beside clouds of other sizes
    other = _cloud(open_model, n=1500, seed=3)
    alone = pipe.predict_landmarks(pts)[0][0]
    assert torch.allclose(pipe.predict_landmarks([other, pts])[0][1], alone, atol=1e-5)
    assert torch.allclose(pipe.predict_landmarks([_cloud(open_model, n=3000, seed=4), pts, other])[0][1], alone, atol=1e-5)


def test_confidence_from_spread():
    s = torch.tensor([0.005, 0.02, 0.04, 0.2])
    assert torch.allclose(confidence_from_spread(s), torch.tensor([1.0, 1.0, 0.5, 0.1]))


@pytest.mark.parametrize("make, match", [
    (lambda p: p[:0], "empty"),
    (lambda p: np.where(np.arange(len(p))[:, None] == 3, np.nan, p), "NaN"),
    (lambda p: p[:10], "fewer than the model needs"),
    (lambda p: p[:, :2], r"\[N, 3\]")])
def test_bad_input(tiny_pipe, open_model, make, match):
    pipe, _ = tiny_pipe
    with pytest.raises(ValueError, match=match):
        pipe(make(_cloud(open_model)))


def test_checkpoint_refusals(tiny_pipe, tiny_npz, tmp_path):
    _, path = tiny_pipe
    # the tiny fixture is SMPL-X-layout but no human body: the bridge's registration fails and is refused
    with pytest.raises(ValueError, match="cannot be bridged"):
        OmniFitPipeline.from_checkpoint(path, str(tiny_npz))
    trunc = tmp_path / "t.safetensors"
    trunc.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="truncated"):
        OmniFitPipeline.from_checkpoint(trunc)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        checkpoint_path(tmp_path / "nope.safetensors")


def test_low_confidence_flags_a_cloud_that_is_no_body(open_model, tmp_path, capsys):
    """The shipped network is sure of a body (median spread ~2 cm) and unsure of a sphere (~25 cm): the result flags it,
    and ``fit scan`` warns and records the spread in summary.json."""
    import json

    from omnifit.cli import main
    from omnifit_model.infer import LOW_CONFIDENCE_SPREAD_M

    pipe = OmniFitPipeline.from_checkpoint("default", open_model)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    sphere = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.8 + np.array([0.0, 0.9, 0.0])
    body = _cloud(open_model, 5000) + np.array([0.0, 1.0, 0.0])
    res = pipe([body, sphere])
    assert res.low_confidence.tolist() == [False, True], res.median_spread
    assert float(res.median_spread[0]) < LOW_CONFIDENCE_SPREAD_M / 2 < 2 * LOW_CONFIDENCE_SPREAD_M < float(res.median_spread[1])
    for name, cloud, warned in (("body", body, False), ("sphere", sphere, True)):
        np.save(tmp_path / f"{name}.npy", cloud.astype(np.float32))
        main(["fit", "scan", str(tmp_path / f"{name}.npy"), "--out", str(tmp_path / name)])
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["landmark_spread_cm"]["median"] > 0
        assert any("low confidence" in w for w in summary["warnings"]) == warned, summary["warnings"]
        assert summary["yaw_retry"]["mode"] == "auto" and summary["yaw_retry"]["retried"] == warned  # auto: the unsure one only
        assert ("cloud_distance_cm" in summary["yaw_retry"]) == warned
        assert ("omnifit: warning: low confidence" in capsys.readouterr().err) == warned


def test_fit_scan_refine_records_itself(open_model, tmp_path):
    """``fit scan`` refines the landmark fit against the cloud by default (``--refine off``: the landmark fit) and says
    so in summary.json."""
    import json

    import trimesh

    from omnifit.cli import main

    np.save(tmp_path / "body.npy", (_cloud(open_model, 5000) + np.array([0.0, 1.0, 0.0])).astype(np.float32))
    seen = {}
    for mode in ("off", "cloud"):
        args = ["fit", "scan", str(tmp_path / "body.npy"), "--out", str(tmp_path / mode)] + (["--refine", mode] if mode == "off" else [])
        assert main(args) == 0
        summary = json.loads((tmp_path / mode / "summary.json").read_text())
        assert summary["refine"]["mode"] == mode and (summary["refine"]["seconds"] > 0) == (mode == "cloud")
        seen[mode] = summary
    # the residuals and measures judged are the landmark fit's, the same with and without the refinement
    assert seen["cloud"]["residual_cm"] == seen["off"]["residual_cm"] and seen["cloud"]["human"] == seen["off"]["human"]
    assert "refined_residual_rms_cm" not in seen["off"]["refine"]
    assert 0 < seen["cloud"]["refine"]["refined_residual_rms_cm"] < 10
    body = {m: np.asarray(trimesh.load(tmp_path / m / "body.obj", process=False).vertices) for m in seen}
    assert np.abs(body["cloud"] - body["off"]).max() > 1e-3  # the refinement moved the body
