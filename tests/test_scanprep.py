"""Scan preparation: loading any mesh / cloud file, pymeshlab cleaning, units, seeded sampling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

from omnifit_data.body.modelfile import UnsafeModelFileError
from omnifit_data.scanprep import UNIT_SCALE, prepare_scan, sample_elimination

R_MM = 800.0  # a body-sized sphere, in millimetres


@pytest.fixture(scope="module")
def dirty_mm_mesh():
    """An 800 mm sphere (2,562 vertices, 5,120 faces) stored as a scanner might: every face with its own
    three vertices (duplicated seam vertices), 10 duplicated faces, and a floating 15 mm fragment 2 m away."""
    ico = trimesh.creation.icosphere(subdivisions=4, radius=R_MM)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    vu = v[f].reshape(-1, 3)
    fu = np.arange(len(vu)).reshape(-1, 3)
    fu = np.concatenate([fu, fu[:10]])
    frag = trimesh.creation.icosphere(subdivisions=1, radius=15.0)
    fv = np.asarray(frag.vertices) + [2000.0, 0.0, 0.0]
    return np.concatenate([vu, fv]), np.concatenate([fu, np.asarray(frag.faces) + len(vu)]), len(v), len(f)


def test_dirty_millimetre_mesh_comes_out_clean_and_metric(dirty_mm_mesh, tmp_path):
    v, f, nv, nf = dirty_mm_mesh
    path = tmp_path / "scan_mm.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    s = prepare_scan(path, num_points=3000, seed=3, units="mm")
    mv, mf = s.mesh
    assert (len(mv), len(mf)) == (nv, nf)  # duplicates merged, duplicate faces and the fragment gone
    assert s.report["merged_vertices"] == len(v) - 42 - nv and s.report["duplicate_faces"] == 10
    assert s.report["debris_components"] == 1 and s.report["debris_faces"] == 80 and s.report["components_out"] == 1
    r = np.linalg.norm(s.points, axis=1)
    assert s.points.shape == (3000, 3) and s.points.dtype == np.float32
    assert np.allclose(r, R_MM * UNIT_SCALE["mm"], atol=2e-3)  # metres, on the sphere (facets within 2 mm)
    assert np.abs(np.linalg.norm(mv, axis=1) - 0.8).max() < 1e-6
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ij,ij->i", s.normals, s.points) > 0).all()  # outward
    same = prepare_scan(path, num_points=3000, seed=3, units="mm")
    assert np.array_equal(same.points, s.points) and np.array_equal(same.normals, s.normals)
    other = prepare_scan(path, num_points=3000, seed=4, units="mm")
    assert not np.allclose(other.points, s.points)


@pytest.mark.parametrize("sampling", ["poisson", "area"])
def test_sampling_modes_are_seeded_and_poisson_spreads(dirty_mm_mesh, sampling):
    v, f, _, _ = dirty_mm_mesh
    a = prepare_scan((v, f), num_points=2000, seed=0, units="mm", sampling=sampling)
    b = prepare_scan((v, f), num_points=2000, seed=0, units="mm", sampling=sampling)
    assert np.array_equal(a.points, b.points) and a.points.shape == (2000, 3)
    from scipy.spatial import cKDTree

    nn = cKDTree(a.points).query(a.points, 2)[0][:, 1]
    area = 4 * np.pi * 0.8**2
    r = np.sqrt(area / (2 * np.sqrt(3) * 2000))  # densest-packing radius for 2,000 disks
    if sampling == "poisson":
        assert nn.min() > 0.5 * r and nn.std() / nn.mean() < 0.25
    else:  # i.i.d. points: some nearly coincide
        assert nn.min() < 0.2 * r


def test_sample_elimination_keeps_count_and_is_deterministic():
    rng = np.random.default_rng(0)
    pts = rng.random((4000, 3)) * [1.0, 1.0, 0.0]  # a unit square
    k = sample_elimination(pts, 1000, area=1.0)
    assert len(k) == 1000 and np.array_equal(k, np.unique(k))
    assert np.array_equal(k, sample_elimination(pts, 1000, area=1.0))
    assert np.array_equal(sample_elimination(pts[:10], 20, area=1.0), np.arange(10))


def test_formats_npz_npy_pkl_glb_and_clouds(dirty_mm_mesh, tmp_path):
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    np.savez(tmp_path / "m.npz", vertices=v, faces=f)
    np.save(tmp_path / "c.npy", v)
    with open(tmp_path / "m.pkl", "wb") as fh:  # a 4D-DRESS Meshes_pkl-like dict
        pickle.dump({"vertices": v, "faces": f, "normals": v.astype(np.float32), "uvs": None}, fh)
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(v, f, process=False), transform=trimesh.transformations.translation_matrix([0, 1, 0]))
    scene.export(tmp_path / "m.glb")
    ref = prepare_scan(tmp_path / "m.npz", num_points=500, seed=1)
    assert len(ref.mesh[1]) == len(f)
    assert np.array_equal(prepare_scan(tmp_path / "m.pkl", num_points=500, seed=1).points, ref.points)
    glb = prepare_scan(tmp_path / "m.glb", num_points=500, seed=1)
    assert abs(glb.points[:, 1].mean() - 1.0) < 0.05  # the node transform is applied
    cloud = prepare_scan(tmp_path / "c.npy", num_points=100, seed=1, units="cm")
    assert cloud.mesh is None and cloud.normals is None and cloud.points.shape == (100, 3)
    assert np.allclose(np.linalg.norm(cloud.points, axis=1), 0.005, atol=1e-6)
    assert np.array_equal(prepare_scan(v, num_points=100, seed=1, sampling="area").points,
                          prepare_scan(v, num_points=100, seed=1, sampling="area").points)
    assert prepare_scan(v, num_points=10_000).points.shape == (len(v), 3)  # fewer points than asked: all of them


def test_bad_inputs_name_the_file_and_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="scan not found: .*nope.ply"):
        prepare_scan(tmp_path / "nope.ply")
    np.savez(tmp_path / "bad.npz", verts=np.zeros((3, 3)), faces=np.array([[0, 1, 5]]))
    with pytest.raises(ValueError, match=r"bad.npz: faces index vertices outside"):
        prepare_scan(tmp_path / "bad.npz")
    np.savez(tmp_path / "nov.npz", colors=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"nov.npz: no vertex field"):
        prepare_scan(tmp_path / "nov.npz")
    with pytest.raises(ValueError, match="units must be one of"):
        prepare_scan(np.zeros((5, 3)), units="inch")
    with pytest.raises(ValueError, match="sampling must be one of"):
        prepare_scan(np.zeros((5, 3)), sampling="grid")
    (tmp_path / "x.xyz").write_text("0 0 0\n")
    with pytest.raises(ValueError, match=r"x.xyz: unknown scan file type"):
        prepare_scan(tmp_path / "x.xyz")


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned",))


def test_malicious_pickle_scan_is_refused(tmp_path):
    with open(tmp_path / "evil.pkl", "wb") as fh:
        pickle.dump({"vertices": _Evil()}, fh)
    with pytest.raises(UnsafeModelFileError, match=r"evil.pkl: refusing to load 'posix.system'"):
        prepare_scan(tmp_path / "evil.pkl")


def test_generated_non_manifold_clothed_mesh_keeps_its_garments(synth_cape_mini):
    """A synthetic clothed mesh (body skin, garments, hair and shoes: overlapping open pieces) loses
    only tiny debris (the eyeballs' closed shells), never a garment."""
    from omnifit_eval.datasets import load_split

    sample = load_split("synth-cape-v1-mini", root=synth_cape_mini, verify="manifest")[0]
    v, f = sample.surface
    s = prepare_scan((v, f), num_points=2000, seed=0)
    assert s.report["faces_out"] >= 0.99 * len(f)
    assert s.report["merged_vertices"] == 0 and s.report["duplicate_faces"] == 0
    lo, hi = s.mesh[0].min(0), s.mesh[0].max(0)
    assert np.allclose(lo, v.min(0), atol=1e-6) and np.allclose(hi, v.max(0), atol=1e-6)


def test_the_old_module_path_warns_and_gives_the_same_objects():
    """``omnifit_data.scan`` (the path the README used to show) still imports, with a DeprecationWarning."""
    import importlib
    import sys

    sys.modules.pop("omnifit_data.scan", None)
    with pytest.warns(DeprecationWarning, match="omnifit_data.scanprep"):
        old = importlib.import_module("omnifit_data.scan")
    assert old.prepare_scan is prepare_scan and old.UNIT_SCALE is UNIT_SCALE
    assert set(old.__all__) == set(importlib.import_module("omnifit_data.scanprep").__all__)
