"""CAPE adapter: ETCH's CAPE test subjects as :class:`EvalSample` s, SMPL ground truth.

Layout read (the CAPE release)::

    {root}/sequences/{subject}/{seq}/{seq}.{i:06d}.npz    v_posed [6890,3] m (clothed registration, SMPL
                                                          topology), pose [72] (SMPL axis-angle), transl [3]
    {root}/minimal_body_shape/{subject}/{subject}_minimal.npy   [6890,3] the subject's minimal body, rest pose
    {root}/misc/subj_genders.pkl                          {subject: "male" | "female"}: a Python-2 pickle
                                                          (latin1), str or bytes values, 17 subjects for 15 shipped
    {scans}/{subject}/{seq}/*.ply                         optional raw scans, **millimetres** (``scans=``;
                                                          default ``{root}/raw_scans``), paired with the
                                                          sequence's npz frames by sorted order (their names are
                                                          specified nowhere); a count mismatch is refused

What is scored, and why: CAPE ships SMPL registrations only.

* **Joints** (``joints_kind="smpl24"``): the 24 SMPL joints of the frame, from the user's SMPL model
  file (``smpl_model=`` a file or a folder, default ``{body_models}/smpl``; every name of
  :mod:`~omnifit_eval.datasets.bodyfiles`: ``SMPL_{MALE,FEMALE}.pkl``, ``basicModel_f_lbs_10_207_0_v1.0.0.pkl``,
  ``basicmodel_m_lbs_10_207_0_v1.0.0.pkl``, PTF's ``{male,female}/model.pkl``): its ``J_regressor`` on the
  subject's minimal body gives the rest joints, and forward kinematics with ``pose`` plus ``transl``
  poses them. The first 22 are the joints SMPL and SMPL-X share, hence MPJPE-22. Without a SMPL
  model, joints are None; a neutral file for a gendered subject is a warning in the notes.
* **Vertices**, protocol ``paper`` (``cape-test``): only where the user supplies SMPL-X fits
  (``smplx_fits=`` a folder with ``{subject}/{seq}/{seq}.{i:06d}.npz`` holding ``vertices`` [V,3] m, or
  SMPL-X parameters together with ``body_model=``). Otherwise None: no V2V.
* **Vertices**, protocol ``etch`` (``cape-test-etch``): the SMPL body (the subject's minimal shape
  posed by the frame's ``pose`` and ``transl`` with the SMPL file's skinning and pose correctives, as
  PTF's ``v_template`` = minimal shape); predictions are carried to SMPL topology by the body-model
  bridge before V2V.
* **Input**: the raw scan when found (cleaned, millimetres -> metres, 5,000 Poisson-disk points;
  ``scan_units=`` if yours differ: a scan that is not person-sized is refused with the likely unit);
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
           "read_genders", "smpl_joints", "SmplJoints", "raw_scan_pairs", "make_split"]

FRAME_FILE = "sequences/{subject}/{seq}/{seq}.{i:06d}.npz"
MINIMAL_FILE = "minimal_body_shape/{subject}/{subject}_minimal.npy"
GENDERS_FILE = "misc/subj_genders.pkl"
FIT_FILE = "{subject}/{seq}/{seq}.{i:06d}.npz"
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


def _load_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    """The arrays of an npz; one line naming the file when it is missing or damaged."""
    import zipfile

    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise ValueError(f"{path}: not a readable npz ({type(e).__name__}: {e})") from None


def read_frame(path: Path) -> dict[str, np.ndarray]:
    """``v_posed``, ``pose``, ``transl`` of a CAPE frame, shape-checked (errors name the file)."""
    d = _load_npz(path, "CAPE frame")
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


class _PlainUnpickler:
    """Plain containers, str and bytes only (no globals at all), Python-2 strings decoded as latin1."""

    @staticmethod
    def load(path: Path):
        import pickle

        from omnifit_data.body.modelfile import UnsafeModelFileError

        class U(pickle.Unpickler):
            def find_class(self, module, name):
                raise UnsafeModelFileError(f"{path}: refusing to load '{module}.{name}' (a genders file holds plain data only)")

        with open(path, "rb") as f:
            try:
                return U(f, encoding="latin1").load()
            except UnsafeModelFileError:
                raise
            except Exception as e:  # noqa: BLE001 - any damage: one line naming the file
                raise ValueError(f"{path}: cannot unpickle ({type(e).__name__}: {e})") from None


def read_genders(path: Path) -> dict[str, str]:
    """``{subject: 'male' | 'female' | 'neutral'}`` of ``misc/subj_genders.pkl`` (Python 2 or 3; str or bytes)."""
    from omnifit_eval.datasets.bodyfiles import parse_gender

    g = _PlainUnpickler.load(path)
    if not isinstance(g, dict):
        raise ValueError(f"{path}: expected a dict {{subject: gender}}, got {type(g).__name__}")
    out = {}
    for k, v in g.items():
        key = k.decode("latin1") if isinstance(k, bytes) else str(k)
        out[key] = parse_gender(v, path, f"gender of subject {key}")
    return out


class SmplJoints:
    """The 24 SMPL joints (and the SMPL body) of a posed subject from a SMPL model file."""

    def __init__(self, model_file: Path) -> None:
        from omnifit_data.body.modelfile import read_model_file

        arrays = read_model_file(model_file)
        jr = np.asarray(arrays["J_regressor"], dtype=np.float64)
        if jr.shape != (24, SMPL_VERTICES):
            raise ValueError(f"{model_file}: field 'J_regressor' must be [24, {SMPL_VERTICES}] (a SMPL model), got {list(jr.shape)}")
        parents = np.asarray(arrays["kintree_table"])[0].astype(np.int64)
        parents[0] = -1
        self.J_regressor, self.parents, self.source = jr, parents, str(model_file)
        self.weights = np.asarray(arrays["weights"], np.float64)
        pd = arrays.get("posedirs")
        self.posedirs = None if pd is None or not np.any(pd) else np.asarray(pd, np.float64).reshape(SMPL_VERTICES, 3, -1)

    def __call__(self, minimal: np.ndarray, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        return smpl_joints(self.J_regressor, self.parents, minimal, pose, transl)

    def body(self, minimal: np.ndarray, pose: np.ndarray, transl: np.ndarray) -> np.ndarray:
        """6890x3 float32: the minimal body posed by SMPL's skinning and pose correctives, translated."""
        import torch

        from omnifit_data.body.lbs import lbs

        V = SMPL_VERTICES
        t = lambda a: torch.as_tensor(np.asarray(a, np.float64))  # noqa: E731
        v, _ = lbs(torch.zeros(1, 0, dtype=torch.float64), t(pose).reshape(1, 24, 3), t(minimal), torch.zeros(V, 3, 0,
                   dtype=torch.float64), None if self.posedirs is None else t(self.posedirs), t(self.J_regressor),
                   torch.as_tensor(self.parents), t(self.weights))
        return (v[0].numpy() + np.asarray(transl, np.float64)).astype(np.float32)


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


def raw_scan_pairs(root: Path, scans: Path, subject: str, seq: str) -> tuple[dict[int, Path], str | None]:
    """``{frame: raw scan}`` of a sequence, paired by sorted order with its npz frames, and a problem (counts differ)."""
    d = Path(scans) / subject / seq
    if not d.is_dir():
        return {}, None
    plys = sorted(d.glob("*.ply"))
    frames = sequence_frames(root, subject, seq)
    if not plys:
        return {}, None
    if len(plys) != len(frames):
        return {}, (f"{d}: {len(plys)} raw scans for {len(frames)} npz frames of {subject}/{seq}; raw scans are paired with "
                    "frames by sorted order only, so the counts must agree (remove the extra files or pass scans=None)")
    return dict(zip(frames, plys)), None


class _Reader:
    def __init__(self, root, name, protocol, genders, smpl, scans, smplx_fits, body_model, num_points, seed, sampling,
                 scan_units) -> None:
        self.root, self.name, self.protocol, self.genders, self.smpl = Path(root), name, protocol, genders, smpl
        self.scans, self.smplx_fits, self.body_model = scans, smplx_fits, body_model
        self.num_points, self.seed, self.sampling, self.scan_units = num_points, seed, sampling, scan_units
        self._pairs: dict[tuple[str, str], dict[int, Path]] = {}

    def scan_path(self, subj: str, seq: str, i: int) -> Path | None:
        if self.scans is None:
            return None
        if (subj, seq) not in self._pairs:
            self._pairs[(subj, seq)] = raw_scan_pairs(self.root, self.scans, subj, seq)[0]
        return self._pairs[(subj, seq)].get(i)

    def _minimal(self, subj: str) -> np.ndarray:
        path = self.root / MINIMAL_FILE.format(subject=subj)
        try:
            m = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise ValueError(f"{path}: not a readable .npy ({type(e).__name__}: {e})") from None
        if m.shape != (SMPL_VERTICES, 3):
            raise ValueError(f"{path}: the minimal body must be [{SMPL_VERTICES}, 3], got {list(m.shape)}")
        return m

    def load(self, frame_id: str, with_input: bool = True) -> EvalSample:
        from omnifit_data.scanprep import prepare_scan
        from omnifit_eval.datasets.dress4d import frame_seed
        from omnifit_eval.datasets.units import check_person_extent

        subj, seq, i = _parse(frame_id)
        fpath = self.root / FRAME_FILE.format(subject=subj, seq=seq, i=i)
        fr = read_frame(fpath)
        gender = self.genders[subj]
        jf = self.smpl.get(gender)
        points, surface, what, report = np.zeros((0, 3), np.float32), None, "", {}
        if with_input:
            scan_path = self.scan_path(subj, seq, i)
            rng_seed = frame_seed(frame_id.replace("/", "_"), self.seed)
            if scan_path is not None:
                sc = prepare_scan(scan_path, num_points=self.num_points, seed=rng_seed, units=self.scan_units,
                                  sampling=self.sampling)
                check_person_extent(sc.mesh[0] if sc.mesh is not None else sc.points, scan_path, "the raw scan",
                                    self.scan_units, "pass scan_units= (CAPE's raw scans are millimetres: mm)")
                points, surface, what, report = sc.points, sc.mesh, f"raw scan ({self.scan_units}) {scan_path}", sc.report
            else:
                check_person_extent(fr["v_posed"], fpath, "field 'v_posed'", "m", "CAPE's registrations are metres")
                sc = prepare_scan(fr["v_posed"], num_points=self.num_points, seed=rng_seed, units="m", sampling=self.sampling)
                points, what, report = sc.points, "clothed registration v_posed (no raw scan found)", sc.report
        joints = vertices = params = None
        if jf is not None:
            minimal = self._minimal(subj)
            joints = jf(minimal, fr["pose"], fr["transl"])
            if self.protocol == "etch":
                vertices = jf.body(minimal, fr["pose"], fr["transl"])
                check_person_extent(vertices, fpath, "the SMPL body", "m", "check the minimal body file")
        if self.protocol == "paper" and self.smplx_fits is not None:
            vertices, params = _smplx_fit(Path(self.smplx_fits) / FIT_FILE.format(subject=subj, seq=seq, i=i), self.body_model)
        meta = {"subject": subj, "sequence": seq, "frame": i, "gender": gender, "input": what, "cleaning": report,
                "smpl_model": None if jf is None else jf.source, "protocol": self.protocol, "split": self.name}
        return EvalSample(id=frame_id, points=points, vertices=vertices, joints=joints, joints_kind="smpl24",
                          landmarks=None, params=params, surface=surface, meta=meta)

    def check(self, frame_id: str) -> list[str]:
        from omnifit_data.scanprep import load_geometry
        from omnifit_eval.datasets.units import UNIT_SCALE, check_person_extent

        subj, seq, i = _parse(frame_id)
        s = self.load(frame_id, with_input=False)
        sp = self.scan_path(subj, seq, i)
        if sp is not None:
            v, _, _ = load_geometry(sp)
            check_person_extent(np.asarray(v) * UNIT_SCALE[self.scan_units], sp, "the raw scan", self.scan_units,
                                "pass scan_units= (CAPE's raw scans are millimetres: mm)")
        del s
        return []


def _smplx_fit(path: Path, body_model: Any) -> tuple[np.ndarray, dict[str, np.ndarray] | None]:
    d = _load_npz(path, "SMPL-X fit (smplx_fits= needs one npz per frame)")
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


def make_split(name: str, root: Path, variant: str, subjects: list[str] | None = None, protocol: str = "paper",
               body_models: Any = None, smpl_model: Any = None, scans: Any = "auto", scan_units: str = "mm",
               smplx_fits: Any = None, body_model: Any = None, num_points: int = 5000, seed: int = 0,
               sampling: str = "poisson") -> tuple[Split, list[str]]:
    """The split and its list of problems (missing files, genders, model files), which the caller reports.

    Args:
        body_models: the folder of the user's body-model files (default ``$OMNIFIT_BODY_MODELS``): SMPL files
            under ``smpl/`` (unless ``smpl_model=``), and ``smplx/SMPLX_NEUTRAL`` which the methods fit.
        scans: the raw-scan folder (``"auto"``: ``{root}/raw_scans`` where present; None: registrations only).
        scan_units: the raw scans' unit (``mm`` as CAPE ships them).
    """
    from omnifit_eval.datasets import bodyfiles
    from omnifit_eval.datasets.protocols import PROTOCOL_TEXT, PROTOCOLS, bridge_available
    from omnifit_eval.datasets.selection import selection_digest
    from omnifit_eval.datasets.units import UNIT_SCALE

    root = Path(root)
    if protocol not in PROTOCOLS:
        raise ValueError(f"split {name}: protocol must be one of {list(PROTOCOLS)}, got {protocol!r}")
    if scan_units not in UNIT_SCALE:
        raise ValueError(f"split {name}: scan_units must be one of {list(UNIT_SCALE)}, got {scan_units!r}")
    problems: list[str] = []
    notes: list[str] = [PROTOCOL_TEXT[protocol], "CAPE test subjects 00122, 00159, 00215 (ETCH); SMPL registrations only"]
    genders: dict[str, str] = {}
    gpath = root / GENDERS_FILE
    if gpath.is_file():
        try:
            genders = read_genders(gpath)
        except ValueError as e:
            problems.append(str(e))
    else:
        problems.append(f"{gpath} is missing")
    ids = selection(root, variant, subjects)
    found = {_parse(f)[0] for f in ids}
    for subj in subjects or etch.cape_test_subjects():
        if subj not in found:
            problems.append(f"test subject {subj}: no frames under {root / 'sequences' / subj}")
    for subj in sorted(found):
        if subj not in genders and genders:
            problems.append(f"{gpath}: no gender for subject {subj}")
        if not (root / MINIMAL_FILE.format(subject=subj)).is_file():
            problems.append(f"{root / MINIMAL_FILE.format(subject=subj)} is missing")
    folder = bodyfiles.body_models_folder(body_models)
    loc = Path(smpl_model) if smpl_model is not None else (None if folder is None else folder / "smpl")
    smpl: dict[str, SmplJoints | None] = {}
    subst = []
    for g in sorted({genders[s] for s in found if s in genders}):
        hit, tried = (None, []) if loc is None else bodyfiles.find_smpl(loc, g)
        if hit is None and smpl_model is not None:
            problems.append(f"SMPL model for gender {g} not found under smpl_model={smpl_model} (looked for: "
                            f"{', '.join(str(t) for t in tried[:8])}, ...)")
        if hit is not None and hit.neutral:
            subst.append(g)
        smpl[g] = SmplJoints(hit.path) if hit is not None else None
    if subst:
        notes.append(f"warning: the neutral SMPL model stands in for the {', '.join(subst)} model(s) (no gendered file "
                     f"in {loc}): joints of the wrong gender")
    have_smpl = bool(smpl) and all(smpl.values())
    notes.append("MPJPE-22 from the 24 SMPL joints" + ("" if have_smpl else
                 " (no SMPL model file found: no joints; pass smpl_model= or --smpl-model, or put the SMPL files under "
                 "smpl/ in the body-model folder)"))
    gt_topology = gt_regions = None
    if protocol == "etch":
        why = bridge_available()
        if not have_smpl:
            notes.append("no V2V: no SMPL model file")
        elif why:
            notes.append(f"no V2V: {why}; MPJPE-22 only")
        else:
            from omnifit_eval.datasets.protocols import (
                smpl_regions,
                smpl_template,
                to_smpl_topology,
            )

            tmpl_file = next(iter(smpl.values())).source
            notes.append(f"V2V against the posed SMPL body, predictions carried to SMPL topology through {tmpl_file}")

            def gt_topology(pred_vertices, model):
                return to_smpl_topology(pred_vertices, model, smpl_template(tmpl_file))

            gt_regions = smpl_regions(smpl_template(tmpl_file))
    else:
        notes.append("V2V from the user's SMPL-X fits" if smplx_fits is not None else "no V2V: CAPE has no SMPL-X ground "
                     "truth (pass smplx_fits= / --smplx-fits a folder of SMPL-X npz per frame)")
    scans_dir = (root / "raw_scans") if scans == "auto" else (None if scans is None else Path(scans))
    if scans_dir is not None and scans_dir.is_dir():
        for subj, seq in sorted({_parse(f)[:2] for f in ids}):
            _, problem = raw_scan_pairs(root, scans_dir, subj, seq)
            if problem:
                problems.append(problem)
        notes.append(f"input: raw scans ({scan_units}, converted to metres) paired with the npz frames by sorted order "
                     "(CAPE names them nowhere), where found; else the clothed registration")
    else:
        notes.append("input: the clothed registration v_posed (no raw scans)")
    method_model = "open"
    if folder is not None:
        neutral, _ = bodyfiles.find_smplx(folder, "neutral")
        if neutral is not None:
            method_model = str(neutral.path)
    if protocol == "paper" and smplx_fits is not None and body_model is not None:
        method_model = str(body_model)
    reader = _Reader(root, name, protocol, genders, smpl, scans_dir, smplx_fits, body_model, num_points, seed, sampling,
                     scan_units)
    split = Split(name=name, sha256=selection_digest(ids), source="cape", body_model=method_model, body_model_checksum="",
                  landmark_ids=None, root=root, notes=tuple(notes), protocol=protocol, _ids=ids,
                  _load=lambda i: reader.load(ids[i]), _load_gt=lambda i: reader.load(ids[i], with_input=False),
                  _check=lambda i: reader.check(ids[i]), _to_gt_topology=gt_topology, gt_regions=gt_regions)
    return split, problems
