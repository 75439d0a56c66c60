"""make_sample / sample_clothed: config validation, determinism across processes, exact ground truth,
stage independence, scale distortion, and the ``omnifit data sample`` command."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from omnifit_data.body import BodyParams
from omnifit_data.body.fileio import sha256_arrays
from omnifit_data.synth.sample import (
    MIN_CLOUD_POINTS,
    SynthConfig,
    landmark_indices,
    sample_clothed,
)
from synth_standin import model, naked, posed_params

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"num_points": 3000, "num_partial": 1500, "image_size": 96, "num_landmarks": 60}


def _has_clothing() -> bool:
    try:
        import omnifit_data.synth.clothing  # noqa: F401
        import omnifit_data.synth.shapes  # noqa: F401
    except ImportError:
        return False
    return True


needs_clothing = pytest.mark.skipif(not _has_clothing(), reason="clothing.py / shapes.py not built yet")


def _arrays(sample) -> dict[str, np.ndarray]:
    out = {k: getattr(sample, k) for k in ("points_full", "normals_full", "colors_full", "points_partial", "view_dir",
                                           "image", "mask", "landmarks", "joints", "vertices", "norm_center")}
    out["norm_scale"] = np.asarray(sample.norm_scale)
    out.update({f"params/{k}": v for k, v in sample.params.items()})
    return out


# -- config ---------------------------------------------------------------------------------------
def test_config_defaults_and_round_trip():
    c = SynthConfig()
    assert (c.num_points, c.num_partial, c.image_size, c.num_landmarks) == (20000, 10000, 256, 600)
    assert c.resolved_pose_preset == "daily" and SynthConfig(preset="4ddress_like").resolved_pose_preset == "diverse"
    d = SynthConfig(scale_distortion=[0.3, 3.0]).to_dict()
    assert d["scale_distortion"] == [0.3, 3.0]
    assert SynthConfig.from_dict(json.loads(json.dumps(d))) == SynthConfig(scale_distortion=(0.3, 3.0))
    # new options stay out of the dict (and the config hashes) at their defaults
    assert "shape" not in d and "render_views" not in d
    w = SynthConfig(shape="wide", pose_preset="hard").to_dict()
    assert w["shape"] == "wide" and SynthConfig.from_dict(w) == SynthConfig(shape="wide", pose_preset="hard")


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"preset": "bedlam"}, r"unknown preset 'bedlam'; valid: \['cape_like', '4ddress_like'\]"),
        ({"pose_preset": "yoga"}, r"valid: \['daily', 'diverse', 'hard'\]"),
        ({"shape": "giant"}, r"unknown shape mode 'giant'; valid: \['adult', 'wide', 'child'\]"),
        ({"num_points": 0}, r"num_points=0 is out of range; valid: \[500, 2000000\]"),
        ({"num_points": 1}, r"SynthConfig.num_points=1 is out of range; valid: \[500, 2000000\]"),
        ({"num_points": 1000, "num_partial": 499}, r"SynthConfig.num_partial=499 is out of range; valid: \[500, 1000000\]"),
        ({"num_points": 1000, "num_partial": 1001}, r"SynthConfig.num_partial=1001 is more than num_points=1000"),
        ({"num_points": 5000}, r"num_partial=10000 is more than num_points=5000"),  # the default num_partial
        ({"num_landmarks": -1}, r"SynthConfig.num_landmarks=-1 is out of range; valid: \[0, 100000\]"),
        ({"image_size": 100000}, r"image_size=100000 is out of range"),
        ({"num_points": 12.5}, r"must be an integer"),
        ({"view_elevation_max_deg": 120}, r"valid: \[0.0, 90.0\]"),
        ({"partial_mode": "lidar"}, r"valid: \['view', 'depth'\]"),
        ({"scale_distortion": [3.0, 0.3]}, r"lo <= hi"),
        ({"depth_noise": -1}, r"out of range"),
        ({"colour": True}, r"unknown field\(s\) \['colour'\]; valid: \["),
        ({"garments": "tshirt"}, r"list of garment names"),
    ],
)
def test_config_errors_list_valid_choices(bad, match):
    with pytest.raises(ValueError, match=match):
        SynthConfig.from_dict(bad, source="cfg.yaml")
    with pytest.raises(ValueError, match="cfg.yaml"):
        SynthConfig.from_dict(bad, source="cfg.yaml")


def test_synth_counts_that_make_no_sense_are_refused_naming_file_and_field(tmp_path, capsys):
    """Clouds of at least the fewest points a scan fit takes; no more partial points than full ones."""
    import yaml

    from omnifit.cli import main
    from omnifit_model.fitting.plausibility import MIN_SCAN_POINTS

    assert MIN_CLOUD_POINTS == MIN_SCAN_POINTS
    edge = SynthConfig(num_points=MIN_CLOUD_POINTS, num_partial=MIN_CLOUD_POINTS)  # the edges are allowed
    assert (edge.num_points, edge.num_partial) == (500, 500)
    for synth, want in (({"num_points": 1, "num_partial": 1}, "SynthConfig.num_points=1 is out of range"),
                        ({"num_points": 1000, "num_partial": 2000}, "SynthConfig.num_partial=2000 is more than num_points=1000"),
                        ({"num_points": 1000, "num_partial": -5}, "SynthConfig.num_partial=-5 is out of range")):
        cfg = tmp_path / "d.yaml"
        cfg.write_text(yaml.safe_dump({"name": "x", "num_samples": 2, "synth": synth}))
        rc = main(["data", "generate", "--config", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith(f"omnifit: error: {cfg}: field 'synth': ") and want in err[0], err[0]
        assert not (tmp_path / "o").exists()


@needs_clothing
def test_unknown_garment_lists_valid_ones():
    with pytest.raises(ValueError, match=r"unknown garment\(s\) \['toga'\]; valid: \["):
        SynthConfig(garments=("toga",))


def test_yaml_config(tmp_path):
    p = tmp_path / "synth.yaml"
    p.write_text("preset: 4ddress_like\nnum_points: 5000\nnum_partial: 2500\nscale_distortion: [0.5, 2.0]\n")
    c = SynthConfig.from_yaml(p)
    assert c.preset == "4ddress_like" and c.num_points == 5000 and c.scale_distortion == (0.5, 2.0)
    p.write_text("num_points: -3\n")
    with pytest.raises(ValueError, match=str(p)):
        SynthConfig.from_yaml(p)


# -- sampling stages on a stand-in clothed mesh ----------------------------------------------------
@pytest.fixture(scope="module")
def standin():
    m = model()
    p = posed_params(m)
    return m, p, naked(m, p)


def test_sample_clothed_fields(standin):
    m, p, body = standin
    cfg = SynthConfig.from_dict(SMALL)
    out = sample_clothed(5, cfg, body, p.global_orient[0, 0].numpy())
    assert out["points_full"].shape == (3000, 3) and out["points_full"].dtype == np.float32
    assert out["normals_full"].dtype == np.float32
    assert np.allclose(np.linalg.norm(out["normals_full"], axis=1), 1.0, atol=1e-5)
    assert out["colors_full"].dtype == np.uint8 and out["points_partial"].shape == (1500, 3)
    assert out["image"].shape == (96, 96, 3) and out["mask"].shape == (96, 96) and out["mask"].any()
    assert abs(np.linalg.norm(out["view_dir"]) - 1) < 1e-6
    x = (out["points_full"] - out["norm_center"]) / out["norm_scale"]
    assert np.abs(x).max() <= 0.9 + 1e-5
    assert 0.2 < out["info"]["visible_share"] < 0.6
    json.dumps(out["camera"]) and json.dumps(out["info"])


def test_stages_do_not_shift_each_other(standin):
    _, p, body = standin
    go = p.global_orient[0, 0].numpy()
    a = sample_clothed(9, SynthConfig.from_dict(SMALL), body, go)
    b = sample_clothed(9, SynthConfig.from_dict({**SMALL, "num_partial": 700, "image_size": 64}), body, go)
    c = sample_clothed(10, SynthConfig.from_dict(SMALL), body, go)
    assert np.array_equal(a["points_full"], b["points_full"]) and np.array_equal(a["view_dir"], b["view_dir"])
    assert not np.array_equal(a["points_full"], c["points_full"])


def test_scale_distortion_scales_observations_only(standin):
    _, p, body = standin
    go = p.global_orient[0, 0].numpy()
    plain = sample_clothed(3, SynthConfig.from_dict(SMALL), body, go)
    dist = sample_clothed(3, SynthConfig.from_dict({**SMALL, "scale_distortion": [0.3, 3.0]}), body, go)
    k = dist["info"]["scale_distortion"]
    assert 0.3 <= k <= 3.0 and k != 1.0 and plain["info"]["scale_distortion"] == 1.0
    c = plain["norm_center"].astype(np.float64)
    assert np.array_equal(plain["norm_center"], dist["norm_center"]) and plain["norm_scale"] == dist["norm_scale"]
    assert np.allclose(dist["points_full"], c + k * (plain["points_full"] - c), atol=1e-5)
    assert np.allclose(dist["points_partial"], c + k * (plain["points_partial"] - c), atol=1e-5)
    assert dist["camera"]["half_extent"] == pytest.approx(k * plain["camera"]["half_extent"])
    assert np.array_equal(plain["image"], dist["image"])
    # the normalised input is unchanged: X_norm = (X_obs - c) / (k S)
    xn_p = (plain["points_full"] - c) / plain["norm_scale"]
    xn_d = (dist["points_full"] - c) / (k * dist["norm_scale"])
    assert np.allclose(xn_p, xn_d, atol=1e-5)


_CHILD = textwrap.dedent(
    """
    import json, sys
    sys.path.insert(0, {tests!r})
    import numpy as np
    from omnifit_data.body.fileio import sha256_arrays
    from omnifit_data.synth.sample import SynthConfig, make_sample, sample_clothed
    from synth_standin import model, naked, posed_params
    from test_sample import _arrays, _has_clothing, SMALL
    m = model()
    hashes = {{}}
    # the sampling stages alone (depth mode with noise), on the naked-body stand-in
    cfg = SynthConfig.from_dict({{**SMALL, "partial_mode": "depth", "scale_distortion": [0.3, 3.0]}})
    p = posed_params(m)
    out = sample_clothed(21, cfg, naked(m, p), p.global_orient[0, 0].numpy())
    for k in ("points_full", "normals_full", "colors_full", "points_partial", "view_dir", "image", "mask"):
        hashes["standin/" + k] = sha256_arrays({{k: out[k]}})
    if _has_clothing():  # the whole sample
        s = make_sample(21, SynthConfig.from_dict(SMALL), m)
        hashes.update({{k: sha256_arrays({{k: v}}) for k, v in _arrays(s).items()}})
        hashes["meta"] = json.dumps(s.meta, sort_keys=True)
    print(json.dumps(hashes))
    """
)


def test_bitwise_deterministic_across_processes():
    """Same seed and config in two separate processes: identical array bytes (sha256 per array)."""
    code = _CHILD.format(tests=str(Path(__file__).parent))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, cwd=ROOT) for _ in range(2)]
    outs = []
    for pr in procs:
        so, se = pr.communicate(timeout=300)
        assert pr.returncode == 0, se[-2000:]
        outs.append(json.loads(so.strip().splitlines()[-1]))
    a, b = outs
    assert a == b and "standin/points_partial" in a
    if _has_clothing():
        assert "points_partial" in a and "params/body_pose" in a and "landmarks" in a


# -- the whole sample --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full_sample():
    if not _has_clothing():
        pytest.skip("clothing.py / shapes.py not built yet")
    from omnifit_data.synth.sample import make_sample

    return make_sample(4, SynthConfig.from_dict({**SMALL, "return_mesh": True}), model())


@needs_clothing
def test_ground_truth_is_exact(full_sample):
    m = model()
    s = full_sample
    ids = landmark_indices(m, 60)
    assert np.array_equal(ids, m.landmarks(60).indices)
    assert np.array_equal(s.landmarks, s.vertices[ids])
    p = BodyParams.from_numpy(s.params, num_betas=m.num_betas, num_expression=m.num_expression)
    out = m(p)
    assert np.array_equal(out.vertices[0].detach().numpy(), s.vertices)
    assert np.array_equal(out.joints[0].detach().numpy(), s.joints)
    for k, v in s.params.items():
        assert v.dtype == np.float32 and v.ndim == 1, k


@needs_clothing
def test_partial_points_of_a_clothed_sample_are_visible(full_sample):
    """A ray from every partial point towards the viewer hits nothing nearer than 1 mm (real clothing)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    s = full_sample
    v, f, _ = s.clothed_mesh
    inter = RayMeshIntersector(trimesh.Trimesh(v.astype(np.float64), f, process=False))
    d = s.view_dir.astype(np.float64)
    pts = s.points_partial.astype(np.float64)
    assert not inter.intersects_any(pts + 1e-3 * d, np.tile(d, (len(pts), 1))).any()
    assert 0.1 < s.meta["visible_share"] < 0.7


@needs_clothing
def test_explicit_garments():
    from omnifit_data.synth.sample import make_sample

    cfg = SynthConfig.from_dict({**SMALL, "render": False, "num_landmarks": 0, "garments": ["tshirt", "shorts"]})
    s = make_sample(2, cfg, model())
    assert [g for g in s.meta["garments"] if g in ("tshirt", "shorts")] == ["tshirt", "shorts"]
    assert not s.mask.any() and s.landmarks.shape == (0, 3)


@needs_clothing
def test_render_mask_matches_the_clothed_full_cloud(full_sample):
    from omnifit_data.synth import render as rd

    s = full_sample
    assert rd.mask_iou(rd.point_silhouette(s.points_full, s.camera, close=3), s.mask) >= 0.9


@needs_clothing
def test_make_sample_meta_and_mesh(full_sample):
    s = full_sample
    for key in ("id", "seed", "preset", "garments", "generator_version", "visible_share", "stature", "pose_family"):
        assert key in s.meta
    json.dumps(s.meta)
    v, f, c = s.clothed_mesh
    assert v.dtype == np.float32 and f.dtype == np.int64 and c.dtype == np.uint8
    assert sha256_arrays(_arrays(s))  # hashable arrays of declared dtypes


@needs_clothing
def test_cli_writes_all_files(tmp_path):
    import trimesh

    from omnifit.cli import main

    out = tmp_path / "s7"
    rc = main(["data", "sample", "--preset", "cape_like", "--seed", "7", "--out", str(out), "--set", "num_points=2000",
               "--set", "num_partial=1000", "--set", "image_size=64", "--set", "num_landmarks=60"])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"clothed.ply", "body.obj", "points_full.ply", "points_partial.ply", "landmarks.ply", "front.png",
            "params.npz", "contact_sheet.png", "sample.json"} <= names
    mesh = trimesh.load(out / "clothed.ply", process=False)
    assert mesh.visual.vertex_colors.shape[0] == len(mesh.vertices)
    pc = trimesh.load(out / "points_full.ply")
    assert len(pc.vertices) == 2000
    p = BodyParams.load_npz(out / "params.npz")
    assert p.body_pose.shape == (1, 21, 3)
    assert not list(out.glob("*.tmp"))


def test_cli_bad_preset_is_a_clear_error(tmp_path, capsys):
    from omnifit.cli import main

    rc = main(["data", "sample", "--preset", "nope", "--seed", "1", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "unknown preset 'nope'; valid: ['cape_like', '4ddress_like']" in capsys.readouterr().err


@needs_clothing
def test_dressed_body_is_the_first_half_of_make_sample(full_sample):
    """dressed_body (what the pool's fork server warms with) gives the sample's exact body and clothing."""
    from omnifit_data.synth.sample import dressed_body

    db = dressed_body(4, SynthConfig.from_dict({**SMALL, "return_mesh": True}), model())
    s = full_sample
    assert np.array_equal(db.vertices, s.vertices) and np.array_equal(db.landmarks, s.landmarks)
    assert all(np.array_equal(db.params[k], s.params[k]) for k in s.params)
    assert np.allclose(db.clothed.vertices, s.clothed_mesh[0], atol=1e-6)
    with pytest.raises(ValueError, match="seed"):
        dressed_body(-1, None, model())


def test_pool_preload_warms_without_leaving_threads():
    """The fork server's warm-up succeeds and leaves a single-threaded process (safe to fork)."""
    import os

    from omnifit_data.workers import SINGLE_THREAD_ENV

    code = ("import glob\n"
            "from omnifit_data import pool_preload\n"
            "print(pool_preload.STATUS, len(glob.glob('/proc/self/task/*')))")
    env = {**os.environ, **SINGLE_THREAD_ENV, "OMNIFIT_POOL_PRELOAD": "1"}  # the fork server's environment
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    status, threads = r.stdout.split()
    assert status == "ok" and (threads == "1" or not Path("/proc/self/task").exists())
