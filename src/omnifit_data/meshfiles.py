"""Meshes and point clouds written as files (OBJ, PLY), atomically, in their vertex order.

:func:`write_mesh` writes a triangle mesh as ``.obj`` (positions and faces only) or ``.ply`` (binary, with
per-vertex RGB when given) through trimesh, which is imported on the first call; :func:`write_point_ply`
writes a cloud as a binary little-endian PLY without trimesh. Coordinates are written as given (metres
everywhere in the project); nothing is merged, re-ordered or re-oriented.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from omnifit_data.body.fileio import atomic_write, write_bytes

__all__ = ["MESH_FORMATS", "write_mesh", "write_point_ply"]

#: the mesh file formats :func:`write_mesh` writes (by the path's suffix)
MESH_FORMATS = ("obj", "ply")


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
               vertex_colors: np.ndarray | None = None) -> Path:
    """Write a mesh to ``path`` (``.obj`` or ``.ply`` by its suffix) atomically; returns the path.

    Args:
        vertices: Vx3 positions (written in their dtype, e.g. float32 or float64).
        faces: Fx3 vertex indices.
        vertex_colors: optional Vx3 or Vx4 uint8 colours (PLY keeps them; OBJ has no colours).
    """
    import trimesh

    path = Path(path)
    kind = path.suffix.lower().lstrip(".")
    if kind not in MESH_FORMATS:
        raise ValueError(f"{path}: mesh format must be .obj or .ply")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=vertex_colors, process=False)
    data = mesh.export(file_type=kind, **({"include_normals": False, "include_texture": False} if kind == "obj" else {}))
    return write_bytes(path, data if isinstance(data, bytes) else data.encode())


def write_point_ply(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None,
                    colors: np.ndarray | None = None) -> Path:
    """Binary little-endian PLY of a cloud, atomically: Nx3 ``points`` (float32 xyz), optional Nx3 ``normals``
    (float32) and Nx3 ``colors`` (uint8 rgb); returns the path."""
    n = len(points)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(n, dtype=[(k, "<" + t) for k, t in fields])
    for i, k in enumerate("xyz"):
        rec[k] = points[:, i]
    if normals is not None:
        for i, k in enumerate(("nx", "ny", "nz")):
            rec[k] = normals[:, i]
    if colors is not None:
        for i, k in enumerate(("red", "green", "blue")):
            rec[k] = colors[:, i]
    ply_t = {"f4": "float", "u1": "uchar"}
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property {ply_t[t]} {k}\n" for k, t in fields) + "end_header\n"
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return Path(path)
