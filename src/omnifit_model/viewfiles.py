"""Image and camera files of the image adapter (``omnifit fit scan --image ... --camera ...``).

* An image is an 8-bit RGB file (PNG, JPEG, ...; read with Pillow) of the adapter's size; an image with
  another channel layout (grey, RGBA, palette) is an error naming the file.
* A camera is a JSON object as :mod:`omnifit_model.net.camera` describes (orthographic: ``center``,
  ``half_extent``, ``direction``, ``up``, ``resolution``; pinhole: ``model: pinhole``, ``position``,
  ``direction``, ``up``, ``focal``, ``principal``, ``resolution``), in the scan's frame and units.
* Without a camera file, :func:`default_front_camera` assumes the renderer's front view: an
  orthographic camera on +Z (the SMPL-X forward) framing the cloud, Y up.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["read_image", "read_camera", "default_front_camera", "scan_views"]


def read_image(path: str | Path) -> np.ndarray:
    """[H,W,3] uint8 RGB pixels of an image file; a one-line error for a missing, unreadable or non-RGB file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    try:
        with Image.open(path) as im:
            mode = im.mode
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as e:
        raise ValueError(f"{path}: not a readable image ({e})") from None
    if mode != "RGB":
        raise ValueError(f"{path}: has {len(mode) if mode in ('L', 'LA', 'RGBA', 'CMYK') else '?'} channel(s) "
                         f"(mode {mode}); the adapter reads 8-bit RGB images (convert it, e.g. drop the alpha channel)")
    return np.ascontiguousarray(arr, dtype=np.uint8)


def fit_view(image: np.ndarray, cam: dict[str, Any], size: int) -> tuple[np.ndarray, dict[str, Any], str | None]:
    """An image and its checked camera brought to the adapter's ``size x size``: the centred square crop of a non-square
    image, resized (Lanczos); the camera follows (:func:`~omnifit_model.net.camera.cropped_camera`). Returns (image,
    camera, a note saying what was done, None when nothing was)."""
    from PIL import Image

    from omnifit_model.net.camera import cropped_camera

    H, W = image.shape[:2]
    if tuple(cam["resolution"]) != (H, W):
        raise ValueError(f"an image is {H}x{W} pixels but its camera's resolution is {cam['resolution'][0]}x{cam['resolution'][1]}")
    if (H, W) == (size, size):
        return image, cam, None
    side = min(H, W)
    top, left = (H - side) // 2, (W - side) // 2
    crop = image[top : top + side, left : left + side]
    out = np.asarray(Image.fromarray(crop).resize((size, size), Image.LANCZOS), dtype=np.uint8)
    note = (f"{W}x{H} pixels" + (f" cropped to the centred {side}x{side}" if side != max(H, W) else "")
            + f" and resized to {size}x{size} (the adapter's size; the camera follows)")
    return out, cropped_camera(cam, top, left, side, size), note


def read_camera(path: str | Path) -> dict[str, Any]:
    """The camera dict of a JSON file, checked (:func:`~omnifit_model.net.camera.check_camera`, errors name the file)."""
    from omnifit_model.net.camera import check_camera

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"camera file not found: {path}")
    try:
        cam = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if isinstance(cam, dict) and isinstance(cam.get("camera"), dict):
        cam = cam["camera"]  # a sample's or a render's JSON holding a 'camera' object
    return check_camera(cam, str(path))


def default_front_camera(points: np.ndarray, resolution: tuple[int, int]) -> dict[str, Any]:
    """The synthesis' front camera for a cloud facing +Z with +Y up: orthographic, framing ``points`` [N,3]."""
    from omnifit_data.synth.render import front_camera

    return front_camera(np.asarray(points, dtype=np.float64), np.array([0.0, 0.0, 1.0]), tuple(resolution))


def scan_views(image_paths, camera_paths, points: np.ndarray, up, units: float) -> tuple[list, list]:
    """(images, cameras) of a scan's ``--image`` / ``--camera`` files, one camera per image in order, the cameras
    in metres like the ``points`` [N,3] (a camera file in the scan's units is scaled by ``units``, the factor to
    metres). A single front image may go without its camera (:func:`default_front_camera`, for a Y-up scan:
    ``up`` None or +Y); a one-line error otherwise, or for cameras without images."""
    from omnifit_model.net.camera import check_camera, scaled_camera

    images_in, cams_in = list(image_paths or []), list(camera_paths or [])
    if not images_in:
        raise ValueError(f"--camera given {len(cams_in)} time(s) without --image")
    if cams_in and len(cams_in) != len(images_in):
        raise ValueError(f"{len(images_in)} --image but {len(cams_in)} --camera: give one camera per image, in order")
    if not cams_in and len(images_in) > 1:
        raise ValueError(f"{len(images_in)} --image without --camera: only a single front image may go without its camera")
    images = [read_image(p) for p in images_in]
    if cams_in:
        cameras = [scaled_camera(read_camera(p), units) if units != 1.0 else read_camera(p) for p in cams_in]
    else:
        if isinstance(up, tuple | list) and not np.allclose(np.asarray(up, float) / np.linalg.norm(up), [0.0, 1.0, 0.0]):
            raise ValueError("--image without --camera assumes a Y-up scan facing +Z; give --camera for --up other than 0,1,0")
        cameras = [check_camera(default_front_camera(points, images[0].shape[:2]), "default front camera")]
    return images, cameras
