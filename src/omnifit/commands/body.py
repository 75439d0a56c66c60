"""``omnifit body ...``: info, export, landmarks, build-open.

Model loading for every command (a damaged file named, ``body info``'s cache) is
:func:`omnifit_data.body.registry.load_model` / :func:`~omnifit_data.body.registry.model_info`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    spec_help = "body model: open (default), smplx, or a model file path (.npz / .pkl)"
    p = sub.add_parser("info", help="vertices, faces, joints, region counts, stature, checksum")
    p.add_argument("spec", nargs="?", default="open", help=spec_help)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_info)

    p = sub.add_parser("export", help="pose a body from a parameter file and write a mesh")
    p.add_argument("spec", nargs="?", default="open", help=spec_help)
    p.add_argument("--params", required=True, help=".npz with SMPL-X keys (betas, body_pose [B,63], ...)")
    p.add_argument("--out", required=True, help="output mesh (.obj or .ply); a batch writes name_000.obj, ...")
    p.set_defaults(func=_export)

    p = sub.add_parser("landmarks", help="choose a dense landmark set and save it as JSON")
    p.add_argument("spec", nargs="?", default="open", help=spec_help)
    p.add_argument("--count", type=int, default=600, help="number of landmarks, >= 1 (default 600)")
    p.add_argument("--allocation", default=None, help='JSON, e.g. \'{"head": 120, "body": 300, "hands": 180}\'')
    p.add_argument("--seed", type=int, default=0, help="farthest-point sampling seed (default 0)")
    p.add_argument("--out", required=True, help="output .json")
    p.set_defaults(func=_landmarks)

    p = sub.add_parser("build-open", help="rebuild the open model from anny (needs the 'build' extra)")
    p.add_argument("--out", default=None, help="output folder (default: the package's open_model/)")
    p.add_argument("--samples", type=int, default=None, help="phenotype samples (default: the shipped build's)")
    p.set_defaults(func=_build_open)


def _info(args: argparse.Namespace) -> int:
    from omnifit_data.body.registry import model_info

    info = model_info(args.spec)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"body model: {args.spec}")
    width = max(len(k) for k in info)
    for k, v in info.items():  # plain lines: nothing is cut, whatever the terminal width
        text = ", ".join(f"{a}: {b}" for a, b in v.items()) if isinstance(v, dict) else str(v)
        print(f"  {k:<{width}}  {text}")
    return 0


def _export(args: argparse.Namespace) -> int:
    import torch

    from omnifit_data.body.params import BodyParams
    from omnifit_data.body.registry import load_model
    from omnifit_data.meshfiles import write_mesh

    model = load_model(args.spec)
    params = BodyParams.load_npz(args.params, num_betas=model.num_betas, num_expression=model.num_expression)
    with torch.no_grad():
        out = model(params)
    out_path = Path(args.out)
    verts = out.vertices.numpy()
    if len(verts) == 1:
        write_mesh(out_path, verts[0], model.faces)
        print(f"wrote {out_path}")
    else:
        for i, v in enumerate(verts):
            p = out_path.with_name(f"{out_path.stem}_{i:03d}{out_path.suffix}")
            write_mesh(p, v, model.faces)
        print(f"wrote {len(verts)} meshes next to {out_path}")
    return 0


def _landmarks(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise ValueError(f"--count must be >= 1, got {args.count}")
    from omnifit_data.body.registry import load_model

    model = load_model(args.spec)
    allocation = None
    if args.allocation:
        try:
            allocation = {str(k): int(v) for k, v in json.loads(args.allocation).items()}
        except (json.JSONDecodeError, AttributeError, ValueError) as e:
            raise ValueError(f"--allocation must be a JSON object of region counts, got {args.allocation!r}") from e
    lm = model.landmarks(count=args.count, allocation=allocation, seed=args.seed)
    lm.save_json(args.out)
    print(f"wrote {args.out}: {lm.count} landmarks {lm.allocation}")
    return 0


def _build_open(args: argparse.Namespace) -> int:
    import dataclasses

    from omnifit_data.body.open_model.build import BuildConfig, write_open_model
    from omnifit_data.body.registry import OPEN_MODEL_PATH

    cfg = BuildConfig()
    if args.samples:
        cfg = dataclasses.replace(cfg, num_samples=args.samples)
    out = Path(args.out) if args.out else OPEN_MODEL_PATH.parent
    path = write_open_model(out, cfg)
    print(f"wrote {path}")
    return 0
