"""Orthographic front renders of clothed humans (pyrender offscreen through OSMesa).

The camera faces the body's front: the body's forward (+Z of its local frame) is
rotated by the root orientation and projected on the ground plane (Y up); the camera
sits along that direction and looks back at the centre of the mesh's bounding box.
The view square is just large enough for the whole mesh (plus a 4 % margin).

The camera is a small dict, stored with every sample, such that :func:`project`
maps world points onto the image:

* ``center`` [3]: the world point at the image centre (metres);
* ``half_extent``: half the side of the square seen by the image (metres);
* ``direction`` [3]: unit vector from the body towards the camera (the camera looks
  along ``-direction``); ``up`` [3]: the image's up in the world (+Y);
* ``resolution`` [H, W] in pixels.

Pixel coordinates are ``(column, row)`` floats with (0, 0) the top-left corner of the
top-left pixel, so pixel ``(r, c)`` covers ``[c, c+1) x [r, r+1)``.

Rendering uses pyrender (``pyrender-maintained``) on OSMesa: ``PYOPENGL_PLATFORM`` is set to
``osmesa`` before pyrender is imported (unless the user chose another platform).
Each process creates its own renderer (cached per process and image size). Lighting is
ambient plus two directional lights (from the camera, and from above), see :func:`shade`. OSMesa needs the
system library ``libosmesa6`` (``make system-libs`` installs it).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

__all__ = ["front_direction", "front_camera", "camera_basis", "project", "point_silhouette", "mask_iou", "shade",
           "render_mesh", "render_front", "yaw_directions", "view_cameras"]

UP = np.array([0.0, 1.0, 0.0])
MARGIN = 1.04
_RENDERERS: dict[tuple[int, int, int], object] = {}


def front_direction(global_orient: np.ndarray) -> np.ndarray:
    """Unit ground-plane direction the body faces: R(global_orient) · +Z with the Y part dropped.

    Args:
        global_orient: 3 axis-angle root orientation (radians).
    Returns:
        3 float64 unit vector with zero Y (falls back to R · +Y projected when the body
        lies face down or up, and to +Z when both vanish).
    """
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(np.asarray(global_orient, dtype=np.float64).reshape(3)).as_matrix()
    for axis in (R[:, 2], -R[:, 1]):
        f = np.array([axis[0], 0.0, axis[2]])
        n = float(np.linalg.norm(f))
        if n > 1e-3:
            return f / n
    return np.array([0.0, 0.0, 1.0])


def camera_basis(camera: dict) -> np.ndarray:
    """3x3 rows (right, up, back) of the camera frame in world coordinates."""
    back = np.asarray(camera["direction"], dtype=np.float64)
    back = back / np.linalg.norm(back)
    up = np.asarray(camera.get("up", UP), dtype=np.float64)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return np.stack([right, up, back])


def front_camera(vertices: np.ndarray, direction: np.ndarray, resolution: int | tuple[int, int] = 256) -> dict:
    """The orthographic camera that frames ``vertices`` (Vx3) seen from ``direction`` (see module doc)."""
    v = np.asarray(vertices, dtype=np.float64)
    center = 0.5 * (v.min(0) + v.max(0))
    H, W = (resolution, resolution) if np.isscalar(resolution) else tuple(resolution)
    cam = {"center": center, "half_extent": 1.0, "direction": np.asarray(direction, dtype=np.float64),
           "up": UP.copy(), "resolution": [int(H), int(W)]}
    B = camera_basis(cam)
    local = (v - center) @ B[:2].T
    aspect = W / H  # half_extent is the vertical half side; the horizontal one is half_extent * W / H
    half = max(float(np.abs(local[:, 1]).max()), float(np.abs(local[:, 0]).max()) / aspect) * MARGIN
    cam["half_extent"] = half
    cam["direction"] = B[2]
    return {k: (np.asarray(val, dtype=np.float64).tolist() if isinstance(val, np.ndarray) else val) for k, val in cam.items()}


def project(points: np.ndarray, camera: dict, return_depth: bool = False):
    """Pixel coordinates of world ``points`` (Nx3) in the camera's image.

    Returns:
        Nx2 float64 (column, row) coordinates (see module doc); with ``return_depth``
        also N distances in front of the image plane through ``center`` (positive
        towards the camera, metres).
    """
    B = camera_basis(camera)
    H, W = camera["resolution"]
    half = float(camera["half_extent"])
    local = (np.asarray(points, dtype=np.float64) - np.asarray(camera["center"], dtype=np.float64)) @ B.T
    col = (local[:, 0] / (half * W / H) + 1.0) * 0.5 * W
    row = (1.0 - local[:, 1] / half) * 0.5 * H
    uv = np.stack([col, row], axis=1)
    return (uv, local[:, 2]) if return_depth else uv


def point_silhouette(points: np.ndarray, camera: dict, close: int = 3) -> np.ndarray:
    """HxW bool silhouette of a point cloud in the camera's image: the pixels its points project to,
    morphologically closed with a ``close`` x ``close`` square and hole-filled (20,000 points give
    about two per covered pixel at 256², so single pixels would leave gaps; a 3x3 closing fills
    those without bridging the real gaps between arms and torso that a 5x5 one closes)."""
    from scipy import ndimage

    H, W = camera["resolution"]
    c = np.floor(project(points, camera)).astype(np.int64)
    ok = (c[:, 0] >= 0) & (c[:, 0] < W) & (c[:, 1] >= 0) & (c[:, 1] < H)
    m = np.zeros((H, W), bool)
    m[c[ok, 1], c[ok, 0]] = True
    if close > 1:
        m = ndimage.binary_closing(m, structure=np.ones((close, close), bool), border_value=0)
    return ndimage.binary_fill_holes(m)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (1.0 when both are empty)."""
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


def _renderer(width: int, height: int):
    key = (os.getpid(), int(width), int(height))
    r = _RENDERERS.get(key)
    if r is None:
        try:
            import pyrender
        except Exception as e:  # OSMesa missing: say how to get it
            raise RuntimeError(
                f"pyrender could not start on PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM')!r} ({e}); "
                "install the OSMesa library (`make system-libs`, or `apt-get install libosmesa6`)"
            ) from e
        for k in [k for k in _RENDERERS if k[0] != os.getpid()]:
            _RENDERERS.pop(k)  # inherited through fork: never touch the parent's GL context
        r = pyrender.OffscreenRenderer(int(width), int(height))
        _RENDERERS[key] = r
    return r


#: lighting baked into vertex colours: ambient + a directional light from the camera
#: (two-sided) + a key light from above-front
AMBIENT = 0.38
CAMERA_LIGHT = 0.50
KEY_LIGHT = 0.22
KEY_ELEVATION_DEG = 50.0


def shade(vertex_colors: np.ndarray | None, vertex_normals: np.ndarray, camera: dict) -> np.ndarray:
    """Vx4 float32 RGBA vertex colours lit by ambient + directional light (Lambert, per vertex).

    The camera light is two-sided (``|n · d|``) so that the inside of a garment seen through
    an opening is lit like its outside; the key light comes from above the camera at
    ``KEY_ELEVATION_DEG``.
    """
    B = camera_basis(camera)
    n = np.asarray(vertex_normals, dtype=np.float64)
    a = math.radians(KEY_ELEVATION_DEG)
    key = math.cos(a) * B[2] + math.sin(a) * B[1]
    light = AMBIENT + CAMERA_LIGHT * np.abs(n @ B[2]) + KEY_LIGHT * np.clip(n @ key, 0.0, None)
    if vertex_colors is None:
        albedo = np.full((len(n), 3), 0.75)
    else:
        albedo = np.asarray(vertex_colors)[:, :3] / 255.0
    rgba = np.ones((len(n), 4), dtype=np.float32)
    rgba[:, :3] = np.clip(albedo * light[:, None], 0.0, 1.0)
    return rgba


def render_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray | None,
    camera: dict,
    vertex_normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a mesh with an orthographic ``camera`` (see module doc).

    Lighting (ambient + directional, :func:`shade`) is evaluated per vertex and interpolated
    (Gouraud); the rasteriser runs pyrender's flat shader, which under OSMesa was 3-4x faster
    than its per-pixel PBR shader on the same 256² image (measured here).

    Args:
        vertices: Vx3 metres; faces: Fx3; vertex_colors: Vx3 uint8 albedo (light grey when None);
        vertex_normals: Vx3 unit normals (computed when None).
    Returns:
        image HxWx3 uint8 (black background), mask HxW bool (pixels covered by the mesh).
    """
    import pyrender

    from omnifit_data.body.geometry import vertex_normals as _vn

    H, W = camera["resolution"]
    v = np.asarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.uint32)
    vn = _vn(v, np.asarray(faces, dtype=np.int64)) if vertex_normals is None else vertex_normals
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], doubleSided=True)
    prim = pyrender.Primitive(positions=v, color_0=shade(vertex_colors, vn, camera), indices=f, material=material)
    scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
    scene.add(pyrender.Mesh([prim]))
    B = camera_basis(camera)
    center = np.asarray(camera["center"], dtype=np.float64)
    half = float(camera["half_extent"])
    radius = float(np.linalg.norm(v - center, axis=1).max())
    pose = np.eye(4)
    pose[:3, :3] = B.T  # columns: right, up, back
    pose[:3, 3] = center + B[2] * (radius + 1.0)
    cam = pyrender.OrthographicCamera(xmag=half * W / H, ymag=half, znear=0.5, zfar=2.0 * radius + 1.5)
    scene.add(cam, pose=pose)
    color, depth = _renderer(W, H).render(scene, flags=pyrender.RenderFlags.FLAT)
    return np.ascontiguousarray(color[:, :, :3]), depth > 0


def render_front(vertices, faces, vertex_colors, global_orient, resolution=256, vertex_normals=None):
    """Front camera for the body's root orientation, and its render: (image, mask, camera)."""
    cam = front_camera(vertices, front_direction(global_orient), resolution)
    image, mask = render_mesh(vertices, faces, vertex_colors, cam, vertex_normals=vertex_normals)
    return image, mask, cam


def yaw_directions(front: np.ndarray, count: int) -> np.ndarray:
    """``count`` x 3 unit directions: ``front`` turned about +Y by ``j * 360 / count`` degrees,
    j = 0..count-1 (so row 0 is ``front``; with 4: front, left side, back, right side)."""
    f = np.asarray(front, dtype=np.float64).reshape(3)
    out = []
    for j in range(int(count)):
        a = 2.0 * math.pi * j / count
        c, s = math.cos(a), math.sin(a)
        out.append(np.array([c * f[0] + s * f[2], f[1], -s * f[0] + c * f[2]]))
    return np.stack(out) if out else np.zeros((0, 3))


def view_cameras(vertices: np.ndarray, front: np.ndarray, count: int, resolution: int | tuple[int, int] = 256) -> list[dict]:
    """The orthographic cameras of ``count`` yaw-spaced views (:func:`yaw_directions`), each framing ``vertices``."""
    return [front_camera(vertices, d, resolution) for d in yaw_directions(front, count)]
