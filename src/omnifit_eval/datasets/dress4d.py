"""4D-DRESS adapter: ETCH's test frames of a 4D-DRESS download as :class:`EvalSample` s, under two protocols.

Layout read (the published one, eth-ait/4d-dress)::

    {root}/{subject}/{Inner|Outer}/Take{n}/
        basic_info.pkl                      dict: gender (str or bytes), scan_frames (5-digit strings), rotation, offset
        Meshes_pkl/mesh-f{frame:05d}.pkl    dict: vertices [V,3] m, faces [F,3], colors, normals, uvs (any dtypes)
        SMPLX/mesh-f{frame:05d}_smplx.pkl   dict of flat SMPL-X arrays: global_orient [3], body_pose [63],
                                            left/right_hand_pose [12] (PCA, as shipped) or [45], jaw/leye/reye_pose [3],
                                            betas [10], expression [10], transl [3]
        SMPL/mesh-f{frame:05d}_smpl.pkl     the SMPL fit (its ``transl`` zero-translates the etch protocol's scan)
    {smplh}/{id}/mesh_smpl_{id}.obj         etch protocol: ETCH's SMPL(-H) ground truth (default {root}/smplh),
    {smplh}/{id}/info_{id}.npz              transl [3], joints [73,3], gender (0 female / 1 male), ...
    {smplh}/../model/{id}/{id}.obj          ETCH's zero-translated scans, used where present

Frames are addressed by ``basic_info['scan_frames']``; some takes start late (``00122_Outer_Take16`` at 00016).

**Hands.** The shipped fits hold 12 PCA components per hand (eth-ait/4d-dress#9: ``num_pca_comps=12,
use_pca=True, flat_hand_mean=False`` on the gendered SMPL-X v1.1 model). They are expanded through
the ground-truth model file's ``hands_components{l,r}`` (first rows) plus ``hands_mean{l,r}``. A
45-value hand is read as the full axis-angle hand pose.

**Body models.** The user's SMPL-X files (licence-restricted, not shipped) are in the body-model folder
(``body_models=``, default ``$OMNIFIT_BODY_MODELS``, see :mod:`~omnifit_eval.datasets.bodyfiles`).
``body_model="gendered"`` (default) takes each take's ``SMPLX_{MALE,FEMALE}`` by ``basic_info['gender']``;
the neutral file stands in for a missing gendered one only with a warning in the split's notes. A spec
or path takes that one model for every take (a warning when the takes' genders differ); None skips the
ground truth. Methods fit ``SMPLX_NEUTRAL`` of the folder (the topology the ground truth shares).

**Protocols** (:mod:`~omnifit_eval.datasets.protocols`): ``paper`` gives 5,000 Poisson-disk points
of the cleaned scan (:func:`omnifit_data.scanprep.prepare_scan`, seeded by the frame id) and SMPL-X ground
truth; ``etch`` gives ETCH's points and SMPL ground truth. Scan and body are zero-translated by the
fit's ``transl`` in both (``zero_transl=False`` keeps the capture frame under ``paper``).

**Guards.** The scan's and the body's extents must be person-sized (:mod:`~omnifit_eval.datasets.units`):
a unit mix-up is refused with the measured size and the likely unit. Betas beyond the model's components
are a warning in the notes. Every error names the file. Every pickle goes through the restricted unpickler.
"""

from __future__ import annotations

import dataclasses
import hashlib
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.datasets import etch
from omnifit_eval.datasets.types import EvalSample, Split

__all__ = ["MESH_FILE", "SMPLX_FILE", "SMPL_FILE", "BASIC_INFO", "ETCH_MESH", "ETCH_INFO", "ETCH_SCAN", "POSE_SHAPES",
           "take_frames", "selection", "read_smplx_params", "expand_hands", "hand_pca", "frame_seed", "read_basic_info",
           "make_split"]

MESH_FILE = "Meshes_pkl/mesh-f{frame:05d}.pkl"
SMPLX_FILE = "SMPLX/mesh-f{frame:05d}_smplx.pkl"
SMPL_FILE = "SMPL/mesh-f{frame:05d}_smpl.pkl"
BASIC_INFO = "basic_info.pkl"
ETCH_MESH = "{id}/mesh_smpl_{id}.obj"
ETCH_INFO = "{id}/info_{id}.npz"
ETCH_SCAN = "{id}/{id}.obj"
#: required shape of each SMPL-X field of a fit (betas / expression: any length; hands: 45, or PCA components)
POSE_SHAPES = {"global_orient": 3, "body_pose": 63, "left_hand_pose": 45, "right_hand_pose": 45,
               "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3, "transl": 3}
HANDS = {"left_hand_pose": "l", "right_hand_pose": "r"}
REQUIRED = ("global_orient", "body_pose", "betas", "transl")
SAMPLINGS = ("poisson", "area", "etch")


# -- files -----------------------------------------------------------------------------------------
def read_basic_info(take_dir: Path) -> dict[str, Any]:
    """``gender`` ('male' | 'female' | 'neutral') and ``scan_frames`` (ints, sorted) of a take's basic_info.pkl."""
    from omnifit_data.body.modelfile import read_pickle
    from omnifit_eval.datasets.bodyfiles import parse_gender

    path = Path(take_dir) / BASIC_INFO
    info = read_pickle(path)
    if not isinstance(info, dict):
        raise ValueError(f"{path}: expected a dict (gender, scan_frames, ...), got {type(info).__name__}")
    out: dict[str, Any] = {"gender": parse_gender(info.get("gender"), path)}
    frames = info.get("scan_frames")
    if frames is not None:
        try:
            out["scan_frames"] = sorted(int(f.decode() if isinstance(f, bytes) else f) for f in np.asarray(frames).reshape(-1))
        except (TypeError, ValueError):
            raise ValueError(f"{path}: field 'scan_frames' must list frame numbers (e.g. '00016'), got {frames!r}") from None
    return out


def take_frames(root: Path, take: str) -> list[int]:
    """The frames of a take: ``basic_info['scan_frames']`` where readable, else its ``Meshes_pkl/mesh-f*.pkl``, sorted."""
    d = etch.take_path(root, take)
    if (d / BASIC_INFO).is_file():
        frames = read_basic_info(d).get("scan_frames")
        if frames is not None:
            return frames
    out = []
    for p in (d / "Meshes_pkl").glob("mesh-f*.pkl"):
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
    """The flat float32 SMPL-X arrays of a fit pickle, shape-checked (errors name the file and field).

    Hand poses keep their length: 45 (axis-angle) or fewer (PCA components, see :func:`expand_hands`)."""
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
        try:
            a = np.asarray(d[k], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: field '{k}' is not numeric") from None
        if k in HANDS:
            if not 1 <= a.size <= 45:
                raise ValueError(f"{path}: field '{k}' has {a.size} values, expected 45 (axis-angle) or 1-45 PCA components")
        elif k in POSE_SHAPES and a.size != POSE_SHAPES[k]:
            raise ValueError(f"{path}: field '{k}' has {a.size} values, expected {POSE_SHAPES[k]}")
        if not np.isfinite(a).all():
            raise ValueError(f"{path}: field '{k}' holds NaN or infinite values")
        out[k] = a.astype(np.float32)
    return out


@lru_cache(maxsize=8)
def _hand_pca(path: str, mtime: float) -> dict[str, np.ndarray]:
    from omnifit_data.body.modelfile import read_model_file

    a = read_model_file(path)
    out = {}
    for side in "lr":
        for f, shape in ((f"hands_components{side}", (45, 45)), (f"hands_mean{side}", (45,))):
            if f not in a:
                raise ValueError(f"{path}: missing field '{f}' (needed to expand 4D-DRESS's PCA hand poses)")
            x = np.asarray(a[f], np.float64)
            if x.shape[1:] != shape[1:] or x.shape[0] < 1:
                raise ValueError(f"{path}: field '{f}' has shape {list(x.shape)}, expected {list(shape)}")
            out[f] = x
    return out


def hand_pca(model_path) -> dict[str, np.ndarray]:
    """``hands_components{l,r}`` [K,45] and ``hands_mean{l,r}`` [45] of an SMPL-X model file (cached per file)."""
    p = Path(model_path)
    return _hand_pca(str(p), p.stat().st_mtime)


def expand_hands(params: dict[str, np.ndarray], pca: dict[str, np.ndarray] | None, path) -> dict[str, np.ndarray]:
    """``params`` with PCA hand poses expanded to 45 axis-angle values, as smplx with ``use_pca=True,
    flat_hand_mean=False``: ``pose = coeffs @ hands_components[:K] + hands_mean``. 45-value hands are kept."""
    out = dict(params)
    for k, side in HANDS.items():
        a = params.get(k)
        if a is None or a.size == 45:
            continue
        if pca is None:
            raise ValueError(f"{path}: field '{k}' holds {a.size} PCA components; expanding them needs the SMPL-X model file")
        comps = pca[f"hands_components{side}"]
        if a.size > len(comps):
            raise ValueError(f"{path}: field '{k}' has {a.size} PCA components, the model file has {len(comps)}")
        out[k] = (a.astype(np.float64) @ comps[: a.size] + pca[f"hands_mean{side}"]).astype(np.float32)
    return out


def frame_seed(frame_id: str, seed: int = 0) -> int:
    """The point-sampling seed of a frame (protocol ``paper``): from the split seed and the frame id only."""
    return int.from_bytes(hashlib.sha256(f"{int(seed)}/{frame_id}".encode()).digest()[:8], "little") >> 1


def _read_mesh(path: Path, units: str) -> tuple[np.ndarray, np.ndarray]:
    from omnifit_data.body.modelfile import read_pickle
    from omnifit_eval.datasets.units import UNIT_SCALE, check_person_extent

    mesh = read_pickle(path)
    if not isinstance(mesh, dict) or "vertices" not in mesh or "faces" not in mesh:
        raise ValueError(f"{path}: expected a dict with fields 'vertices' and 'faces'")
    try:
        v = np.asarray(mesh["vertices"], dtype=np.float64).reshape(-1, 3) * UNIT_SCALE[units]
        f = np.asarray(mesh["faces"], dtype=np.int64).reshape(-1, 3)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: fields 'vertices' / 'faces' must be [V,3] / [F,3] numbers") from None
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{path}: field 'faces' indexes vertices outside [0, {len(v)})")
    check_person_extent(v, path, "the scan", units, "pass scan_units= (m, cm, mm) to the 4D-DRESS reader")
    return v, f


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    try:
        m = trimesh.load_mesh(path, process=False, maintain_order=True)
    except Exception as e:  # noqa: BLE001 - trimesh raises many types for a damaged file
        raise ValueError(f"{path}: not a readable mesh ({type(e).__name__}: {e})") from None
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _read_etch_info(path: Path) -> dict[str, np.ndarray]:
    import zipfile

    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable npz ({type(e).__name__}: {e})") from None
    for k in ("transl", "joints"):
        if k not in d:
            raise ValueError(f"{path}: missing field '{k}'")
    j = np.asarray(d["joints"], np.float64)
    if j.ndim != 2 or j.shape[1] != 3 or j.shape[0] < 22:
        raise ValueError(f"{path}: field 'joints' must be [J>=22, 3], got {list(j.shape)}")
    d["joints"], d["transl"] = j, np.asarray(d["transl"], np.float64).reshape(3)
    return d


# -- the split ---------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Take:
    gender: str
    model: Path | None          # the ground truth's SMPL-X file (paper)
    neutral: bool               # the neutral file stands in for the gendered one


class _Reader:
    """Reads frames of one split configuration (built by :func:`make_split`)."""

    def __init__(self, root: Path, name: str, protocol: str, takes: dict[str, _Take], single_model: Any, num_points: int,
                 seed: int, sampling: str, zero_transl: bool, scan_units: str, smplh: Path, smpl_model: Path | None) -> None:
        self.root, self.name, self.protocol, self.takes = root, name, protocol, takes
        self.single_model, self.num_points, self.seed, self.sampling = single_model, num_points, seed, sampling
        self.zero_transl, self.scan_units, self.smplh, self.smpl_model = zero_transl, scan_units, smplh, smpl_model

    def _gt_model_path(self, take: str):
        if self.single_model is not None:
            return self.single_model
        return self.takes[take].model

    def paper_gt(self, frame_id: str) -> tuple[dict, np.ndarray | None, np.ndarray | None, dict]:
        """(params zero-translated, vertices, joints, meta) of a frame's SMPL-X fit."""
        from omnifit_data.body import load_body_model
        from omnifit_data.synth.sample import body_forward
        from omnifit_eval.datasets.units import check_person_extent

        take, frame = etch.split_frame_id(frame_id)
        path = etch.take_path(self.root, take) / SMPLX_FILE.format(frame=frame)
        raw = read_smplx_params(path)
        spec = self._gt_model_path(take)
        model_path = None
        if spec is not None:
            from omnifit_data.body.registry import resolve_model_path

            model_path = resolve_model_path(spec)
        pca = hand_pca(model_path) if model_path is not None and any(
            raw.get(k) is not None and raw[k].size != 45 for k in HANDS) else None
        params = expand_hands(raw, pca, path)
        shift = params["transl"].astype(np.float64) if self.zero_transl else np.zeros(3)
        gt = dict(params)
        gt["transl"] = (params["transl"] - shift).astype(np.float32)
        meta: dict[str, Any] = {"transl": params["transl"].tolist(), "hands": "pca" if pca is not None else "axis-angle",
                                "fit": str(path)}
        vertices = joints = None
        if model_path is not None:
            model = load_body_model(str(model_path))
            nb = len(gt["betas"])
            if nb > model.num_betas:
                dropped = gt["betas"][model.num_betas:]
                meta["betas_ignored"] = {"count": int(nb - model.num_betas), "max_abs": float(np.abs(dropped).max())}
            vertices, joints, _ = body_forward(model, gt)
            check_person_extent(vertices, path, "the ground-truth body", "m", "check the fit and the SMPL-X model file")
            meta["body_model"] = model.checksum
        return gt, vertices, joints, {**meta, "shift": shift}

    def etch_gt(self, frame_id: str) -> tuple[np.ndarray, np.ndarray, dict]:
        """(SMPL vertices [6890,3], joints [24,3], meta) of ETCH's ground truth, zero-translated."""
        from omnifit_eval.datasets.protocols import SMPL_VERTICES
        from omnifit_eval.datasets.units import check_person_extent

        mpath, ipath = self.smplh / ETCH_MESH.format(id=frame_id), self.smplh / ETCH_INFO.format(id=frame_id)
        v, _ = _read_obj(mpath)
        if v.shape != (SMPL_VERTICES, 3):
            raise ValueError(f"{mpath}: a SMPL mesh has {SMPL_VERTICES} vertices, got {len(v)}")
        info = _read_etch_info(ipath)
        t = info["transl"]
        check_person_extent(v, mpath, "the SMPL body", "m", "ETCH's meshes are metres: check the file")
        j = info["joints"][:24] - t  # the first 22 are scored (MPJPE-22); SMPL-H's 22, 23 are not SMPL's hand joints
        return (v - t).astype(np.float32), j.astype(np.float32), {"smpl_mesh": str(mpath), "smpl_info": str(ipath),
                                                                  "smpl_transl": t.tolist()}

    def etch_scan(self, frame_id: str, info_transl: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
        """The uncleaned scan, zero-translated: ETCH's ``model/{id}/{id}.obj`` where present, else the take's
        mesh pickle minus the SMPL fit's ``transl``."""
        from omnifit_data.body.modelfile import read_pickle
        from omnifit_eval.datasets.units import check_person_extent

        processed = self.smplh.parent / "model" / ETCH_SCAN.format(id=frame_id)
        if processed.is_file():
            v, f = _read_obj(processed)
            check_person_extent(v, processed, "the scan", "m", "ETCH's scans are metres: check the file")
            return v - info_transl, f, str(processed)
        take, frame = etch.split_frame_id(frame_id)
        d = etch.take_path(self.root, take)
        v, f = _read_mesh(d / MESH_FILE.format(frame=frame), self.scan_units)
        spath = d / SMPL_FILE.format(frame=frame)
        fit = read_pickle(spath)
        if not isinstance(fit, dict) or "transl" not in fit:
            raise ValueError(f"{spath}: missing SMPL field 'transl' (it zero-translates the scan under protocol etch)")
        t = np.asarray(fit["transl"], np.float64).reshape(-1)
        if t.size != 3:
            raise ValueError(f"{spath}: field 'transl' has {t.size} values, expected 3")
        return v - t - info_transl, f, str(d / MESH_FILE.format(frame=frame))

    def load(self, frame_id: str, with_input: bool = True) -> EvalSample:
        from omnifit_data.scanprep import prepare_scan
        from omnifit_eval.datasets.protocols import etch_points

        take, frame = etch.split_frame_id(frame_id)
        d = etch.take_path(self.root, take)
        meta: dict[str, Any] = {"take": take, "frame": frame, "gender": self.takes[take].gender, "protocol": self.protocol,
                                "split": self.name}
        points = np.zeros((0, 3), np.float32)
        surface = None
        if self.protocol == "etch":
            vertices, joints, m = self.etch_gt(frame_id)
            meta.update(m)
            params, kind = None, "smpl24"
            if with_input:
                sv, sf, where = self.etch_scan(frame_id, np.asarray(m["smpl_transl"]))
                points = etch_points(sv, sf, self.num_points, self.seed)
                surface = (sv.astype(np.float32), sf)
                meta.update(scan=where, sampling="etch: trimesh.sample.sample_surface, uncleaned scan, seed+15")
        else:
            params, vertices, joints, m = self.paper_gt(frame_id)
            shift = m.pop("shift")
            meta.update(m)
            kind = "smplx55"
            if with_input:
                mesh_path = d / MESH_FILE.format(frame=frame)
                v, f = _read_mesh(mesh_path, self.scan_units)
                scan = prepare_scan((v - shift, f), num_points=self.num_points, seed=frame_seed(frame_id, self.seed),
                                    units="m", sampling=self.sampling)
                points, surface = scan.points, scan.mesh
                meta.update(scan=str(mesh_path), zero_transl=self.zero_transl, cleaning=scan.report)
        return EvalSample(id=frame_id, points=points, vertices=vertices, joints=joints, joints_kind=kind,
                          landmarks=None, params=params, surface=surface, meta=meta)

    def check(self, frame_id: str) -> list[str]:
        """Read and check every file of a frame (no sampling); raises on a problem, returns warnings."""
        take, frame = etch.split_frame_id(frame_id)
        d = etch.take_path(self.root, take)
        warn = []
        if self.protocol == "etch":
            _, _, m = self.etch_gt(frame_id)
            self.etch_scan(frame_id, np.asarray(m["smpl_transl"]))
        else:
            _read_mesh(d / MESH_FILE.format(frame=frame), self.scan_units)
            _, _, _, m = self.paper_gt(frame_id)
            if "betas_ignored" in m:
                warn.append(f"{m['fit']}: {m['betas_ignored']['count']} betas beyond the model's components ignored "
                            f"(largest |value| {m['betas_ignored']['max_abs']:.3g})")
        return warn


def make_split(name: str, root: Path, variant: str, takes: list[str] | None = None, protocol: str = "paper",
               body_models: Any = None, body_model: Any = "gendered", num_points: int = 5000, seed: int = 0,
               sampling: str | None = None, zero_transl: bool = True, scan_units: str = "m", smplh: Any = None,
               smpl_model: Any = None) -> tuple[Split, list[str]]:
    """The split and its list of problems (missing files, genders, model files), which the caller reports.

    Args:
        protocol: ``paper`` or ``etch`` (the split name decides it).
        body_models: the folder of the user's body-model files (default ``$OMNIFIT_BODY_MODELS``).
        body_model: ``"gendered"``, a spec / path (one model for every take), or None (no ground truth; paper).
        sampling: ``poisson`` (default, paper) or ``area`` on the cleaned scan; ``etch`` (ETCH's, the etch default).
        scan_units: the mesh pickles' unit (``m``; refused with the likely unit when the scans are not person-sized).
        smplh: the folder of ETCH's SMPL ground truth (etch; default ``{root}/smplh``).
        smpl_model: the SMPL file / folder whose template the bridge carries predictions to (etch; default
            ``{body_models}/smpl``).
    """
    from omnifit_eval.datasets import bodyfiles
    from omnifit_eval.datasets.protocols import PROTOCOL_TEXT, PROTOCOLS, bridge_available
    from omnifit_eval.datasets.selection import selection_digest
    from omnifit_eval.datasets.units import UNIT_SCALE

    root = Path(root)
    if protocol not in PROTOCOLS:
        raise ValueError(f"split {name}: protocol must be one of {list(PROTOCOLS)}, got {protocol!r}")
    sampling = sampling or ("etch" if protocol == "etch" else "poisson")
    if sampling not in SAMPLINGS or (protocol == "etch") != (sampling == "etch"):
        raise ValueError(f"split {name}: sampling {sampling!r} does not fit protocol {protocol} "
                         "(paper: poisson | area on the cleaned scan; etch: etch)")
    if scan_units not in UNIT_SCALE:
        raise ValueError(f"split {name}: scan_units must be one of {list(UNIT_SCALE)}, got {scan_units!r}")
    ids = selection(root, variant, takes)
    problems: list[str] = []
    notes: list[str] = [PROTOCOL_TEXT[protocol]]
    per_take: dict[str, int] = {}
    for f in ids:
        per_take[etch.split_frame_id(f)[0]] = per_take.get(etch.split_frame_id(f)[0], 0) + 1
    if variant == "all":
        per_take.update({t: 0 for t in (takes or etch.dress_test_takes()) if t not in per_take})
    folder = bodyfiles.body_models_folder(body_models)
    take_info: dict[str, _Take] = {}
    absent = set()
    for t, n in sorted(per_take.items()):
        d = etch.take_path(root, t)
        if not d.is_dir() or (variant == "all" and n == 0):
            absent.add(t)
            problems.append(f"take {t}: {d} is missing" + (f" ({n} frames of the split)" if n else " (or holds no Meshes_pkl)"))
            continue
        if not (d / BASIC_INFO).is_file():
            problems.append(f"{d / BASIC_INFO} is missing")
            absent.add(t)
            continue
        try:
            gender = read_basic_info(d)["gender"]
        except (ValueError, OSError) as e:
            problems.append(str(e))
            absent.add(t)
            continue
        take_info[t] = _Take(gender, None, False)
    # ground-truth and method models
    single = None
    method_model = "open"
    genders = sorted({ti.gender for ti in take_info.values()})
    need_smplx = protocol == "paper" and body_model is not None
    if protocol == "paper" and body_model not in (None, "gendered"):
        single = body_model
        method_model = str(body_model)
        if len(genders) > 1:
            notes.append(f"warning: one SMPL-X model ({body_model}) for every take, although the takes are {', '.join(genders)}"
                         " (body_model='gendered' takes each take's own)")
    elif need_smplx:
        if folder is None:
            problems.append(f"no body-model folder: pass body_models= (or --body-models) or set ${bodyfiles.ENV_VAR} to the "
                            "folder holding smplx/SMPLX_{MALE,FEMALE,NEUTRAL}.npz (or pass body_model=None to load the scans "
                            "without ground-truth bodies)")
        else:
            subst = set()
            for g in genders:
                found, tried = bodyfiles.find_smplx(folder, g)
                if found is None:
                    problems.append(f"SMPL-X model for gender {g} not found (looked in: {', '.join(map(str, tried))}); "
                                    "SMPL-X is licence-restricted: download it from https://smpl-x.is.tue.mpg.de")
                    continue
                if found.neutral:
                    subst.add(g)
                for ti in take_info.values():
                    if ti.gender == g:
                        ti.model, ti.neutral = found.path, found.neutral
            if subst:
                n = sum(1 for ti in take_info.values() if ti.neutral)
                notes.append(f"warning: SMPLX_NEUTRAL stands in for the {', '.join(sorted(subst))} model(s) of {n} take(s) "
                             f"(no SMPLX_{'/'.join(g.upper() for g in sorted(subst))} in {folder}): ground truth of the wrong gender")
    if folder is not None and single is None:
        neutral, _ = bodyfiles.find_smplx(folder, "neutral")
        if neutral is not None:
            method_model = str(neutral.path)
        elif take_info and any(ti.model for ti in take_info.values()):
            method_model = str(next(ti.model for ti in take_info.values() if ti.model))
            notes.append(f"methods fit {method_model} (no SMPLX_NEUTRAL in {folder})")
    if need_smplx:  # betas beyond the model's components: probe each take's first frame
        from omnifit_data.body import load_body_model

        first: dict[str, int] = {}
        for f in ids:
            first.setdefault(etch.split_frame_id(f)[0], etch.split_frame_id(f)[1])
        over = []
        for t, fr in first.items():
            spec = single if single is not None else (take_info[t].model if t in take_info else None)
            path = etch.take_path(root, t) / SMPLX_FILE.format(frame=fr)
            if spec is None or not path.is_file():
                continue
            try:
                nb = len(read_smplx_params(path)["betas"])
            except (ValueError, OSError):
                continue  # reported when the frame is read
            k = load_body_model(str(spec)).num_betas
            if nb > k:
                over.append((path, nb, k))
        if over:
            path, nb, k = over[0]
            notes.append(f"warning: the fits hold {nb} betas, the SMPL-X model uses {k} components: the values past {k} are "
                         f"ignored ({path}" + (f" and {len(over) - 1} more take(s))" if len(over) > 1 else ")"))
    # protocol etch: the SMPL ground truth and the bridge's template
    smplh_dir = Path(smplh) if smplh is not None else root / "smplh"
    smpl_file = None
    if protocol == "etch":
        if not smplh_dir.is_dir():
            problems.append(f"ETCH's SMPL ground truth folder {smplh_dir} is missing (protocol etch reads "
                            "{id}/mesh_smpl_{id}.obj and info_{id}.npz there; pass smplh=)")
        loc = smpl_model if smpl_model is not None else (None if folder is None else folder / "smpl")
        if loc is not None:
            found, tried = bodyfiles.find_smpl(loc, "neutral")
            if found is None:
                for g in ("male", "female"):
                    found, more = bodyfiles.find_smpl(loc, g)
                    tried += more
                    if found is not None:
                        break
            if found is None and smpl_model is not None:
                problems.append(f"SMPL model not found (looked in: {', '.join(map(str, tried[:6]))}, ...)")
            smpl_file = None if found is None else found.path
        why = bridge_available()
        if smpl_file is None:
            notes.append("no V2V: no SMPL model file to carry predictions to SMPL topology (pass smpl_model= or put "
                         "smpl/SMPL_NEUTRAL.pkl in the body-model folder); MPJPE-22 only")
        elif why:
            notes.append(f"no V2V: {why}; MPJPE-22 only")
        else:
            notes.append(f"V2V against the SMPL mesh, predictions carried to SMPL topology through {smpl_file}")
    for f in ids:
        take, frame = etch.split_frame_id(f)
        if take in absent:
            continue
        d = etch.take_path(root, take)
        rels = [MESH_FILE] + ([SMPLX_FILE] if protocol == "paper" else [])
        for rel in rels:
            p = d / rel.format(frame=frame)
            if not p.is_file():
                if protocol == "etch" and rel == MESH_FILE and (smplh_dir.parent / "model" / ETCH_SCAN.format(id=f)).is_file():
                    continue
                problems.append(f"{p} is missing")
        if protocol == "etch" and smplh_dir.is_dir():
            for rel in (ETCH_MESH, ETCH_INFO):
                p = smplh_dir / rel.format(id=f)
                if not p.is_file():
                    problems.append(f"{p} is missing")
    notes.append("4D-DRESS scans, ETCH's test takes; input: " + (
        f"{num_points:,} area-uniform points of the uncleaned scan (ETCH)" if protocol == "etch"
        else f"{num_points:,} {'Poisson-disk' if sampling == 'poisson' else 'area-uniform'} points of the cleaned scan"))
    if protocol == "paper":
        notes.append("ground truth: the dataset's SMPL-X fits (12-component PCA hands expanded, flat_hand_mean=False) through "
                     + ("no body model (no vertices or joints)" if body_model is None else
                        f"the SMPL-X model {body_model}" if single is not None else "each take's gendered SMPL-X model"))
    notes.append("scan and body zero-translated (the fit's transl subtracted), as ETCH" if zero_transl or protocol == "etch"
                 else "capture frame")
    reader = _Reader(root, name, protocol, take_info, single, num_points, seed, sampling, zero_transl, scan_units,
                     smplh_dir, smpl_file)
    gt_topology = None
    gt_regions = None
    if protocol == "etch" and smpl_file is not None and bridge_available() is None:
        from omnifit_eval.datasets.protocols import smpl_regions, smpl_template, to_smpl_topology

        def gt_topology(pred_vertices, model):
            return to_smpl_topology(pred_vertices, model, smpl_template(smpl_file))

        gt_regions = smpl_regions(smpl_template(smpl_file))
    sha = selection_digest(ids)
    checksum = ""
    if single is not None:
        from omnifit_data.body import load_body_model

        checksum = load_body_model(single).checksum
    split = Split(name=name, sha256=sha, source="4ddress", body_model=method_model, body_model_checksum=checksum,
                  landmark_ids=None, root=root, notes=tuple(notes), protocol=protocol, _ids=ids,
                  _load=lambda i: reader.load(ids[i]), _load_gt=lambda i: reader.load(ids[i], with_input=False),
                  _check=lambda i: reader.check(ids[i]), _to_gt_topology=gt_topology, gt_regions=gt_regions)
    return split, problems
