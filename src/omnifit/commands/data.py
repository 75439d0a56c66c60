"""``omnifit data sample | generate | verify | inspect | stats``: one synthetic sample as files, HDF5 shards.

``omnifit data sample --preset cape_like --seed 7 --out runs/sample7/`` writes one sample as plain
files (:func:`write_sample`: ``clothed.ply``, ``body.obj``, the point clouds and landmarks as PLY,
``front.png``, ``mask.png``, ``params.npz``, ``sample.json``, ``contact_sheet.png``; every write atomic,
meshes in their vertex order). ``generate`` writes resumable shards from a data config
(:mod:`omnifit_data.generation`), ``verify`` checks them, ``inspect`` renders a stored sample's sheet and
``stats`` summarises the samples' meta.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["register", "write_sample", "write_point_ply", "load_sample", "meta_stats", "contact_sheet"]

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

    p = subparsers.add_parser("generate", help="generate HDF5 shards from a data config (resumable)")
    p.add_argument("--config", required=True, help="data config YAML (configs/data/*.yaml)")
    p.add_argument("--out", required=True, help="output folder (a rerun finishes an interrupted run)")
    p.add_argument("--workers", type=int, default=1,
                   help="local worker processes (0 = no pool: in this process, for debugging), "
                        "or CPUs of a local Ray instance (default 1)")
    p.add_argument("--executor", choices=("local", "ray"), default="local", help="local process pool or Ray (default local)")
    p.add_argument("--address", default=None, help="Ray cluster address: auto or HOST:PORT (default: start a local instance)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set num_samples=100 --set synth.image_size=128")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (default: a bar on a terminal, a plain line every 10 s in a log)")
    p.set_defaults(func=_generate)

    p = subparsers.add_parser("verify", help="check a shard folder: checksums, schema, NaN/inf, ranges, counts")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--no-checksum", action="store_true", help="skip the sha256 comparison (faster)")
    p.add_argument("--no-progress", action="store_true", help="no progress")
    p.set_defaults(func=_verify)

    p = subparsers.add_parser("inspect", help="render one stored sample's contact sheet")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--index", type=int, default=0, help="global sample index (default 0)")
    p.add_argument("--out", required=True, help="output image (.png)")
    p.set_defaults(func=_inspect)

    p = subparsers.add_parser("stats", help="statistics of a shard folder from the samples' meta")
    p.add_argument("dir", help="shard folder")
    p.add_argument("--json", dest="json_out", default=None, help="also write the statistics as JSON here")
    p.add_argument("--all", action="store_true", help="every meta key, nested ones too (default: the headline keys)")
    p.set_defaults(func=_stats)


def _generate(args: argparse.Namespace) -> int:
    import shlex

    from omnifit_data.generation import generate, load_config

    if args.workers < 0:
        raise ValueError(f"--workers must be >= 0 (0 = in this process), got {args.workers}")
    cfg = load_config(args.config, args.overrides)
    t0 = time.perf_counter()
    try:
        man = generate(cfg, args.out, workers=args.workers, executor=args.executor, address=args.address,
                       progress=not args.no_progress, source=str(args.config))
    except KeyboardInterrupt as e:
        done = _recorded_samples(args.out)
        again = " ".join(shlex.quote(a) for a in ["omnifit", "data", "generate", "--config", args.config, "--out", args.out,
                                                  "--workers", str(args.workers), *sum((["--set", o] for o in args.overrides), [])])
        print(f"omnifit: stopped; {done} of {cfg['num_samples']} samples are finished and recorded in "
              f"{Path(args.out) / 'manifest.json'}; resume with: {again}", file=sys.stderr)
        e.reported = True
        raise
    dt = time.perf_counter() - t0
    n = sum(s["count"] for s in man["shards"])
    size = sum(s["bytes"] for s in man["shards"])
    print(f"{args.out}: {n} samples in {len(man['shards'])} shards, {size / 1e6:.1f} MB "
          f"({size / max(n, 1) / 1e3:.1f} kB/sample), {dt:.1f} s this run, complete={man['complete']}")
    return 0 if man["complete"] else 1


def _recorded_samples(out: str) -> int:
    try:
        return sum(int(s["count"]) for s in json.loads((Path(out) / "manifest.json").read_text())["shards"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def _verify(args: argparse.Namespace) -> int:
    from omnifit_data.shards.verify import verify_dir

    man, probs = verify_dir(args.dir, checksum=not args.no_checksum, progress=not args.no_progress)
    n = sum(s["count"] for s in man["shards"])
    if probs:
        for p in probs:
            print(f"FAIL {Path(args.dir) / p.file}{' field ' + repr(p.field) if p.field else ''}: {p.message}")
        print(f"{args.dir}: {len(probs)} problem(s) in {len(man['shards'])} shards")
        return 1
    print(f"{args.dir}: OK, {n} samples in {len(man['shards'])} shards (schema {man['schema_version']}, "
          f"checksums {'skipped' if args.no_checksum else 'match'})")
    return 0


# ----------------------------------------------------------------------------- sample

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
    from omnifit_data.body.registry import load_model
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


# ----------------------------------------------------------------------------- inspect

def load_sample(root: str | Path, index: int):
    """One stored sample as a :class:`~omnifit_data.synth.sample.Sample` (``clothed_mesh`` None), unrotated."""
    from omnifit_data.shards.reader import READER_FIELDS, ShardDataset
    from omnifit_data.synth.sample import Sample

    fields = [f for f in READER_FIELDS if f not in ("points", "normals", "colors", "views")]
    ds = ShardDataset(root, fields=fields, num_points=1, partial_ratio=0.0, rotate=None, allow_incomplete=True)
    if not 0 <= index < len(ds):
        raise ValueError(f"{root}: --index {index} is outside 0..{len(ds) - 1}")
    d = ds[index]
    k = next(i for i, s in enumerate(ds.shards) if s["start"] <= index < s["start"] + s["count"])
    h = ds._shard(k)
    j = index - ds.shards[k]["start"]
    f = h["file"]
    full = {name: f[name][j] for name in ("points_full", "normals_full", "colors_full", "points_partial")}
    ds.close()
    return Sample(points_full=full["points_full"], normals_full=full["normals_full"], colors_full=full["colors_full"],
                  points_partial=full["points_partial"], view_dir=d["view_dir"].numpy(), image=d["image"].numpy(),
                  mask=d["mask"].numpy(), camera=d["camera"], landmarks=d["landmarks"].numpy(), joints=d["joints"].numpy(),
                  vertices=d["vertices"].numpy(), params={k: v.numpy() for k, v in d["params"].items()},
                  norm_center=d["norm_center"].numpy(), norm_scale=np.float32(d["norm_scale"].item()), meta=d["meta"])


def contact_sheet(sample: Any, out: str | Path, title: str = "") -> Path:
    """A simple matplotlib sheet: image, full cloud, partial cloud + view direction, body with landmarks/joints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnifit_data.body.fileio import atomic_write

    fig, ax = plt.subplots(1, 4, figsize=(16, 4.6))
    ax[0].imshow(sample.image)
    ax[0].set_title(f"render {sample.image.shape[1]}x{sample.image.shape[0]}")
    pf = sample.points_full
    ax[1].scatter(pf[:, 0], pf[:, 1], s=0.3, c=sample.colors_full / 255.0)
    ax[1].set_title(f"full cloud (N={len(pf)}), front")
    pp = sample.points_partial
    ax[2].scatter(pp[:, 2], pp[:, 1], s=0.3, c="tab:blue")
    c = pp.mean(axis=0)
    v = sample.view_dir
    ax[2].annotate("", xy=(c[2] + 0.5 * v[2], c[1] + 0.5 * v[1]), xytext=(c[2], c[1]),
                   arrowprops={"arrowstyle": "->", "color": "red"})
    ax[2].set_title(f"partial (Np={len(pp)}), side; red = view_dir")
    vv = sample.vertices
    ax[3].scatter(vv[:, 0], vv[:, 1], s=0.2, c="0.75")
    ax[3].scatter(sample.landmarks[:, 0], sample.landmarks[:, 1], s=2, c="tab:green", label="landmarks")
    ax[3].scatter(sample.joints[:, 0], sample.joints[:, 1], s=8, c="tab:red", label="joints")
    ax[3].legend(loc="lower right", fontsize=7)
    ax[3].set_title("body (front): landmarks, joints")
    for a in ax[1:]:
        a.set_aspect("equal")
        a.set_xticks([])
        a.set_yticks([])
    ax[0].axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    with atomic_write(out, "wb") as f:
        fig.savefig(f, format=out.suffix.lstrip(".") or "png", dpi=110)
    plt.close(fig)
    return out


STORED_TITLES = ("full front", "full left", "full back", "full right", "partial", "render", "body")


def stored_sheet(sample: Any, body_faces: np.ndarray | None, out: str | Path, title: str = "", size: int = 192) -> Path:
    """The synthesis contact sheet's layout (:mod:`omnifit_data.synth.sheet`) for a *stored* sample.

    Shards keep no clothed mesh, so the four side views show the stored full cloud (splatted,
    shaded by depth) instead of the mesh; then the partial cloud seen from 90 degrees beside its
    viewer, the stored front render and the ground-truth body (rendered with the body model's
    faces when an OpenGL context is available, else splatted).
    """
    import math

    from omnifit_data.synth import render as rd
    from omnifit_data.synth import sheet as sh

    def yaw(d: np.ndarray, a: float) -> np.ndarray:
        c, s_ = math.cos(a), math.sin(a)
        return np.array([c * d[0] + s_ * d[2], d[1], -s_ * d[0] + c * d[2]])

    front = np.asarray(sample.camera["direction"], dtype=np.float64)
    pf = sample.points_full
    panels = [sh.splat_points(pf, rd.front_camera(pf, yaw(front, k * math.pi / 2), size)) for k in range(4)]
    side = yaw(np.asarray(sample.view_dir, dtype=np.float64), math.pi / 2)
    side[1] = 0.0
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else front
    panels.append(sh.splat_points(sample.points_partial, rd.front_camera(sample.points_partial, side, size)))
    from PIL import Image

    img = sample.image.copy()
    img[~sample.mask] = 255
    panels.append(np.asarray(Image.fromarray(img).resize((size, size), Image.BILINEAR)))
    cam = rd.front_camera(sample.vertices, front, size)
    body = None
    if body_faces is not None:
        try:
            im, mk = rd.render_mesh(sample.vertices, body_faces, None, cam)
            body = im.copy()
            body[~mk] = 255
        except Exception:  # no OpenGL context here: fall back to points
            body = None
    panels.append(body if body is not None else sh.splat_points(sample.vertices, cam))
    png = sh.compose_sheet([panels], labels=[title[:120]], title=None, titles=STORED_TITLES)
    sh.write_sheet(out, png)
    return Path(out)


def _inspect(args: argparse.Namespace) -> int:
    s = load_sample(args.dir, args.index)
    meta = {k: s.meta[k] for k in ("id", "preset", "garments", "pose_family", "stature") if k in s.meta}
    title = f"sample {args.index}: " + json.dumps(meta)
    try:
        import omnifit_data.synth.sheet  # noqa: F401
    except ImportError:
        contact_sheet(s, args.out, title=title)
    else:
        from omnifit_data.shards.manifest import load_manifest

        faces = None
        try:
            from omnifit_data.body import load_body_model

            faces = load_body_model(load_manifest(args.dir)["body_model"]["spec"]).faces
        except (FileNotFoundError, ValueError, KeyError):
            pass
        stored_sheet(s, faces, args.out, title=title)
    print(f"wrote {args.out}")
    return 0


# ----------------------------------------------------------------------------- stats

HEADLINE = {"stature": "stature [m]", "garments": "garments", "pose_family": "pose families", "visible_share": "visible share",
            "preset": "preset", "pose_preset": "pose preset", "scale_distortion": "scale distortion",
            "view_elevation_deg": "view elevation [deg]"}


def meta_stats(metas: list[dict[str, Any]], nested: bool = True) -> dict[str, Any]:
    """Summaries of every meta key: numbers -> mean/std/min/max, strings and string lists -> counts."""
    keys: list[str] = []
    for m in metas:
        keys += [k for k in m if k not in keys]
    out: dict[str, Any] = {}
    for k in keys:
        vals = [m[k] for m in metas if k in m]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            if k in ("seed", "index"):
                continue
            a = np.asarray(vals, dtype=np.float64)
            out[k] = {"n": len(a), "mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}
        elif all(isinstance(v, (str, bool)) for v in vals):
            c = Counter(str(v) for v in vals)
            if len(c) <= 50 and not (len(vals) > 1 and len(c) == len(vals)):  # skip per-sample ids
                out[k] = dict(c.most_common())
        elif all(isinstance(v, list) and all(isinstance(x, str) for x in v) for v in vals):
            out[k] = dict(Counter(x for v in vals for x in v).most_common())
        elif nested and all(isinstance(v, dict) for v in vals):
            sub = meta_stats(vals)
            for sk, sv in sub.items():
                out[f"{k}.{sk}"] = sv
    return out


def _stats(args: argparse.Namespace) -> int:
    import h5py
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from omnifit_data.shards.manifest import load_manifest
    from omnifit_data.shards.verify import open_shard

    root = Path(args.dir)
    man = load_manifest(root)
    metas: list[dict[str, Any]] = []
    for s in man["shards"]:
        with open_shard(root / s["file"], s["bytes"]) as f:
            assert isinstance(f, h5py.File)
            metas += [json.loads(b.decode("utf-8")) for b in f["meta"][()]]
    st = meta_stats(metas, nested=args.all)
    if not args.all:
        st = {HEADLINE[k]: st[k] for k in HEADLINE if k in st}
    con = Console()
    con.print(escape(f"{root}: {len(metas)} samples, {len(man['shards'])} shards, config '{man['config'].get('name')}'"))
    num = Table("meta key", "mean", "std", "min", "max", title="numeric")
    cat = Table("meta key", "counts", title="categories")
    for k, v in st.items():
        if "mean" in v:
            num.add_row(escape(k), *(f"{v[x]:.4g}" for x in ("mean", "std", "min", "max")))
        else:
            cat.add_row(escape(k), ", ".join(f"{a}: {b}" for a, b in list(v.items())[:12]) + (" ..." if len(v) > 12 else ""))
    con.print(num)
    con.print(cat)
    if args.json_out:
        from omnifit_data.body.fileio import write_json

        write_json(args.json_out, {"num_samples": len(metas), "stats": st})
    return 0
