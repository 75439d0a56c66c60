"""Dense landmark sets: deterministic subsets of template vertices per region.

A landmark set is chosen by farthest-point sampling (FPS) on the rest template
within each region (body / head / hands), among **outer-surface** vertices only:
a vertex is outer surface when a ray leaving it along one of many directions of
its outward hemisphere escapes the mesh. That drops the mouth cavity, the
tongue, the back of the eyeballs and other hidden geometry of any
SMPL-X-layout model, open or real. The default is OmniFit's 600 = 120 head +
300 body + 180 hands. Sets are saved as JSON together with the model checksum;
loading one against another model is an error.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from omnifit_data.body.fileio import write_json
from omnifit_data.body.geometry import vertex_normals
from omnifit_data.body.regions import REGION_NAMES

__all__ = [
    "DEFAULT_ALLOCATION",
    "LandmarkModel",
    "LandmarkSet",
    "farthest_point_sampling",
    "fps_start",
    "model_outer_mask",
    "fibonacci_sphere",
    "outer_surface_mask",
    "select_landmarks",
]

DEFAULT_ALLOCATION: dict[str, int] = {"head": 120, "body": 300, "hands": 180}
SCHEMA = "omnifit.landmarks/1"


class LandmarkModel(Protocol):
    """What choosing and checking a landmark set reads of a body model: a
    :class:`~omnifit_data.body.model.BodyModel` (which calls :func:`select_landmarks`, so this module
    does not import it back)."""

    @property
    def checksum(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def num_vertices(self) -> int: ...
    @property
    def faces(self) -> np.ndarray: ...  # [F, 3] int
    @property
    def v_template(self) -> Any: ...  # torch.Tensor [V, 3], metres
    @property
    def regions(self) -> Any: ...  # .vertex: [V] region codes (REGION_NAMES order)
    @property
    def extra(self) -> dict[str, np.ndarray]: ...  # "omnifit_outer_surface": a stored outer-surface mask [V]


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit directions, nx3."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def fps_start(points: np.ndarray, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The start every farthest-point sampler shares: (``points`` as float64 [N,3], the [count] int64 picks with the
    first one drawn from ``seed``, the rest unset); ``count`` above N is an error."""
    n = len(points)
    if count > n:
        raise ValueError(f"cannot pick {count} points out of {n}")
    chosen = np.empty(count, dtype=np.int64)
    if count:
        chosen[0] = int(np.random.default_rng(seed).integers(n))
    return np.asarray(points, dtype=np.float64), chosen


def farthest_point_sampling(points: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """Indices of ``count`` points chosen by FPS, starting from a seeded random point.

    Args:
        points: Nx3 array.
        count: how many to pick (at most N).
        seed: chooses the first point; the rest follows deterministically.
    Returns:
        count int64 indices into ``points``, in selection order.
    """
    pts, chosen = fps_start(points, count, seed)
    if count == 0:
        return chosen
    dist = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for k in range(1, count):
        nxt = int(np.argmax(dist))
        chosen[k] = nxt
        dist = np.minimum(dist, np.linalg.norm(pts - pts[nxt], axis=1))
    return chosen


def outer_surface_mask(vertices: np.ndarray, faces: np.ndarray, num_dirs: int = 96, offset: float = 2e-4) -> np.ndarray:
    """V bools: True where some ray from the vertex into its outward hemisphere escapes the mesh.

    Uses Embree through trimesh (embreex). ``offset`` (metres) lifts ray origins off the
    surface along the normal so that a ray does not hit its own triangles.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    normals = vertex_normals(np.asarray(vertices, dtype=np.float64), np.asarray(faces))
    dirs = fibonacci_sphere(num_dirs)
    visible = np.zeros(len(vertices), dtype=bool)
    origins = vertices + offset * normals
    for d in dirs:
        todo = np.flatnonzero(~visible & (normals @ d > 0.05))
        if todo.size == 0:
            continue
        hit = intersector.intersects_any(origins[todo], np.broadcast_to(d, (todo.size, 3)))
        visible[todo[~hit]] = True
    return visible


@dataclasses.dataclass(frozen=True)
class LandmarkSet:
    """A dense landmark set.

    Attributes:
        indices: M int64 template-vertex indices (grouped by region in ``REGION_NAMES`` order).
        region: M int64 region codes (index into ``REGION_NAMES``).
        allocation: landmarks per region name.
        seed: FPS seed.
        model_checksum: checksum of the body model they belong to.
    """

    indices: np.ndarray
    region: np.ndarray
    allocation: dict[str, int]
    seed: int
    model_checksum: str

    @property
    def count(self) -> int:
        return int(len(self.indices))

    def mask(self, name: str) -> np.ndarray:
        return self.region == REGION_NAMES.index(name)

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "count": self.count,
            "allocation": self.allocation,
            "seed": self.seed,
            "model_checksum": self.model_checksum,
            "region_names": list(REGION_NAMES),
            "indices": self.indices.tolist(),
            "region": self.region.tolist(),
        }

    def save_json(self, path: str | os.PathLike) -> Path:
        return write_json(path, self.to_json())

    @classmethod
    def load_json(cls, path: str | os.PathLike, model: LandmarkModel | None = None) -> LandmarkSet:
        """Read a set; with ``model``, refuse a set made for another model."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a landmark JSON file ({e})") from e
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise ValueError(f"{path}: field 'schema' must be '{SCHEMA}', got {d.get('schema') if isinstance(d, dict) else type(d).__name__!r}")
        for key in ("indices", "region", "model_checksum", "allocation", "seed"):
            if key not in d:
                raise ValueError(f"{path}: missing field '{key}'")
        idx, reg = np.asarray(d["indices"], dtype=np.int64), np.asarray(d["region"], dtype=np.int64)
        if idx.shape != reg.shape:
            raise ValueError(f"{path}: fields 'indices' and 'region' differ in length ({idx.size} vs {reg.size})")
        if model is not None:
            if d["model_checksum"] != model.checksum:
                raise ValueError(
                    f"{path}: field 'model_checksum' is {d['model_checksum'][:12]}..., but the body model "
                    f"({model.source}) has {model.checksum[:12]}...: these landmarks belong to another model"
                )
            if idx.size and (idx.min() < 0 or idx.max() >= model.num_vertices):
                raise ValueError(f"{path}: field 'indices' has ids outside [0, {model.num_vertices})")
        return cls(idx, reg, dict(d["allocation"]), int(d["seed"]), str(d["model_checksum"]))


def select_landmarks(
    model: LandmarkModel, count: int = 600, allocation: dict[str, int] | None = None, seed: int = 0
) -> LandmarkSet:
    """Choose ``count`` landmarks on ``model``'s rest template.

    Args:
        count: total number of landmarks.
        allocation: landmarks per region; default: OmniFit's 120/300/180 proportions
            scaled to ``count`` (exactly 120/300/180 for 600).
        seed: FPS seed (also perturbs nothing else: the same seed gives the same set).
    """
    if allocation is None:
        total = sum(DEFAULT_ALLOCATION.values())
        allocation = {k: int(round(v * count / total)) for k, v in DEFAULT_ALLOCATION.items()}
        allocation["body"] += count - sum(allocation.values())
    unknown = set(allocation) - set(REGION_NAMES)
    if unknown:
        raise ValueError(f"unknown region(s) {sorted(unknown)} in allocation; valid: {list(REGION_NAMES)}")
    if sum(allocation.values()) != count:
        raise ValueError(f"allocation {allocation} sums to {sum(allocation.values())}, not count={count}")
    if any(v < 0 for v in allocation.values()):
        raise ValueError(f"allocation {allocation} has negative entries")
    verts = model.v_template.detach().cpu().double().numpy()
    outer = model_outer_mask(model, verts)
    regions = model.regions.vertex
    idx_all, reg_all = [], []
    for code, name in enumerate(REGION_NAMES):
        k = int(allocation.get(name, 0))
        cand = np.flatnonzero((regions == code) & outer)
        if k > cand.size:
            raise ValueError(f"region '{name}' has {cand.size} outer-surface vertices, cannot place {k} landmarks")
        pick = cand[farthest_point_sampling(verts[cand], k, seed=seed + code)]
        idx_all.append(pick)
        reg_all.append(np.full(k, code, dtype=np.int64))
    return LandmarkSet(
        np.concatenate(idx_all).astype(np.int64),
        np.concatenate(reg_all),
        {name: int(allocation.get(name, 0)) for name in REGION_NAMES},
        int(seed),
        model.checksum,
    )


def model_outer_mask(model: LandmarkModel, verts: np.ndarray) -> np.ndarray:
    """V bool outer-surface mask of ``model`` (vertices ``verts``, Vx3 metres): the model file's stored mask
    (``omnifit_outer_surface``) or :func:`outer_surface_mask`, computed once and kept on the model."""
    cached = getattr(model, "_outer_mask", None)
    if cached is None:
        stored = model.extra.get("omnifit_outer_surface")
        cached = stored.astype(bool) if stored is not None else outer_surface_mask(verts, model.faces)
        model._outer_mask = cached
    return cached
