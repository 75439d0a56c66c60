"""4D-DRESS adapter: ETCH's test frames of a 4D-DRESS download as :class:`EvalSample` s.

Layout read (the published one; nothing else is needed)::

    {root}/{subject}/{Inner|Outer}/Take{n}/
        basic_info.pkl                      dict: gender (str), scan_frames, rotation, offset
        Meshes_pkl/mesh-f{frame:05d}.pkl    dict: vertices [V,3] m, faces [F,3], colors, normals, uvs
        SMPLX/mesh-f{frame:05d}_smplx.pkl   dict of flat SMPL-X arrays: global_orient [3], body_pose [63],
                                            left/right_hand_pose [45], jaw/leye/reye_pose [3], betas [10],
                                            expression [E], transl [3]

Every pickle goes through the restricted unpickler (:func:`omnifit_data.body.modelfile.read_pickle`).
A sample's input is 5,000 points of the cleaned scan (:func:`omnifit_data.scan.prepare_scan`,
Poisson-disk, seeded by the frame id). As in ETCH, the scan and the body are zero-translated:
the SMPL-X ``transl`` is subtracted from both (``zero_transl=False`` keeps the capture frame).
The ground-truth body is the SMPL-X forward of the fit's parameters with the user's SMPL-X model
(licence-restricted, not shipped): ``body_model="gendered"`` (default) takes ``smplx-{gender}`` of the
take's ``basic_info.pkl`` from ``$OMNIFIT_BODY_MODELS``; a spec or path takes that model; None skips
the ground truth (vertices and joints None).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.datasets import etch
from omnifit_eval.datasets.types import EvalSample, Split

__all__ = ["MESH_FILE", "SMPLX_FILE", "BASIC_INFO", "POSE_SHAPES", "take_frames", "selection", "read_smplx_params",
           "frame_seed", "load_frame", "make_split"]

MESH_FILE = "Meshes_pkl/mesh-f{frame:05d}.pkl"
SMPLX_FILE = "SMPLX/mesh-f{frame:05d}_smplx.pkl"
BASIC_INFO = "basic_info.pkl"
#: required shape of each SMPL-X field of a fit (betas / expression: any length)
POSE_SHAPES = {"global_orient": 3, "body_pose": 63, "left_hand_pose": 45, "right_hand_pose": 45,
               "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3, "transl": 3}
REQUIRED = ("global_orient", "body_pose", "betas", "transl")


def take_frames(root: Path, take: str) -> list[int]:
    """The frames of a take found on disk (its ``Meshes_pkl/mesh-f*.pkl``), sorted."""
    d = etch.take_path(root, take) / "Meshes_pkl"
    out = []
    for p in d.glob("mesh-f*.pkl"):
        digits = p.stem[len("mesh-f"):]
        if digits.isdigit():
            out.append(int(digits))
    return sorted(out)


def selection(root: Path, variant: str, takes: list[str] | None = None) -> list[str]:
    """Frame ids of a 4D-DRESS split: ETCH's ratio-10 list, or every frame of the test takes on disk.

    ``takes`` restricts the split to some test takes (a partial download); unknown takes are an error.
    """
    test = etch.dress_test_takes()
    if takes is not None:
        bad = sorted(set(takes) - set(test))
        if bad:
            raise ValueError(f"takes {bad} are not 4D-DRESS test takes of ETCH's split")
    wanted = test if takes is None else [t for t in test if t in set(takes)]
    if variant == "ratio10":
        keep = set(wanted)
        return [f for f in etch.dress_ratio10_frames() if etch.split_frame_id(f)[0] in keep]
    if variant == "all":
        return [f"{t}_{i:05d}" for t in wanted for i in take_frames(root, t)]
    raise ValueError(f"unknown 4D-DRESS selection {variant!r}")


def read_smplx_params(path: Path) -> dict[str, np.ndarray]:
    """The flat float32 SMPL-X arrays of a fit pickle, shape-checked (errors name the file and field)."""
    from omnifit_data.body.modelfile import read_pickle

    d = read_pickle(path)
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a dict of SMPL-X arrays, got {type(d).__name__}")
    miss = [k for k in REQUIRED if k not in d]
    if miss:
        raise ValueError(f"{path}: missing SMPL-X field(s) {miss}")
    out: dict[str, np.ndarray] = {}
    for k in ("betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose",
              "reye_pose", "expression", "transl"):
        if k not in d or d[k] is None:
            continue
        a = np.asarray(d[k], dtype=np.float64).reshape(-1)
        if k in POSE_SHAPES and a.size != POSE_SHAPES[k]:
            raise ValueError(f"{path}: field '{k}' has {a.size} values, expected {POSE_SHAPES[k]}")
        if not np.isfinite(a).all():
            raise ValueError(f"{path}: field '{k}' holds NaN or infinite values")
        out[k] = a.astype(np.float32)
    return out


def frame_seed(frame_id: str, seed: int = 0) -> int:
    """The point-sampling seed of a frame: from the split seed and the frame id only."""
    return int.from_bytes(hashlib.sha256(f"{int(seed)}/{frame_id}".encode()).digest()[:8], "little") >> 1


def _gender(take_dir: Path) -> str:
    from omnifit_data.body.modelfile import read_pickle

    info = read_pickle(take_dir / BASIC_INFO)
    g = info.get("gender") if isinstance(info, dict) else None
    if not isinstance(g, str) or g.lower() not in ("male", "female", "neutral"):
        raise ValueError(f"{take_dir / BASIC_INFO}: field 'gender' must be 'male', 'female' or 'neutral', got {g!r}")
    return g.lower()


def load_frame(root: Path, frame_id: str, body_model: Any = "gendered", num_points: int = 5000, seed: int = 0,
               sampling: str = "poisson", zero_transl: bool = True) -> EvalSample:
    """One frame as an :class:`EvalSample` (see the module doc for ``body_model``)."""
    from omnifit_data.body.modelfile import read_pickle
    from omnifit_data.scan import prepare_scan

    take, frame = etch.split_frame_id(frame_id)
    d = etch.take_path(root, take)
    mesh_path = d / MESH_FILE.format(frame=frame)
    mesh = read_pickle(mesh_path)
    if not isinstance(mesh, dict) or "vertices" not in mesh or "faces" not in mesh:
        raise ValueError(f"{mesh_path}: expected a dict with fields 'vertices' and 'faces'")
    params = read_smplx_params(d / SMPLX_FILE.format(frame=frame))
    gender = _gender(d)
    shift = params["transl"].astype(np.float64) if zero_transl else np.zeros(3)
    verts = np.asarray(mesh["vertices"], dtype=np.float64) - shift
    scan = prepare_scan((verts, np.asarray(mesh["faces"])), num_points=num_points, seed=frame_seed(frame_id, seed),
                        units="m", sampling=sampling)
    gt = dict(params)
    gt["transl"] = (params["transl"] - shift).astype(np.float32)
    vertices = joints = None
    model = _model(body_model, gender)
    if model is not None:
        from omnifit_data.synth.sample import body_forward

        vertices, joints, _ = body_forward(model, gt)
    meta = {"take": take, "frame": frame, "gender": gender, "scan": str(mesh_path), "zero_transl": zero_transl,
            "transl": params["transl"].tolist(), "cleaning": scan.report,
            "body_model": None if model is None else model.checksum}
    return EvalSample(id=frame_id, points=scan.points, vertices=vertices, joints=joints, joints_kind="smplx55",
                      landmarks=None, params=gt, surface=scan.mesh, meta=meta)


def _model(spec: Any, gender: str):
    if spec is None:
        return None
    from omnifit_data.body import load_body_model

    if spec == "gendered":
        return load_body_model("smplx" if gender == "neutral" else f"smplx-{gender}")
    return load_body_model(spec)


def make_split(name: str, root: Path, variant: str, takes: list[str] | None = None,
               body_model: Any = "gendered", num_points: int = 5000, seed: int = 0, sampling: str = "poisson",
               zero_transl: bool = True) -> tuple[Split, list[str]]:
    """The split and its list of problems (missing files), which the caller reports."""
    from omnifit_eval.datasets.real import selection_digest

    ids = selection(root, variant, takes)
    problems = []
    per_take: dict[str, int] = {}
    for f in ids:
        per_take[etch.split_frame_id(f)[0]] = per_take.get(etch.split_frame_id(f)[0], 0) + 1
    if variant == "all":
        per_take.update({t: 0 for t in (takes or etch.dress_test_takes()) if t not in per_take})
    absent = set()
    for t, n in sorted(per_take.items()):
        d = etch.take_path(root, t)
        if not d.is_dir() or (variant == "all" and n == 0):
            absent.add(t)
            problems.append(f"take {t}: {d} is missing" + (f" ({n} frames of the split)" if n else " (or holds no Meshes_pkl)"))
        elif not (d / BASIC_INFO).is_file():
            problems.append(f"{d / BASIC_INFO} is missing")
    for f in ids:
        take, frame = etch.split_frame_id(f)
        if take in absent:
            continue
        for rel in (MESH_FILE, SMPLX_FILE):
            p = etch.take_path(root, take) / rel.format(frame=frame)
            if not p.is_file():
                problems.append(f"{p} is missing")
    checksum = ""
    if body_model not in (None, "gendered"):
        from omnifit_data.body import load_body_model

        checksum = load_body_model(body_model).checksum
    elif body_model == "gendered":
        from omnifit_data.body.registry import resolve_model_path

        for g in ("male", "female"):
            try:
                resolve_model_path(f"smplx-{g}")
            except FileNotFoundError as e:
                problems.append(f"{e} (or pass body_model=None to load the scans without ground-truth bodies)")
                break
    notes = ("4D-DRESS scans, ETCH's test takes; input: 5,000 Poisson-disk points of the cleaned scan",
             "ground truth: the dataset's SMPL-X fits through " + ("no body model (no vertices or joints)" if body_model is None
                                                                   else f"the SMPL-X model {body_model}"),
             "scan and body zero-translated (the fit's transl subtracted), as ETCH" if zero_transl else "capture frame")

    def load(i: int) -> EvalSample:
        s = load_frame(root, ids[i], body_model, num_points, seed, sampling, zero_transl)
        s.meta["split"] = name
        return s

    sha = selection_digest(ids)
    split = Split(name=name, sha256=sha, source="4ddress", body_model=str(body_model), body_model_checksum=checksum,
                  landmark_ids=None, root=Path(root), notes=notes, _ids=ids, _load=load)
    return split, problems
