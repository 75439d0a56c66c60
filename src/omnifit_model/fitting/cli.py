"""``omnifit fit landmarks`` and ``omnifit fit scan``.

Both write ``params.npz`` (flat SMPL-X keys, float32) and ``body.obj`` (``body_000.obj``,
... for several bodies) into ``--out`` and print residual statistics in centimetres.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

__all__ = ["register", "read_landmarks", "read_points", "write_outputs"]


def register(subparsers) -> None:
    lm = subparsers.add_parser("landmarks", help="fit SMPL-X to 3D landmarks (.ply, .npy or .json)")
    lm.add_argument("landmarks_file", metavar="LMK", help="landmark positions in metres: .npy [M,3] or [B,M,3], .ply points, or .json")
    lm.add_argument("--out", required=True, help="output folder")
    lm.add_argument("--method", choices=("fast", "paper"), default="fast", help="solver (default: fast)")
    lm.add_argument("--model", default="open", help="body model: 'open' (default), 'smplx' or a model file path")
    lm.add_argument("--landmarks", dest="landmark_set", default=None,
                    help="landmark set JSON (omnifit body landmarks); default: the model's FPS set of the same count")
    lm.set_defaults(func=_run_landmarks)
    sc = subparsers.add_parser("scan", help="fit SMPL-X to a (clothed) scan or point cloud (.ply or .obj)")
    sc.add_argument("scan_file", metavar="SCAN", help="scan mesh or point cloud, metres")
    sc.add_argument("--out", required=True, help="output folder")
    sc.add_argument("--model", default="open", help="body model: 'open' (default), 'smplx' or a model file path")
    sc.add_argument("--up", default=None, help="world up axis if known, e.g. '0,1,0' (default: from the principal axes)")
    sc.add_argument("--points", type=int, default=20000, help="points sampled from a mesh surface (default 20000)")
    sc.set_defaults(func=_run_scan)


def read_landmarks(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """BxMx3 float64 landmarks and optional BxM weights from .npy / .ply / .json."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"landmark file not found: {path}")
    suffix = path.suffix.lower()
    weights = None
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as e:
            raise ValueError(f"{path}: cannot read as .npy ({e})") from e
    elif suffix == ".ply":
        import trimesh

        try:
            geom = trimesh.load(path, process=False)
        except Exception as e:
            raise ValueError(f"{path}: cannot read as .ply ({e})") from e
        arr = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))))
    elif suffix == ".json":
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        if isinstance(d, dict):
            if "landmarks" not in d:
                raise ValueError(f"{path}: missing field 'landmarks' (a list of [x, y, z] in metres)")
            arr = d["landmarks"]
            if "weights" in d:
                weights = np.asarray(d["weights"], dtype=np.float64)
        else:
            arr = d
        try:
            arr = np.asarray(arr, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: field 'landmarks' is not a numeric [M, 3] array ({e})") from e
    else:
        raise ValueError(f"{path}: unsupported landmark format '{suffix}' (use .npy, .ply or .json)")
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: landmarks are not numeric (dtype {arr.dtype})")
    arr = arr.astype(np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3 or arr.shape[1] == 0:
        raise ValueError(f"{path}: landmarks must have shape [M, 3] or [B, M, 3], got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: landmarks contain NaN or infinite values")
    return arr, weights


def read_points(path: str | Path, n_points: int = 20000, seed: int = 0) -> np.ndarray:
    """Nx3 float64 points of a scan: a mesh is sampled uniformly by area, a cloud is used as is."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scan file not found: {path}")
    if path.suffix.lower() not in (".ply", ".obj"):
        raise ValueError(f"{path}: unsupported scan format '{path.suffix}' (use .ply or .obj)")
    try:
        geom = trimesh.load(path, process=False, force=None)
    except Exception as e:
        raise ValueError(f"{path}: cannot read the scan ({e})") from e
    if isinstance(geom, trimesh.Scene):
        geom = geom.dump(concatenate=True) if len(geom.geometry) else None
    if geom is None or not hasattr(geom, "vertices") or len(geom.vertices) == 0:
        raise ValueError(f"{path}: the scan holds no points")
    if isinstance(geom, trimesh.Trimesh) and len(geom.faces) and geom.area > 0:
        pts, _ = trimesh.sample.sample_surface(geom, n_points, seed=seed)
    else:
        pts = np.asarray(geom.vertices)
    return np.asarray(pts, dtype=np.float64)


def write_outputs(out_dir: str | Path, result, faces: np.ndarray) -> list[Path]:
    """params.npz and body.obj (or body_000.obj, ...) into ``out_dir``, atomically."""
    import trimesh

    from omnifit_data.body.fileio import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [result.params.save_npz(out / "params.npz")]
    verts = result.vertices.detach().cpu().double().numpy()
    for b in range(verts.shape[0]):
        name = "body.obj" if verts.shape[0] == 1 else f"body_{b:03d}.obj"
        mesh = trimesh.Trimesh(vertices=verts[b].astype(np.float32), faces=faces, process=False)
        text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False)
        with atomic_write(out / name, "w") as f:
            f.write(text)
        written.append(out / name)
    return written


def _print_stats(label: str, result, weights=None) -> None:
    s = result.residual_stats(weights)
    print(f"{label}: {result.batch_size} body(ies), {result.iterations} iterations, {result.wall_time:.2f} s")
    print(f"  residual [cm]: mean {s['mean_cm']:.4f}  median {s['median_cm']:.4f}  max {s['max_cm']:.4f}")


def _run_landmarks(args: argparse.Namespace) -> int:
    import torch

    from omnifit_data.body import LandmarkSet, load_body_model
    from omnifit_model.fitting.api import fit_to_landmarks

    lm, weights = read_landmarks(args.landmarks_file)
    model = load_body_model(args.model)
    M = lm.shape[1]
    if args.landmark_set:
        lset = LandmarkSet.load_json(args.landmark_set, model)
    else:
        lset = model.landmarks(M)
    if lset.count != M:
        raise ValueError(f"{args.landmarks_file}: {M} landmarks, but the landmark set has {lset.count} ids")
    with torch.no_grad():
        res = fit_to_landmarks(model, lm, lset.indices, weights=weights, method=args.method)
    written = write_outputs(args.out, res, model.faces)
    _print_stats(f"fit landmarks ({args.method})", res, None if weights is None else torch.as_tensor(weights))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _run_scan(args: argparse.Namespace) -> int:
    from omnifit_data.body import load_body_model
    from omnifit_model.fitting.scan import fit_to_points

    pts = read_points(args.scan_file, args.points)
    up = None
    if args.up:
        try:
            up = [float(v) for v in args.up.split(",")]
        except ValueError as e:
            raise ValueError(f"--up must be three comma-separated numbers, got {args.up!r}") from e
        if len(up) != 3:
            raise ValueError(f"--up must be three comma-separated numbers, got {args.up!r}")
    model = load_body_model(args.model)
    res = fit_to_points(model, pts, up=up)
    written = write_outputs(args.out, res, model.faces)
    _print_stats("fit scan", res)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
