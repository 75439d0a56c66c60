"""Scan files as people have them: each format written by a real writer (trimesh's exporters) or by
hand in the published format with its quirks, read back by :func:`prepare_scan` / :func:`load_geometry`;
broken files give one line naming the file; the vectorised cleaning and farthest-point sampling equal
the pymeshlab filters and the plain loop they replace."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh
from PIL import Image

from omnifit_data.body.landmarks import farthest_point_sampling
from omnifit_data.fps import farthest_point_sampling_grid
from omnifit_data.meshclean import clean_mesh_fast, clean_mesh_meshlab
from omnifit_data.scanprep import load_geometry, prepare_scan


def _tri_set(v: np.ndarray, f: np.ndarray) -> set[tuple]:
    """Triangles as sets of rounded corner coordinates, each rotated to start at its smallest corner
    (orientation kept): equal for any vertex order or duplication."""
    out = set()
    for t in np.round(np.asarray(v)[np.asarray(f)], 6):
        corners = [tuple(c) for c in t]
        k = corners.index(min(corners))
        out.add(tuple(corners[k:] + corners[:k]))
    return out


def _cylinder_quads(nu: int = 12, nv: int = 5, r: float = 0.15, h: float = 1.6):
    """A closed cylinder (a torso stand-in) made of quads with two nu-gon caps: (vertices, quads, caps)."""
    ang = 2 * np.pi * np.arange(nu) / nu
    rings = [np.c_[r * np.cos(ang), r * np.sin(ang), np.full(nu, z)] for z in np.linspace(0, h, nv)]
    v = np.concatenate(rings)
    quads = [[j * nu + i, j * nu + (i + 1) % nu, (j + 1) * nu + (i + 1) % nu, (j + 1) * nu + i]
             for j in range(nv - 1) for i in range(nu)]
    caps = [list(range(nu))[::-1], [(nv - 1) * nu + i for i in range(nu)]]
    return v, quads, caps


def _fan(polys) -> np.ndarray:
    return np.array([[p[0], p[k], p[k + 1]] for p in polys for k in range(1, len(p) - 1)])


# ---------------------------------------------------------------------------------------------
# OBJ
# ---------------------------------------------------------------------------------------------
def test_textured_obj_from_trimesh_with_mtl_and_png_and_without_them(tmp_path):
    """trimesh writes a scene of two textured meshes as OBJ + .mtl + PNGs (a Scene when trimesh reads it
    back); one mesh comes out, placed as in the scene, and the same with the .mtl and images deleted."""
    parts = []
    for k, (radius, shift) in enumerate([(0.3, [0, 0, 1.0]), (0.12, [0, 0, 1.55])]):
        m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
        uv = np.c_[np.arctan2(m.vertices[:, 1], m.vertices[:, 0]) / (2 * np.pi) + 0.5, m.vertices[:, 2] / radius * 0.5 + 0.5]
        img = Image.new("RGB", (16, 16), (200, 120 + 40 * k, 90))
        m.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.SimpleMaterial(image=img))
        m.apply_translation(shift)
        parts.append(m)
    scene = trimesh.Scene(parts)
    path = tmp_path / "avatar.obj"
    scene.export(path)
    assert sorted(p.suffix for p in tmp_path.iterdir()).count(".png") == 2 and (tmp_path / "material.mtl").exists()
    assert isinstance(trimesh.load(path), trimesh.Scene)  # trimesh itself gives several geometries
    expected = set().union(*(_tri_set(m.vertices, m.faces) for m in parts))

    v, f, _ = load_geometry(path)
    assert _tri_set(v, f) == expected
    s = prepare_scan(path, num_points=800, seed=0)
    assert s.report["format"] == "obj" and s.report["materials"] == 2
    assert s.report["components_out"] == 2 and s.report["faces_out"] == sum(len(m.faces) for m in parts)
    for p in tmp_path.iterdir():
        if p.suffix in (".mtl", ".png"):
            p.unlink()
    again = prepare_scan(path, num_points=800, seed=0)
    assert np.array_equal(again.points, s.points)


def test_hand_written_obj_groups_polygons_corner_forms_and_relative_indices(tmp_path):
    """An OBJ as exporters write it: mtllib to a missing file, o/g/usemtl/s lines, comments, vt and vn,
    corners as v, v/vt, v//vn and v/vt/vn, quads and 12-gon caps, CRLF line ends, a continuation line,
    and objects whose faces use negative indices right after their own vertices, followed by more
    vertices (so -1 is the last vertex read so far, not the file's last: trimesh reads these wrong)."""
    v, quads, caps = _cylinder_quads()
    head = _cylinder_quads()[0] * 0.4 + [0, 0, 1.9]
    hand = _cylinder_quads()[0] * 0.2 + [0.5, 0, 1.0]
    n = len(head)
    lines = ["# exported by ScanStudio 3.2", "mtllib missing.mtl", "o head"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in head]
    lines += ["vt 0.5 0.5", "vt 0.25 0.75", "vn 0 0 1", "usemtl skin"]
    for q in quads:  # relative indices: -n is the head's first vertex
        lines.append("f " + " ".join(f"{a - n}//1" for a in q))
    lines += ["o torso"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v] + ["g sides", "s 1"]
    forms = ["{a}", "{a}/1", "{a}//1", "{a}/2/1"]
    for k, q in enumerate(quads):  # absolute indices, after the head's n vertices
        lines.append("f " + " ".join(forms[(k + i) % 4].format(a=n + a + 1) for i, a in enumerate(q)))
    lines += ["g caps", "usemtl cloth", "f " + " ".join(str(n + a + 1) for a in caps[0]),
              "f " + " ".join(f"{n + a + 1}/1/1" for a in caps[1][:6]) + " \\",
              " ".join(f"{n + a + 1}/1/1" for a in caps[1][6:])]
    lines += ["o hand"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in hand]
    lines += ["f " + " ".join(f"{a - n}/2/1" for a in q) for q in quads]
    path = tmp_path / "scan.obj"
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())

    g, f, _ = load_geometry(path)
    tri_body = _fan(quads + caps)
    assert _tri_set(g, f) == _tri_set(v, tri_body) | _tri_set(head, _fan(quads)) | _tri_set(hand, _fan(quads))
    assert len(f) == len(tri_body) + 4 * len(quads)
    rep = prepare_scan(path, num_points=500).report
    assert rep["relative_indices"] and rep["materials"] == 2 and rep["components_out"] == 3
    assert rep["polygons_triangulated"] == 3 * len(quads) + 2 and rep["vertex_colors"] is False


def test_obj_vertex_colours_and_point_cloud_obj(tmp_path):
    # vertex colours, and a byte-order mark before the first vertex (as some Windows tools write)
    (tmp_path / "c.obj").write_bytes(b"\xef\xbb\xbfv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nf 1 2 3\n")
    s = prepare_scan(tmp_path / "c.obj", num_points=50)
    assert s.report["vertex_colors"] is True and len(s.mesh[1]) == 1
    pts = np.random.default_rng(0).random((300, 3))
    (tmp_path / "cloud.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in pts))
    c = prepare_scan(tmp_path / "cloud.obj", num_points=100, sampling="area", seed=2)
    assert c.mesh is None and c.points.shape == (100, 3)
    assert np.isin(c.points, pts.astype(np.float32)).all()


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 9\n", r"bad.obj: line 6: a face points past the 4 vertices \(index 9"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", r"bad.obj: line 4: vertex index 0 \(OBJ indices count from 1\)"),
    ("v 0 0 0\nv 1 0 0\nf -3 -2 -1\nv 0 1 0\n", r"bad.obj: line 3: a face points past the 2 vertices read before it"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", r"bad.obj: line 4: a face with 2 vertices"),
    ("v 0 0 0\nv 1 0\n", r"bad.obj: line 2: a vertex with 2 coordinates"),
    ("v 0 0 0\nv 1 x 0\nv 0 1 0\n", r"bad.obj: line 2: cannot read this vertex line: 'v 1 x 0'"),
    ("# nothing but a comment\nmtllib a.mtl\n", r"bad.obj: no vertices"),
    ("", r"bad.obj: empty file \(0 bytes\)"),
    ("\n  \n", r"bad.obj: empty file"),
])
def test_bad_obj_is_one_line_naming_file_and_line(tmp_path, text, message):
    (tmp_path / "bad.obj").write_text(text)
    with pytest.raises(ValueError, match=message) as e:
        prepare_scan(tmp_path / "bad.obj")
    assert "\n" not in str(e.value)


def test_binary_data_named_obj(tmp_path):
    (tmp_path / "bad.obj").write_bytes(trimesh.creation.box().export(file_type="glb"))
    with pytest.raises(ValueError, match=r"bad.obj: not a text OBJ file"):
        load_geometry(tmp_path / "bad.obj")


# ---------------------------------------------------------------------------------------------
# PLY
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_with_colours_and_normals(tmp_path, encoding):
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    rgba = np.c_[np.random.default_rng(0).integers(0, 256, (len(ico.vertices), 3)), np.full(len(ico.vertices), 255)]
    m = trimesh.Trimesh(ico.vertices, ico.faces, vertex_colors=rgba.astype(np.uint8), vertex_normals=ico.vertex_normals,
                        process=False)
    path = tmp_path / f"{encoding}.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(m, encoding=encoding, vertex_normal=True))
    assert b"property float nx" in path.read_bytes()[:500] and b"property uchar red" in path.read_bytes()[:500]
    v, f, _ = load_geometry(path)
    assert np.allclose(v, ico.vertices, atol=1e-6) and np.array_equal(f, ico.faces)
    s = prepare_scan(path, num_points=400)
    assert s.report["format"] == "ply" and s.report["vertex_colors"] and s.report["vertex_normals"]
    assert s.mesh is not None and len(s.mesh[1]) == len(ico.faces)


def test_hand_written_ascii_ply_with_scanner_quirks(tmp_path):
    """Double coordinates, normals, colours, an extra scalar, 'vertex_index' (not 'vertex_indices'),
    a quad, comments and CRLF line ends."""
    header = ["ply", "format ascii 1.0", "comment Artec Studio export", "obj_info units mm", "element vertex 5",
              "property double x", "property double y", "property double z", "property float nx", "property float ny",
              "property float nz", "property uchar red", "property uchar green", "property uchar blue",
              "property float scalar_Quality", "element face 2", "property list uchar int vertex_index", "end_header"]
    verts = [[0, 0, 0], [1000, 0, 0], [1000, 1000, 0], [0, 1000, 0], [500, 500, 800]]
    rows = [f"{x} {y} {z} 0 0 1 200 180 160 0.9" for x, y, z in verts] + ["4 0 1 2 3", "3 0 1 4"]
    path = tmp_path / "artec.ply"
    path.write_bytes(("\r\n".join(header + rows) + "\r\n").encode())
    v, f, _ = load_geometry(path)
    assert np.array_equal(v, verts)
    assert _tri_set(v, f) == _tri_set(np.array(verts), np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]]))
    s = prepare_scan(path, num_points=200, units="mm")
    assert np.abs(s.points).max() <= 1.0 + 1e-6 and s.report["vertex_colors"]


def test_point_cloud_ply_binary_with_normals_and_ascii_with_zero_faces(tmp_path):
    rng = np.random.default_rng(1)
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pts = 0.9 * n  # a sphere sampled as a depth sensor would: points and their normals, no faces
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 2000\nproperty float x\nproperty float y\n"
              b"property float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\n"
              b"property uchar green\nproperty uchar blue\nend_header\n")
    rec = np.zeros(2000, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    rec["p"], rec["n"], rec["c"] = pts, n, 128
    (tmp_path / "cloud.ply").write_bytes(header + rec.tobytes())
    s = prepare_scan(tmp_path / "cloud.ply", num_points=500, seed=4)
    assert s.mesh is None and s.points.shape == (500, 3)
    assert s.report["normals_from_file"] and s.report["vertex_colors"]
    assert np.allclose(s.normals, s.points / np.linalg.norm(s.points, axis=1, keepdims=True), atol=1e-5)
    ascii_ = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
             "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    (tmp_path / "three.ply").write_text(ascii_)
    c = prepare_scan(tmp_path / "three.ply")
    assert c.mesh is None and c.normals is None and c.points.shape == (3, 3)
    pc = trimesh.PointCloud(pts, colors=np.tile([0, 255, 0, 255], (len(pts), 1)))  # trimesh's own cloud export
    (tmp_path / "tm.ply").write_bytes(trimesh.exchange.ply.export_ply(pc))
    assert load_geometry(tmp_path / "tm.ply")[1] is None


def test_bad_ply_files_are_named(tmp_path):
    ico = trimesh.creation.icosphere(subdivisions=2)
    blob = trimesh.exchange.ply.export_ply(ico, encoding="binary")
    text = trimesh.exchange.ply.export_ply(ico, encoding="ascii")
    cases = {
        "empty.ply": (b"", r"empty.ply: empty file \(0 bytes\)"),
        "cut.ply": (blob[: int(len(blob) * 0.6)], r"cut.ply: truncated or damaged binary little endian PLY "
                                                    r"\(the header declares 162 vertices and 320 faces"),
        "cut_ascii.ply": (text[: int(len(text) * 0.8)], r"cut_ascii.ply: truncated PLY \(the header declares 162 vertices "
                                                         r"and 320 faces.*but holds \d+ vertices and \d+ faces\)"),
        "header.ply": (blob[:60], r"header.ply: truncated PLY header \(no 'end_header' line\)"),
        "notply.ply": (b"solid cube\nfacet normal 0 0 1\n", r"notply.ply: not a PLY file \(it starts with b'solid cube"),
        "oob.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
                    r"oob.ply: faces index vertices outside \[0, 2\]: face 0 is \[0, 1, 7\]"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=message) as e:
            prepare_scan(tmp_path / name)
        assert "\n" not in str(e.value), name


# ---------------------------------------------------------------------------------------------
# scenes: several meshes in one file
# ---------------------------------------------------------------------------------------------
def test_glb_scene_nested_transforms_and_instances_are_joined(tmp_path):
    """A GLB with a parent node (translated and rotated), two children under it (one scaled), and one mesh
    used by two nodes: every instance comes out, in world coordinates."""
    T = trimesh.transformations
    torso = trimesh.creation.box(extents=[0.4, 0.25, 0.7])
    arm = trimesh.creation.cylinder(radius=0.05, height=0.6, sections=12)
    head = trimesh.creation.icosphere(subdivisions=2, radius=0.11)
    root = T.translation_matrix([0.2, -0.1, 1.1]) @ T.rotation_matrix(np.pi / 2, [0, 0, 1])
    left = T.translation_matrix([0.3, 0, 0.05])
    right = T.translation_matrix([-0.3, 0, 0.05])
    up = T.translation_matrix([0, 0, 0.5]) @ T.scale_matrix(1.2)
    scene = trimesh.Scene()
    scene.add_geometry(torso, node_name="torso", geom_name="torso", transform=root)
    scene.add_geometry(arm, node_name="arm_l", geom_name="arm", parent_node_name="torso", transform=left)
    scene.graph.update(frame_to="arm_r", frame_from="torso", matrix=right, geometry="arm")
    scene.add_geometry(head, node_name="head", geom_name="head", parent_node_name="torso", transform=up)
    path = tmp_path / "avatar.glb"
    path.write_bytes(scene.export(file_type="glb"))

    expected = set()
    for mesh, world in [(torso, root), (arm, root @ left), (arm, root @ right), (head, root @ up)]:
        expected |= _tri_set(trimesh.transform_points(mesh.vertices, world), mesh.faces)
    v, f, _ = load_geometry(path)
    assert _tri_set(v, f) == expected
    s = prepare_scan(path, num_points=1000, seed=0)
    assert s.report["format"] == "glb" and s.report["meshes_joined"] == 4 and s.report["components_out"] == 4


def test_several_meshes_in_one_ply_and_stl_soup(tmp_path):
    """Two meshes concatenated into one PLY (how many tools write a scene) and a binary STL (a triangle
    soup: every face its own three vertices): the cleaning merges the soup back."""
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.3).apply_translation([0, 0, 1.0])
    both = trimesh.util.concatenate([a, b])
    both.export(tmp_path / "two.ply")
    s = prepare_scan(tmp_path / "two.ply", num_points=300)
    assert s.report["components_out"] == 2 and s.report["faces_out"] == 2 * len(a.faces)
    a.export(tmp_path / "soup.stl")
    st = prepare_scan(tmp_path / "soup.stl", num_points=300)
    assert st.report["vertices_in"] == 3 * len(a.faces) and st.report["vertices_out"] == len(a.vertices)


# ---------------------------------------------------------------------------------------------
# point clouds as arrays
# ---------------------------------------------------------------------------------------------
def test_npy_npz_clouds_nx6_structured_and_normals(tmp_path):
    rng = np.random.default_rng(2)
    n = rng.normal(size=(1500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    xyz = 0.5 * n + [0, 0, 1]
    rgb = rng.integers(0, 256, (1500, 3)).astype(np.float64)
    np.save(tmp_path / "xyzrgb.npy", np.c_[xyz, rgb])
    np.save(tmp_path / "xyzn.npy", np.c_[xyz, n].astype(np.float32))
    np.save(tmp_path / "xyz.npy", xyz)
    rec = np.zeros(1500, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    np.save(tmp_path / "table.npy", rec)
    np.savez(tmp_path / "pts.npz", points=xyz, normals=n)

    ref = prepare_scan(tmp_path / "xyz.npy", num_points=400, seed=1)
    c = prepare_scan(tmp_path / "xyzrgb.npy", num_points=400, seed=1)
    assert np.array_equal(c.points, ref.points) and c.normals is None
    assert c.report["xyz_of_columns"] == 6 and c.report["extra_columns"] == "colors"
    cn = prepare_scan(tmp_path / "xyzn.npy", num_points=400, seed=1)
    assert cn.report["extra_columns"] == "normals" and cn.report["normals_from_file"]
    assert np.allclose(cn.normals, (cn.points - [0, 0, 1]) / 0.5, atol=1e-5)
    t = prepare_scan(tmp_path / "table.npy", num_points=400, seed=1)
    assert t.report["xyz_from_fields"] and np.allclose(t.points, ref.points, atol=1e-6)
    z = prepare_scan(tmp_path / "pts.npz", num_points=400, seed=1)
    assert np.array_equal(z.points, ref.points) and np.allclose(np.linalg.norm(z.normals, axis=1), 1, atol=1e-6)


@pytest.mark.parametrize("shape, message", [
    ((500, 4), r"points has shape \[500, 4\]: Nx4: which columns are xyz is ambiguous"),
    ((3, 500), r"points has shape \[3, 500\]: 3xN: transposed\? save it as Nx3"),
    ((1, 500, 3), r"points has shape \[1, 500, 3\]: a batch of one cloud"),
    ((40, 3, 3), r"points has shape \[40, 3, 3\]: \[F,3,3\] triangle corners\?"),
    ((0, 3), r"points has shape \[0, 3\]"),
])
def test_ambiguous_clouds_are_refused(tmp_path, shape, message):
    np.save(tmp_path / "a.npy", np.zeros(shape))
    with pytest.raises(ValueError, match="a.npy: " + message):
        prepare_scan(tmp_path / "a.npy")


def test_npz_faces_quirks_and_missing_fields(tmp_path):
    box = trimesh.creation.box()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    np.savez(tmp_path / "float_faces.npz", vertices=v, faces=f.astype(np.float64))  # MATLAB-style
    assert np.array_equal(load_geometry(tmp_path / "float_faces.npz")[1], f)
    np.savez(tmp_path / "one_based.npz", vertices=v, faces=f + 1)
    with pytest.raises(ValueError, match=r"one_based.npz: faces index vertices outside \[0, 7\].*\(1-based indices\?"):
        load_geometry(tmp_path / "one_based.npz")
    quads = np.array([[0, 1, 3, 2]])
    np.savez(tmp_path / "quad.npz", vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), faces=quads)
    qv, qf, _ = load_geometry(tmp_path / "quad.npz")
    assert qf.tolist() == [[0, 1, 3], [0, 3, 2]]
    np.savez(tmp_path / "nov.npz", colors=np.zeros((3, 3)), uv=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"nov.npz: no vertex field \(looked for .*found \['colors', 'uv'\]\)"):
        load_geometry(tmp_path / "nov.npz")
    np.savez(tmp_path / "half.npz", vertices=v, faces=np.array([[0, 1, 2.5]]))
    with pytest.raises(ValueError, match=r"half.npz: faces must be integer vertex indices"):
        load_geometry(tmp_path / "half.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.npz: empty file"):
        load_geometry(tmp_path / "empty.npz")


def test_non_finite_points_are_dropped_and_reported(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.random((1000, 3))
    pts[::10] = np.nan  # an organised depth image's missing returns
    np.save(tmp_path / "depth.npy", pts)
    s = prepare_scan(tmp_path / "depth.npy", num_points=5000)
    assert s.points.shape == (900, 3) and s.report["non_finite_dropped"] == 100
    ico = trimesh.creation.icosphere(subdivisions=2)
    v = np.array(ico.vertices)
    v[0] = np.inf
    m = prepare_scan((v, ico.faces), num_points=100)
    assert m.report["non_finite_dropped"] == 1 and m.report["non_finite_faces_dropped"] == 5
    np.save(tmp_path / "none.npy", np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match=r"none.npy: every one of the 5 vertices/points has a non-finite coordinate"):
        prepare_scan(tmp_path / "none.npy")


# ---------------------------------------------------------------------------------------------
# the fast paths equal what they replace
# ---------------------------------------------------------------------------------------------
def _dirty_meshes():
    rng = np.random.default_rng(0)
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    soup = v[f].reshape(-1, 3)
    frag = np.asarray(trimesh.creation.icosphere(subdivisions=1, radius=0.015).vertices) + [2.0, 0, 0]
    yield "soup + duplicates + fragment", np.concatenate([soup, frag]), np.concatenate(
        [np.arange(len(soup)).reshape(-1, 3), np.arange(30).reshape(-1, 3), f[:1] * 0 + [len(soup), len(soup) + 1, len(soup) + 2]])
    base = rng.random((800, 3))
    jit = np.concatenate([base, base + rng.normal(scale=4e-6, size=base.shape), base + rng.normal(scale=6e-6, size=base.shape)])
    yield "clusters near the merge distance", jit, rng.integers(0, len(jit), size=(2000, 3))
    line = np.zeros((120, 3))
    line[:, 0] = np.arange(120) * 0.8e-5  # a chain: each vertex within the merge distance of the next
    yield "merge chain", np.concatenate([line, rng.random((30, 3))]), np.stack([np.arange(118), np.arange(1, 119), np.full(118, 130)], 1)
    yield "unreferenced far vertex", np.concatenate([v, v * 0.05 + [3, 0, 0], [[10, 10, 10]]]), np.concatenate([f, f + len(v)])
    yield "no unreferenced vertex", np.concatenate([v, v * 0.05 + [3, 0, 0]]), np.concatenate([f, f + len(v)])
    yield "null and degenerate faces", np.concatenate([v, [[0, 0, 0], [1, 1, 1], [2, 2, 2]]]), np.concatenate(
        [f, [[len(v), len(v) + 1, len(v) + 2], [0, 0, 1]]])
    yield "non-manifold bowtie and fins", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [1, 1, 1.0]]), \
        np.array([[0, 1, 2], [0, 3, 4], [0, 1, 5], [0, 1, 6]])
    yield "duplicate faces, flipped and rotated", v, np.concatenate([f, f[:, ::-1], f[rng.permutation(len(f))[:200]][:, [1, 2, 0]]])
    perm = rng.permutation(len(soup))
    yield "shuffled soup", soup[perm], np.argsort(perm)[np.arange(len(soup)).reshape(-1, 3)]


def test_vectorised_cleaning_equals_the_pymeshlab_filters():
    for name, v, f in _dirty_meshes():
        for kw in ({}, {"merge_distance": 0.0}, {"debris": 0.0}, {"debris": 0.5}):
            a, b = clean_mesh_meshlab(v, f, **kw), clean_mesh_fast(v, f, **kw)
            assert a[2] == b[2], (name, kw)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), (name, kw)


def test_grid_farthest_point_sampling_equals_the_plain_loop():
    rng = np.random.default_rng(5)
    lattice = np.stack(np.meshgrid(*[np.arange(12.0)] * 3, indexing="ij"), -1).reshape(-1, 3)  # ties everywhere
    clouds = [rng.normal(size=(3000, 3)), lattice, np.c_[rng.random((4000, 2)), np.zeros(4000)],
              np.repeat(rng.random((200, 3)), 4, axis=0), np.r_[rng.normal(size=(4000, 3)) * 0.01, rng.normal(size=(3, 3)) * 5],
              np.ones((20, 3))]
    for pts in clouds:
        for k in sorted({1, min(len(pts), 5), min(len(pts), 200)}):
            for seed in (0, 7):
                assert np.array_equal(farthest_point_sampling_grid(pts, k, seed=seed), farthest_point_sampling(pts, k, seed=seed))


# ---------------------------------------------------------------------------------------------
# very large scans
# ---------------------------------------------------------------------------------------------
def _grid_ellipsoid(nu: int, nv: int):
    """A body-sized closed ellipsoid as a grid (nu * nv vertices, 2 nu (nv - 1) faces); the rings next to
    the poles are closer than the merge distance, as a scanner's pinched regions are."""
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    w = np.linspace(1e-3, np.pi - 1e-3, nv)
    U, W = np.meshgrid(u, w, indexing="ij")
    v = np.stack([0.25 * np.cos(U) * np.sin(W), 0.15 * np.sin(U) * np.sin(W), 0.9 * np.cos(W) + 0.9], -1).reshape(-1, 3)
    i, j = np.arange(nu)[:, None], np.arange(nv - 1)[None, :]
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    f = np.concatenate([np.stack([a, b, b + 1], -1).reshape(-1, 3), np.stack([a, b + 1, a + 1], -1).reshape(-1, 3)])
    return v, f


@pytest.mark.slow
def test_million_vertex_scan_and_two_million_point_cloud(tmp_path):
    """prepare_scan on a 1M-vertex / 2M-face binary PLY and a 2M-point cloud, in seconds of CPU; the
    cleaning equals pymeshlab's at that size too."""
    v, f = _grid_ellipsoid(1000, 1001)
    assert len(v) >= 1_000_000 and len(f) == 2_000_000
    path = tmp_path / "big.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(v, f, process=False), encoding="binary"))
    for sampling in ("area", "poisson"):
        t = time.process_time()
        s = prepare_scan(path, num_points=5000, seed=0, sampling=sampling)
        cpu = time.process_time() - t
        assert s.points.shape == (5000, 3) and s.report["faces_out"] > 1_990_000 and s.report["components_out"] == 1
        assert cpu < 30.0, (sampling, cpu)  # pymeshlab's filters alone took ~12 CPU-seconds here
    ref = clean_mesh_meshlab(v, f)
    fast = clean_mesh_fast(v, f)
    assert ref[2] == fast[2] and np.array_equal(ref[0], fast[0]) and np.array_equal(ref[1], fast[1])

    rng = np.random.default_rng(0)
    from omnifit_data.synth.surface import sample_surface

    cloud = sample_surface(v, f, 2_000_000, rng).points + rng.normal(scale=0.002, size=(2_000_000, 3))
    np.save(tmp_path / "cloud.npy", cloud.astype(np.float32))
    for sampling in ("area", "poisson"):
        t = time.process_time()
        c = prepare_scan(tmp_path / "cloud.npy", num_points=5000, seed=0, sampling=sampling)
        cpu = time.process_time() - t
        assert c.points.shape == (5000, 3) and c.mesh is None
        assert cpu < 30.0, (sampling, cpu)  # the plain farthest-point loop: ~7 CPU-minutes
