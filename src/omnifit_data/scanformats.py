"""Readers of scan files as people have them, for :func:`omnifit_data.scanprep.load_geometry`.

Each reader returns a :class:`Geometry` (vertices, triangles or None for a point cloud, the file's own
normals of a cloud, and what it found), or raises one ``ValueError`` line naming the file and what is
wrong with it.

- **OBJ** (:func:`read_obj`, our own reader): ``v`` lines (``x y z``, ``x y z w``, or ``x y z r g b``
  vertex colours), ``f`` lines with ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` corners, polygons
  (fan-triangulated), negative indices relative to the vertices read so far (as the OBJ spec says;
  trimesh resolves them from the end of the file, which breaks files that write each object's
  vertices before its faces), ``\\`` line continuations, CRLF line ends, a UTF-8 byte-order mark,
  comments. ``vt``/``vn``,
  materials (``mtllib``/``usemtl``), groups and objects are read over: one mesh comes out of the whole
  file, so a missing ``.mtl`` or texture image never matters and no texture is decoded. An index 0, or
  one past the vertices, is an error naming the line.
- **PLY** (trimesh): binary (either endianness) or ASCII; faces or none (a point cloud); the vertex
  normals of a cloud are kept; the element counts read are checked against the header's (trimesh
  reads a truncated ASCII file without a word).
- **Scenes** (``.glb``/``.gltf``, ``.off``, ``.stl`` through trimesh): every mesh of a scene, instances
  included, with its node's world transform applied, joined into one (vertex offsets only: textures are
  never merged); a scene of point clouds only gives their points.
- **Arrays** (:func:`as_points`, :func:`as_faces`, shared with ``.npz``/``.npy``/``.pkl`` and arrays passed
  in): Nx3 points; an Nx6 array is xyz followed by three more columns (colours or normals, as
  Open3D's and S3DIS-style exports write them): xyz is taken and the report says so; a structured
  array with ``x``/``y``/``z`` fields (e.g. a PLY vertex table saved with ``np.save``); faces Fx3, or
  Fx4 quads (split in two). Other shapes are refused, with what they look like.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Geometry", "read_obj", "read_ply", "read_trimesh", "as_points", "as_faces", "check_not_empty"]


@dataclasses.dataclass
class Geometry:
    """What a scan file holds.

    Attributes:
        vertices: Vx3 float64 positions (the file's units).
        faces: Fx3 int64 triangles, or None for a point cloud.
        normals: Vx3 float64 unit normals read from a point cloud file, or None.
        info: what the reader found, for :attr:`omnifit_data.scanprep.ScanCloud.report` (JSON values).
    """

    vertices: np.ndarray
    faces: np.ndarray | None
    normals: np.ndarray | None
    info: dict[str, Any]


def check_not_empty(path: Path) -> None:
    """Raise ``<path>: empty file`` for a file of zero bytes or only whitespace."""
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: empty file (0 bytes)")
    if size < 4096:
        head = path.read_bytes()
        if not head.strip():
            raise ValueError(f"{path}: empty file ({size} bytes of whitespace)")


# ---------------------------------------------------------------------------------------------
# OBJ
# ---------------------------------------------------------------------------------------------
def _token_counts(text: np.ndarray, line_starts: np.ndarray) -> np.ndarray:
    """Whitespace-separated tokens on each line of ``text`` (uint8; lines start at ``line_starts``)."""
    word = text > 32
    first = word.copy()
    first[1:] &= ~word[:-1]
    return np.add.reduceat(first.view(np.uint8), line_starts, dtype=np.int64)


def _select_lines(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, which: np.ndarray) -> tuple[bytes, np.ndarray]:
    """The bytes of the lines ``which`` (each with its newline), and where each starts in them."""
    lens = ends - starts + 1  # the lines tile the buffer: each runs to its newline
    text = arr[np.repeat(which, lens)].tobytes()
    sel = lens[which]
    off = np.zeros(len(sel), np.int64)
    np.cumsum(sel[:-1], out=off[1:])
    return text, off


def _parse(text: bytes, dtype: type) -> np.ndarray | None:
    """Every whitespace-separated number of ``text``, or None where one cannot be read."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy < 2.3 only warns on unreadable text
        try:
            return np.fromstring(text, dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _first_bad_line(path: Path, lines: list[tuple[int, bytes]], kind: str, parse) -> str:
    for number, text in lines:
        try:
            parse(text)
        except ValueError:
            return f"{path}: line {number}: cannot read this {kind} line: {text.decode('utf-8', 'replace').strip()[:80]!r}"
    return f"{path}: cannot read its {kind} lines"


def read_obj(path: str | Path) -> Geometry:
    """A Wavefront OBJ file as one mesh, or a point cloud when it has no faces (module doc)."""
    path = Path(path)
    check_not_empty(path)
    data = path.read_bytes()
    if b"\0" in data[:65536]:
        raise ValueError(f"{path}: not a text OBJ file (it holds binary data)")
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark (Windows tools)
        data = data[3:]
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    if b"\\\n" in data or b"\\ \n" in data:
        data = re.sub(rb"\\[ \t]*\n", b" ", data)
    if not data.endswith(b"\n"):
        data += b"\n"
    for _ in range(2):
        arr = np.frombuffer(bytearray(data), np.uint8)
        ends = np.flatnonzero(arr == 10)
        starts = np.concatenate([[0], ends[:-1] + 1])
        pad = np.concatenate([arr, np.zeros(2, np.uint8)])
        c0, c1 = pad[starts], pad[starts + 1]
        if not ((c0 == 32) | (c0 == 9)).any():
            break
        data = re.sub(rb"(?m)^[ \t]+", b"", data)  # indented lines (rare): once, then read again
    c1_ok = ((c1 == 32) | (c1 == 9)) & (ends > starts + 1)
    is_v = (c0 == ord("v")) & c1_ok
    is_f = (c0 == ord("f")) & c1_ok
    nv = int(is_v.sum())
    if nv == 0:
        raise ValueError(f"{path}: no vertices (no 'v x y z' lines): not an OBJ mesh")
    arr[starts[is_v | is_f]] = 32  # the tags become spaces
    line_no = np.flatnonzero(is_v)
    vtext, voff = _select_lines(arr, starts, ends, is_v)
    if b"#" in vtext:
        vtext = re.sub(rb"#[^\n]*", b"", vtext)
        vbytes = np.frombuffer(vtext, np.uint8)
        voff = np.concatenate([[0], np.flatnonzero(vbytes == 10)[:-1] + 1])
    vcount = _token_counts(np.frombuffer(vtext, np.uint8), voff)
    values = _parse(vtext, np.float64) if vcount.sum() else np.zeros(0)
    if values is None or len(values) != vcount.sum() or (vcount < 3).any():
        bad = np.flatnonzero(vcount < 3)
        if len(bad):
            raise ValueError(f"{path}: line {line_no[bad[0]] + 1}: a vertex with {vcount[bad[0]]} coordinates (expected x y z)")
        lines = [(int(n) + 1, data[starts[n]:ends[n]]) for n in line_no]
        raise ValueError(_first_bad_line(path, lines, "vertex", lambda t: [float(x) for x in t.split()[1:]]))
    if (vcount == vcount[0]).all():
        vertices = values.reshape(nv, int(vcount[0]))[:, :3].copy()
    else:
        first = np.concatenate([[0], np.cumsum(vcount)[:-1]])
        vertices = values[first[:, None] + np.arange(3)]
    info: dict[str, Any] = {"format": "obj", "vertex_colors": bool(((vcount == 6) | (vcount == 7)).any())}
    materials = {data[starts[i]:ends[i]].split(maxsplit=1)[-1].strip()
                 for i in np.flatnonzero((c0 == ord("u")) & (c1 == ord("s"))) if data[starts[i]:ends[i]].startswith(b"usemtl")}
    if materials:
        info["materials"] = len(materials)
    nf_lines = int(is_f.sum())
    if nf_lines == 0:
        return Geometry(vertices, None, None, info)

    f_no = np.flatnonzero(is_f)
    ftext, foff = _select_lines(arr, starts, ends, is_f)
    if b"#" in ftext:
        ftext = re.sub(rb"#[^\n]*", b"", ftext)
    if b"/" in ftext:
        ftext = re.sub(rb"/[^ \t\n]*", b"", ftext)  # v/vt/vn -> v
    fbytes = np.frombuffer(ftext, np.uint8)
    foff = np.concatenate([[0], np.flatnonzero(fbytes == 10)[:-1] + 1])
    fcount = _token_counts(fbytes, foff)
    idx = _parse(ftext, np.int64) if fcount.sum() else np.zeros(0, np.int64)
    if idx is None or len(idx) != fcount.sum() or (fcount < 3).any():
        bad = np.flatnonzero(fcount < 3)
        if len(bad):
            raise ValueError(f"{path}: line {f_no[bad[0]] + 1}: a face with {fcount[bad[0]]} vertices (at least 3)")
        lines = [(int(n) + 1, data[starts[n]:ends[n]]) for n in f_no]
        raise ValueError(_first_bad_line(path, lines, "face", lambda t: [int(x.split(b"/")[0]) for x in t.split()[1:]]))
    corner_line = np.repeat(np.arange(nf_lines), fcount)
    if (idx == 0).any():
        k = int(np.flatnonzero(idx == 0)[0])
        raise ValueError(f"{path}: line {f_no[corner_line[k]] + 1}: vertex index 0 (OBJ indices count from 1)")
    written = idx
    neg = written < 0
    idx = written - 1
    limit = np.full(len(idx), nv, np.int64)
    if neg.any():  # relative: -1 is the last vertex read before this line
        v_before = np.cumsum(is_v)[f_no][corner_line]
        idx[neg] = v_before[neg] + written[neg]
        limit = v_before
        info["relative_indices"] = True
    out = (idx < 0) | (idx >= nv)
    if out.any():
        k = int(np.flatnonzero(out)[0])
        which = (f"{int(limit[k])} vertices read before it" if neg[k] else f"{nv} vertices")
        raise ValueError(f"{path}: line {f_no[corner_line[k]] + 1}: a face points past the {which} "
                         f"(index {int(written[k])}; {int(out.sum())} corner{'s' if out.sum() > 1 else ''} out of range in the file)")
    if (fcount == 3).all():
        faces = idx.reshape(-1, 3)
    else:  # polygons: a fan from each one's first corner
        first = np.concatenate([[0], np.cumsum(fcount)[:-1]])
        ntri = fcount - 2
        base = np.repeat(first, ntri)
        j = np.arange(int(ntri.sum())) - np.repeat(np.concatenate([[0], np.cumsum(ntri)[:-1]]), ntri)
        faces = np.stack([idx[base], idx[base + j + 1], idx[base + j + 2]], axis=1)
        info["polygons_triangulated"] = int((fcount > 3).sum())
    return Geometry(vertices, faces.astype(np.int64), None, info)


# ---------------------------------------------------------------------------------------------
# PLY and other trimesh formats
# ---------------------------------------------------------------------------------------------
_PLY_COLOUR = {"red", "green", "blue", "r", "g", "b", "diffuse_red", "diffuse_green", "diffuse_blue"}


def _ply_header(path: Path) -> tuple[str, dict[str, int], dict[str, list[str]]]:
    """``(format, element counts, element property names)`` of a PLY header; one ValueError line otherwise."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise ValueError(f"{path}: not a PLY file (it starts with {head[:16]!r})")
    end = head.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: truncated PLY header (no 'end_header' line)")
    fmt, counts, props, current = "", {}, {}, None
    for line in head[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "format" and len(w) > 1:
            fmt = w[1]
        elif w[0] == "element" and len(w) > 2:
            current = w[1]
            try:
                counts[current] = int(w[2])
            except ValueError:
                raise ValueError(f"{path}: PLY header: element {current} has count {w[2]!r}") from None
            props[current] = []
        elif w[0] == "property" and current is not None and len(w) > 2:
            props[current].append(w[-1])
    return fmt, counts, props


def _rows(element: dict | None) -> int | None:
    """Rows trimesh read for a PLY element (its data: a record array, or a dict of columns from ASCII)."""
    if not element or element.get("data") is None:
        return None
    data = element["data"]
    if isinstance(data, dict):
        return min((len(c) for c in data.values()), default=0)
    return len(data)


def read_ply(path: str | Path) -> Geometry:
    """A PLY mesh or point cloud (module doc)."""
    import trimesh

    path = Path(path)
    check_not_empty(path)
    fmt, counts, props = _ply_header(path)
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if nv == 0:
        raise ValueError(f"{path}: the PLY header declares no vertices")
    what = f"the header declares {nv} vertices and {nf} faces; the file has {path.stat().st_size} bytes"
    try:
        obj = trimesh.load(str(path), file_type="ply", process=False)
    except Exception as e:  # trimesh raises many types for broken files
        if "unexpected length" in str(e) or isinstance(e, IndexError | EOFError):
            raise ValueError(f"{path}: truncated or damaged {fmt.replace('_', ' ')} PLY ({what})") from None
        raise ValueError(f"{path}: cannot read this PLY ({type(e).__name__}: {e})") from None
    raw = getattr(obj, "metadata", {}).get("_ply_raw", {})
    got_v = _rows(raw.get("vertex"))
    got_v = len(obj.vertices) if got_v is None else got_v
    got_f = _rows(raw.get("face"))
    if got_v != nv or (got_f is not None and got_f != nf):
        raise ValueError(f"{path}: truncated PLY ({what}, but holds {got_v} vertices"
                         f"{'' if got_f is None else f' and {got_f} faces'})")
    vprops = set(props.get("vertex", []))
    info: dict[str, Any] = {"format": "ply", "vertex_colors": bool(vprops & _PLY_COLOUR),
                            "vertex_normals": {"nx", "ny", "nz"} <= vprops}
    v = np.asarray(obj.vertices, np.float64)
    faces = np.asarray(obj.faces, np.int64) if isinstance(obj, trimesh.Trimesh) and len(obj.faces) else None
    normals = None
    if faces is None and info["vertex_normals"] and "vertex" in raw:
        d = raw["vertex"]["data"]  # a record array (binary) or a dict of columns (ASCII)
        normals = np.stack([np.asarray(d[k], np.float64).reshape(-1) for k in ("nx", "ny", "nz")], axis=1)
    return Geometry(v, faces, normals, info)


def read_trimesh(path: str | Path) -> Geometry:
    """A ``.glb``/``.gltf``/``.off``/``.stl`` file through trimesh: every mesh of a scene joined, node
    transforms applied (module doc)."""
    import trimesh

    path = Path(path)
    check_not_empty(path)
    try:
        obj = trimesh.load(str(path), process=False)
    except FileNotFoundError as e:  # a .gltf's external buffer
        raise ValueError(f"{path}: cannot read: a file it refers to is missing ({e})") from None
    except Exception as e:  # trimesh raises many types for broken files
        raise ValueError(f"{path}: cannot read ({type(e).__name__}: {e})") from None
    fmt = path.suffix.lower().lstrip(".")
    if isinstance(obj, trimesh.Scene):
        if not obj.geometry:
            raise ValueError(f"{path}: the scene holds no geometry")
        parts = obj.dump()  # one copy per node, world transform applied
        meshes = [g for g in parts if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if meshes:
            offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
            v = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes])
            f = np.concatenate([np.asarray(m.faces, np.int64) + o for m, o in zip(meshes, offsets[:-1], strict=True)])
            colours = any(getattr(m.visual, "kind", None) == "vertex" for m in meshes)
            return Geometry(v, f, None, {"format": fmt, "meshes_joined": len(meshes), "vertex_colors": colours})
        clouds = [g for g in parts if isinstance(g, trimesh.PointCloud | trimesh.Trimesh) and len(g.vertices)]
        if not clouds:
            raise ValueError(f"{path}: the scene holds no mesh or point cloud (only {sorted({type(g).__name__ for g in parts})})")
        v = np.concatenate([np.asarray(g.vertices, np.float64) for g in clouds])
        return Geometry(v, None, None, {"format": fmt, "meshes_joined": len(clouds)})
    if isinstance(obj, trimesh.Trimesh):
        return Geometry(np.asarray(obj.vertices, np.float64), np.asarray(obj.faces, np.int64) if len(obj.faces) else None,
                        None, {"format": fmt})
    if isinstance(obj, trimesh.PointCloud):
        return Geometry(np.asarray(obj.vertices, np.float64), None, None, {"format": fmt})
    raise ValueError(f"{path}: holds a {type(obj).__name__}, not a mesh or a point cloud")


# ---------------------------------------------------------------------------------------------
# arrays
# ---------------------------------------------------------------------------------------------
def _extra_columns(extra: np.ndarray) -> str:
    """What three columns after xyz look like: ``"normals"`` (unit rows), ``"colors"`` (0..1 or 0..255), or ``"unknown"``."""
    if not np.isfinite(extra).all():
        return "unknown"
    n = np.linalg.norm(extra, axis=1)
    if len(n) and np.abs(n - 1.0).max() < 1e-2:
        return "normals"
    if extra.min() >= 0 and (extra.max() <= 1.0 or (extra.max() <= 255 and np.array_equal(extra, np.round(extra)))):
        return "colors"
    return "unknown"


def as_points(a: Any, where: str, field: str = "points") -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """``(xyz [N,3] float64, normals [N,3] or None, info)`` of an array of points (module doc)."""
    a = np.asarray(a)
    info: dict[str, Any] = {}
    if a.dtype.names:
        if not {"x", "y", "z"} <= set(a.dtype.names):
            raise ValueError(f"{where}: {field}: a table with fields {list(a.dtype.names)}, no x / y / z")
        xyz = np.stack([np.asarray(a[k], np.float64).reshape(-1) for k in "xyz"], axis=1)
        info["xyz_from_fields"] = True
        normals = None
        if {"nx", "ny", "nz"} <= set(a.dtype.names):
            normals = np.stack([np.asarray(a[k], np.float64).reshape(-1) for k in ("nx", "ny", "nz")], axis=1)
        return xyz, normals, info
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{where}: {field} must be numbers, got dtype {a.dtype}")
    shape = list(a.shape)
    if a.ndim == 2 and a.shape[1] == 3 and a.shape[0] > 0:
        return a.astype(np.float64), None, info
    if a.ndim == 2 and a.shape[1] == 6 and a.shape[0] > 0:
        extra = a[:, 3:].astype(np.float64)
        kind = _extra_columns(extra)
        info.update(xyz_of_columns=6, extra_columns=kind)
        return a[:, :3].astype(np.float64), (extra if kind == "normals" else None), info
    if a.ndim == 2 and a.shape[0] == 3 and a.shape[1] > 3:
        hint = "3xN: transposed? save it as Nx3"
    elif a.ndim == 2 and a.shape[1] in (4, 7, 9):
        hint = (f"Nx{a.shape[1]}: which columns are xyz is ambiguous (xyz + intensity, homogeneous xyzw, "
                "xyz + rgb + normals, triangle corners...); save the xyz columns as Nx3")
    elif a.ndim == 3 and a.shape[-1] == 3 and a.shape[0] == 1:
        hint = "a batch of one cloud [1,N,3]: save it as [N,3]"
    elif a.ndim == 3 and a.shape[1:] == (3, 3):
        hint = "[F,3,3] triangle corners? save vertices and faces in an .npz"
    else:
        hint = "expected [N,3] (xyz) or [N,6] (xyz + colours or normals) with N > 0"
    raise ValueError(f"{where}: {field} has shape {shape}: {hint}")


def as_faces(f: Any, nv: int, where: str) -> tuple[np.ndarray | None, dict[str, Any]]:
    """``(faces [F,3] int64 or None when empty, info)`` of a faces array on ``nv`` vertices (module doc)."""
    f = np.asarray(f)
    info: dict[str, Any] = {}
    if f.size == 0:
        return None, info
    if f.dtype.kind == "f":
        if not (np.isfinite(f).all() and np.array_equal(f, np.round(f))):
            raise ValueError(f"{where}: faces must be integer vertex indices, got non-integral {f.dtype} values")
    elif f.dtype.kind not in "iu":
        raise ValueError(f"{where}: faces must be integer vertex indices, got dtype {f.dtype}")
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"{where}: faces must be [F,3] triangles (or [F,4] quads), got shape {list(f.shape)}")
    f = f.astype(np.int64)
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= nv:
        bad = int(np.flatnonzero(((f < 0) | (f >= nv)).any(1))[0])
        one_based = " (1-based indices? they must count from 0)" if lo >= 1 and hi == nv else ""
        raise ValueError(f"{where}: faces index vertices outside [0, {nv - 1}]: face {bad} is {f[bad].tolist()}{one_based}")
    if f.shape[1] == 4:
        info["polygons_triangulated"] = int(len(f))
        f = np.stack([f[:, [0, 1, 2]], f[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    return f, info
