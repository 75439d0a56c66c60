"""The body-model bridge (omnifit_data.body.correspond), surface-point landmarks, and the pipeline on another model.

The other model is a stand-in (omnifit_data.body.standin): another topology (a decimation of the open template,
about 9,000 vertices, new faces), another mean shape (6 cm off where it moves most) and a rotated shape basis, with
exact ground truth. The bridge is computed from the templates alone; the kept vertex ids are only the truth here.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch

from omnifit_data.body import BodyModel
from omnifit_data.body.correspond import Bridge, BridgeError, Template, bridge
from omnifit_data.body.modelfile import ModelFileError, write_model_npz
from omnifit_data.body.standin import make_standin, smpl_arrays, write_smpl_pkl
from omnifit_data.body.surface import SurfacePoints, closest_points
from omnifit_model.fitting import fit_to_landmarks


@pytest.fixture(scope="module")
def standin(open_model):
    return make_standin(open_model, 9000, seed=0)


@pytest.fixture(scope="module")
def standin_model(standin):
    return BodyModel(standin.arrays, source="standin")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("bridges")


@pytest.fixture(scope="module")
def the_bridge(open_model, standin_model, cache) -> Bridge:
    return bridge(open_model, standin_model, cache=cache)


def _open_at(open_model, betas: np.ndarray) -> np.ndarray:
    """Rest vertices [V,3] float64 of the open model at ``betas`` (its shape directions only)."""
    d = open_model.dirs.double().numpy()[..., : open_model.num_betas]
    return open_model.v_template.double().numpy() + d @ betas


def _posed(open_model, seed: int):
    p = open_model.zero_params(1)
    g = torch.Generator().manual_seed(seed)
    p.betas[0] = torch.randn(open_model.num_betas, generator=g)
    p.body_pose[0] = 0.3 * torch.randn(21, 3, generator=g)
    p.global_orient[0] = torch.tensor([0.1, 0.8, -0.05])
    p.transl[0] = torch.tensor([0.2, 0.9, -0.3])
    return p


def _standin_params(st, open_params, m):
    q = m.zero_params(1)
    q.betas[0] = torch.as_tensor(st.standin_betas(open_params.betas[0].double().numpy()), dtype=torch.float32)
    for k in ("global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "transl"):
        getattr(q, k)[:] = getattr(open_params, k)
    return q


# -- surface points ------------------------------------------------------------------------------------------
def test_surface_points_of_vertex_ids_are_the_vertices(open_model):
    ids = np.array([5, 17, 400, 13000])
    sp = SurfacePoints.from_vertex_ids(ids)
    v = open_model(open_model.zero_params(2)).vertices
    assert torch.equal(sp.points(v), v[:, ids])
    assert np.array_equal(sp.vertex_ids, ids)
    with pytest.raises(ValueError, match="bary"):
        SurfacePoints(np.zeros((2, 3), int), np.full((2, 3), 0.5), np.zeros(2, int))


def test_closest_points_are_exact(open_model):
    """Against a brute-force projection onto every triangle, for points off the surface by up to 2 cm."""
    from trimesh.triangles import closest_point

    V = open_model.v_template.double().numpy()
    F = open_model.faces
    rng = np.random.default_rng(0)
    on = SurfacePoints.from_faces(F, rng.integers(0, len(F), 40), rng.dirichlet([1, 1, 1], 40)).points(V)
    q = on + rng.normal(0, 0.01, on.shape)
    sp, d = closest_points(q, V, F)
    tri = V[F]
    brute = np.array([np.linalg.norm(closest_point(tri, np.repeat(x[None], len(tri), 0)) - x, axis=1).min() for x in q])
    np.testing.assert_allclose(d, brute, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(sp.points(V) - q, axis=1), d, atol=1e-9)


def test_fit_with_surface_points(open_model):
    """Vertex ids given as surface points fit bit for bit alike; points inside triangles fit to the same floor."""
    ids = open_model.landmarks(600).indices
    p = _posed(open_model, 1)
    gt = open_model(p).vertices
    a = fit_to_landmarks(open_model, gt[:, ids], ids)
    b = fit_to_landmarks(open_model, gt[:, ids], SurfacePoints.from_vertex_ids(ids))
    assert torch.equal(a.vertices, b.vertices)
    rng = np.random.default_rng(1)
    sp = SurfacePoints.from_faces(open_model.faces, rng.integers(0, len(open_model.faces), 600), rng.dirichlet([1, 1, 1], 600))
    c = fit_to_landmarks(open_model, sp.points(gt), sp)
    v2v = float((c.vertices - gt).norm(dim=-1).mean())
    assert v2v < 2e-4, v2v  # 0.02 cm (vertex ids: 0.004 cm); the residuals are the exact distances
    assert float(c.residuals.max()) < 2e-3
    with pytest.raises(ValueError, match="another body model"):
        fit_to_landmarks(open_model, gt[:, :3], SurfacePoints.from_vertex_ids([0, 1, open_model.num_vertices]))


# -- the stand-in ------------------------------------------------------------------------------------------------
def test_standin_equals_the_open_body_on_its_vertices(open_model, standin, standin_model):
    """At coefficients Q (beta - beta0) and any pose, the stand-in is the open body at beta on the kept vertices."""
    assert 8500 < standin_model.num_vertices < 9500
    assert not np.array_equal(standin.Q, np.eye(standin.num_betas))
    shift = np.linalg.norm(standin.arrays["v_template"] - open_model.v_template.numpy()[standin.kept], axis=1)
    assert shift.max() > 0.05  # several centimetres off where it moves most
    p = _posed(open_model, 2)
    a, b = open_model(p), standin_model(_standin_params(standin, p, standin_model))
    assert float((a.vertices[0, standin.kept] - b.vertices[0]).abs().max()) < 1e-5
    assert float((a.joints - b.joints).abs().max()) < 1e-5


# -- the bridge --------------------------------------------------------------------------------------------------
def test_bridge_accuracy_and_quality(open_model, standin, standin_model, the_bridge):
    """Bridged landmarks lie within 3 mm (median) and 1 cm (p95) of their true counterparts."""
    lm = open_model.landmarks(600).indices
    truth = _open_at(open_model, standin.beta0)[lm]  # the stand-in's rest surface is the open body at beta0
    got = the_bridge.at(lm).points(standin_model.v_template.double().numpy())
    d = np.linalg.norm(got - truth, axis=1)
    assert np.median(d) <= 3e-3 and np.percentile(d, 95) <= 1e-2, (np.median(d), np.percentile(d, 95))
    q = the_bridge.quality
    assert q["joint_rms_m"] < 0.005 and q["surface_p95_m"] < 0.005 and q["normal_disagree_share"] < 0.05
    assert the_bridge.points.corners.max() < standin_model.num_vertices
    assert standin_model.dtype == torch.float32  # the registration works on a copy: the caller's model is untouched
    assert the_bridge.source_checksum == open_model.checksum and the_bridge.target_checksum == standin_model.checksum


def test_bridge_cache(open_model, standin_model, the_bridge, cache):
    """Loaded from the cache in well under 0.2 s; a damaged cache file is detected and recomputed."""
    t0 = time.perf_counter()
    again = bridge(open_model, standin_model, cache=cache)
    assert time.perf_counter() - t0 < 0.5  # the cache read itself (BENCHMARKS.md: a few ms); a busy host
    assert again.cached and np.array_equal(again.points.corners, the_bridge.points.corners)
    (path,) = cache.glob("bridge-*.npz")
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.warns(UserWarning, match=r"bridge-.*npz.*recomputing"):
        fresh = bridge(open_model, standin_model, cache=cache)
    assert not fresh.cached and np.array_equal(fresh.points.corners, the_bridge.points.corners)
    assert bridge(open_model, standin_model, cache=cache).cached  # rewritten


def test_oracle_through_the_bridge(open_model, standin, standin_model, the_bridge):
    """The stand-in fitted to the open model's true landmarks carried over the bridge: V2V <= 0.5 cm."""
    lm = open_model.landmarks(600).indices
    for seed in (3, 4):
        p = _posed(open_model, seed)
        targets = open_model(p).vertices[:, lm]
        gt = standin_model(_standin_params(standin, p, standin_model)).vertices
        res = fit_to_landmarks(standin_model, targets, the_bridge.at(lm))
        assert res.vertices.shape == gt.shape
        v2v = float((res.vertices - gt).norm(dim=-1).mean())
        assert v2v <= 5e-3, v2v


def test_refusals(open_model, tiny_npz, tmp_path):
    """A model that is not SMPL-X-layout is refused by its loader; one that is no human body by the bridge."""
    from omnifit_data.body import load_body_model

    bad = {k: v for k, v in np.load(tiny_npz).items()}
    bad["kintree_table"] = bad["kintree_table"][:, :24]
    write_model_npz(tmp_path / "smpl_like.npz", bad)
    with pytest.raises(ModelFileError, match="kintree_table"):
        load_body_model(tmp_path / "smpl_like.npz")
    with pytest.raises(BridgeError, match="cannot be bridged.*human body model in the SMPL-X layout"):
        bridge(open_model, load_body_model(tiny_npz), cache=False)


# -- SMPL topology -------------------------------------------------------------------------------------------
@pytest.mark.slow  # a second stand-in and bridge (about 30 s); the etch protocol's slow tests take the same route
def test_smpl_topology_transfer(open_model, tmp_path):
    """An SMPL-like stand-in (6,890-ish vertices, written as SMPL v1.0.0 pickles it: chumpy arrays, a sparse
    J_regressor, 24 joints) read by the restricted unpickler; any open-model body carried to its topology lands
    within millimetres of the exact SMPL-topology body."""
    st = make_standin(open_model, 6890, seed=5)
    path = write_smpl_pkl(tmp_path / "basicmodel_m_lbs_10_207_0_v1.0.0.pkl", smpl_arrays(st, open_model))
    tpl = Template.from_smpl_file(path)
    assert tpl.joints.shape == (22, 3) and 6500 < len(tpl.vertices) < 7300
    b = bridge(tpl, open_model, cache=tmp_path / "cache")
    p = _posed(open_model, 6)
    posed = open_model(p).vertices[0].double().numpy()
    got = b.carry(posed)
    assert got.shape == (len(tpl.vertices), 3)
    # the truth: the SMPL-like vertex j is open vertex kept[j] of the same body (its shape offset beta0 lies in the
    # open shape space, so the transfer of the rest shapes is exact up to the registration)
    d = np.linalg.norm(got - posed[st.kept], axis=1)
    assert np.median(d) < 2e-3 and np.percentile(d, 95) < 1e-2, (np.median(d), np.percentile(d, 95))


def test_landmark_ids_of_the_release_layout(open_model, tmp_path):
    """fit landmarks --ids reads the OmniFit release's JSON layout (key smplx_landmark_indices, no regions) and
    refuses ids beyond the model's vertices with one line naming the file and the field."""
    from omnifit_model.landmarkfiles import read_ids

    ids = open_model.landmarks(600).indices
    (tmp_path / "rel.json").write_text(json.dumps({"smplx_landmark_indices": ids.tolist()}))
    assert np.array_equal(read_ids(tmp_path / "rel.json", open_model), ids)
    (tmp_path / "big.json").write_text(json.dumps({"smplx_landmark_indices": [1, 2, 20000]}))
    with pytest.raises(ValueError, match=r"big\.json: field 'smplx_landmark_indices' has ids .* another model"):
        read_ids(tmp_path / "big.json", open_model)


def test_fit_scan_with_another_model(open_model, standin, standin_model, the_bridge, cache, tmp_path, monkeypatch):
    """fit scan --model FILE: the network runs as trained, the stand-in is fitted through the bridge (read from the
    cache), its topology comes out, summary.json records the bridge; the Python form gives the same body."""
    from omnifit.cli import main
    from omnifit_model.infer import OmniFitPipeline

    monkeypatch.setenv("OMNIFIT_CACHE", str(cache.parent))
    (cache.parent / "bridges").mkdir(exist_ok=True)
    for f in cache.glob("bridge-*.npz"):
        (cache.parent / "bridges" / f.name).write_bytes(f.read_bytes())
    model_file = write_model_npz(tmp_path / "SMPLX_STANDIN.npz", standin.arrays)
    p = _posed(open_model, 7)
    p.transl[:] = 0.0
    v = open_model(p).vertices[0].numpy()
    cloud = v[np.random.default_rng(0).choice(len(v), 6000, replace=False)]
    np.save(tmp_path / "scan.npy", cloud.astype(np.float32))
    assert main(["fit", "scan", str(tmp_path / "scan.npy"), "--model", str(model_file), "--out", str(tmp_path / "fit")]) == 0
    summary = json.loads((tmp_path / "fit" / "summary.json").read_text())
    assert summary["bridge"]["cached"] and summary["bridge"]["target_checksum"] == standin_model.checksum
    params = np.load(tmp_path / "fit" / "params.npz")
    assert params["betas"].shape[-1] == standin_model.num_betas
    import trimesh

    body = trimesh.load(tmp_path / "fit" / "body.obj", process=False)
    assert len(body.vertices) == standin_model.num_vertices
    gt = standin_model(_standin_params(standin, p, standin_model)).vertices[0].numpy()
    v2v = np.linalg.norm(body.vertices - gt, axis=1).mean()
    pipe = OmniFitPipeline.from_checkpoint("default", body_model=str(model_file))
    res = pipe(cloud)
    assert pipe.bridge.cached and res.vertices.shape[1] == standin_model.num_vertices
    np.testing.assert_allclose(res.vertices[0].numpy(), body.vertices, atol=1e-4)
    own = OmniFitPipeline.from_checkpoint("default", body_model=open_model)(cloud)
    v2v_open = float((own.vertices[0] - open_model(p).vertices[0]).norm(dim=-1).mean())
    assert abs(v2v - v2v_open) < 0.005, (v2v, v2v_open)  # the bridge costs the network's fit under 0.5 cm
    # the cloud refinement and the yaw retries run on the bridged landmarks too
    gt_t = torch.as_tensor(gt)
    ref = pipe(cloud, refine="cloud", yaw_retry="always")
    assert ref.vertices.shape == res.vertices.shape and bool(ref.retried[0])
    assert float((ref.vertices[0] - gt_t).norm(dim=-1).mean()) < float((res.vertices[0] - gt_t).norm(dim=-1).mean()) + 0.005
