"""Mesh and point-cloud files (omnifit_data.meshfiles): vertex order, colours, formats, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from omnifit_data.meshfiles import write_mesh, write_point_ply


def _mesh(rng):
    v = rng.standard_normal((30, 3)).astype(np.float32)
    f = np.concatenate([rng.permutation(30).reshape(10, 3), [rng.permutation(30)[:3] for _ in range(10)]])
    return v, f  # every vertex on a face: a reader may drop unreferenced ones


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_a_mesh_reads_back_in_its_vertex_order(tmp_path, suffix):
    v, f = _mesh(np.random.default_rng(0))
    path = write_mesh(tmp_path / f"m{suffix}", v, f)
    back = trimesh.load(path, process=False)
    assert np.allclose(back.vertices, v, atol=1e-6) and np.array_equal(back.faces, f)
    assert [p.name for p in tmp_path.iterdir()] == [f"m{suffix}"]  # no temporary left


def test_ply_keeps_vertex_colours_and_other_formats_are_refused(tmp_path):
    rng = np.random.default_rng(1)
    v, f = _mesh(rng)
    c = rng.integers(0, 256, (30, 4)).astype(np.uint8)
    back = trimesh.load(write_mesh(tmp_path / "c.ply", v, f, vertex_colors=c), process=False)
    assert np.array_equal(back.visual.vertex_colors, c)
    with pytest.raises(ValueError, match=r"m\.stl: mesh format must be \.obj or \.ply"):
        write_mesh(tmp_path / "m.stl", v, f)


def test_point_ply_holds_points_normals_and_colours(tmp_path):
    rng = np.random.default_rng(2)
    p = rng.standard_normal((50, 3)).astype(np.float32)
    n = rng.standard_normal((50, 3)).astype(np.float32)
    c = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    path = write_point_ply(tmp_path / "p.ply", p, n, c)
    header, body = path.read_bytes().split(b"end_header\n", 1)
    assert b"element vertex 50" in header and b"property float nx" in header and b"property uchar red" in header
    rec = np.frombuffer(body, dtype=[(k, "<f4") for k in ("x", "y", "z", "nx", "ny", "nz")] + [(k, "u1") for k in ("red", "green", "blue")])
    assert np.array_equal(np.stack([rec["x"], rec["y"], rec["z"]], 1), p)
    assert np.array_equal(np.stack([rec["nx"], rec["ny"], rec["nz"]], 1), n)
    assert np.array_equal(np.stack([rec["red"], rec["green"], rec["blue"]], 1), c)
