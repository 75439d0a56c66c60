"""`prepare` of the full 4ddress-test-ratio10 split (1,943 frames of the 128 ETCH test takes) on a generated root.

Target: preparing the 1,943-frame list from a full root takes under 10 minutes on this CPU,
methods excluded. The root is generated in the shipped 4D-DRESS layout (basic_info.pkl with scan_frames and
gender, Meshes_pkl, SMPLX fits with 12-component PCA hands, SMPL fits) for every frame of ETCH's list; the
scans are small person-sized meshes (a 2,562-vertex ellipsoid), the SMPL-X files copies of the open model
(tests/real_fixtures.py). ``prepare`` reads and checks every frame: both pickles, the scan's extent, the
PCA hands through the gendered model file and the ground-truth body's forward and extent.

    python benchmarks/bench_real_prepare.py [--root /tmp/omnifit-4ddress-full] [--keep]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import real_fixtures as rf  # noqa: E402
from common import machine, machine_line, write_result  # noqa: E402
from omnifit_eval.datasets import dress4d, etch, prepare_split  # noqa: E402


def generate(root: Path, bm: Path) -> dict:
    import trimesh

    t0 = time.perf_counter()
    rf.write_smplx_models(bm)
    ell = trimesh.creation.icosphere(subdivisions=4)
    scan_v = (np.asarray(ell.vertices) * [0.25, 0.85, 0.15]).astype(np.float32)
    faces = np.asarray(ell.faces, np.int32)
    frames: dict[str, list[int]] = {}
    for fid in etch.dress_ratio10_frames():
        take, fr = etch.split_frame_id(fid)
        frames.setdefault(take, []).append(fr)
    for k, (take, frs) in enumerate(frames.items()):
        d = etch.take_path(root, take)
        rf.dump(d / dress4d.BASIC_INFO, {"scan_frames": [f"{f:05d}" for f in frs], "rotation": np.eye(3), "offset": None,
                                         "gender": ("male", "female")[k % 2]})
        for fr in frs:
            p = rf.smplx_params(fr)
            rf.dump(d / dress4d.MESH_FILE.format(frame=fr), {"vertices": scan_v + p["transl"].astype(np.float32),
                                                             "faces": faces})
            rf.dump(d / dress4d.SMPLX_FILE.format(frame=fr), {kk: np.asarray(v, np.float32) for kk, v in p.items()})
            rf.dump(d / dress4d.SMPL_FILE.format(frame=fr), {"transl": p["transl"].astype(np.float32)})
    return {"takes": len(frames), "frames": sum(len(v) for v in frames.values()), "seconds": time.perf_counter() - t0,
            "scan_vertices": len(scan_v), "scan_faces": len(faces)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="/tmp/omnifit-4ddress-full")
    ap.add_argument("--keep", action="store_true", help="keep the generated root")
    a = ap.parse_args()
    base = Path(a.root)
    shutil.rmtree(base, ignore_errors=True)
    root, bm = base / "4d-dress", base / "body_models"
    m = machine()
    gen = generate(root, bm)
    t0 = time.perf_counter()
    prepare_split("4ddress-test-ratio10", root=root, body_models=bm, progress=False)
    sec = time.perf_counter() - t0
    data = {"machine": m, "generated": gen, "summary": {"frames": gen["frames"], "prepare_seconds": sec,
                                                        "frames_per_second": gen["frames"] / sec,
                                                        "under_10_minutes": sec < 600}}
    md = (f"## Real-split prepare: 4ddress-test-ratio10 (1,943 frames)\n\n{machine_line(m)}\n\n"
          f"| frames | takes | prepare [s] | frames / s | under 10 min |\n|---|---|---|---|---|\n"
          f"| {gen['frames']:,} | {gen['takes']} | {sec:.1f} | {gen['frames'] / sec:.1f} | {'yes' if sec < 600 else 'NO'} |\n\n"
          f"Generated root (not timed: {gen['seconds']:.0f} s): the shipped layout, PCA hands, scans of "
          f"{gen['scan_vertices']:,} vertices. `prepare` reads and checks every frame (both pickles, the scan's extent, the "
          "hands through the gendered SMPL-X file, the ground-truth forward and its extent); methods excluded.\n")
    write_result("real_prepare", data, md)
    if not a.keep:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
