"""Skirts, dresses and coat tails: a draped tube that bridges the legs, built in the posed frame.

A tube hangs from the waist along an axis between the pelvis's own down axis and gravity.
Its cross-sections are star-shaped rings (``sectors`` angles); ring 0 hugs the waist of the
clothed surface (tucked a few millimetres inside it, so there is no gap), every lower ring
encloses all lower-body points of its slab plus an ease, never narrows (A-line, with a flare),
is smoothed around the ring and carries vertical folds that deepen towards the hem. The fabric
has a length: each angular sector of the profile is cut at that arc length, so a skirt that runs
over sitting thighs ends higher in front than behind. Because
the rings are fitted to the posed legs, the tube contains the legs in any pose (walking,
sitting: it drapes over the thighs) instead of following one leg. See :func:`drape_tube`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Tube", "drape_tube", "tube_faces"]


@dataclasses.dataclass
class Tube:
    """A draped tube.

    Attributes:
        vertices: (K+1)*S x 3 posed vertices, ring-major (ring k, sector s at k*S + s).
        faces: 2*K*S x 3 triangles, outward.
        radius: (K+1) x S ring radii (metres); axial: (K+1) x S axial positions along ``axis``.
        origin, axis, e1, e2: the tube frame (axis points down).
        uv: (K+1)*S x 3 unrolled coordinates for patterns (arc length, -axial, 0).
        inside: bool per query point of :func:`drape_tube` (well inside the tube).
    """

    vertices: np.ndarray
    faces: np.ndarray
    radius: np.ndarray
    axial: np.ndarray
    origin: np.ndarray
    axis: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    uv: np.ndarray
    inside: np.ndarray

    def closed(self) -> tuple[np.ndarray, np.ndarray]:
        """The tube with a cap at the top and at the hem (vertices, faces), for inside tests."""
        K1, S = self.radius.shape
        v = self.vertices
        top_c = v[:S].mean(0)
        bot_c = v[-S:].mean(0)
        vv = np.concatenate([v, top_c[None], bot_c[None]])
        it, ib = len(v), len(v) + 1
        s = np.arange(S)
        s1 = (s + 1) % S
        cap_top = np.stack([np.full(S, it), s1, s], 1)
        cap_bot = np.stack([np.full(S, ib), (K1 - 1) * S + s, (K1 - 1) * S + s1], 1)
        f = np.concatenate([self.faces, cap_top, cap_bot])
        return vv, f


def tube_faces(rings: int, sectors: int) -> np.ndarray:
    """2*(rings-1)*sectors triangles of a ring-major grid; outward when the sector angle grows
    counter-clockwise seen from above and rings go down."""
    k, s = np.meshgrid(np.arange(rings - 1), np.arange(sectors), indexing="ij")
    a = k * sectors + s
    b = k * sectors + (s + 1) % sectors
    c = a + sectors
    d = b + sectors
    return np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])


def _circ_smooth(r: np.ndarray) -> np.ndarray:
    return 0.25 * np.roll(r, 1, axis=-1) + 0.5 * r + 0.25 * np.roll(r, -1, axis=-1)


def _fill_circular(vals: np.ndarray, have: np.ndarray) -> np.ndarray:
    """Fill missing sector values by circular linear interpolation."""
    S = len(vals)
    if have.all():
        return vals
    if not have.any():
        return np.zeros_like(vals)
    idx = np.flatnonzero(have)
    xs = np.concatenate([idx - S, idx, idx + S])
    ys = np.concatenate([vals[idx]] * 3)
    return np.interp(np.arange(S), xs, ys)


def drape_tube(points: np.ndarray, ring_ids: np.ndarray, lower_ids: np.ndarray, origin: np.ndarray, down: np.ndarray,
               forward: np.ndarray, length: float, p: dict, rng: np.random.Generator, sectors: int = 64,
               ring_step: float = 0.02) -> Tube:
    """Build a tube (see the module docstring).

    Args:
        points: Nx3 posed clothed-surface points (metres).
        ring_ids: ids of the waist-ring points (where the tube attaches).
        lower_ids: ids of the lower-body points the tube must enclose.
        origin: 3 point on the axis (e.g. the posed pelvis joint); down: 3 unit axis (down);
        forward: 3 the body's forward direction (fixes the angle origin).
        length: tube length from the waist ring to the hem (metres).
        p: tube parameters: ``ease`` (m), ``flare`` (radius gain per metre), ``nfolds``, ``fold_amp``.
        rng: generator (fold phases and jitter).
    """
    down = down / np.linalg.norm(down)
    e1 = forward - (forward @ down) * down
    e1 /= max(np.linalg.norm(e1), 1e-9)
    e2 = np.cross(down, e1)
    rel = points - origin
    a = rel @ down
    rx, ry = rel @ e1, rel @ e2
    r = np.hypot(rx, ry)
    theta = np.arctan2(ry, rx)
    S = sectors
    sec = np.floor((theta + np.pi) / (2 * np.pi) * S).astype(np.int64) % S
    # top ring
    rs = sec[ring_ids]
    cnt = np.bincount(rs, minlength=S)
    a_top = np.bincount(rs, weights=a[ring_ids], minlength=S) / np.maximum(cnt, 1)
    r_top = np.zeros(S)
    np.maximum.at(r_top, rs, r[ring_ids])
    a_top = _fill_circular(a_top, cnt > 0)
    r_top = _fill_circular(r_top, cnt > 0)
    a_top = _circ_smooth(_circ_smooth(a_top))
    # rings
    lo = lower_ids
    a_min_hem = float(a[lo].max()) + 0.01 if lo.size else a_top.mean() + length
    length = float(np.clip(length, 3 * ring_step, max(a_min_hem - a_top.mean(), 3 * ring_step)))
    K = int(np.ceil(length / ring_step))
    dz = length / K
    k_of = np.rint((a[lo] - a_top[sec[lo]]) / dz).astype(np.int64)
    ok = (k_of >= 1) & (k_of <= K)
    ext = np.zeros((K + 1, S))
    np.maximum.at(ext, (k_of[ok], sec[lo][ok]), r[lo][ok])
    ext = np.maximum.reduce([ext, np.roll(ext, 1, 1), np.roll(ext, -1, 1)])
    ext = np.maximum.reduce([ext, np.vstack([ext[1:], ext[-1:]]), np.vstack([ext[:1], ext[:-1]])])
    rad = np.zeros((K + 1, S))
    rad[0] = r_top - 0.004
    ease, flare = p["ease"], p["flare"]
    for k in range(1, K + 1):
        ease_k = 0.004 + ease * min(1.0, k * dz / 0.12)
        rad[k] = np.maximum(rad[k - 1] + flare * dz, ext[k] + ease_k)
    for _ in range(4):
        rad[1:] = np.maximum(rad[1:], _circ_smooth(rad[1:]))
    # folds deepening towards the hem
    ang = (np.arange(S) + 0.5) / S * 2 * np.pi - np.pi
    phase = rng.uniform(0, 2 * np.pi)
    jitter = np.cumsum(rng.normal(0, 0.08, size=K + 1))
    depth = (np.arange(K + 1) / K) ** 0.8
    folds = 1.0 + p["fold_amp"] * depth[:, None] * np.sin(p["nfolds"] * ang[None, :] + phase + jitter[:, None])
    folded = rad * folds
    folded[1:] = np.maximum(folded[1:], ext[1:] + 0.006)
    axial = a_top[None, :] + dz * np.arange(K + 1)[:, None]
    # the fabric has a length: where the profile runs outward (over sitting thighs, a flare) it
    # uses more of it, so every sector is cut at arc length ``length`` and resampled evenly
    arc = np.vstack([np.zeros((1, S)), np.cumsum(np.sqrt(dz ** 2 + np.diff(folded, axis=0) ** 2), axis=0)])
    t = np.linspace(0.0, 1.0, K + 1)
    res_r, res_a = np.empty_like(folded), np.empty_like(axial)
    for j in range(S):
        tj = t * min(arc[-1, j], length)
        res_r[:, j] = np.interp(tj, arc[:, j], folded[:, j])
        res_a[:, j] = np.interp(tj, arc[:, j], axial[:, j])
    a_end = res_a[-1]
    profile_r = folded
    folded, axial = res_r, res_a
    ca, sa = np.cos(ang), np.sin(ang)
    verts = origin + axial[..., None] * down + folded[..., None] * (ca[None, :, None] * e1 + sa[None, :, None] * e2)
    verts = verts.reshape(-1, 3)
    faces = tube_faces(K + 1, S)
    # orientation: outward
    f0 = verts[faces[0]]
    n0 = np.cross(f0[1] - f0[0], f0[2] - f0[0])
    radial0 = f0.mean(0) - (origin + ((f0.mean(0) - origin) @ down) * down)
    if n0 @ radial0 < 0:
        faces = faces[:, [0, 2, 1]]
    mean_r = float(folded.mean())
    uv = np.stack([np.tile(ang, K + 1) * mean_r, -axial.reshape(-1), np.zeros((K + 1) * S)], 1)
    # which query points are well inside (for dropping hidden body faces)
    kq = (a - a_top[sec]) / dz
    kr = np.clip(np.rint(kq).astype(np.int64), 0, K)
    inside = (kq > 1.5) & (a < a_end[sec] - 0.5 * dz) & (r < profile_r[kr, sec] - 0.004)
    return Tube(verts, faces, folded, axial, origin, down, e1, e2, uv, inside)
