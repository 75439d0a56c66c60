"""``omnifit data sample``: one synthetic sample written as plain files.

    omnifit data sample --preset cape_like --seed 7 --out runs/sample7/

writes ``clothed.ply`` (mesh with vertex colours), ``body.obj``, ``points_full.ply``
(points, normals, colours), ``points_partial.ply``, ``landmarks.ply``, ``front.png``
and ``mask.png``, ``params.npz`` (SMPL-X keys), ``sample.json`` (meta, camera, view,
normalisation, the resolved config) and ``contact_sheet.png``. Every write is atomic;
meshes keep their vertex order (``process=False``).
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["register", "write_sample", "write_point_ply"]

SAMPLE_DESCRIPTION = """\
Generate one synthetic clothed human and write it as plain files:

    omnifit data sample --preset cape_like --seed 7 --out runs/sample7/

writes clothed.ply (mesh with vertex colours), body.obj, points_full.ply (points, normals,
colours), points_partial.ply, landmarks.ply, front.png and mask.png, params.npz (SMPL-X keys),
sample.json (meta, camera, view, normalisation, the resolved config) and contact_sheet.png.
Every write is atomic; meshes keep their vertex order.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from omnifit_data.synth.sample import PRESETS

    p = subparsers.add_parser("sample", help="generate one synthetic clothed human and write it as files",
                              description=SAMPLE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default=None, help=f"clothing preset: {' | '.join(PRESETS)} (default: cape_like)")
    p.add_argument("--seed", type=int, default=0, help="sample seed (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model", default="open", help="body model: 'open' or a path to an SMPL-X .npz/.pkl (default: open)")
    p.add_argument("--config", default=None, help="YAML synth config (SynthConfig fields)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set num_points=5000 --set partial_mode=depth")
    p.set_defaults(func=_cmd_sample)


def _parse_overrides(items: list[str]) -> dict[str, Any]:
    import yaml

    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE (e.g. num_points=5000)")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _cmd_sample(args: argparse.Namespace) -> int:

    from omnifit_data.body.cli import load_model
    from omnifit_data.paths import output_folder
    from omnifit_data.synth.sample import SynthConfig, make_sample

    output_folder(args.out)
    d: dict[str, Any] = {}
    if args.config:
        from omnifit_data.configio import read_yaml_mapping

        d = read_yaml_mapping(args.config, "synth config")
    d.update(_parse_overrides(args.set))
    if args.preset is not None:
        d["preset"] = args.preset
    d["return_mesh"] = True
    source = " with ".join(x for x in (args.config, "--set overrides" if args.set else "") if x) or "command line"
    cfg = SynthConfig.from_dict(d, source=source)
    model = load_model(args.model)
    sample = make_sample(args.seed, cfg, model)
    files = write_sample(args.out, sample, model.faces, cfg.to_dict())
    print(f"wrote {len(files)} files to {args.out}: {', '.join(sorted(p.name for p in files))}")
    return 0


def write_point_ply(path, points: np.ndarray, normals: np.ndarray | None = None, colors: np.ndarray | None = None) -> Path:
    """Binary little-endian PLY of a point cloud (float32 xyz, optional float32 normals, uint8 rgb), atomic."""
    from omnifit_data.body.fileio import atomic_write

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


def _write_bytes(path: Path, data: bytes) -> Path:
    from omnifit_data.body.fileio import atomic_write

    with atomic_write(path, "wb") as f:
        f.write(data)
    return path


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def write_sample(out, sample, body_faces: np.ndarray, config: dict | None = None, sheet: bool = True) -> list[Path]:
    """Write one sample's files into folder ``out`` (see module doc). Needs ``sample.clothed_mesh``."""
    import trimesh

    from omnifit_data.body import BodyParams
    from omnifit_data.body.fileio import write_json
    from omnifit_data.synth.sheet import compose_sheet, sample_panels

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if sample.clothed_mesh is None:
        raise ValueError("write_sample needs the clothed mesh: generate with return_mesh=True")
    cv, cf, cc = sample.clothed_mesh
    files = []
    clothed = trimesh.Trimesh(cv, cf, vertex_colors=cc, process=False)
    files.append(_write_bytes(out / "clothed.ply", clothed.export(file_type="ply")))
    body = trimesh.Trimesh(sample.vertices, body_faces, process=False)
    obj = body.export(file_type="obj", include_normals=False, include_texture=False)
    files.append(_write_bytes(out / "body.obj", obj.encode() if isinstance(obj, str) else obj))
    files.append(write_point_ply(out / "points_full.ply", sample.points_full, sample.normals_full, sample.colors_full))
    files.append(write_point_ply(out / "points_partial.ply", sample.points_partial))
    files.append(write_point_ply(out / "landmarks.ply", sample.landmarks))
    files.append(_write_bytes(out / "front.png", _png(sample.image)))
    files.append(_write_bytes(out / "mask.png", _png(sample.mask.astype(np.uint8) * 255)))
    files.append(BodyParams.from_numpy(sample.params).save_npz(out / "params.npz"))
    info = {"meta": sample.meta, "camera": sample.camera, "view_dir": sample.view_dir.tolist(),
            "norm_center": sample.norm_center.tolist(), "norm_scale": float(sample.norm_scale),
            "config": config}
    files.append(write_json(out / "sample.json", info))
    if sheet:
        panels = sample_panels(sample, cv, cf, cc, body_faces, size=160)
        label = f"{sample.meta.get('id', '')}  {', '.join(sample.meta.get('garments', []))}"
        png = compose_sheet([panels], labels=[label])
        files.append(_write_bytes(out / "contact_sheet.png", png))
    return files
