"""The clothed-human mesh that clothing produces and every later stage consumes."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["ClothedMesh"]


@dataclasses.dataclass
class ClothedMesh:
    """A posed clothed human: skin where uncovered, garments, hair and shoes. Metres, world frame.

    Attributes:
        vertices: Vcx3 float32 posed vertices.
        faces: Fcx3 int64 triangles, outward-facing (counter-clockwise seen from outside).
        vertex_colors: Vcx3 uint8 RGB.
        face_part: Fc int16 part code per face: 0 = skin, k >= 1 = ``parts[k - 1]``.
        parts: names of the garments / hair / shoes in ``face_part`` order, e.g. ("tshirt", "trousers", "hair_short").
        meta: JSON-serialisable description (outfit, colours, offsets per garment, ...).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    face_part: np.ndarray
    parts: tuple[str, ...]
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        V, F = len(self.vertices), len(self.faces)
        if self.vertices.shape != (V, 3) or self.faces.shape != (F, 3):
            raise ValueError(f"ClothedMesh: vertices must be [V,3] and faces [F,3], got {self.vertices.shape}, {self.faces.shape}")
        if self.vertex_colors.shape != (V, 3) or self.face_part.shape != (F,):
            raise ValueError("ClothedMesh: vertex_colors must be [V,3] and face_part [F]")

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=self.vertex_colors, process=False)
