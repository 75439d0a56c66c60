"""Quick, dependency-light mesh pictures (matplotlib, painter's algorithm, Lambert shading).

Good for contact sheets and debugging; not a renderer for training images
(``omnifit_data.synth.render`` is).
"""

from __future__ import annotations

import numpy as np

__all__ = ["REGION_COLORS", "view_rotation", "draw_mesh"]

REGION_COLORS = np.array([[0.55, 0.65, 0.80], [0.90, 0.65, 0.45], [0.45, 0.75, 0.45]])  # body, head, hands


def view_rotation(azimuth_deg: float, elevation_deg: float = 0.0) -> np.ndarray:
    """3x3 rotation taking world (Y up) to view coordinates (x right, y up, z towards the viewer).

    Azimuth 0 looks at the body's front (+Z towards the viewer), 90 at its left side.
    """
    a, e = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    ry = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return rx @ ry


def draw_mesh(ax, vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray, rotation: np.ndarray | None = None,
              points: np.ndarray | None = None, point_color="crimson", point_size: float = 2.0) -> None:
    """Draw a shaded mesh (and optional points) on a matplotlib axis in an orthographic view.

    Args:
        vertices: Vx3 metres; faces: Fx3; face_colors: Fx3 RGB in [0,1] (or 3 for one colour).
        rotation: 3x3 world-to-view rotation (default: front view).
        points: optional Px3 points drawn on top (hidden points are not culled).
    """
    from matplotlib.collections import PolyCollection

    R = np.eye(3) if rotation is None else rotation
    v = np.asarray(vertices, dtype=np.float64) @ R.T
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    front = n[:, 2] > 0
    light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    shade = 0.35 + 0.65 * np.clip(n @ light, 0, 1)
    fc = np.broadcast_to(np.asarray(face_colors, dtype=np.float64), (len(faces), 3))
    order = np.argsort(tri[:, :, 2].mean(1))
    order = order[front[order]]
    cols = np.clip(fc[order] * shade[order, None], 0, 1)
    ax.add_collection(PolyCollection(tri[order, :, :2], facecolors=cols, edgecolors="none", antialiased=False))
    if points is not None:
        p = np.asarray(points) @ R.T
        ax.scatter(p[:, 0], p[:, 1], s=point_size, c=point_color, linewidths=0, zorder=3)
    used = v[np.unique(faces)]
    lo, hi = used[:, :2].min(0), used[:, :2].max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_aspect("equal")
    ax.axis("off")
