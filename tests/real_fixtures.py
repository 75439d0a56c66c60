"""Writers of 4D-DRESS / ETCH / CAPE fixtures in the upstream layouts (no dataset file is committed).

The SMPL-X files are copies of the open model (``SMPLX_{MALE,FEMALE,NEUTRAL}.npz``), each with its own
template scale and a non-trivial hand PCA (a seeded orthonormal ``hands_components`` and a non-zero
``hands_mean``), so a reader that ignores the gender or the PCA gets measurably wrong bodies. With
``standin=True`` they are instead one SMPL-X-layout stand-in (:func:`omnifit_data.body.standin.make_standin`:
another topology of about 9,000 vertices, another mean shape and shape basis) with the same per-gender
scales and hand PCA, so that every method must reach them through the body-model bridge. The SMPL file is
a SMPL-layout model whose 6,890 template vertices are a fixed subset of an SMPL-X file's (by default the
open model's; the takes' ETCH meshes take the same subset of the posed body).
"""

from __future__ import annotations

import pickle
from functools import lru_cache
from pathlib import Path

import numpy as np

from omnifit_eval.datasets import dress4d, etch

GENDER_SCALE = {"male": 1.03, "female": 0.97, "neutral": 1.0}
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]


def dump(path: Path, obj, protocol: int = 4) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(obj, f, protocol=protocol)


def open_arrays() -> dict[str, np.ndarray]:
    from omnifit_data.body.registry import OPEN_MODEL_PATH

    with np.load(OPEN_MODEL_PATH) as z:
        return {k: z[k] for k in z.files}


STANDIN_SEED = 11


@lru_cache(maxsize=1)
def _standin_arrays() -> tuple[tuple[str, np.ndarray], ...]:
    from omnifit_data.body import load_body_model
    from omnifit_data.body.standin import make_standin

    a = dict(make_standin(load_body_model("open"), 9000, seed=STANDIN_SEED).arrays)
    # the smplx package reads the static face landmarks of every SMPL-X file (unused here: no face contour)
    a["lmk_faces_idx"] = np.zeros(51, np.int64)
    a["lmk_bary_coords"] = np.full((51, 3), 1 / 3, np.float32)
    return tuple(a.items())


def standin_arrays() -> dict[str, np.ndarray]:
    """The fields of the SMPL-X-layout stand-in (seed ``STANDIN_SEED``, built once per process)."""
    return dict(_standin_arrays())


def write_smplx_models(folder: Path, genders=("male", "female", "neutral"), ext: str = "npz",
                       standin: bool = False) -> dict[str, Path]:
    """``folder/smplx/SMPLX_{G}.npz`` copies of the open model (``standin``: of the stand-in); returns {gender: path}."""
    base = standin_arrays() if standin else open_arrays()
    out = {}
    for k, g in enumerate(("male", "female", "neutral")):
        if g not in genders:
            continue
        a = dict(base)
        a["v_template"] = (base["v_template"] * GENDER_SCALE[g]).astype(np.float32)
        rng = np.random.default_rng(100 + k)
        for side in "lr":
            q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
            a[f"hands_components{side}"] = q.astype(np.float32)
            a[f"hands_mean{side}"] = rng.normal(0, 0.15, 45).astype(np.float32)
        a = {kk: v for kk, v in a.items() if not kk.startswith("omnifit_model_name")}
        p = Path(folder) / "smplx" / f"SMPLX_{g.upper()}.{ext}"
        p.parent.mkdir(parents=True, exist_ok=True)
        if ext == "npz" and standin:
            from omnifit_data.body.modelfile import write_model_npz

            write_model_npz(p, a)
        elif ext == "npz":
            np.savez(p, **a)
        else:
            dump(p, a)
        out[g] = p
    return out


def smpl_subset_ids(num_vertices: int = 13718) -> np.ndarray:
    """The 6,890 vertex ids of an SMPL-X model of ``num_vertices`` (default the open model's) that make the SMPL
    fixture's template."""
    return np.linspace(0, num_vertices - 1, 6890).round().astype(np.int64)


def strip_faces() -> np.ndarray:
    """The default SMPL fixture's faces: a strip over its 6,890 vertices (not a surface)."""
    return np.stack([np.arange(6888), np.arange(1, 6889), np.arange(2, 6890)], 1)


def smpl_topology(smplx_file: Path) -> tuple[np.ndarray, np.ndarray]:
    """(6,890 vertex ids of ``smplx_file``'s template, faces [F,3] on them): a quadric edge collapse that keeps vertex
    positions, its face target corrected until exactly 6,890 vertices are left, so the SMPL fixture is a surface."""
    import pymeshlab
    from scipy.spatial import cKDTree

    from omnifit_data.body.modelfile import read_model_file

    a = read_model_file(smplx_file)
    v, f = np.asarray(a["v_template"], np.float64), np.asarray(a["f"], np.int64)
    target = 2 * 6890
    for _ in range(8):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f))
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, optimalplacement=False, preservetopology=True,
                                                    preserveboundary=True, qualitythr=0.5, autoclean=True)
        m = ms.current_mesh()
        n = m.vertex_number()
        if n == 6890:
            d, ids = cKDTree(v).query(m.vertex_matrix())
            assert d.max() < 1e-7, d.max()
            return ids.astype(np.int64), m.face_matrix().astype(np.int64)
        target += 2 * (6890 - n)
    raise RuntimeError(f"{smplx_file}: no decimation to 6,890 vertices (last {n})")


def write_smpl_model(path: Path, scale: float = 1.0, smplx_file: Path | None = None,
                     topology: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """A SMPL-layout model pickle (6,890 vertices, 24 joints, J_regressor a scipy sparse matrix as in SMPL's files),
    a vertex subset of ``smplx_file`` (default the open model).

    By default the subset is :func:`smpl_subset_ids` with :func:`strip_faces` and each joint the mean of its 8
    nearest vertices. With ``topology`` (``(ids, faces)`` of :func:`smpl_topology`) the faces are a surface and the
    regressor reproduces the SMPL-X file's first 24 rest joints exactly (min-norm weights on the 40 nearest vertices)."""
    import scipy.sparse

    if smplx_file is None:
        base = open_arrays()
    else:
        from omnifit_data.body.modelfile import read_model_file

        base = read_model_file(smplx_file)
    ids, faces = (smpl_subset_ids(len(base["v_template"])), strip_faces()) if topology is None else topology
    v = base["v_template"][ids].astype(np.float64) * scale
    rest = np.asarray(base["J_regressor"])[:24].astype(np.float64) @ base["v_template"].astype(np.float64) * scale
    jr = np.zeros((24, 6890))
    for j in range(24):
        near = np.argsort(np.linalg.norm(v - rest[j], axis=1))[: 8 if topology is None else 40]
        if topology is None:
            jr[j, near] = 1 / 8
        else:  # sum(w) = 1 and sum(w v) = joint: the min-norm change of the uniform weights
            A = np.vstack([v[near].T, np.ones((1, len(near)))])
            w0 = np.full(len(near), 1 / len(near))
            jr[j, near] = w0 + np.linalg.lstsq(A, np.r_[rest[j], 1.0] - A @ w0, rcond=None)[0]
    w = base["weights"][ids][:, :24].astype(np.float64) + 1e-6
    w /= w.sum(1, keepdims=True)
    kin = np.array([[4294967295, *SMPL_PARENTS[1:]], list(range(24))], dtype=np.int64)
    dump(path, {"v_template": v, "f": faces, "shapedirs": np.zeros((6890, 3, 10)), "posedirs": np.zeros((6890, 3, 207)),
                "J_regressor": scipy.sparse.csc_matrix(jr), "weights": w, "kintree_table": kin})
    return Path(path)


def smplx_params(frame: int, hands: str = "pca12", num_betas: int = 10) -> dict[str, np.ndarray]:
    """A frame's SMPL-X fit as 4D-DRESS ships it (12 PCA components per hand), or with 45-value hands."""
    rng = np.random.default_rng(frame)
    nh = 12 if hands == "pca12" else 45
    return {"global_orient": rng.normal(0, 0.2, 3), "body_pose": rng.normal(0, 0.15, 63),
            "left_hand_pose": rng.normal(0, 0.8, nh), "right_hand_pose": rng.normal(0, 0.8, nh),
            "jaw_pose": rng.normal(0, 0.05, 3), "leye_pose": np.zeros(3), "reye_pose": np.zeros(3),
            "betas": rng.normal(0, 0.5, num_betas), "expression": rng.normal(0, 0.3, 10),
            "transl": np.array([0.3, 0.9, -0.4]) + [0.001 * frame, 0, 0]}


def forward_smplx(model_path: Path, p: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """An independent SMPL-X forward of a pkl's parameters: the smplx package with the 4D-DRESS settings
    (use_pca, 12 components, flat_hand_mean=False); vertices [V,3], joints [55,3], float64."""
    import smplx
    import torch

    nh = len(p["left_hand_pose"])
    m = smplx.SMPLX(str(model_path), ext=Path(model_path).suffix[1:], use_pca=nh < 45, num_pca_comps=min(nh, 44),
                    flat_hand_mean=nh == 45, num_betas=len(p["betas"]), num_expression_coeffs=len(p["expression"]),
                    dtype=torch.float64)
    # the package's extra joints (after the 55, unused) pick SMPL-X vertex ids: kept in range for another topology
    m.vertex_joint_selector.extra_joints_idxs.clamp_(max=m.v_template.shape[0] - 1)
    t = {k: torch.as_tensor(np.asarray(v, np.float64)[None]) for k, v in p.items()}
    with torch.no_grad():
        o = m(**t, return_verts=True)
    return o.vertices[0].numpy(), o.joints[0, :55].numpy()


def ratio10_frames(take: str) -> list[int]:
    """The frames of ``take`` in ETCH's ratio-10 list."""
    return [etch.split_frame_id(f)[1] for f in etch.dress_ratio10_frames() if etch.split_frame_id(f)[0] == take]


def write_dress_take(root: Path, take: str, frames, gender="male", models: dict[str, Path] | None = None,
                     hands: str = "pca12", scan_scale: float = 1.0, gender_bytes: bool = False, num_betas: int = 10,
                     smplh: Path | None = None, smpl_ids: np.ndarray | None = None, scan_frames=None,
                     smpl_faces: np.ndarray | None = None) -> None:
    """One 4D-DRESS take: basic_info.pkl (scan_frames as 5-digit strings), Meshes_pkl, SMPLX and SMPL pickles; with
    ``smplh``, ETCH's ``{id}/mesh_smpl_{id}.obj`` + ``info_{id}.npz`` beside (the posed body's vertices ``smpl_ids``,
    faces ``smpl_faces``: the SMPL fixture's; default :func:`smpl_subset_ids` and :func:`strip_faces`). The scan is the
    posed body of the take's gendered model (so every method has something to fit), times ``scan_scale`` (1000:
    millimetres)."""
    import trimesh

    from omnifit_data.body import load_body_model
    from omnifit_data.synth.sample import body_forward

    d = etch.take_path(root, take)
    frames = list(frames)
    g = gender.encode() if gender_bytes else gender
    listed = frames if scan_frames is None else list(scan_frames)
    dump(d / dress4d.BASIC_INFO, {"scan_frames": [f"{f:05d}" for f in listed], "rotation": np.eye(3), "offset": None,
                                  "gender": g})
    model = load_body_model(str(models[gender])) if models else load_body_model("open")
    pca = dress4d.hand_pca(models[gender]) if models else None
    for fr in frames:
        p = smplx_params(fr, hands, num_betas)
        full = dress4d.expand_hands({k: np.asarray(v, np.float32) for k, v in p.items()}, pca, "fixture")
        v, j, _ = body_forward(model, full)
        dump(d / dress4d.MESH_FILE.format(frame=fr), {"vertices": (v * scan_scale).astype(np.float32),
                                                      "faces": model.faces.astype(np.int32),
                                                      "normals": np.zeros_like(v), "uvs": np.zeros((len(v), 2))})
        dump(d / dress4d.SMPLX_FILE.format(frame=fr), {k: np.asarray(val, np.float32) for k, val in p.items()})
        dump(d / dress4d.SMPL_FILE.format(frame=fr), {"transl": p["transl"].astype(np.float32), "betas": np.zeros(10)})
        if smplh is not None:
            fid = f"{take}_{fr:05d}"
            ids = smpl_subset_ids(len(v)) if smpl_ids is None else smpl_ids
            t = p["transl"]
            mesh = trimesh.Trimesh(v[ids] - t, strip_faces() if smpl_faces is None else smpl_faces, process=False)
            out = Path(smplh) / fid
            out.mkdir(parents=True, exist_ok=True)
            mesh.export(out / f"mesh_smpl_{fid}.obj")
            joints = np.zeros((73, 3), np.float32)
            joints[:55] = j - t
            np.savez(out / f"info_{fid}.npz", transl=np.zeros(3, np.float32), global_orient=p["global_orient"],
                     body_pose=p["body_pose"][:63].reshape(21, 3), betas=np.zeros(10, np.float32),
                     gender=np.array([1 if gender == "male" else 0], np.int32), joints=joints)
