"""Dress a posed body: offsets in the rest pose, the body's own skinning, drapes, hair, shoes.

The pipeline of :func:`dress_layers` (CAPE-style; one batch element):

1. shaped rest body, refined (:mod:`.bodymap`), rest normals;
2. every body-topology garment's coverage and thickness (:mod:`.fields`); the clothed rest
   surface is ``X + max_g(coverage_g * thickness_g) * n`` (the outermost layer wins);
3. posing: each clothed vertex is skinned with its body vertex's weights (midpoints with the
   mean of their edge's weights) and the body's own rigid transforms (``omnifit_data.body.lbs``);
4. clearance: an offset may use at most about :data:`CLEARANCE_SHARE` of the free space to the
   next body surface (nearest-neighbour test on the posed body), so that an arm's sleeve and the torso's
   cloth (or two trouser legs) do not pass through each other;
5. skirts, dresses and coats: a draped tube in the posed frame (:mod:`.drape`); body faces
   hidden inside it are dropped; a bun is a small ellipsoid skinned rigidly to the head;
6. vertex colours (skin, hair, garment patterns) and the part of every face.

The result is one outer surface: uncovered skin, garments, hair and shoes (mouth and eye
cavities dropped). The body stays under the clothes: offsets are outward, and the tube is
fitted around the posed legs.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import torch

from omnifit_data.body import lbs
from omnifit_data.body.geometry import vertex_normals
from omnifit_data.body.skeleton import JOINT_NAMES
from omnifit_data.synth.clothing.bodymap import BodyMap, body_map
from omnifit_data.synth.clothing.colors import pattern_colors
from omnifit_data.synth.clothing.drape import Tube, drape_tube
from omnifit_data.synth.clothing.fields import garment_field
from omnifit_data.synth.clothing.garments import GARMENTS, Outfit, check_garments
from omnifit_data.synth.mesh import ClothedMesh

__all__ = ["CLEARANCE_SHARE", "DressLayers", "dress", "dress_layers"]

CLEARANCE_SHARE = 0.5
NORMAL_SMOOTHING = 2  # iterations on the body's own (~2 cm) adjacency
J = {name: i for i, name in enumerate(JOINT_NAMES)}


@dataclasses.dataclass
class DressLayers:
    """Everything :func:`dress_layers` computed (for statistics and tests).

    Attributes:
        mesh: the :class:`~omnifit_data.synth.mesh.ClothedMesh`.
        body_vertices: Vx3 posed body vertices (float64, world frame, with ``transl``).
        body_faces: Fx3 body triangles.
        surface_vertices, surface_faces: the closed refined clothed surface (before dropping
            faces under a tube): N vertices, the first V of which sit over the body's vertices.
        offset: N final offset per refined vertex (metres, after the clearance limit).
        owner: N part code per refined vertex (0 skin, k = parts[k-1]).
        tube: the draped tube or None; tube_covered: V bools, body vertices hidden inside it.
        parts: names in ``mesh.face_part`` order.
    """

    mesh: ClothedMesh
    body_vertices: np.ndarray
    body_faces: np.ndarray
    surface_vertices: np.ndarray
    surface_faces: np.ndarray
    offset: np.ndarray
    owner: np.ndarray
    tube: Tube | None
    tube_covered: np.ndarray
    parts: tuple[str, ...]


def _coeffs(body_model, params) -> torch.Tensor:
    b, e = params.betas, params.expression
    nb, ne = body_model.num_betas, body_model.num_expression
    if b.shape[1] > nb or e.shape[1] > ne:
        raise ValueError(f"params have {b.shape[1]} betas / {e.shape[1]} expression coefficients; the model uses {nb} / {ne}")
    z = b.new_zeros
    return torch.cat([b, z(1, nb - b.shape[1]), e, z(1, ne - e.shape[1])], dim=1)


def _pose_transforms(body_model, params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rest vertices Vx3, rel transforms 55x3x4, posed joints 55x3) in float64 numpy, no transl."""
    m = body_model
    with torch.no_grad():
        p = params.to(m.dtype)
        coeffs = _coeffs(m, p)
        rest = (m.v_template + lbs.blend_shapes(coeffs, m.dirs))[0]
        rot = lbs.batch_rodrigues(p.full_pose())
        joints, _, rel = lbs.batch_rigid_transform(rot, m.rest_joints(coeffs), m.parents)
        if m.posedirs is not None:  # real SMPL-X: pose correctives act on the rest shape
            pf = lbs.pose_features(rot)
            rest = rest + torch.einsum("p,vcp->vc", pf[0], m.posedirs)
    return rest.double().cpu().numpy(), rel[0].double().cpu().numpy(), joints[0].double().cpu().numpy()


def _skin_transforms(W, rel: np.ndarray) -> np.ndarray:
    """Nx3x4 blended transforms of N vertices with (sparse) NxJ weights."""
    return np.asarray(W @ rel.reshape(len(rel), 12)).reshape(-1, 3, 4)


def _apply(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", T[:, :, :3], X) + T[:, :, 3]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def _tree(B: np.ndarray):
    from scipy.spatial import cKDTree

    return cKDTree(B, balanced_tree=False, compact_nodes=False)


def _clearance_ratio(tree, B: np.ndarray, Cp: np.ndarray, ids: np.ndarray, steps=(1.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.08)) -> np.ndarray:
    """Largest share s (of ``steps``) of each posed offset ``Cp - B`` (at ``ids``) such that the
    point ``B + s (Cp - B)`` has no body point nearer than 0.9 times its distance to its own base:
    it stays in its own half (:data:`CLEARANCE_SHARE`) of the gap to any other body part.
    Nearest-neighbour search over the refined posed body ``B`` (``tree``, a cKDTree of it)."""
    ratio = np.zeros(len(ids))
    if len(ids) == 0:
        return ratio
    vec = Cp[ids] - B[ids]
    o = np.linalg.norm(vec, axis=1)
    pending = np.arange(len(ids))
    for s in steps:
        q = B[ids[pending]] + s * vec[pending]
        d, _ = tree.query(q, k=1)
        ok = d >= 0.9 * s * o[pending] - 1e-6
        ratio[pending[ok]] = s
        pending = pending[~ok]
        if pending.size == 0:
            break
    return ratio


#: positional smoothing of the clothed rest surface (iterations) per garment: shoes hide the toes,
#: loose cloth bridges small hollows of the body instead of following every detail
BRIDGE_ITERATIONS = {"shoes": 20, "hoodie": 3, "jacket": 3, "coat": 3, "wide_trousers": 3}
MIN_THICKNESS_M = 0.003
#: garments exempt from the clearance limit (none: exempting shoes fuses the toes better but lets the
#: toes' offset sheets cross, see the clothing report's parity share)
NO_CLEARANCE: tuple[str, ...] = ()


def _bridge(bm: BodyMap, X: np.ndarray, n: np.ndarray, offset: np.ndarray, owner: np.ndarray, parts) -> np.ndarray:
    """Offsets of bridging garments raised to a smoothed body: cloth spans the body's hollows
    (between the toes, the small of the back) instead of following them. Where the body smoothed
    over the garment's vertices (``BRIDGE_ITERATIONS``) lies outside the body by ``h`` along the
    normal, the offset becomes at least ``h +`` :data:`MIN_THICKNESS_M` (capped by the garment's
    maximum); offsets are never lowered, so the body stays under the cloth."""
    out = offset
    for gi, g in enumerate(parts, start=1):
        k = BRIDGE_ITERATIONS.get(g, 0)
        ids = np.flatnonzero(owner == gi)
        if k == 0 or ids.size == 0:
            continue
        A = bm.refined_adjacency[ids]
        Xs = X.copy()
        for _ in range(k):
            Xs[ids] = A @ Xs
        h = np.einsum("ij,ij->i", Xs[ids] - X[ids], n[ids])
        if out is offset:
            out = offset.copy()
        out[ids] = np.maximum(out[ids], np.minimum(h + MIN_THICKNESS_M, GARMENTS[g].max_offset))
    return out


@lru_cache(maxsize=4)
def _icosphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _drape(bm: BodyMap, tp: dict, Cp: np.ndarray, rel: np.ndarray, joints: np.ndarray, transl: np.ndarray, rng) -> Tube:
    """The skirt / dress / coat tube around the posed clothed surface ``Cp`` (world frame)."""
    L = bm.levels
    ring = np.flatnonzero((np.abs(bm.y - L["waist"]) < 0.015) & (bm.ax < bm.x_shoulder) & ~bm.hands)
    lower = np.flatnonzero((bm.y < L["waist"]) & ~bm.hands)
    Rp = rel[J["pelvis"], :, :3]
    down = 0.5 * (Rp @ np.array([0.0, -1.0, 0.0])) + 0.5 * np.array([0.0, -1.0, 0.0])  # hips and gravity
    fwd = Rp @ np.array([0.0, 0.0, 1.0])
    leg = np.linalg.norm(joints[J["left_hip"]] - joints[J["left_knee"]]) + np.linalg.norm(joints[J["left_knee"]] - joints[J["left_ankle"]])
    hip_drop = (L["waist"] - L["hip"]) / max(L["hip"] - L["ankle"], 1e-6)
    length = (hip_drop + tp["length"]) * leg  # waist to hem, in the posed body's leg lengths
    return drape_tube(Cp, ring, lower, joints[J["pelvis"]] + transl, down, fwd, length, tp, rng)


def _bun(bm: BodyMap, body_model, rest: np.ndarray, rel: np.ndarray, transl: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A bun: a small ellipsoid at the back of the head, skinned rigidly to the head joint."""
    sv, sf = _icosphere(2)
    L = bm.levels
    centre = np.array([0.0, L["head"] + 0.75 * (L["top"] - L["head"]), bm.head_back_z + 0.01])
    sv = sv * np.array([radius, 0.85 * radius, 0.8 * radius]) + centre + _rest_head_shift(body_model, rest, bm)
    Th = rel[J["head"]]
    return sv @ Th[:, :3].T + Th[:, 3] + transl, sf


def _check(outfit: Outfit, params) -> None:
    if not isinstance(outfit, Outfit):
        raise TypeError(f"outfit must be an Outfit, got {type(outfit).__name__}")
    check_garments(outfit.garments)
    if params.batch_size != 1:
        raise ValueError(f"dress: params must hold a batch of 1, got {params.batch_size}")


def dress_layers(rng: np.random.Generator, outfit: Outfit, body_model, params) -> DressLayers:
    """Dress the body of ``params`` (batch of 1) in ``outfit``; see the module docstring."""
    _check(outfit, params)
    bm: BodyMap = body_map(body_model)
    parts = tuple(outfit.garments)
    rest, rel, joints = _pose_transforms(body_model, params)
    transl = params.transl.detach().double().cpu().numpy().reshape(3)
    X = bm.S @ rest
    n0 = vertex_normals(rest, np.asarray(body_model.faces))
    n_rest = _unit(bm.S @ n0)
    n_off = n0
    for _ in range(NORMAL_SMOOTHING):  # offset directions: normals smoothed over a few cm
        n_off = bm.adjacency @ n_off
    n_off = _unit(bm.S @ n_off)

    # 1-2. offset fields
    G = len(parts)
    E = np.zeros((G + 1, bm.N))  # row 0: skin
    COV = np.zeros((G + 1, bm.N))
    COV[0] = 1.0  # skin: the innermost layer everywhere
    for gi, g in enumerate(parts, start=1):
        spec = GARMENTS[g]
        if g == "skirt":
            continue  # a skirt is only its tube
        cov, thick = garment_field(bm, g, spec.kind, outfit.params[g], n_rest, rng)
        E[gi] = cov * np.minimum(thick, spec.max_offset)
        COV[gi] = cov
    # the outermost layer (last in the outfit) that covers a vertex owns it (colour, face part)
    owner = np.where(COV > 0.5, np.arange(G + 1)[:, None], -1).max(0)
    offset = E.max(0)
    offset = 0.5 * (offset + bm.refined_adjacency @ offset)
    offset = _bridge(bm, X, n_off, offset, owner, parts)
    C = X + offset[:, None] * n_off

    # 3. pose with the body's skinning
    T = _skin_transforms(bm.weights, rel)
    B = _apply(T, X)
    Cp = _apply(T, C)

    # 4. clearance: an offset stops where it would cross into another body part's half of the gap
    Vb = bm.V
    free = np.isin(owner[:Vb], [gi for gi, g in enumerate(parts, start=1) if g in NO_CLEARANCE])
    cand = np.flatnonzero((offset[:Vb] > 1e-3) & ~free)
    ratio = np.ones(Vb)
    ratio[cand] = _clearance_ratio(_tree(B), B, Cp, cand)
    ratio = np.minimum(ratio, bm.adjacency @ ratio)
    ratio_n = np.minimum(1.0, bm.S @ ratio)
    Cp = B + ratio_n[:, None] * (Cp - B)
    offset = offset * ratio_n
    B += transl
    Cp += transl

    # 5. tube, bun
    faces = bm.faces
    keep = ~bm.interior[faces].all(1)
    tube = None
    tube_covered = np.zeros(Vb, dtype=bool)
    tube_g = [g for g in parts if GARMENTS[g].kind == "tube"]
    if tube_g:
        tube = _drape(bm, outfit.params[tube_g[0]], Cp, rel, joints, transl, rng)
        keep &= ~tube.inside[faces].all(1)
        tube_covered = tube.inside[:Vb].copy()
    kept = faces[keep]
    used = np.zeros(bm.N, dtype=bool)
    used[kept.reshape(-1)] = True
    new_id = np.cumsum(used) - 1
    V_parts = [Cp[used]]
    F_parts = [new_id[kept]]
    fo = owner[kept]
    P_parts = [fo[np.arange(len(kept)), offset[kept].argmax(1)].astype(np.int16)]
    coords = np.stack([bm.x, bm.y, bm.z], 1)
    col = np.zeros((bm.N, 3))
    col[:] = np.asarray(outfit.colors.get("skin", [200, 160, 130]), float)
    for gi, g in enumerate(parts, start=1):
        sel = owner == gi
        if sel.any():
            col[sel] = pattern_colors(outfit.colors[g], coords[sel])
    # a garment's shade from its offset (an outfit of no garments: the bare body, unshaded)
    shade = 1.0 + 0.06 * np.tanh((offset - np.median(offset[owner > 0]) if (owner > 0).any() else np.zeros_like(offset)) / 0.01)
    C_parts = [(col * shade[:, None])[used]]
    nv = int(used.sum())
    if tube is not None:
        gi = parts.index(tube_g[0]) + 1
        V_parts.append(tube.vertices)
        F_parts.append(tube.faces + nv)
        P_parts.append(np.full(len(tube.faces), gi, dtype=np.int16))
        C_parts.append(pattern_colors(outfit.colors[tube_g[0]], tube.uv))
        nv += len(tube.vertices)
    if "hair_bun" in parts:
        sv, sf = _bun(bm, body_model, rest, rel, transl, outfit.params["hair_bun"]["bun_radius"])
        V_parts.append(sv)
        F_parts.append(sf + nv)
        P_parts.append(np.full(len(sf), parts.index("hair_bun") + 1, dtype=np.int16))
        C_parts.append(np.tile(np.asarray(outfit.colors["hair_bun"]["base"], float) * 0.92, (len(sv), 1)))
        nv += len(sv)
    verts = np.concatenate(V_parts).astype(np.float32)
    fcs = np.concatenate(F_parts).astype(np.int64)
    colors = np.clip(np.concatenate(C_parts), 0, 255).astype(np.uint8)
    fpart = np.concatenate(P_parts).astype(np.int16)
    stats = {}
    for gi, g in enumerate(parts, start=1):
        sel = (owner == gi)
        if g == "skirt" or not sel.any():
            stats[g] = {"mean_offset_m": None, "max_offset_m": None}
        else:
            stats[g] = {"mean_offset_m": round(float(offset[sel].mean()), 5), "max_offset_m": round(float(offset[sel].max()), 5)}
    meta = {"outfit": outfit.asdict(), "offsets": stats, "tube": tube_g[0] if tube_g else None,
            "dropped_faces": int((~keep).sum())}
    mesh = ClothedMesh(vertices=verts, faces=fcs, vertex_colors=colors, face_part=fpart, parts=parts, meta=meta)
    return DressLayers(mesh=mesh, body_vertices=B[:Vb], body_faces=np.asarray(body_model.faces), surface_vertices=Cp,
                       surface_faces=bm.faces, offset=offset, owner=owner, tube=tube, tube_covered=tube_covered, parts=parts)


def _rest_head_shift(body_model, rest: np.ndarray, bm: BodyMap) -> np.ndarray:
    """Shift of the shaped head from the template's (so a bun follows the head's shape)."""
    hv = bm.head[: bm.V]
    vt = body_model.v_template.detach().cpu().numpy().astype(np.float64)
    return rest[hv].mean(0) - vt[hv].mean(0) if hv.any() else np.zeros(3)


def dress(rng: np.random.Generator, outfit: Outfit, body_model, params) -> ClothedMesh:
    """The :class:`~omnifit_data.synth.mesh.ClothedMesh` of :func:`dress_layers` (posed, world frame)."""
    return dress_layers(rng, outfit, body_model, params).mesh
