"""Colours: skin and hair tones, garment colours with simple patterns (solid, stripes, checks).

Colours are plain RGB lists of ints (JSON-friendly). Patterns are evaluated on template
(rest) coordinates, so they move with the body.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PATTERNS", "sample_body_colors", "sample_garment_colors", "pattern_colors"]

PATTERNS = ("solid", "stripes", "checks")

# skin: a ramp from light to dark (sRGB), sampled continuously
_SKIN = np.array([[255, 224, 196], [241, 194, 160], [224, 172, 128], [198, 134, 94], [160, 102, 66], [112, 70, 44], [74, 46, 30]], float)
_HAIR = np.array([[20, 16, 14], [45, 30, 22], [85, 55, 35], [130, 90, 55], [190, 150, 95], [225, 200, 140], [150, 60, 30],
                  [160, 160, 160], [90, 90, 95]], float)
_CLOTH = np.array([
    [20, 20, 22], [240, 240, 235], [120, 120, 125], [30, 45, 90], [60, 90, 160], [140, 30, 35], [200, 60, 50],
    [40, 100, 60], [110, 140, 80], [200, 170, 120], [150, 110, 70], [230, 200, 60], [230, 130, 40], [120, 60, 140],
    [230, 150, 170], [70, 160, 170], [95, 70, 55], [180, 190, 200],
], float)
_DENIM = np.array([[40, 60, 100], [60, 85, 130], [90, 120, 160], [30, 35, 50]], float)


def _rgb(c: np.ndarray) -> list[int]:
    return [int(v) for v in np.clip(np.round(c), 0, 255)]


def sample_body_colors(rng: np.random.Generator) -> dict:
    """{"skin": rgb, "hair": rgb} from continuous ramps."""
    t = rng.uniform(0, len(_SKIN) - 1)
    i = int(min(t, len(_SKIN) - 2))
    skin = _SKIN[i] + (t - i) * (_SKIN[i + 1] - _SKIN[i])
    hair = _HAIR[int(rng.integers(len(_HAIR)))] * rng.uniform(0.85, 1.15)
    return {"skin": _rgb(skin), "hair": _rgb(hair)}


def sample_garment_colors(rng: np.random.Generator, garment: str, body_colors: dict) -> dict:
    """A garment's colour description: base, second colour, pattern, period (m) and axis."""
    if garment.startswith("hair"):
        streak = np.asarray(body_colors["hair"], float) * rng.uniform(0.7, 0.9)  # fine vertical strands
        return {"base": body_colors["hair"], "second": _rgb(streak), "pattern": "stripes", "period": float(rng.uniform(0.008, 0.015)),
                "axis": 0}
    if garment == "shoes":
        base = _CLOTH[int(rng.choice([0, 1, 2, 16, 10]))] * rng.uniform(0.8, 1.1)
        return {"base": _rgb(base), "second": _rgb(base * 0.6), "pattern": "solid", "period": 0.05, "axis": 1}
    pal = _DENIM if garment in ("trousers", "shorts", "wide_trousers") and rng.random() < 0.5 else _CLOTH
    base = pal[int(rng.integers(len(pal)))] * rng.uniform(0.85, 1.1)
    second = _CLOTH[int(rng.integers(len(_CLOTH)))] * rng.uniform(0.85, 1.1)
    pattern = PATTERNS[int(rng.choice(3, p=[0.55, 0.3, 0.15]))]
    return {"base": _rgb(base), "second": _rgb(second), "pattern": pattern, "period": float(rng.uniform(0.02, 0.09)),
            "axis": int(rng.choice([0, 1], p=[0.25, 0.75]))}


def pattern_colors(desc: dict, coords: np.ndarray) -> np.ndarray:
    """Nx3 float RGB of a garment description at Nx3 rest coordinates (metres)."""
    base, second = np.asarray(desc["base"], float), np.asarray(desc["second"], float)
    n = len(coords)
    if desc["pattern"] == "solid" or n == 0:
        return np.tile(base, (n, 1))
    p = float(desc["period"])
    if desc["pattern"] == "stripes":
        u = coords[:, int(desc["axis"])]
        m = (np.sin(2 * np.pi * u / p) > 0.3).astype(float)
    else:
        a = np.sin(2 * np.pi * coords[:, 0] / p) > 0
        b = np.sin(2 * np.pi * coords[:, 1] / p) > 0
        c = np.sin(2 * np.pi * coords[:, 2] / p) > 0
        m = (a ^ b ^ c).astype(float)
    return base[None] * (1 - m[:, None]) + second[None] * m[:, None]
