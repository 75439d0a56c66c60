"""Build the open SMPL-X-layout body model from the ``anny`` package.

Needs the ``build`` extra (``pip install -e '.[build]'``, anny==0.6.2); nothing at run
time needs anny. The steps, each a small function below:

1. sample a realistic adult phenotype distribution with anny's own calibrated
   sampler (WHO-calibrated stature/weight/muscle/proportions given age), ages 18–70,
   and take anny's rest meshes (13,718 vertices, Z up, facing −Y) and bone heads;
2. map anny's ``rig="makehuman"`` skeleton (163 bones) onto the 55 SMPL-X joints
   (:data:`BONE_MAP`; other bones merge into their nearest mapped ancestor) and sum
   the skinning weights accordingly; a joint sits at its first bone's head;
3. convert to the SMPL-X frame (Y up, +Z forward) and bake a **T-pose rest**: arms
   horizontal with straight elbows and palms down, legs straight, feet flat — with
   linear blend skinning on the merged weights, per shape sample;
4. shape space: PCA of the T-posed samples (betas of unit variance);
5. expression space: PCA of anny's facial-action blend shapes (minus eye gaze, jaw and
   tongue actions, which SMPL-X drives with joints);
6. a sparse, non-negative joint regressor (rows sum to 1) fitted by NNLS over the
   samples on vertices around each joint, so joints stay within millimetres of anny's
   bone heads across shapes;
7. write the SMPL-X layout (300 shape + 100 expression slots, zero posedirs, identity
   hand PCA, facial landmarks) plus ``omnifit_*`` metadata, and a manifest.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.body.fileio import sha256_file, write_json
from omnifit_data.body.modelfile import write_model_npz
from omnifit_data.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

__all__ = ["BuildConfig", "BONE_MAP", "build_open_model", "main"]

ANNY_VERSION = "0.6.2"
MODEL_NAME = "omnifit-open-smplx"

# anny (x, y, z) with Z up and the body facing -Y  ->  SMPL-X (x, z, -y): Y up, facing +Z.
TO_SMPLX = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_SIDE = {"L": "left", "R": "right"}
_FINGER = {"1": "thumb", "2": "index", "3": "middle", "4": "ring", "5": "pinky"}


def _mapped_joint(bone: str) -> str | None:
    """SMPL-X joint of an anny makehuman bone, or None to merge it into its nearest mapped ancestor."""
    base, _, side = bone.partition(".")
    s = _SIDE.get(side)
    if bone in ("root", "pelvis.L", "pelvis.R", "spine05"):
        return "pelvis"
    if base in ("spine04", "spine03"):
        return "spine1"
    if base == "spine02":
        return "spine2"
    if base == "spine01":
        return "spine3"
    if base in ("neck01", "neck02", "neck03"):
        return "neck"
    if base == "head":
        return "head"
    if base == "jaw":
        return "jaw"
    if base == "eye" and s:
        return f"{s}_eye_smplhf"
    if s is None:
        return None
    if base in ("upperleg01", "upperleg02"):
        return f"{s}_hip"
    if base in ("lowerleg01", "lowerleg02"):
        return f"{s}_knee"
    if base == "foot":
        return f"{s}_ankle"
    if base.startswith("toe"):
        return f"{s}_foot"
    if base in ("clavicle", "shoulder01"):
        return f"{s}_collar"
    if base in ("upperarm01", "upperarm02"):
        return f"{s}_shoulder"
    if base in ("lowerarm01", "lowerarm02"):
        return f"{s}_elbow"
    if base == "wrist" or base.startswith("metacarpal"):
        return f"{s}_wrist"
    if base.startswith("finger"):
        finger, _, k = base[len("finger"):].partition("-")
        return f"{s}_{_FINGER[finger]}{k}"
    return None


#: the bone -> SMPL-X joint mapping of step 2 above (README, "The open body model"); computed per bone by :func:`_mapped_joint`
BONE_MAP = _mapped_joint

# Joints whose location is not the head of their first bone.
_LOCATION_OVERRIDE = {"pelvis": ("spine05",)}
_EXCLUDED_ACTIONS = ("eyeLook", "jaw", "tongue")


@dataclasses.dataclass(frozen=True)
class BuildConfig:
    """Parameters of a build (recorded in the manifest).

    Attributes:
        num_samples: adult phenotype samples for the shape PCA and the regressor fit.
        num_heldout: further samples to measure reconstruction and joint errors.
        num_betas: shape components kept (stored in the first slots of 300).
        num_expression: expression components kept (first slots of 100).
        age_range: morphological ages sampled (years).
        seed: torch seed of anny's phenotype sampler.
        regressor_ridge: ridge weight of the NNLS joint regressor (spreads weights, keeps them stable).
        shrink: phenotypes pulled towards 0.5 by a factor (``p' = 0.5 + f (p - 0.5)``). anny's calibrated
            weight and muscle spread nearly uniformly over [0, 1]; at 3σ of that spread a linear
            shape space leaves the human range (the thinnest extreme folds the inner thighs), so the
            PCA sees the central 75 % of those two ranges. Statures are untouched.
    """

    num_samples: int = 2000
    num_heldout: int = 200
    num_betas: int = 16
    num_expression: int = 10
    age_range: tuple[float, float] = (18.0, 70.0)
    seed: int = 0
    regressor_ridge: float = 1e-3
    shrink: tuple[tuple[str, float], ...] = (("weight", 0.75), ("muscle", 0.75))


# --------------------------------------------------------------------------------------------
# 1. anny
# --------------------------------------------------------------------------------------------
def _load_anny():
    try:
        import anny
        import torch
    except ImportError as e:  # pragma: no cover - depends on the extra
        raise RuntimeError("building the open model needs the 'build' extra: pip install -e '.[build]' (anny==0.6.2)") from e
    if anny.__version__ != ANNY_VERSION:
        raise RuntimeError(f"the open model is defined on anny {ANNY_VERSION}; found {anny.__version__}")
    model = anny.Anny(rig="makehuman", topology="anny", facial_actions="all", skinning_method="lbs")
    return anny, torch, model


def sample_anny_shapes(model, torch, n: int, age_range: tuple[float, float], seed: int, shrink=()) -> dict[str, np.ndarray]:
    """Rest meshes of ``n`` adults from anny's calibrated sampler, anny frame.

    Returns ``vertices [n,V,3]``, ``bone_heads [n,163,3]`` (float64), the phenotypes and ``age_years`` [n]
    (the morphological age, anny's WHO-calibrated years).
    """
    from anny.shape_distribution import SimpleShapeDistribution

    lo, hi = (torch.tensor(a, dtype=torch.float64) for a in age_range)
    dist = SimpleShapeDistribution(model, morphological_age_distribution=torch.distributions.Uniform(lo, hi))
    torch.manual_seed(seed)
    _, phen = dist.sample(n)
    for key, factor in shrink:
        phen[key] = 0.5 + factor * (phen[key] - 0.5)
    verts, heads = [], []
    with torch.no_grad():
        for start in range(0, n, 250):
            chunk = {k: v[start : start + 250] for k, v in phen.items()}
            out = model(None, phenotype_kwargs=chunk)
            verts.append(out["rest_vertices"].double().numpy())
            heads.append(out["rest_bone_heads"].double().numpy())
    return {
        "vertices": np.concatenate(verts),
        "bone_heads": np.concatenate(heads),
        "phenotypes": {k: v.numpy() for k, v in phen.items()},
        "age_years": dist.morphological_age_mapping.anny_to_morphological_age(phen["age"]).numpy(),
    }


# --------------------------------------------------------------------------------------------
# 2. skeleton mapping
# --------------------------------------------------------------------------------------------
def map_skeleton(bone_labels: list[str], bone_parents: list[int]) -> tuple[np.ndarray, dict[str, list[int]]]:
    """Bone -> joint index (B), and for each joint the bones mapped to it (first = location bone)."""
    joint_of = np.full(len(bone_labels), -1, dtype=np.int64)
    for b, label in enumerate(bone_labels):
        name = _mapped_joint(label)
        if name is not None:
            joint_of[b] = JOINT_NAMES.index(name)
        else:
            p = bone_parents[b]
            if p < 0:
                raise ValueError(f"anny bone '{label}' has no mapped ancestor")
            joint_of[b] = joint_of[p]
    bones_of: dict[str, list[int]] = {n: [] for n in JOINT_NAMES}
    for b, label in enumerate(bone_labels):
        if _mapped_joint(label) is not None:
            bones_of[JOINT_NAMES[joint_of[b]]].append(b)
    missing = [n for n, bs in bones_of.items() if not bs]
    if missing:
        raise ValueError(f"no anny bone maps to SMPL-X joint(s) {missing}")
    return joint_of, bones_of


def merged_weights(vertex_bone_idx: np.ndarray, vertex_bone_w: np.ndarray, joint_of: np.ndarray) -> np.ndarray:
    """Vx55 skinning weights: each anny bone's weight summed into its joint."""
    V = vertex_bone_idx.shape[0]
    W = np.zeros((V, NUM_JOINTS))
    np.add.at(W, (np.repeat(np.arange(V), vertex_bone_idx.shape[1]), joint_of[vertex_bone_idx.reshape(-1)]), vertex_bone_w.reshape(-1))
    return W / W.sum(1, keepdims=True)


def joint_locations(bone_heads: np.ndarray, bone_labels: list[str], bones_of: dict[str, list[int]]) -> np.ndarray:
    """[n,55,3] joint locations: the head of each joint's first bone (feet: mean of the toe bases)."""
    idx = {label: i for i, label in enumerate(bone_labels)}
    out = np.zeros(bone_heads.shape[:-2] + (NUM_JOINTS, 3))
    for j, name in enumerate(JOINT_NAMES):
        if name in _LOCATION_OVERRIDE:
            ids = [idx[b] for b in _LOCATION_OVERRIDE[name]]
        elif name.endswith("_foot"):
            side = "L" if name.startswith("left") else "R"
            ids = [idx[f"toe{k}-1.{side}"] for k in range(1, 6)]
        else:
            ids = bones_of[name][:1]
        out[..., j, :] = bone_heads[..., ids, :].mean(-2)
    return out


# --------------------------------------------------------------------------------------------
# 3. T-pose
# --------------------------------------------------------------------------------------------
def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[n,3,3] smallest rotations taking directions a [n,3] onto b [n,3] (or [3])."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.broadcast_to(b / np.linalg.norm(b, axis=-1, keepdims=True), a.shape)
    v = np.cross(a, b)
    c = (a * b).sum(-1)
    vx = np.zeros(a.shape[:-1] + (3, 3))
    vx[..., 0, 1], vx[..., 0, 2], vx[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    vx[..., 1, 0], vx[..., 2, 0], vx[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    return np.eye(3) + vx + (vx @ vx) * k[..., None, None]


def tpose_world_rotations(joints: np.ndarray) -> np.ndarray:
    """[n,55,3,3] world rotations that bring the (SMPL-X frame) rest skeleton into a T-pose.

    Arms: shoulder, elbow and wrist each turn their bone (to elbow, wrist, middle-finger
    base) onto ±X by the smallest rotation after their parent's — straight horizontal arms,
    palms down; fingers follow their wrist. Legs keep anny's rest: they are already
    straight (knees within a few degrees) and slightly apart, like SMPL-X's; turning them
    per shape would make the crotch skinning shape-dependent and fold it. Everything else
    is unrotated.
    """
    n = joints.shape[0]
    J = {name: i for i, name in enumerate(JOINT_NAMES)}
    R = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    for side, sx in (("left", 1.0), ("right", -1.0)):
        target = np.array([sx, 0.0, 0.0])
        chain = [(f"{side}_shoulder", f"{side}_elbow"), (f"{side}_elbow", f"{side}_wrist"), (f"{side}_wrist", f"{side}_middle1")]
        parent_rot = np.broadcast_to(np.eye(3), (n, 3, 3))
        for joint, child in chain:
            d = joints[:, J[child]] - joints[:, J[joint]]
            d = np.einsum("nij,nj->ni", parent_rot, d)
            rot = _min_rotation(d, target) @ parent_rot
            R[:, J[joint]] = rot
            parent_rot = rot
        for k in range(len(JOINT_NAMES)):  # fingers follow the wrist
            if JOINT_NAMES[k].startswith(f"{side}_") and k >= 25:
                R[:, k] = R[:, J[f"{side}_wrist"]]
    return R


def pose_with_world_rotations(vertices: np.ndarray, joints: np.ndarray, weights: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LBS with given world rotations [n,55,3,3]: posed vertices [n,V,3] and joints [n,55,3]."""
    posed_j = joints.copy()
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        posed_j[:, j] = posed_j[:, p] + np.einsum("nij,nj->ni", R[:, p], joints[:, j] - joints[:, p])
    t = posed_j - np.einsum("nkij,nkj->nki", R, joints)  # x' = R x + t per joint
    A = np.concatenate([R, t[..., None]], axis=-1).reshape(R.shape[0], NUM_JOINTS, 12)
    T = np.einsum("vk,nkc->nvc", weights, A).reshape(R.shape[0], -1, 3, 4)
    posed_v = np.einsum("nvij,nvj->nvi", T[..., :3], vertices) + T[..., 3]
    return posed_v, posed_j


def skinning_weights(model) -> np.ndarray:
    """Vx55 skinning weights of an anny model on the SMPL-X joints (:func:`merged_weights`)."""
    joint_of, _ = map_skeleton(list(model.bone_labels), list(model.bone_parents))
    return merged_weights(model.vertex_bone_indices.numpy(), model.vertex_bone_weights.double().numpy(), joint_of)


def tposed_samples(model, torch, n: int, age_range: tuple[float, float], seed: int, shrink=()) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``n`` anny bodies from the calibrated sampler (:func:`sample_anny_shapes`), T-posed in the SMPL-X frame.

    Returns:
        vertices [n,V,3] and joints [n,55,3] (metres, float64, not yet centred on a pelvis), and the
        phenotypes (each [n], anny's [0, 1] units) with ``age_years`` [n].
    """
    labels = list(model.bone_labels)
    _, bones_of = map_skeleton(labels, list(model.bone_parents))
    W = skinning_weights(model)
    s = sample_anny_shapes(model, torch, n, age_range, seed, shrink)
    verts = s["vertices"] @ TO_SMPLX.T
    joints = joint_locations(s["bone_heads"] @ TO_SMPLX.T, labels, bones_of)
    R = tpose_world_rotations(joints)
    X = np.empty_like(verts)
    Jt = np.empty_like(joints)
    for a in range(0, n, 100):
        X[a : a + 100], Jt[a : a + 100] = pose_with_world_rotations(verts[a : a + 100], joints[a : a + 100], W, R[a : a + 100])
    return X, Jt, {**s["phenotypes"], "age_years": s["age_years"]}


# --------------------------------------------------------------------------------------------
# 4-6. shape space, expression space, regressor
# --------------------------------------------------------------------------------------------
def _fix_signs(components: np.ndarray) -> np.ndarray:
    """Deterministic PCA signs: the largest-magnitude entry of each component is positive."""
    idx = np.abs(components).argmax(axis=1)
    signs = np.sign(components[np.arange(len(components)), idx])
    return components * signs[:, None]


def shape_pca(X: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean [V,3], directions [V,3,k] (scaled to unit-variance coefficients), explained variance ratios."""
    n = X.shape[0]
    flat = X.reshape(n, -1)
    mean = flat.mean(0)
    C = flat - mean
    gram = C @ C.T
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1][:k]
    evals, evecs = evals[order], evecs[:, order]
    comps = (evecs.T @ C) / np.sqrt(np.maximum(evals, 1e-30))[:, None]  # unit-norm principal directions
    comps = _fix_signs(comps)
    std = np.sqrt(evals / (n - 1))
    dirs = (comps * std[:, None]).T.reshape(-1, 3, k)
    ratio = evals / np.trace(gram)
    return mean.reshape(-1, 3), dirs, ratio


def expression_pca(offsets: np.ndarray, k: int) -> np.ndarray:
    """[V,3,k] expression directions from [A,V,3] facial-action offsets (scaled by S/sqrt(A))."""
    A = offsets.reshape(offsets.shape[0], -1)
    _, S, Vt = np.linalg.svd(A, full_matrices=False)
    comps = _fix_signs(Vt[:k])
    return (comps * (S[:k] / np.sqrt(A.shape[0]))[:, None]).T.reshape(-1, 3, k)


def _bone_direction(mean_j: np.ndarray, j: int) -> np.ndarray:
    """Unit direction of joint j's bone: towards its (mean) children, or from its parent for leaves."""
    kids = [k for k in range(NUM_JOINTS) if PARENTS[k] == j]
    d = mean_j[kids].mean(0) - mean_j[j] if kids else mean_j[j] - mean_j[PARENTS[j]]
    return d / max(np.linalg.norm(d), 1e-9)


def _vertex_neighbours(faces: np.ndarray, V: int):
    """CSR adjacency (scipy) of the mesh's vertices."""
    import scipy.sparse as sp

    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    A = sp.csr_matrix((np.ones_like(i, dtype=np.float64), (i, j)), shape=(V, V))
    A.data[:] = 1.0
    return A


def flipped_faces(template: np.ndarray, faces: np.ndarray, dirs: np.ndarray, sigma: float) -> np.ndarray:
    """Faces whose normal turns against the template's at ±sigma along any single component."""
    def normals(v):
        t = v[faces]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    n0 = normals(template)
    bad = np.zeros(len(faces), dtype=bool)
    for k in range(dirs.shape[-1]):
        for s in (-sigma, sigma):
            bad |= (normals(template + s * dirs[:, :, k]) * n0).sum(1) <= 0
    return np.flatnonzero(bad)


def unflip_directions(template: np.ndarray, faces: np.ndarray, dirs: np.ndarray, sigma: float = 3.5, max_iter: int = 200) -> tuple[np.ndarray, int]:
    """Locally smooth blend-shape directions where they flip triangles at ±sigma.

    Extrapolating a PCA component past the sampled range (e.g. a gender axis at 3σ)
    can fold small, detailed areas (the crotch). Each round smooths the directions on
    the flipped faces' vertices and their neighbours towards the neighbour mean, until
    no single component flips a triangle at ±sigma. Returns the directions and the
    number of vertices touched.
    """
    A = _vertex_neighbours(faces, len(template))
    deg = np.asarray(A.sum(1)).ravel()
    dirs = dirs.copy()
    touched = np.zeros(len(template), dtype=bool)
    for _ in range(max_iter):
        bad = flipped_faces(template, faces, dirs, sigma)
        if bad.size == 0:
            break
        verts = np.zeros(len(template), dtype=bool)
        verts[faces[bad].ravel()] = True
        verts |= (A @ verts.astype(np.float64)) > 0
        touched |= verts
        flat = dirs.reshape(len(template), -1)
        mean_nb = (A @ flat) / deg[:, None]
        flat[verts] = 0.5 * flat[verts] + 0.5 * mean_nb[verts]
        dirs = flat.reshape(dirs.shape)
    else:
        raise RuntimeError(f"blend shapes still flip triangles after {max_iter} smoothing rounds")
    return dirs, int(touched.sum())


def fit_joint_regressor(X: np.ndarray, joints: np.ndarray, weights: np.ndarray, ridge: float) -> np.ndarray:
    """Sparse non-negative [55,V] regressor, rows summing to 1, fitted over samples.

    Each joint is regressed from a ring of vertices around it: vertices skinned mostly
    to the joint, its parent or its children, within a thin slab through the joint
    perpendicular to its bone and within 30 cm. NNLS with a small ridge term and a
    heavily weighted sum-to-one row; tiny weights are dropped and the row renormalised.
    """
    from scipy.optimize import nnls

    n, V, _ = X.shape
    mean_v, mean_j = X.mean(0), joints.mean(0)
    dominant = weights.argmax(1)
    R = np.zeros((NUM_JOINTS, V))
    sub = np.arange(0, n, max(1, n // 400))  # 400 samples are plenty for ~100 unknowns
    for j in range(NUM_JOINTS):
        d = _bone_direction(mean_j, j)
        kids = [k for k in range(NUM_JOINTS) if PARENTS[k] == j]
        near = [np.linalg.norm(mean_j[k] - mean_j[j]) for k in kids + ([PARENTS[j]] if j else [])]
        slab = float(np.clip(0.25 * min(near), 0.004, 0.04))
        related = {j, PARENTS[j]} | set(kids)
        rel = mean_v - mean_j[j]
        cand = np.flatnonzero(np.isin(dominant, list(related)) & (np.abs(rel @ d) < slab) & (np.linalg.norm(rel, axis=1) < 0.3))
        if cand.size < 8:
            cand = np.argsort(np.linalg.norm(rel, axis=1))[:64]
        if cand.size > 300:
            cand = cand[np.linspace(0, cand.size - 1, 300).astype(int)]
        A = X[sub][:, cand, :].transpose(0, 2, 1).reshape(-1, cand.size)  # rows: sample, coord
        b = joints[sub, j, :].reshape(-1)
        scale = np.sqrt(len(sub))
        A_aug = np.vstack([A, np.sqrt(ridge) * scale * 0.01 * np.eye(cand.size), 1e3 * np.ones((1, cand.size))])
        b_aug = np.concatenate([b, np.zeros(cand.size), [1e3]])
        w, _ = nnls(A_aug, b_aug, maxiter=50 * cand.size)
        w[w < 1e-4 * w.max()] = 0.0
        R[j, cand] = w / w.sum()
    return R


def facial_landmarks(v: np.ndarray, faces: np.ndarray, head_mask: np.ndarray, outer: np.ndarray, count: int = 51) -> tuple[np.ndarray, np.ndarray]:
    """``count`` landmark triangles on the front of the face (FPS), barycentric (1,0,0).

    A deterministic placeholder for SMPL-X's 51 iBUG facial landmarks: same count and
    format, not the iBUG semantics.
    """
    from omnifit_data.body.geometry import vertex_normals
    from omnifit_data.body.landmarks import farthest_point_sampling

    normals = vertex_normals(v, faces)
    head_top = v[head_mask, 1].max()
    cand = np.flatnonzero(head_mask & outer & (normals[:, 2] > 0.6) & (v[:, 1] > head_top - 0.2) & (v[:, 2] > np.percentile(v[head_mask, 2], 60)))
    pick = cand[farthest_point_sampling(v[cand], count, seed=0)]
    assert pick.size == count
    face_of = np.full(len(v), -1)
    corner_of = np.zeros(len(v), dtype=np.int64)
    for c in (2, 1, 0):  # any face containing the vertex; prefer the vertex as first corner
        face_of[faces[::-1, c]] = np.arange(len(faces))[::-1]
        corner_of[faces[::-1, c]] = c
    idx = face_of[pick].astype(np.int64)
    bary = np.zeros((count, 3))
    bary[np.arange(count), corner_of[pick]] = 1.0
    return idx, bary


def _interior_vertices(anny, model) -> np.ndarray:
    """Vertices of anny's mouth cavity, tongue, eye backs and eye cavities (V bools)."""
    from anny.face_segmentation import get_face_segmentation_mask

    labels = ["mouth_cavity", "tongue", "eye_back.L", "eye_back.R", "eye_cavity.L", "eye_cavity.R"]
    mask = np.asarray(get_face_segmentation_mask(model, labels)).astype(bool).reshape(-1)
    faces = model.faces.numpy()
    out = np.zeros(model.template_vertices.shape[0], dtype=bool)
    out[np.unique(faces[mask[: len(faces)]])] = True
    return out


# --------------------------------------------------------------------------------------------
# 7. assemble
# --------------------------------------------------------------------------------------------
def build_open_model(config: BuildConfig = BuildConfig(), progress=print) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Build the model arrays (SMPL-X layout + ``omnifit_*`` extras) and a quality report."""
    t0 = time.time()
    anny, torch, model = _load_anny()
    W = skinning_weights(model)
    faces = model.faces.numpy().astype(np.int64)
    progress(f"skeleton mapped: {len(model.bone_labels)} bones -> 55 joints")

    n_total = config.num_samples + config.num_heldout
    X, Jt, _ = tposed_samples(model, torch, n_total, config.age_range, config.seed, config.shrink)
    progress(f"sampled {n_total} adult phenotypes, T-pose baked ({time.time() - t0:.0f} s)")

    train, held = slice(0, config.num_samples), slice(config.num_samples, n_total)
    mean, shapedirs, ratio = shape_pca(X[train], config.num_betas)
    shapedirs, n_smoothed = unflip_directions(mean, faces, shapedirs)
    origin = None  # fixed below from the regressor's pelvis
    Jreg = fit_joint_regressor(X[train], Jt[train], W, config.regressor_ridge)
    origin = Jreg[0] @ mean
    mean = mean - origin
    X = X - origin
    Jt = Jt - origin
    progress(f"shape PCA + joint regressor ({time.time() - t0:.0f} s)")

    # expression: facial actions, in the SMPL-X frame (the head is not rotated by the T-pose)
    bl = list(model.blendshape_labels)
    act = [i for i, lab in enumerate(bl) if lab.startswith("facial_action:") and not lab.split(":", 1)[1].startswith(_EXCLUDED_ACTIONS)]
    offsets = model.blendshapes[act].double().numpy() @ TO_SMPLX.T
    exprdirs = expression_pca(offsets, config.num_expression)
    expr_flips = [int(flipped_faces(mean, faces, exprdirs[:, :, k : k + 1], 2.0).size) for k in range(config.num_expression)]

    from omnifit_data.body.landmarks import outer_surface_mask

    interior = _interior_vertices(anny, model)
    outer = outer_surface_mask(mean, faces) & ~interior
    from omnifit_data.body.regions import compute_regions

    regions = compute_regions(W)
    lmk_idx, lmk_bary = facial_landmarks(mean, faces, regions.vertex_mask("head"), outer)

    V = mean.shape[0]
    sd = np.zeros((V, 3, 400), dtype=np.float32)
    sd[:, :, : config.num_betas] = shapedirs
    sd[:, :, 300 : 300 + config.num_expression] = exprdirs
    kintree = np.stack([np.array(PARENTS, dtype=np.int64), np.arange(NUM_JOINTS)]).astype(np.int64)
    kintree[0, 0] = -1
    arrays = {
        "v_template": mean.astype(np.float32),
        "f": faces.astype(np.int64),
        "shapedirs": sd,
        "posedirs": np.zeros((V, 3, 9 * (NUM_JOINTS - 1)), dtype=np.float32),
        "J_regressor": Jreg.astype(np.float32),
        "weights": W.astype(np.float32),
        "kintree_table": kintree,
        "hands_componentsl": np.eye(45, dtype=np.float32),
        "hands_componentsr": np.eye(45, dtype=np.float32),
        "hands_meanl": np.zeros(45, dtype=np.float32),
        "hands_meanr": np.zeros(45, dtype=np.float32),
        "lmk_faces_idx": lmk_idx,
        "lmk_bary_coords": lmk_bary.astype(np.float32),
        "omnifit_model_name": np.array(MODEL_NAME),
        "omnifit_outer_surface": outer,
        "omnifit_interior": interior,
    }
    report = quality_report(arrays, X[held], Jt[held], mean, shapedirs, ratio)
    report["vertices_smoothed_against_flips"] = n_smoothed
    report["expression_flipped_faces_at_2"] = expr_flips
    report["build_seconds"] = round(time.time() - t0, 1)
    return arrays, report


def quality_report(arrays, X_held, J_held, mean, shapedirs, ratio) -> dict[str, Any]:
    """Held-out reconstruction error, joint-regressor error, statures, flips."""
    k = shapedirs.shape[-1]
    D = shapedirs.reshape(-1, k)
    C = (X_held - mean).reshape(len(X_held), -1)
    betas, *_ = np.linalg.lstsq(D, C.T, rcond=None)
    recon = (D @ betas).T.reshape(X_held.shape) + mean
    err = np.linalg.norm(recon - X_held, axis=-1)
    Jreg = arrays["J_regressor"].astype(np.float64)
    jerr = np.linalg.norm(np.einsum("jv,nvc->njc", Jreg, X_held) - J_held, axis=-1)
    stature = X_held[..., 1].max(1) - X_held[..., 1].min(1)
    return {
        "shape_explained_variance": float(ratio.sum()),
        "heldout_reconstruction_mm": {"mean": float(err.mean() * 1e3), "p99": float(np.percentile(err, 99) * 1e3)},
        "heldout_betas_std": [round(float(x), 3) for x in betas.std(1)],
        "joint_regressor_error_mm": {"mean": float(jerr.mean() * 1e3), "max": float(jerr.max() * 1e3),
                                     "per_joint_mean_max": {n: [round(float(jerr[:, j].mean() * 1e3), 2), round(float(jerr[:, j].max() * 1e3), 2)] for j, n in enumerate(JOINT_NAMES)}},
        "regressor_nonzeros_per_joint": {"min": int((Jreg > 0).sum(1).min()), "max": int((Jreg > 0).sum(1).max())},
        "heldout_stature_m": {"mean": float(stature.mean()), "min": float(stature.min()), "max": float(stature.max())},
    }


def write_open_model(out_dir: str | Path, config: BuildConfig = BuildConfig(), progress=print) -> Path:
    """Build and write ``omnifit_open_smplx.npz`` + ``manifest.json`` into ``out_dir``."""
    out_dir = Path(out_dir)
    arrays, report = build_open_model(config, progress)
    path = write_model_npz(out_dir / "omnifit_open_smplx.npz", arrays)
    manifest = {
        "name": MODEL_NAME,
        "file": path.name,
        "sha256": sha256_file(path),
        "anny_version": ANNY_VERSION,
        "anny_options": {"rig": "makehuman", "topology": "anny", "facial_actions": "all", "skinning_method": "lbs"},
        "build_config": dataclasses.asdict(config),
        "frame": "SMPL-X: Y up, +Z forward, metres; T-pose rest",
        "num_vertices": int(arrays["v_template"].shape[0]),
        "num_faces": int(arrays["f"].shape[0]),
        "quality": report,
        "licence": "code Apache-2.0 (anny, NAVER Corp.); assets CC0 (MakeHuman); see NOTICE",
    }
    write_json(out_dir / "manifest.json", manifest)
    progress(json.dumps(report, indent=1)[:3000])
    return path


def main(out_dir: str | Path | None = None) -> int:
    out = Path(out_dir) if out_dir else Path(__file__).parent
    write_open_model(out)
    return 0
