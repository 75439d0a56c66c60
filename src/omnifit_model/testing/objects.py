"""Clouds of things that are not one human, for the not-a-human checks and benchmarks.

Each is an area-uniform cloud on a closed surface, Y up, metres, standing on (or centred over) the floor
``y = 0`` and centred on the vertical axis, drawn from the ``numpy.random.Generator`` passed in, with the
pinned splits' point count by default (5,000):

- :func:`cylinder_cloud`: a capped cylinder 1.75 m tall (the height of an adult);
- :func:`box_cloud`: a closed box (a cabinet, 0.6 x 1.2 x 0.45 m by default);
- :func:`chair_cloud`: a chair (seat at 0.45 m, four legs, a back to 0.9 m);
- :func:`two_people_cloud`: two open-model bodies side by side, arms lowered, their pelvises ``apart``
  metres apart (default 0.6 m) along X.

:data:`OBJECTS` names them (the benchmarks' and tests' set).
"""

from __future__ import annotations

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.synth.surface import sample_surface

__all__ = ["PINNED_POINTS", "OBJECTS", "cylinder_cloud", "box_cloud", "chair_cloud", "two_people_cloud", "arms_down_body"]

#: the pinned splits' cloud size
PINNED_POINTS = 5000


def _boxes_mesh(boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]]) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of axis-aligned boxes, each given as (lower corner, upper corner) in metres."""
    import trimesh

    parts = [trimesh.creation.box(bounds=np.array([lo, hi], dtype=np.float64)) for lo, hi in boxes]
    mesh = trimesh.util.concatenate(parts)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _sample(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return sample_surface(vertices, faces, n, rng, normals="face").points.astype(np.float64)


def cylinder_cloud(rng: np.random.Generator, n: int = PINNED_POINTS, height: float = 1.75, radius: float = 0.15) -> np.ndarray:
    """[n,3] points on a capped cylinder ``height`` tall (along +Y, base on y = 0) of ``radius`` (metres)."""
    import trimesh

    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=64)  # along Z, centred
    v = np.asarray(mesh.vertices, dtype=np.float64)[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])  # Z -> Y (a rotation)
    v[:, 1] += height / 2
    return _sample(v, np.asarray(mesh.faces, dtype=np.int64), n, rng)


def box_cloud(rng: np.random.Generator, n: int = PINNED_POINTS, size: tuple[float, float, float] = (0.6, 1.2, 0.45)) -> np.ndarray:
    """[n,3] points on a closed box of ``size`` (x, y, z metres) standing on y = 0."""
    sx, sy, sz = size
    return _sample(*_boxes_mesh([((-sx / 2, 0.0, -sz / 2), (sx / 2, sy, sz / 2))]), n, rng)


def chair_cloud(rng: np.random.Generator, n: int = PINNED_POINTS, seat: float = 0.45, width: float = 0.45,
                back: float = 0.9) -> np.ndarray:
    """[n,3] points on a chair: a 4 cm seat ``width`` square at height ``seat``, four 4 cm legs, a back to ``back``."""
    w, t, leg = width / 2, 0.04, 0.04
    boxes = [((-w, seat - t, -w), (w, seat, w)),  # seat
             ((-w, seat, -w), (w, back, -w + t))]  # back, at -Z
    for x in (-w, w - leg):
        for z in (-w, w - leg):
            boxes.append(((x, 0.0, z), (x + leg, seat - t, z + leg)))
    return _sample(*_boxes_mesh(boxes), n, rng)


def arms_down_body(model: BodyModel, transl: tuple[float, float, float] = (0.0, 0.0, 0.0), arm_angle: float = 1.3) -> np.ndarray:
    """[V,3] float64 vertices of the mean body with its arms lowered by ``arm_angle`` (radians) from the T-pose."""
    p = model.zero_params(1)
    pose = p.body_pose.clone()
    pose[0, 15, 2], pose[0, 16, 2] = -arm_angle, arm_angle  # left / right shoulder about +Z
    p.body_pose = pose
    p.transl = torch.tensor([transl], dtype=p.transl.dtype)
    with torch.no_grad():
        return model(p).vertices[0].double().numpy()


def two_people_cloud(rng: np.random.Generator, model: BodyModel, n: int = PINNED_POINTS, apart: float = 0.6) -> np.ndarray:
    """[n,3] points on two open-model bodies (arms lowered) whose pelvises are ``apart`` metres apart along X."""
    faces = np.asarray(model.faces, dtype=np.int64)
    a = arms_down_body(model, (-apart / 2, 0.0, 0.0))
    b = arms_down_body(model, (apart / 2, 0.0, 0.0))
    v = np.concatenate([a, b])
    f = np.concatenate([faces, faces + len(a)])
    return _sample(v, f, n, rng)


#: name -> cloud(rng, model, n): the objects the not-a-human measure must flag
OBJECTS = {
    "cylinder": lambda rng, model, n=PINNED_POINTS: cylinder_cloud(rng, n),
    "box": lambda rng, model, n=PINNED_POINTS: box_cloud(rng, n),
    "chair": lambda rng, model, n=PINNED_POINTS: chair_cloud(rng, n),
    "two_people": lambda rng, model, n=PINNED_POINTS: two_people_cloud(rng, model, n),
}
