"""Any mesh or point-cloud file -> a clean, metric, seeded point cloud (docs/architecture.md, "A scan to a fit").

One function, :func:`prepare_scan`, serves the CAPE and 4D-DRESS adapters, ``omnifit fit scan`` and
the landmark pipeline:

1. **Load** (:mod:`omnifit_data.scanformats`): a path (``.obj`` by our own reader: one mesh from the whole
   file, polygons fan-triangulated, relative negative indices, materials and textures read over;
   ``.ply`` meshes and point clouds; ``.glb``/``.gltf``, ``.off``, ``.stl`` through trimesh, a scene's
   meshes joined with their node transforms; ``.npz`` with ``vertices``/``faces`` or ``points``;
   ``.npy`` points; ``.pkl`` with ``vertices``/``faces`` read by the restricted unpickler, e.g. a
   4D-DRESS ``Meshes_pkl`` file), a ``(vertices, faces)`` pair, or an Nx3 points array. An Nx6 cloud is
   xyz followed by colours or normals: xyz is taken (and the report says which the rest looked like);
   a cloud's normals are kept where the file names them (PLY ``nx ny nz``, ``.npz`` ``normals``).
   Vertices with a NaN or infinite coordinate (a depth sensor's missing returns) are dropped with the
   faces on them. A bad file is one ``ValueError`` line naming the file and what is wrong.
2. **Units**: ``units`` (``m``, ``cm``, ``mm``: CAPE's raw scans are millimetres) scales to metres
   first, so every threshold below is in metres.
3. **Clean** (meshes: MeshLab's filters, computed in numpy by :mod:`omnifit_data.meshclean` with the same
   results as the pymeshlab chain, a 1M-vertex scan in about 3 CPU-seconds): merge vertices closer than
   ``merge_distance`` (duplicated seam vertices), remove duplicate faces, zero-area faces and
   unreferenced vertices, then remove *debris*: connected components whose bounding-box diagonal is
   below ``debris`` times the whole mesh's (a floating fragment, scanner noise). Components as large as
   a shoe or a garment stay, so generated meshes made of several overlapping, non-manifold pieces keep
   all of them. Nothing is re-triangulated or re-oriented.
4. **Sample** ``num_points`` points from ``numpy.random.default_rng(seed)``:
   ``"area"``: i.i.d. area-uniform (:func:`omnifit_data.synth.surface.sample_surface`, as a
   synthetic sample's cloud); ``"poisson"``: a Poisson-disk set, evenly spread: weighted sample
   elimination (:func:`sample_elimination`) of ``4 * num_points`` area-uniform candidates. A point
   cloud input is subsampled (``area``: a seeded random subset; ``poisson``: farthest-point
   sampling, :func:`omnifit_data.fps.farthest_point_sampling_grid`, exact and fast on millions of
   points); with fewer points than asked it is returned whole.

The same source, settings and seed give the same points, bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.fps import farthest_point_sampling_grid
from omnifit_data.meshclean import clean_mesh_fast
from omnifit_data.scanformats import (
    Geometry,
    as_faces,
    as_points,
    check_not_empty,
    read_obj,
    read_ply,
    read_trimesh,
)

__all__ = ["UNIT_SCALE", "SAMPLINGS", "MESH_SUFFIXES", "SCAN_SUFFIXES", "ScanCloud", "load_geometry", "clean_mesh", "sample_elimination",
           "prepare_scan"]

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
SAMPLINGS = ("poisson", "area")
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".off", ".stl")
#: every file suffix :func:`load_geometry` reads (a folder of scans is walked for these)
SCAN_SUFFIXES = (*MESH_SUFFIXES, ".npz", ".npy", ".pkl")
POISSON_OVERSAMPLE = 4


@dataclasses.dataclass
class ScanCloud:
    """A prepared scan.

    Attributes:
        points: Nx3 float32 points, metres.
        normals: Nx3 float32 unit normals (interpolated vertex normals of the mesh; a cloud's own normals
            where its file has them), or None for a cloud input without normals.
        mesh: the cleaned mesh ``(vertices [V,3] float32 m, faces [F,3] int64)``, or None for a cloud.
        units: the units the source was in.
        source: where the scan came from (a path, or ``"array"``).
        report: what loading and cleaning did (JSON values):

            - the request: ``units``, ``sampling``, ``seed``, ``num_points``;
            - what the file held (keys present only where they apply): ``format`` (``obj``, ``ply``,
              ``glb``, ``npz``, ... ; absent for arrays), ``vertex_colors`` / ``vertex_normals``
              (the file has them; colours are not used), ``materials`` (an OBJ's distinct ``usemtl``
              names; textures are never read), ``meshes_joined`` (a scene's meshes, instances
              counted, joined into one), ``polygons_triangulated`` (quads / polygons split into
              triangles), ``relative_indices`` (an OBJ with negative indices), ``xyz_of_columns``
              (6: xyz taken from an Nx6 array) with ``extra_columns`` (``normals``, used as the
              cloud's normals; ``colors``; ``unknown``), ``xyz_from_fields`` (a table with x/y/z
              fields), ``non_finite_dropped`` / ``non_finite_faces_dropped``; for a cloud
              ``normals_from_file``;
            - counts before/after each cleaning step (``vertices_in``, ``faces_in``,
              ``merged_vertices``, ``duplicate_faces``, ``null_faces``, ``unreferenced_vertices``,
              ``debris_components``, ``debris_faces``, ``vertices_out``, ``faces_out``,
              ``components_out``; a cloud: ``vertices_in`` and ``faces_in`` = 0).
    """

    points: np.ndarray
    normals: np.ndarray | None
    mesh: tuple[np.ndarray, np.ndarray] | None
    units: str
    source: str
    report: dict[str, Any]


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
_VERTEX_KEYS = ("vertices", "verts", "v", "points", "v_posed", "xyz")
_FACE_KEYS = ("faces", "f", "triangles")
_NORMAL_KEYS = ("normals", "vertex_normals")


def _from_mapping(d: dict[str, Any], where: str) -> Geometry:
    vk = next((k for k in _VERTEX_KEYS if k in d), None)
    if vk is None:
        raise ValueError(f"{where}: no vertex field (looked for {list(_VERTEX_KEYS)}; found {sorted(d)})")
    fk = next((k for k in _FACE_KEYS if k in d and d[k] is not None), None)
    v, normals, info = as_points(d[vk], where, vk)
    faces = None
    if fk is not None:
        faces, finfo = as_faces(d[fk], len(v), where)
        info.update(finfo)
    nk = next((k for k in _NORMAL_KEYS if k in d and d[k] is not None), None)
    if faces is None and normals is None and nk is not None and np.shape(d[nk]) == v.shape:
        normals = np.asarray(d[nk], np.float64)
    return Geometry(v, faces, normals, info)


def _load(source: Any) -> tuple[Geometry, str]:
    """The :class:`~omnifit_data.scanformats.Geometry` of a path, pair or array, and its name."""
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"scan not found: {path}")
        suffix = path.suffix.lower()
        where = str(path)
        if suffix in SCAN_SUFFIXES:
            check_not_empty(path)
        if suffix == ".npz":
            from omnifit_data.npz import read_npz

            g = _from_mapping(read_npz(path), where)
            g.info["format"] = "npz"
        elif suffix == ".npy":
            from omnifit_data.npz import read_npy

            v, normals, info = as_points(read_npy(path), where)
            g = Geometry(v, None, normals, {"format": "npy", **info})
        elif suffix == ".pkl":
            from omnifit_data.body.modelfile import read_pickle

            d = read_pickle(path)
            if not isinstance(d, dict):
                raise ValueError(f"{where}: expected a dict with vertices (and faces), got {type(d).__name__}")
            g = _from_mapping(d, where)
            g.info["format"] = "pkl"
        elif suffix == ".obj":
            g = read_obj(path)
        elif suffix in MESH_SUFFIXES:
            g = read_ply(path) if suffix == ".ply" else read_trimesh(path)
            if g.faces is not None:
                g.faces, finfo = as_faces(g.faces, len(g.vertices), where)
                g.info.update(finfo)
        else:
            raise ValueError(f"{where}: unknown scan file type '{suffix}' (expected one of {list(SCAN_SUFFIXES)})")
    elif isinstance(source, tuple | list) and len(source) == 2 and not np.isscalar(source[0]):
        where = "array"
        v, normals, info = as_points(source[0], where, "vertices")
        faces = None
        if source[1] is not None:
            faces, finfo = as_faces(source[1], len(v), where)
            info.update(finfo)
        g = Geometry(v, faces, normals if faces is None else None, info)
    else:
        where = "array"
        v, normals, info = as_points(source, where)
        g = Geometry(v, None, normals, info)
    return _drop_non_finite(g, where), where


def _drop_non_finite(g: Geometry, where: str) -> Geometry:
    """Drop vertices with a NaN or infinite coordinate (a depth sensor's missing returns) and the faces on them."""
    v = g.vertices
    if len(v) == 0:
        raise ValueError(f"{where}: no vertices/points")
    ok = np.isfinite(v).all(1)
    if g.normals is not None:
        n = np.linalg.norm(g.normals, axis=1, keepdims=True)
        good = np.isfinite(n[:, 0]) & (n[:, 0] > 0)
        g.normals = np.divide(g.normals, n, out=np.zeros_like(g.normals), where=good[:, None]) if good.all() else None
    if ok.all():
        return g
    if not ok.any():
        raise ValueError(f"{where}: every one of the {len(v)} vertices/points has a non-finite coordinate")
    g.info["non_finite_dropped"] = int((~ok).sum())
    if g.faces is not None:
        keep_f = ok[g.faces].all(1)
        g.info["non_finite_faces_dropped"] = int((~keep_f).sum())
        new = np.cumsum(ok) - 1
        g.faces = new[g.faces[keep_f]] if keep_f.any() else None
    g.vertices = v[ok]
    if g.normals is not None:
        g.normals = g.normals[ok]
    return g


def load_geometry(source: Any) -> tuple[np.ndarray, np.ndarray | None, str]:
    """``(vertices [V,3] float64, faces [F,3] int64 or None, source name)`` of a path, pair or array
    (module doc, step 1; the readers: :mod:`omnifit_data.scanformats`).

    Raises FileNotFoundError for a missing file and ValueError (one line naming the file and what is
    wrong) for an unreadable one.
    """
    g, where = _load(source)
    return g.vertices, g.faces, where


# ---------------------------------------------------------------------------------------------
# cleaning
# ---------------------------------------------------------------------------------------------
def clean_mesh(vertices: np.ndarray, faces: np.ndarray, merge_distance: float = 1e-5,
               debris: float = 0.05) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Clean a triangle mesh as MeshLab's filters do (module doc, step 3). Metres in, metres out.

    The filters' results, computed in numpy (:func:`omnifit_data.meshclean.clean_mesh_fast`: the same
    vertices, faces and counts as the pymeshlab chain, in about a quarter of its CPU time).

    Args:
        vertices: Vx3 float positions, metres. faces: Fx3 int triangles.
        merge_distance: vertices closer than this (metres) are merged.
        debris: components with a bounding-box diagonal below ``debris`` x the mesh's are removed (0: keep all).
    Returns:
        (vertices [V',3] float64, faces [F',3] int64, report dict of counts).
    """
    return clean_mesh_fast(vertices, faces, merge_distance=merge_distance, debris=debris)


# ---------------------------------------------------------------------------------------------
# sampling and the whole preparation
# ---------------------------------------------------------------------------------------------
def sample_elimination(points: np.ndarray, count: int, area: float, alpha: float = 8.0) -> np.ndarray:
    """Indices of ``count`` of ``points`` (Mx3 on a surface of ``area`` m^2): weighted sample
    elimination (Yuksel 2015, "Sample Elimination for Generating Poisson Disk Sample Sets").

    Every candidate weighs ``sum_j (1 - d_ij / (2 r))^alpha`` over its neighbours closer than ``2 r``,
    with ``r = sqrt(area / (2 sqrt(3) count))`` the radius of the densest packing of ``count``
    disks on the surface. The most crowded candidates are removed and their neighbours' weights
    lowered until ``count`` remain. Removal runs in rounds (the parallel form of the greedy loop):
    each round removes every candidate heavier than all its live neighbours (no two of them are
    neighbours, so each removal is the one the sequential loop would make there), the last round only
    the heaviest of them. Deterministic (ties break on the index); returns the kept indices sorted.
    """
    from scipy.spatial import cKDTree

    m = len(points)
    if count >= m:
        return np.arange(m, dtype=np.int64)
    r2 = 2.0 * np.sqrt(max(area, 1e-12) / (2.0 * np.sqrt(3.0) * count))
    pairs = cKDTree(points).query_pairs(r2, output_type="ndarray")
    d = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    w = (1.0 - d / r2) ** alpha
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    ww = np.concatenate([w, w])
    weight = np.bincount(src, weights=ww, minlength=m)
    alive = np.ones(m, dtype=bool)
    idx = np.arange(m)
    todo = m - count
    while todo > 0:
        ws, wt = weight[src], weight[dst]
        # src is beaten by a live neighbour dst: heavier, or as heavy with a higher index
        beaten = (wt > ws) | ((wt == ws) & (dst > src))
        top = alive.copy()
        top[src[beaten]] = False
        cand = idx[top]
        if len(cand) > todo:
            order = np.lexsort((-cand, -weight[cand]))  # heaviest first, then the higher index
            cand = cand[order[:todo]]
        alive[cand] = False
        todo -= len(cand)
        hit = ~alive[src]  # edges from a removed candidate: lower the weight of its (live) neighbour
        weight -= np.bincount(dst[hit], weights=ww[hit], minlength=m)
        keep = alive[src] & alive[dst]
        src, dst, ww = src[keep], dst[keep], ww[keep]
    return np.flatnonzero(alive).astype(np.int64)


def _sample_mesh(v: np.ndarray, f: np.ndarray, n: int, rng: np.random.Generator,
                 sampling: str) -> tuple[np.ndarray, np.ndarray]:
    from omnifit_data.synth.surface import face_geometry, sample_surface

    geom = face_geometry(v, f)
    count = n * (POISSON_OVERSAMPLE if sampling == "poisson" else 1)
    s = sample_surface(v, f, count, rng, geometry=geom)
    if sampling == "area":
        return s.points, s.normals
    keep = sample_elimination(s.points, n, geom.total_area)
    return s.points[keep], s.normals[keep]


def prepare_scan(source: Any, num_points: int = 5000, seed: int = 0, units: str = "m", clean: bool = True,
                 sampling: str = "poisson", merge_distance: float = 1e-5, debris: float = 0.05) -> ScanCloud:
    """Load, convert to metres, clean and sample a scan (see the module doc).

    Args:
        source: a file path, a ``(vertices, faces)`` pair, or an Nx3 points array.
        num_points: N points to sample.
        seed: the sampling seed (``numpy.random.default_rng(seed)``).
        units: the source's units, one of :data:`UNIT_SCALE`.
        clean: run :func:`clean_mesh` on a mesh.
        sampling: ``"poisson"`` or ``"area"``.
        merge_distance, debris: see :func:`clean_mesh` (metres, fraction).
    """
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {list(UNIT_SCALE)}, got {units!r}")
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling must be one of {list(SAMPLINGS)}, got {sampling!r}")
    if isinstance(num_points, bool) or not isinstance(num_points, int | np.integer) or num_points < 1:
        raise ValueError(f"num_points must be a positive integer, got {num_points!r}")
    g, where = _load(source)
    v, f = g.vertices * UNIT_SCALE[units], g.faces
    rng = np.random.default_rng(seed)
    report: dict[str, Any] = {"units": units, "sampling": sampling, "seed": int(seed), "num_points": int(num_points),
                              **g.info}
    if f is None:
        report.update(vertices_in=int(len(v)), faces_in=0, normals_from_file=g.normals is not None)
        if len(v) <= num_points:
            keep = np.arange(len(v))
        elif sampling == "area":
            keep = np.sort(rng.choice(len(v), num_points, replace=False))
        else:  # Poisson-disk-like subset of a cloud: FPS (no surface area to size the disks by)
            keep = np.sort(farthest_point_sampling_grid(v, num_points, seed=int(rng.integers(2**63))))
        return ScanCloud(points=v[keep].astype(np.float32),
                         normals=None if g.normals is None else g.normals[keep].astype(np.float32), mesh=None,
                         units=units, source=where, report=report)
    if clean:
        v, f, rep = clean_mesh(v, f, merge_distance=merge_distance, debris=debris)
        report.update(rep)
        if len(f) == 0:
            raise ValueError(f"{where}: no faces left after cleaning (debris={debris}, merge_distance={merge_distance} m)")
    else:
        report.update(vertices_in=int(len(v)), faces_in=int(len(f)))
    pts, nrm = _sample_mesh(v, f, int(num_points), rng, sampling)
    return ScanCloud(points=pts.astype(np.float32), normals=nrm.astype(np.float32),
                     mesh=(v.astype(np.float32), f.astype(np.int64)), units=units, source=where, report=report)
