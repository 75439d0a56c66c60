"""Garment offset fields on the refined body surface, in the rest pose.

Each body-topology garment gives two N-vectors over the refined vertices of a
:class:`~omnifit_data.synth.clothing.bodymap.BodyMap`:

* ``coverage`` in [0, 1]: 1 inside the garment, 0 outside, a smooth ramp of :data:`HEM_WIDTH_M`
  across each hem (soft hems at natural boundaries: waist, hip, neckline, sleeve and leg ends);
* ``thickness`` (metres): the outward offset along the rest normals where covered: a base
  thickness, resting on the shoulders, low-frequency 3D wrinkle noise (a sum of random plane
  waves over rest coordinates), ring folds at elbows / knees / hems and a small hem lip.

The offset of the garment is ``coverage * thickness``. All functions are vectorised numpy.
"""

from __future__ import annotations

import numpy as np

from omnifit_data.synth.clothing.bodymap import BodyMap

__all__ = ["HEM_WIDTH_M", "smooth_noise", "garment_field"]

HEM_WIDTH_M = 0.012


def _soft(d: np.ndarray, w: float = HEM_WIDTH_M) -> np.ndarray:
    """Smoothstep of a signed distance ``d`` (positive inside) over width ``w``."""
    t = np.clip(d / w, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def smooth_noise(rng: np.random.Generator, coords: np.ndarray, wavelengths=(0.05, 0.25), waves: int = 10) -> np.ndarray:
    """Low-frequency 3D noise in about [-1, 1] (std ~0.5) at Nx3 ``coords``: a sum of ``waves``
    random plane waves with wavelengths drawn log-uniformly in ``wavelengths`` (metres)."""
    d = rng.normal(size=(waves, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lam = np.exp(rng.uniform(np.log(wavelengths[0]), np.log(wavelengths[1]), size=waves))
    k = d * (2 * np.pi / lam)[:, None]
    phase = rng.uniform(0, 2 * np.pi, size=waves)
    return np.sin(coords @ k.T + phase).sum(1) * np.sqrt(2.0 / waves) * 0.5


def _rings(u: np.ndarray, lam: float, phase: float) -> np.ndarray:
    return np.sin(2 * np.pi * u / lam + phase)


def _top(bm: BodyMap, p: dict) -> np.ndarray:
    L = bm.levels
    d_hem = bm.y - (L["hip"] + p["hem"] * L["thigh"])
    if p.get("sleeve", -1.0) >= 0.05:
        x_end = bm.x_shoulder + p["sleeve"] * (bm.x_wrist - bm.x_shoulder)
    else:  # sleeveless: an armhole inside the shoulder
        x_end = bm.x_shoulder - 0.03
    d_arm = np.maximum(x_end - bm.ax, L["armpit"] - bm.y)
    rho = np.sqrt(bm.x ** 2 + (bm.z - bm.z_neck) ** 2)
    cosf = np.clip((bm.z - bm.z_neck) / np.maximum(rho, 1e-6), 0.0, 1.0)
    y_nl = L["neck"] - 0.04 - p.get("neck_drop", 0.0) * cosf ** 2
    d_neck = y_nl + 2.5 * np.maximum(rho - 0.065, 0.0) - bm.y
    return np.minimum(np.minimum(d_hem, d_arm), d_neck)


def _bottom(bm: BodyMap, p: dict) -> np.ndarray:
    L = bm.levels
    top = L["hip"] + p["top"] * (L["waist"] - L["hip"])
    hem = L["ankle"] + p["leg_hem"] * (L["hip"] - L["ankle"])
    return np.minimum(top - bm.y, bm.y - hem)


def _scalp(bm: BodyMap) -> np.ndarray:
    L = bm.levels
    zf, zb = bm.head_front_z, bm.head_back_z
    y_front = L["head"] + 0.55 * (L["top"] - L["head"])
    y_back = L["neck"] + 0.06
    s = np.clip((bm.z - zb) / max(zf - zb, 1e-6), 0.0, 1.0)
    y_hl = y_back + (y_front - y_back) * s + 0.03 * np.clip(bm.ax / 0.075, 0, 1) ** 2 * (1 - s)
    return bm.y - y_hl


def _coverage(bm: BodyMap, name: str, kind: str, p: dict) -> np.ndarray:
    """Signed distance (metres, > 0 inside) to the garment's hems on the refined template."""
    L = bm.levels
    if kind in ("top", "tube"):
        d = _top(bm, p)
    elif kind == "bottom":
        d = _bottom(bm, p)
    elif kind == "hair":
        d = _scalp(bm)
        if name == "hair_long":
            y_end = L["neck"] - p["hair_end"] * (L["neck"] - L["spine2"])
            # a U-shaped fall over the back: an ellipse below the nape, behind the coronal plane
            yc, w = L["neck"] + 0.05, 0.085 + 0.04 * p["hair_end"]
            u = np.sqrt((bm.ax / w) ** 2 + (np.maximum(yc - bm.y, 0.0) / max(yc - y_end, 1e-3)) ** 2)
            d_back = np.minimum(0.06 * (1.0 - u), -0.005 - bm.z)
            d = np.maximum(d, np.where(bm.y < L["neck"] + 0.08, d_back, -1.0))
        else:
            d = np.where(bm.y > L["neck"], d, -1.0)
    elif kind == "shoes":
        d = np.where(bm.y < L["ankle"] + 0.1, (L["ankle"] + p["height"]) - bm.y, -1.0)
    else:
        raise ValueError(f"garment_field: unknown kind '{kind}' of garment '{name}'")
    cov = _soft(d)
    cov[bm.head & (kind != "hair")] = 0.0
    cov[bm.hands | bm.interior] = 0.0
    if kind != "hair":
        cov[bm.y > L["neck"] + 0.02] = 0.0
    if kind != "shoes":
        cov[bm.feet & (bm.y < L["ankle"] - 0.02)] = 0.0
    return d, cov


def garment_field(bm: BodyMap, name: str, kind: str, p: dict, normals: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(coverage [N], thickness [N] metres) of one garment on the refined rest body.

    Args:
        bm: the model's body map.
        name, kind: the garment and its kind ("top", "bottom", "tube" (its top part), "hair", "shoes").
        p: its parameters (see :data:`~omnifit_data.synth.clothing.garments.GARMENTS`).
        normals: Nx3 rest vertex normals of the shaped, refined body.
        rng: generator for the noise.
    Thickness is evaluated only where the coverage is non-zero (zero elsewhere).
    """
    L = bm.levels
    d_all, cov = _coverage(bm, name, kind, p)
    idx = np.flatnonzero(cov > 0)
    x, y, z, ax, d = bm.x[idx], bm.y[idx], bm.z[idx], bm.ax[idx], d_all[idx]
    coords = np.stack([x, y, z], 1)
    nrm = normals[idx]
    ny = nrm[:, 1]
    t0 = p.get("thickness", 0.005)
    extra = np.zeros(idx.size)
    folds_at = []
    if kind in ("top", "tube"):
        base = t0 * (1.0 - 0.5 * np.clip(ny, 0.0, 1.0) * (y > L["armpit"]))  # cloth rests on the shoulders
        if name == "hoodie":  # folded hood: a roll behind the neck
            rho = np.sqrt(x ** 2 + (z - bm.z_neck) ** 2)
            extra += p["hood"] * np.exp(-((y - L["neck"] + 0.05) / 0.05) ** 2) * np.exp(-(x / 0.1) ** 2) * (z < bm.z_neck) * (rho < 0.16)
        folds_at = [(ax, bm.x_shoulder + 0.55 * (bm.x_wrist - bm.x_shoulder), 0.06, 0.035),  # elbow rings
                    (y, L["hip"] + p["hem"] * L["thigh"] + 0.04, 0.05, 0.04)]  # bunching above the hem
    elif kind == "bottom":
        base = t0 + p.get("flare", 0.0) * np.clip((L["hip"] - y) / (L["hip"] - L["ankle"]), 0.0, 1.0)
        hem = L["ankle"] + p["leg_hem"] * (L["hip"] - L["ankle"])
        folds_at = [(y, L["knee"], 0.07, 0.035), (y, hem + 0.05, 0.06, 0.03), (y, L["crotch"], 0.05, 0.03)]
    elif kind == "hair":
        base = t0 * (0.6 + 0.4 * np.clip(ny, 0.0, 1.0))
        if name == "hair_long":
            extra += 0.02 * np.exp(-((y - L["neck"] - 0.01) / 0.04) ** 2) * (z < bm.z_neck)  # bridge the nape
    else:  # shoes
        base = t0 + p["sole"] * _soft(-ny - 0.55, 0.2) + 0.004 * np.clip(nrm[:, 2], 0.0, 1.0)
    noise = smooth_noise(rng, coords, (0.04, 0.25) if t0 < 0.015 else (0.06, 0.35))
    thick = base * (1.0 + p.get("wrinkle", 0.2) * noise)
    amp = p.get("folds", 0.0)
    for u, centre, width, lam in folds_at:  # ring folds, their depth modulated by the same noise
        w = np.exp(-((u - centre) / width) ** 2)
        thick += amp * w * 0.5 * (1 + _rings(u, lam * rng.uniform(0.8, 1.2), rng.uniform(0, 2 * np.pi))) * (1 + 0.5 * noise)
    thick += 0.25 * t0 * np.exp(-((d - 1.5 * HEM_WIDTH_M) / HEM_WIDTH_M) ** 2) * (d > 0)  # small lip inside each hem
    thick += extra
    out = np.zeros(bm.N)
    out[idx] = np.clip(thick, 0.0, None)
    return cov, out
