"""The body-model bridge: a dense correspondence between two body models' surfaces, from their templates alone.

A landmark network trained on one model (the open model) predicts points on *its* surface. To fit another
SMPL-X-layout model (a user's ``SMPLX_NEUTRAL.npz``), each of those points needs its counterpart on the other
model's surface. Nothing is shared between the two files but the meaning of the 55 SMPL-X joints: no vertex ids,
no shape space. So the bridge registers the target model to the source template:

1. **pose and shape**: the target's betas, the 55 joint rotations and a translation are fitted so that its joints
   meet the source's joints and its surface meets the source's (a symmetric nearest-point term, re-matched as it
   goes);
2. **non-rigid refinement**: per-vertex offsets of that target body, smooth by a mesh Laplacian whose weight is
   annealed from stiff to loose (non-rigid ICP), pulling it onto the source surface in both directions; pairs
   farther than a few centimetres or with opposed normals are ignored;
3. **closest surface point**: every source vertex is projected onto the deformed target: a triangle of the
   target and barycentric weights (:class:`~omnifit_data.body.surface.SurfacePoints`), which hold for the
   target's own rest surface too, because the deformation kept its topology.

The result, :class:`Bridge`, maps source vertices (or landmarks: :meth:`Bridge.at`) to target surface points and
carries target-topology vertices to the source topology (:meth:`Bridge.carry`: how an SMPL-X fit gets an SMPL
mesh). It reports its quality: the registration's joint and surface residuals and the share of points whose
normals disagree.

A bridge is computed once per pair of model checksums and cached in the user's cache folder
(``$OMNIFIT_CACHE``, else ``$XDG_CACHE_HOME/omnifit``, else ``~/.cache/omnifit``; subfolder ``bridges/``), written
atomically with a content hash; a damaged cache file is detected, reported and recomputed.

The source can also be an SMPL model (:meth:`Template.from_smpl_file`: 24 joints, of which the first 22 are
SMPL-X's first 22): the bridge from SMPL's template to an SMPL-X-layout model gives every SMPL vertex a point on
that model, so any fit of it can be scored against SMPL meshes (CAPE, ETCH's protocol).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifit_data.body.fileio import atomic_write
from omnifit_data.body.geometry import face_cross, vertex_normals
from omnifit_data.body.surface import SurfacePoints, closest_points, vertex_faces

if TYPE_CHECKING:
    from omnifit_data.body.model import BodyModel

__all__ = ["BRIDGE_VERSION", "Bridge", "BridgeError", "BridgeOptions", "Template", "bridge", "bridge_to_template", "cache_dir", "register"]

BRIDGE_VERSION = "omnifit-bridge/1"
SMPL_SHARED_JOINTS = 22  # SMPL's joints 0..21 are SMPL-X's 0..21 (pelvis to wrists); 22/23 (hands) have no twin


@dataclasses.dataclass(frozen=True)
class Template:
    """A rest surface with joints: what a bridge's source is computed from.

    Attributes:
        vertices: Vx3 float64 rest vertices, metres (Y up).
        faces: Fx3 int64 triangles.
        joints: Jx3 float64 rest joints, metres.
        joint_ids: J int64: the SMPL-X joint (0..54) each row of ``joints`` is.
        checksum: identity of the model it came from (part of the cache key).
        source: where it came from (messages).
        outer: V bools, the vertices on the outer surface (not inside the mouth or behind the eyes), over which the
            quality report is taken (landmarks lie there); None: all.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    joint_ids: np.ndarray
    checksum: str
    source: str = "<template>"
    outer: np.ndarray | None = None

    @classmethod
    def from_model(cls, model: BodyModel) -> Template:
        """The rest template (zero shape, zero pose) of an SMPL-X-layout model, with its 55 joints."""
        from omnifit_data.body.landmarks import model_outer_mask

        v = model.v_template.detach().cpu().double().numpy()
        return cls(v, np.asarray(model.faces, np.int64), model.J_template.detach().cpu().double().numpy(), np.arange(55),
                   model.checksum, model.source, model_outer_mask(model, v))

    @classmethod
    def from_arrays(cls, vertices, faces, joints, joint_ids=None, source: str = "<arrays>") -> Template:
        """A template from plain arrays (``joint_ids``: default 0..J-1); its checksum hashes the arrays."""
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        j = np.asarray(joints, np.float64)
        ids = np.arange(len(j)) if joint_ids is None else np.asarray(joint_ids, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or j.shape != (len(ids), 3):
            raise ValueError(f"{source}: a template needs vertices [V,3], faces [F,3] and joints [J,3] matching joint_ids "
                             f"[J], got {list(v.shape)}, {list(f.shape)}, {list(j.shape)}, {list(ids.shape)}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{source}: faces index vertices outside [0, {len(v)})")
        if ids.min() < 0 or ids.max() >= 55:
            raise ValueError(f"{source}: joint_ids must be SMPL-X joints 0..54")
        h = hashlib.sha256()
        for a in (v.astype(np.float32), f, j.astype(np.float32), ids):
            h.update(np.ascontiguousarray(a).tobytes())
        return cls(v, f, j, ids, h.hexdigest(), source)

    @classmethod
    def from_smpl_file(cls, path: str | os.PathLike) -> Template:
        """An SMPL model file (``SMPL_NEUTRAL.pkl``, ``basicModel_f_lbs_10_207_0_v1.0.0.pkl``, ``.npz``; the pickle read
        with the restricted unpickler, no chumpy needed): its template and the joints its ``J_regressor`` gives;
        the first 22 joints are SMPL-X's first 22, the two hand joints are left out."""
        from omnifit_data.body.modelfile import ModelFileError, read_model_file

        a = read_model_file(path)
        for key in ("v_template", "f", "J_regressor"):
            if key not in a:
                raise ModelFileError(f"{path}: missing field '{key}' (not an SMPL model file)")
        v = np.asarray(a["v_template"], np.float64)
        jr = np.asarray(a["J_regressor"], np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ModelFileError(f"{path}: field 'v_template' must be [V,3], got {list(v.shape)}")
        if jr.ndim != 2 or jr.shape[1] != len(v) or jr.shape[0] < SMPL_SHARED_JOINTS:
            raise ModelFileError(f"{path}: field 'J_regressor' must be [24,{len(v)}], got {list(jr.shape)}")
        t = cls.from_arrays(v, a["f"], (jr @ v)[:SMPL_SHARED_JOINTS], np.arange(SMPL_SHARED_JOINTS), source=str(path))
        return t


class BridgeError(ValueError):
    """Two models whose surfaces cannot be registered (the target is not a human body in the SMPL-X layout, or
    its joints mean something else)."""


@dataclasses.dataclass(frozen=True)
class BridgeOptions:
    """Registration settings (metres). Part of the cache key.

    Attributes:
        fit_steps: Adam steps of the pose-and-shape stage (the first third on the joints alone).
        stiffness: the Laplacian weights of the non-rigid stages, stiff to loose.
        max_distance: pairs farther apart than this are ignored in the non-rigid stages.
        min_normal_dot: pairs whose normals agree less than this are ignored (and counted as disagreeing in the
            quality report).
        max_joint_rms, max_surface_p95, max_normal_disagree: a registration worse than any of these is refused
            (:class:`BridgeError`) instead of used: the stand-in SMPL-X of the tests registers at 0.05 cm / 0.03 cm /
            1.9 % (``benchmarks/bench_bridge.py``); a model that is not a human body fails them by far.
    """

    fit_steps: int = 300
    stiffness: tuple[float, ...] = (30.0, 10.0, 3.0, 1.0, 0.5)
    max_distance: float = 0.05
    min_normal_dot: float = 0.5
    max_joint_rms: float = 0.05
    max_surface_p95: float = 0.02
    max_normal_disagree: float = 0.15

    def key(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


@dataclasses.dataclass(frozen=True)
class Bridge:
    """Source vertices as points on a target model's surface.

    Attributes:
        points: the Vs source vertices' points on the target (triangles of the target's faces, barycentric weights).
        source_checksum, target_checksum: the two models' identities.
        quality: registration figures, metres unless named: ``joint_rms_m`` (stage 1, the shared joints),
            ``surface_median_m`` / ``surface_p95_m`` / ``surface_max_m`` (source vertices to the registered
            target surface), ``normal_disagree_share`` (source vertices whose normal and the target's normal at
            the point differ by more than 60 degrees), over the source's outer-surface vertices (``over``; the
            mouth's and eyes' insides have no counterpart on every model), ``seconds`` (time to compute), ``version``.
        cached: loaded from the cache (not computed by this call).
    """

    points: SurfacePoints
    source_checksum: str
    target_checksum: str
    quality: dict[str, Any]
    cached: bool = False

    @property
    def num_source_vertices(self) -> int:
        return len(self.points)

    def at(self, source_ids) -> SurfacePoints:
        """The target surface points of source vertex ids [M] (e.g. a landmark set)."""
        ids = np.asarray(source_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= len(self.points)):
            raise ValueError(f"source vertex ids must lie in [0, {len(self.points)}), got [{ids.min()}, {ids.max()}]")
        return self.points.subset(ids)

    def carry(self, target_vertices):
        """Target-topology vertices [..., Vt, 3] (numpy or torch) -> source topology [..., Vs, 3]."""
        return self.points.points(target_vertices)

    def summary(self) -> dict[str, Any]:
        """What a result file records of the bridge (JSON-ready)."""
        q = self.quality
        return {"version": q.get("version"), "source_checksum": self.source_checksum, "target_checksum": self.target_checksum,
                "joint_rms_cm": round(100 * q["joint_rms_m"], 3), "surface_median_cm": round(100 * q["surface_median_m"], 3),
                "surface_p95_cm": round(100 * q["surface_p95_m"], 3), "normal_disagree_share": round(q["normal_disagree_share"], 4),
                "cached": self.cached}


# ------------------------------------------------------------------------------------------------
# registration
# ------------------------------------------------------------------------------------------------
def _seeded_subset(n: int, k: int, seed: int) -> np.ndarray:
    """``min(n, k)`` sorted row indices of ``n``, a seeded uniform draw."""
    if n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


def _fit_pose_shape(src: Template, model: BodyModel, steps: int, log, subset: int = 2500) -> tuple[np.ndarray, float]:
    """Stage 1: the target model's betas, pose and translation fitted to the source joints (the first third of the
    steps), then to its surface as well (a symmetric nearest-vertex term on seeded subsets of both meshes, re-matched
    every 10 steps). Returns (the target's posed vertices [Vt,3] float64, the joint rms in metres)."""
    import torch
    from scipy.spatial import cKDTree

    from omnifit_data.body.params import BodyParams

    m = copy.deepcopy(model).double() if model.dtype != torch.float64 else model  # .double() works in place: a copy
    p = m.zero_params(1)
    jt = torch.as_tensor(src.joints)
    jid = torch.as_tensor(src.joint_ids)
    s_sub = _seeded_subset(len(src.vertices), subset, 1)
    t_sub = torch.as_tensor(_seeded_subset(m.num_vertices, subset, 2))
    sv = torch.as_tensor(src.vertices[s_sub])
    sn = torch.as_tensor(vertex_normals(src.vertices, src.faces)[s_sub])
    src_tree = cKDTree(src.vertices[s_sub])
    # start: betas and translation in closed form from the rest joints (linear in both), a small ridge on the betas
    nb = m.num_betas
    Jd = m.J_dirs[jid, :, :nb].detach().double().numpy().reshape(-1, nb)  # [3J, K]
    A = np.hstack([Jd, np.tile(np.eye(3), (len(jid), 1))])
    r = (src.joints - m.J_template[jid].detach().double().numpy()).reshape(-1)
    x0 = np.linalg.solve(A.T @ A + np.diag(np.r_[np.full(nb, 1e-6), np.zeros(3)]), A.T @ r)
    free = {"betas": torch.as_tensor(x0[:nb]).reshape(1, nb).clone().requires_grad_(True),
            "pose": torch.zeros(1, 55, 3, dtype=torch.float64, requires_grad=True),
            "transl": torch.as_tensor(x0[nb:]).reshape(1, 3).clone().requires_grad_(True)}
    opt = torch.optim.Adam(list(free.values()), lr=0.005)
    joints_only = steps // 3
    nn_t = nn_s = None

    def params() -> BodyParams:
        pose = free["pose"]
        return BodyParams(betas=free["betas"], global_orient=pose[:, 0], body_pose=pose[:, 1:22], jaw_pose=pose[:, 22],
                          leye_pose=pose[:, 23], reye_pose=pose[:, 24], left_hand_pose=pose[:, 25:40],
                          right_hand_pose=pose[:, 40:55], transl=free["transl"], expression=p.expression)

    for step in range(steps):
        for g in opt.param_groups:
            g["lr"] = 0.005 * (0.05 + 0.95 * (1.0 - step / steps))
        opt.zero_grad(set_to_none=True)
        out = m.forward_subset(params(), t_sub if step >= joints_only else t_sub[:1])
        j = out.joints[0]
        loss = (j[jid] - jt).square().sum(-1).mean() + 1e-5 * free["pose"].square().sum() + 1e-7 * free["betas"].square().sum()
        if step >= joints_only:
            v = out.vertices[0]
            if nn_t is None or step % 10 == 0:  # re-match: target vertex -> nearest source vertex, and back
                vd = v.detach().numpy()
                nn_t = torch.as_tensor(src_tree.query(vd)[1])
                nn_s = torch.as_tensor(cKDTree(vd).query(sv.numpy())[1])
            d_t = ((v - sv[nn_t]) * sn[nn_t]).sum(-1)  # point-to-plane, target -> source
            d_s = (sv - v[nn_s]).norm(dim=-1)  # point-to-point, source -> target
            loss = loss + (d_t.square().mean() + d_s.square().mean())
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = m(params())
        jr = float((out.joints[0, jid] - jt).norm(dim=-1).square().mean().sqrt())
        log(f"bridge: pose and shape fitted ({steps} steps), joint rms {100 * jr:.2f} cm")
        return out.vertices[0].numpy().astype(np.float64), jr


def _laplacian(faces: np.ndarray, n: int):
    """Uniform graph Laplacian [n,n] (scipy CSR): I - D^-1 A over the mesh's edges."""
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    A.data[:] = 1.0  # duplicate edges count once
    deg = np.asarray(A.sum(1)).ravel()
    inv = np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)
    return sp.identity(n, format="csr") - sp.diags(inv) @ A


def _nonrigid(src: Template, faces_t: np.ndarray, y0: np.ndarray, o: BridgeOptions, log) -> np.ndarray:
    """Stage 2: smooth per-vertex offsets of the target body ``y0`` [Vt,3] that bring it onto the source surface."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import factorized
    from scipy.spatial import cKDTree

    n = len(y0)
    L = _laplacian(faces_t, n)
    LtL = (L.T @ L).tocsc()
    s_tree = cKDTree(src.vertices)
    s_adj = vertex_faces(src.faces, len(src.vertices))
    s_fn = face_cross(src.vertices, src.faces)
    s_fn /= np.linalg.norm(s_fn, axis=1, keepdims=True).clip(1e-12)
    s_vn = vertex_normals(src.vertices, src.faces)
    y = y0.copy()
    for stage, alpha in enumerate(o.stiffness):
        exact = stage == len(o.stiffness) - 1  # exact closest points in the last stage, nearest vertices before
        yn = vertex_normals(y, faces_t)
        # target vertices -> the source
        if exact:
            cp, d = closest_points(y, src.vertices, src.faces, tree=s_tree, adjacency=s_adj)
            c_t, n_t = cp.points(src.vertices), s_fn[cp.face]
        else:
            d, nn = s_tree.query(y)
            c_t, n_t = src.vertices[nn], s_vn[nn]
        ok_t = (d < o.max_distance) & ((yn * n_t).sum(1) > o.min_normal_dot)
        # source vertices -> the target
        if exact:
            tp, ds = closest_points(src.vertices, y, faces_t)
            t_n = face_cross(y, faces_t)[tp.face]
            t_n /= np.linalg.norm(t_n, axis=1, keepdims=True).clip(1e-12)
            corners, bary = tp.corners, tp.bary
        else:
            ds, nn = cKDTree(y).query(src.vertices)
            t_n, corners = yn[nn], np.repeat(nn[:, None], 3, axis=1)
            bary = np.tile([1.0, 0.0, 0.0], (len(nn), 1))
        ok_s = (ds < o.max_distance) & ((s_vn * t_n).sum(1) > o.min_normal_dot)
        rows = np.repeat(np.flatnonzero(ok_s), 3)
        B = sp.csr_matrix((bary[ok_s].ravel(), (rows, corners[ok_s].ravel())), shape=(len(src.vertices), n))
        W = sp.diags(ok_t.astype(np.float64))
        # min |W^.5 (y + D - c_t)|^2 + |B (y + D) - x_s|^2 (kept rows) + alpha^2 |L D|^2
        Hm = (W + B.T @ B + alpha**2 * LtL).tocsc() + sp.identity(n, format="csc") * 1e-9
        rhs = W @ (c_t - y) + B.T @ (np.where(ok_s[:, None], src.vertices, 0.0) - B @ y)
        solve = factorized(Hm)
        D = np.stack([solve(rhs[:, k]) for k in range(3)], axis=1)
        y = y + D
        log(f"bridge: non-rigid stage (stiffness {alpha:g}): {ok_t.mean():.1%} / {ok_s.mean():.1%} pairs kept, "
            f"median offset {1000 * np.median(np.linalg.norm(D, axis=1)):.1f} mm")
    return y


def register(source: Template, target: BodyModel, options: BridgeOptions | None = None, log=None) -> Bridge:
    """Compute the bridge from ``source`` to ``target`` (no cache; see :func:`bridge`)."""
    o = options or BridgeOptions()
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    y0, joint_rms = _fit_pose_shape(source, target, o.fit_steps, log)
    if joint_rms > o.max_joint_rms:  # joints that cannot meet: no surface registration will rescue it
        raise BridgeError(_refusal(source, target, [f"joint rms {100 * joint_rms:.2f} cm (limit {100 * o.max_joint_rms:.2f})"]))
    faces_t = np.asarray(target.faces, np.int64)
    y = _nonrigid(source, faces_t, y0, o, log)
    pts, dist = closest_points(source.vertices, y, faces_t)
    t_fn = face_cross(y, faces_t)[pts.face]
    t_fn /= np.linalg.norm(t_fn, axis=1, keepdims=True).clip(1e-12)
    dots = (vertex_normals(source.vertices, source.faces) * t_fn).sum(1)
    outer = np.ones(len(dist), bool) if source.outer is None else source.outer
    quality = {
        "version": BRIDGE_VERSION,
        "over": "outer-surface source vertices" if source.outer is not None else "all source vertices",
        "joint_rms_m": joint_rms,
        "surface_median_m": float(np.median(dist[outer])),
        "surface_p95_m": float(np.percentile(dist[outer], 95)),
        "surface_max_m": float(dist[outer].max()),
        "normal_disagree_share": float(np.mean(dots[outer] < o.min_normal_dot)),
        "seconds": time.perf_counter() - t0,
        "source": source.source,
        "target": target.source,
    }
    log(f"bridge: {len(pts)} points, surface distance median {100 * quality['surface_median_m']:.2f} cm, "
        f"p95 {100 * quality['surface_p95_m']:.2f} cm, normals disagree at {quality['normal_disagree_share']:.2%}, "
        f"{quality['seconds']:.1f} s")
    bad = [f"{name} {100 * val:.2f} {unit} (limit {100 * lim:.2f})" for name, val, lim, unit in (
        ("joint rms", joint_rms, o.max_joint_rms, "cm"), ("surface p95", quality["surface_p95_m"], o.max_surface_p95, "cm"),
        ("normals disagreeing", quality["normal_disagree_share"], o.max_normal_disagree, "%")) if val > lim]
    if bad:
        raise BridgeError(_refusal(source, target, bad))
    return Bridge(pts, source.checksum, target.checksum, quality)


def _refusal(source: Template, target: BodyModel, bad: list[str]) -> str:
    return (f"{target.source}: cannot be bridged from {source.source}: the registration of their surfaces failed "
            f"({', '.join(bad)}); the bridge needs a human body model in the SMPL-X layout whose 55 joints are SMPL-X's "
            "(for a landmark set of this model itself, train or pass a checkpoint made for it)")


# ------------------------------------------------------------------------------------------------
# cache
# ------------------------------------------------------------------------------------------------
def cache_dir() -> Path:
    """The user's cache folder of OmniFit: ``$OMNIFIT_CACHE``, else ``$XDG_CACHE_HOME/omnifit``, else ``~/.cache/omnifit``."""
    env = os.environ.get("OMNIFIT_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "omnifit"


def _cache_path(source: Template, target: BodyModel, o: BridgeOptions, folder: Path | None) -> Path:
    key = hashlib.sha256(f"{BRIDGE_VERSION}|{source.checksum}|{target.checksum}|{o.key()}".encode()).hexdigest()[:24]
    return (folder if folder is not None else cache_dir() / "bridges") / f"bridge-{key}.npz"


def _content_hash(corners: np.ndarray, bary: np.ndarray, face: np.ndarray, quality: str) -> str:
    h = hashlib.sha256()
    for a in (corners, bary, face):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(quality.encode())
    return h.hexdigest()


def _save(path: Path, b: Bridge) -> None:
    q = json.dumps(b.quality, sort_keys=True)
    p = b.points
    with atomic_write(path) as f:
        np.savez(f, corners=p.corners.astype(np.int32), bary=p.bary.astype(np.float64), face=p.face.astype(np.int32),
                 quality=np.array(q), source_checksum=np.array(b.source_checksum), target_checksum=np.array(b.target_checksum),
                 sha256=np.array(_content_hash(p.corners.astype(np.int32), p.bary, p.face.astype(np.int32), q)))


def _load(path: Path, source: Template, target: BodyModel) -> Bridge:
    """A cached bridge; ValueError naming the file and the field when it is damaged or belongs elsewhere."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # a truncated or foreign file: zipfile, OSError, ValueError
        raise ValueError(f"{path}: not a readable bridge file ({type(e).__name__}: {e})") from None
    for k in ("corners", "bary", "face", "quality", "source_checksum", "target_checksum", "sha256"):
        if k not in d:
            raise ValueError(f"{path}: missing field '{k}'")
    q = str(d["quality"])
    if _content_hash(d["corners"], d["bary"], d["face"], q) != str(d["sha256"]):
        raise ValueError(f"{path}: field 'sha256' does not match the file's content (damaged)")
    if str(d["source_checksum"]) != source.checksum or str(d["target_checksum"]) != target.checksum:
        raise ValueError(f"{path}: fields 'source_checksum' / 'target_checksum' belong to other models")
    if len(d["corners"]) != len(source.vertices) or d["corners"].max() >= target.num_vertices:
        raise ValueError(f"{path}: field 'corners' does not fit the models' vertex counts")
    return Bridge(SurfacePoints(d["corners"], d["bary"], d["face"]), source.checksum, target.checksum, json.loads(q), cached=True)


def bridge(source, target: BodyModel, options: BridgeOptions | None = None, cache: bool | str | os.PathLike = True,
           log=None) -> Bridge:
    """The bridge from ``source`` (a :class:`BodyModel` or a :class:`Template`) to the SMPL-X-layout ``target``.

    Computed once per pair of model checksums (and options) and cached (``cache``: True for :func:`cache_dir`,
    a folder, or False for none); a damaged cache file is reported with a warning and recomputed. ``log``: a
    callable taking progress lines.
    """
    from omnifit_data.body.model import BodyModel

    src = source if isinstance(source, Template) else Template.from_model(source)
    if not isinstance(target, BodyModel):
        raise ValueError(f"bridge: the target must be an SMPL-X-layout BodyModel, got {type(target).__name__}")
    o = options or BridgeOptions()
    if cache is False:
        return register(src, target, o, log)
    path = _cache_path(src, target, o, None if cache is True else Path(cache))
    if path.exists():
        try:
            return _load(path, src, target)
        except ValueError as e:
            warnings.warn(f"{e}; recomputing the bridge", stacklevel=2)
    if log is not None:
        log(f"bridge: computing the correspondence {src.source} -> {target.source} (once per pair of models; cached at {path})")
    b = register(src, target, o, log)
    try:
        _save(path, b)
    except OSError as e:  # a read-only home: the bridge still works, it is only recomputed next time
        warnings.warn(f"could not cache the bridge at {path} ({e}); it will be recomputed next time", stacklevel=2)
    return b


def bridge_to_template(vertices, faces, joints, model: BodyModel, joint_ids=None, **kwargs) -> Bridge:
    """The bridge from a plain template (e.g. SMPL's: ``vertices`` [6890,3], ``faces``, rest ``joints`` [J,3] whose
    rows are SMPL-X joints ``joint_ids``, default 0..J-1) to ``model``; ``carry`` then gives any of the model's
    bodies in the template's topology."""
    return bridge(Template.from_arrays(vertices, faces, joints, joint_ids), model, **kwargs)
