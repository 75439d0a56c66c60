"""CAPE adapter: ETCH's CAPE test subjects as :class:`EvalSample` s, SMPL ground truth.

Layout read (the CAPE release)::

    {root}/sequences/{subject}/{seq}/{seq}.{i:06d}.npz    v_posed [6890,3] m (clothed registration, SMPL
                                                          topology), pose [72] (SMPL axis-angle), transl [3]
    {root}/minimal_body_shape/{subject}/{subject}_minimal.npy   [6890,3] the subject's minimal body, rest pose
    {root}/misc/subj_genders.pkl                          {subject: "male" | "female"}
    {scans}/{subject}/{seq}/{seq}.{i:06d}.ply             optional raw scans, **millimetres** (``scans=``;
                                                          default ``{root}/raw_scans``)

What is scored, and why: CAPE ships SMPL registrations only.

* **Joints** (``joints_kind="smpl24"``): the 24 SMPL joints of the frame, from the user's SMPL model
  file (``smpl_model=`` a path or folder with ``SMPL_{MALE,FEMALE}.pkl`` / ``basicModel_{m,f}_lbs_*.pkl``;
  default ``$OMNIFIT_BODY_MODELS/smpl``): its ``J_regressor`` on the subject's minimal body gives
  the rest joints, and forward kinematics with ``pose`` plus ``transl`` poses them. The first 22
  are the joints SMPL and SMPL-X share, hence MPJPE-22. Without a SMPL model, joints are None.
* **Vertices**: only where the user supplies SMPL-X fits (``smplx_fits=`` a folder with
  ``{subject}/{seq}/{seq}.{i:06d}.npz`` holding ``vertices`` [V,3] m, or SMPL-X parameters together
  with ``body_model=``). Otherwise None: no V2V on CAPE.
* **Input**: the raw scan when found (cleaned, millimetres -> metres, 5,000 Poisson-disk points);
  else the clothed registration ``v_posed`` as a cloud (6,890 points, subsampled to 5,000). The
  sample's ``meta["input"]`` says which.

Every pickle goes through the restricted unpickler. Frames: every 5th of each test sequence
(``cape-test``, ETCH's subsampling as inherited from PTF) or every frame (``cape-test-all``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.datasets import etch
from omnifit_eval.datasets.types import EvalSample, Split

__all__ = ["FRAME_FILE", "MINIMAL_FILE", "GENDERS_FILE", "FRAME_STEP", "sequence_frames", "selection", "read_frame",
           "smpl_joints", "SmplJoints", "load_frame", "make_split"]

FRAME_FILE = "sequences/{subject}/{seq}/{seq}.{i:06d}.npz"
MINIMAL_FILE = "minimal_body_shape/{subject}/{subject}_minimal.npy"
GENDERS_FILE = "misc/subj_genders.pkl"
SCAN_FILE = "{subject}/{seq}/{seq}.{i:06d}.ply"
FRAME_STEP = {"step5": 5, "all": 1}
SMPL_VERTICES = 6890


def sequence_frames(root: Path, subject: str, seq: str) -> list[int]:
    d = Path(root) / "sequences" / subject / seq
    out = []
    for p in d.glob(f"{seq}.*.npz"):
        digits = p.name[len(seq) + 1:-len(".npz")]
        if digits.isdigit():
            out.append(int(digits))
    return sorted(out)


def selection(root: Path, variant: str, subjects: list[str] | None = None) -> list[str]:
    """Frame ids ``{subject}/{seq}/{i:06d}`` of the test subjects' sequences found under ``root``."""
    test = etch.cape_test_subjects()
    if subjects is not None:
        bad = sorted(set(subjects) - set(test))
        if bad:
            raise ValueError(f"subjects {bad} are not CAPE test subjects of ETCH's split ({test})")
    step = FRAME_STEP[variant]
    out = []
    for subj in test if subjects is None else [s for s in test if s in set(subjects)]:
        d = Path(root) / "sequences" / subj
        for seq in sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []:
            out += [f"{subj}/{seq}/{i:06d}" for i in etch.every_nth(sequence_frames(root, subj, seq), step)]
    return out


def _parse(frame_id: str) -> tuple[str, str, int]:
    subj, seq, i = frame_id.split("/")
    return subj, seq, int(i)


def read_frame(path: Path) -> dict[str, np.ndarray]:
    """``v_posed``, ``pose``, ``transl`` of a CAPE frame, shape-checked."""
    if not path.is_file():
        raise FileNotFoundError(f"CAPE frame not found: {path}")
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    want = {"v_posed": (SMPL_VERTICES, 3), "pose": (72,), "transl": (3,)}
    out = {}
    for k, shape in want.items():
        if k not in d:
            raise ValueError(f"{path}: missing field '{k}'")
        a = np.asarray(d[k], dtype=np.float64)
        a = a.reshape(shape) if a.size == int(np.prod(shape)) else a
        if a.shape != shape or not np.isfinite(a).all():
            raise ValueError(f"{path}: field '{k}' must be finite with shape {list(shape)}, got {list(np.shape(d[k]))}")
        out[k] = a
    return out


class SmplJoints:
    """The 24 SMPL joints of a posed subject from a SMPL model file's ``J_regressor`` and kinematic tree."""

    def __init__(self, model_file: Path) -> None:
        from omnifit_data.body.modelfile import read_model_file

        arrays = read_model_file(model_file)
        jr = np.asarray(arrays["J_regressor"], dtype=np.float64)
        if jr.shape != (24, SMPL_VERTICES):
            raise ValueError(f"{model_file}: field 'J_regressor' must be [24, {SMPL_VERTICES}] (a SMPL model), got {list(jr.shape)}")
        parents = np.asarray(arrays["kintree_table"])[0].astype(np.int64)
        parents[0] = -1
        self.J_regressor, self.parents, self.source = jr, parents, str(model_file)

    def __call__(self, minimal: np.ndarray, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        return smpl_joints(self.J_regressor, self.parents, minimal, pose, transl)


def smpl_joints(J_regressor: np.ndarray, parents: np.ndarray, rest_vertices: np.ndarray, pose: np.ndarray,
                transl: np.ndarray) -> np.ndarray:
    """24x3 float32 posed joints: ``J_regressor @ rest_vertices`` posed by forward kinematics.

    Args:
        J_regressor: 24xV. parents: 24 (root -1). rest_vertices: Vx3 rest-pose body, metres.
        pose: 72 axis-angle (root first). transl: 3, added to every joint.
    """
    import torch

    from omnifit_data.body.lbs import batch_rigid_transform, batch_rodrigues

    rest = torch.as_tensor(np.asarray(J_regressor, np.float64) @ np.asarray(rest_vertices, np.float64))[None]
    rot = batch_rodrigues(torch.as_tensor(np.asarray(pose, np.float64).reshape(24, 3))).reshape(1, 24, 3, 3)
    posed, _, _ = batch_rigid_transform(rot, rest, torch.as_tensor(parents))
    return (posed[0].numpy() + np.asarray(transl, np.float64)).astype(np.float32)


def _find_smpl(smpl_model: Any, gender: str) -> Path | None:
    import os

    if smpl_model is None:
        base = os.environ.get("OMNIFIT_BODY_MODELS")
        if not base:
            return None
        smpl_model = Path(base) / "smpl"
    p = Path(smpl_model)
    if p.is_file():
        return p
    g = gender[0].lower()
    for name in (f"SMPL_{gender.upper()}.pkl", f"SMPL_{gender.upper()}.npz", f"basicModel_{g}_lbs_10_207_0_v1.0.0.pkl",
                 f"basicmodel_{g}_lbs_10_207_0_v1.1.0.pkl", "SMPL_NEUTRAL.pkl"):
        if (p / name).is_file():
            return p / name
    return None


def load_frame(root: Path, frame_id: str, genders: dict[str, str], smpl: dict[str, SmplJoints | None],
               scans: Path | None, smplx_fits: Path | None, body_model: Any, num_points: int = 5000,
               seed: int = 0, sampling: str = "poisson") -> EvalSample:
    """One CAPE frame (see the module doc)."""
    from omnifit_data.scan import prepare_scan
    from omnifit_eval.datasets.dress4d import frame_seed

    subj, seq, i = _parse(frame_id)
    fpath = Path(root) / FRAME_FILE.format(subject=subj, seq=seq, i=i)
    fr = read_frame(fpath)
    gender = genders[subj]
    scan_path = None if scans is None else Path(scans) / SCAN_FILE.format(subject=subj, seq=seq, i=i)
    rng_seed = frame_seed(frame_id.replace("/", "_"), seed)
    if scan_path is not None and scan_path.is_file():
        sc = prepare_scan(scan_path, num_points=num_points, seed=rng_seed, units="mm", sampling=sampling)
        points, surface, what, report = sc.points, sc.mesh, f"raw scan (mm) {scan_path}", sc.report
    else:
        sc = prepare_scan(fr["v_posed"], num_points=num_points, seed=rng_seed, units="m", sampling=sampling)
        points, surface, what, report = sc.points, None, "clothed registration v_posed (no raw scan found)", sc.report
    joints = None
    jf = smpl.get(gender)
    if jf is not None:
        minimal = np.load(Path(root) / MINIMAL_FILE.format(subject=subj), allow_pickle=False)
        joints = jf(minimal, fr["pose"], fr["transl"])
    vertices = params = None
    if smplx_fits is not None:
        vertices, params = _smplx_fit(Path(smplx_fits) / SCAN_FILE.format(subject=subj, seq=seq, i=i).replace(".ply", ".npz"),
                                      body_model)
    meta = {"subject": subj, "sequence": seq, "frame": i, "gender": gender, "input": what, "cleaning": report,
            "smpl_model": None if jf is None else jf.source}
    return EvalSample(id=frame_id, points=points, vertices=vertices, joints=joints, joints_kind="smpl24",
                      landmarks=None, params=params, surface=surface, meta=meta)


def _smplx_fit(path: Path, body_model: Any) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
    if not path.is_file():
        raise FileNotFoundError(f"SMPL-X fit not found: {path} (smplx_fits= needs one npz per frame)")
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if "vertices" in d:
        v = np.asarray(d["vertices"], np.float32).reshape(-1, 3)
        if not np.isfinite(v).all():
            raise ValueError(f"{path}: field 'vertices' holds NaN or infinite values")
        return v, None
    if body_model is None:
        raise ValueError(f"{path}: holds SMPL-X parameters but no 'vertices'; pass body_model= to run the SMPL-X model")
    from omnifit_data.body import load_body_model
    from omnifit_data.synth.sample import body_forward

    params = {k: np.asarray(v, np.float32).reshape(-1) for k, v in d.items()}
    verts, _, _ = body_forward(load_body_model(body_model), params)
    return verts, params


def make_split(name: str, root: Path, variant: str, subjects: list[str] | None = None, smpl_model: Any = None,
               scans: Any = "auto", smplx_fits: Any = None, body_model: Any = None, num_points: int = 5000,
               seed: int = 0, sampling: str = "poisson") -> tuple[Split, list[str]]:
    """The split and its list of problems (missing files), which the caller reports."""
    from omnifit_data.body.modelfile import read_pickle
    from omnifit_eval.datasets.real import selection_digest

    root = Path(root)
    problems: list[str] = []
    genders: dict[str, str] = {}
    gpath = root / GENDERS_FILE
    if gpath.is_file():
        g = read_pickle(gpath)
        if not isinstance(g, dict):
            problems.append(f"{gpath}: expected a dict {{subject: gender}}")
        else:
            genders = {str(k): str(v).lower() for k, v in g.items()}
    else:
        problems.append(f"{gpath} is missing")
    ids = selection(root, variant, subjects)
    found = {_parse(f)[0] for f in ids}
    for subj in subjects or etch.cape_test_subjects():
        if subj not in found:
            problems.append(f"test subject {subj}: no frames under {root / 'sequences' / subj}")
    for subj in sorted({_parse(f)[0] for f in ids}):
        if subj not in genders and genders:
            problems.append(f"{gpath}: no gender for subject {subj}")
        if not (root / MINIMAL_FILE.format(subject=subj)).is_file():
            problems.append(f"{root / MINIMAL_FILE.format(subject=subj)} is missing")
    smpl = {}
    for g in sorted(set(genders.values())):
        p = _find_smpl(smpl_model, g)
        smpl[g] = SmplJoints(p) if p is not None else None
    scans_dir = (root / "raw_scans") if scans == "auto" else (None if scans is None else Path(scans))
    notes = ("CAPE test subjects 00122, 00159, 00215 (ETCH); SMPL registrations only",
             "MPJPE-22 from the 24 SMPL joints" + ("" if all(smpl.values()) and smpl else
                                                    " (no SMPL model file found: no joints; pass smpl_model=)"),
             "V2V from the user's SMPL-X fits" if smplx_fits is not None else "no V2V: CAPE has no SMPL-X ground truth "
             "(pass smplx_fits= a folder of SMPL-X npz per frame)",
             "input: raw scans in millimetres, converted to metres, where found; else the clothed registration")

    def load(i: int) -> EvalSample:
        s = load_frame(root, ids[i], genders, smpl, scans_dir, smplx_fits, body_model, num_points, seed, sampling)
        s.meta["split"] = name
        return s

    split = Split(name=name, sha256=selection_digest(ids), source="cape", body_model="smpl (joints)" if smplx_fits is None
                  else str(body_model or "smplx fits"), body_model_checksum="", landmark_ids=None, root=root, notes=notes,
                  _ids=ids, _load=load)
    return split, problems
