"""The garment catalogue, outfit presets and :func:`sample_outfit`.

Every garment is a :class:`GarmentSpec`: what kind of geometry it is and the ranges its
parameters are drawn from (metres; heights are fractions between named body levels of
:class:`~omnifit_data.synth.clothing.bodymap.BodyMap`, so that they follow the body's
proportions). Tight garments offset the skin by 0.3-2 cm, loose ones by 2-8 cm; skirts,
dresses and coats add a draped tube that bridges the legs.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

from omnifit_data.synth.clothing.colors import sample_body_colors, sample_garment_colors

__all__ = ["GarmentSpec", "GARMENTS", "CLOTHING_PRESETS", "Outfit", "sample_outfit", "make_outfit", "sample_garment_params",
           "check_garments"]


@dataclasses.dataclass(frozen=True)
class GarmentSpec:
    """One garment type.

    Attributes:
        name: catalogue key.
        kind: "top" (torso + sleeves), "bottom" (hips + legs), "tube" (skirt-like drape, maybe with a
            top part), "hair", "shoes".
        loose: True for the 2-8 cm family.
        ranges: parameter -> (low, high) drawn uniformly by :func:`sample_garment_params`.
        max_offset: cap of the offset field (metres).
    """

    name: str
    kind: str
    loose: bool
    ranges: dict
    max_offset: float


def _g(name, kind, loose, max_offset, **ranges) -> GarmentSpec:
    return GarmentSpec(name, kind, loose, {k: tuple(float(x) for x in v) for k, v in ranges.items()}, max_offset)


_TIGHT_NOISE = dict(wrinkle=(0.15, 0.35), folds=(0.001, 0.003))
_LOOSE_NOISE = dict(wrinkle=(0.2, 0.4), folds=(0.004, 0.012))
#: the catalogue. ``hem``: top hem, in thigh lengths below the hip joint (negative = below);
#: ``sleeve``: fraction shoulder->wrist; ``neck_drop``: front neckline depth (m); ``leg_hem``:
#: leg hem height as a fraction ankle (0) -> hip (1); ``top``: waistband as a fraction hip (0) ->
#: waist (1); ``length``: tube hem as a fraction hip (0) -> ankle (1).
GARMENTS: dict[str, GarmentSpec] = {g.name: g for g in [
    _g("tshirt", "top", False, 0.02, thickness=(0.004, 0.011), sleeve=(0.2, 0.45), hem=(-0.25, 0.05), neck_drop=(0.0, 0.05), **_TIGHT_NOISE),
    _g("tank_top", "top", False, 0.02, thickness=(0.003, 0.009), sleeve=(-1, -1), hem=(-0.2, 0.1), neck_drop=(0.02, 0.08), **_TIGHT_NOISE),
    _g("long_sleeve", "top", False, 0.02, thickness=(0.004, 0.012), sleeve=(0.85, 0.96), hem=(-0.25, 0.05), neck_drop=(0.0, 0.04), **_TIGHT_NOISE),
    _g("leggings", "bottom", False, 0.012, thickness=(0.003, 0.006), leg_hem=(0.0, 0.08), top=(0.3, 0.9), flare=(0.0, 0.0), **_TIGHT_NOISE),
    _g("shorts", "bottom", False, 0.02, thickness=(0.005, 0.013), leg_hem=(0.55, 0.8), top=(0.3, 0.9), flare=(0.0, 0.004), **_TIGHT_NOISE),
    _g("trousers", "bottom", False, 0.02, thickness=(0.006, 0.014), leg_hem=(0.02, 0.07), top=(0.3, 0.9), flare=(0.0, 0.004), **_TIGHT_NOISE),
    _g("hoodie", "top", True, 0.08, thickness=(0.025, 0.045), sleeve=(0.88, 0.97), hem=(-0.35, -0.1), neck_drop=(0.0, 0.02), hood=(0.03, 0.05), **_LOOSE_NOISE),
    _g("jacket", "top", True, 0.08, thickness=(0.02, 0.04), sleeve=(0.88, 0.97), hem=(-0.3, -0.05), neck_drop=(0.03, 0.1), **_LOOSE_NOISE),
    _g("coat", "tube", True, 0.08, thickness=(0.025, 0.045), sleeve=(0.88, 0.97), hem=(-0.2, -0.1), neck_drop=(0.03, 0.1),
       length=(0.55, 0.8), ease=(0.015, 0.03), flare=(0.05, 0.2), nfolds=(5, 9), fold_amp=(0.02, 0.06), **_LOOSE_NOISE),
    _g("wide_trousers", "bottom", True, 0.08, thickness=(0.018, 0.03), leg_hem=(0.0, 0.04), top=(0.3, 0.9), flare=(0.02, 0.05), **_LOOSE_NOISE),
    _g("skirt", "tube", True, 0.08, length=(0.3, 0.95), ease=(0.01, 0.03), flare=(0.05, 0.45), nfolds=(6, 14), fold_amp=(0.02, 0.08), **_LOOSE_NOISE),
    _g("dress", "tube", True, 0.08, thickness=(0.004, 0.012), sleeve=(-1, 0.4), hem=(0.05, 0.15), neck_drop=(0.02, 0.1),
       length=(0.4, 0.95), ease=(0.01, 0.03), flare=(0.05, 0.45), nfolds=(6, 14), fold_amp=(0.02, 0.08), **_LOOSE_NOISE),
    _g("hair_short", "hair", False, 0.03, thickness=(0.006, 0.02), **_TIGHT_NOISE),
    _g("hair_long", "hair", False, 0.05, thickness=(0.01, 0.025), hair_end=(0.2, 0.75), **_TIGHT_NOISE),
    _g("hair_bun", "hair", False, 0.03, thickness=(0.004, 0.01), bun_radius=(0.035, 0.055), **_TIGHT_NOISE),
    _g("shoes", "shoes", False, 0.04, thickness=(0.005, 0.01), sole=(0.01, 0.03), height=(0.0, 0.06), **_TIGHT_NOISE),
]}

#: which garments may be worn together is decided by the preset recipes below
CLOTHING_PRESETS: tuple[str, ...] = ("cape_like", "4ddress_like")

_HAIR = (("hair_short", 0.45), ("hair_long", 0.3), ("hair_bun", 0.15), (None, 0.1))


def _pick(rng: np.random.Generator, items) -> Any:
    names = [n for n, _ in items]
    p = np.array([w for _, w in items], dtype=float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _recipe(rng: np.random.Generator, preset: str) -> list[str]:
    """Garment names, inner to outer (shoes under trouser hems, tops over bottoms, coats outermost)."""
    shoes = ["shoes"] if rng.random() < 0.9 else []
    if preset == "cape_like":
        top = _pick(rng, [("tshirt", 0.45), ("long_sleeve", 0.3), ("tank_top", 0.25)])
        bottom = _pick(rng, [("trousers", 0.4), ("shorts", 0.3), ("leggings", 0.3)])
        g = shoes + [bottom, top]
    else:
        style = _pick(rng, [("dress", 0.25), ("skirt", 0.25), ("outer", 0.3), ("coat", 0.2)])
        if style == "dress":
            g = shoes + ["dress"] + (["jacket"] if rng.random() < 0.2 else [])
        elif style == "skirt":
            g = shoes + [_pick(rng, [("tshirt", 0.3), ("long_sleeve", 0.25), ("hoodie", 0.25), ("tank_top", 0.2)]), "skirt"]
        elif style == "outer":
            g = shoes + [_pick(rng, [("wide_trousers", 0.7), ("trousers", 0.3)]), _pick(rng, [("hoodie", 0.5), ("jacket", 0.5)])]
        else:
            g = shoes + [_pick(rng, [("trousers", 0.5), ("wide_trousers", 0.5)]), "coat"]
    h = _pick(rng, _HAIR)
    if h is not None:
        g.append(h)
    return g


def check_garments(names) -> None:
    """ValueError naming the unknown garment(s) and listing the valid ones."""
    bad = [n for n in names if n not in GARMENTS]
    if bad:
        raise ValueError(f"unknown garment(s) {bad}; valid: {sorted(GARMENTS)}")


def sample_garment_params(rng: np.random.Generator, name: str) -> dict:
    """Draw a garment's parameters from its ranges (plain floats, JSON-serialisable)."""
    check_garments([name])
    out = {}
    for k, (lo, hi) in GARMENTS[name].ranges.items():
        out[k] = float(lo if lo == hi else rng.uniform(lo, hi))
    if "nfolds" in out:
        out["nfolds"] = int(round(out["nfolds"]))
    return out


@dataclasses.dataclass
class Outfit:
    """What a person wears.

    Attributes:
        garments: garment names (keys of :data:`GARMENTS`), inner to outer.
        colors: "skin" and "hair" RGB (0-255 ints) and, per garment, {"base", "second", "pattern",
            "period" (m), "axis"} (see :mod:`~omnifit_data.synth.clothing.colors`).
        params: per garment the drawn parameters (metres / fractions, see :data:`GARMENTS`).
        preset: the preset it came from ("" if built by hand).
    """

    garments: tuple[str, ...]
    colors: dict
    params: dict
    preset: str = ""

    def __post_init__(self) -> None:
        self.garments = tuple(self.garments)
        check_garments(self.garments)
        if len(set(self.garments)) != len(self.garments):
            raise ValueError(f"Outfit.garments has duplicates: {list(self.garments)}")
        missing = [g for g in self.garments if g not in self.params]
        if missing:
            raise ValueError(f"Outfit.params lacks parameters of {missing}")
        tubes = [g for g in self.garments if GARMENTS[g].kind == "tube"]
        if len(tubes) > 1:
            raise ValueError(f"Outfit.garments: at most one of skirt/dress/coat, got {tubes}")

    def asdict(self) -> dict:
        return {"garments": list(self.garments), "colors": self.colors, "params": self.params, "preset": self.preset}

    def to_json(self) -> str:
        return json.dumps(self.asdict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> Outfit:
        return cls(tuple(d["garments"]), d["colors"], d["params"], d.get("preset", ""))


def make_outfit(rng: np.random.Generator, garments, preset: str = "") -> Outfit:
    """An outfit of the named garments (inner to outer) with random parameters and colours.
    Unknown garments raise ValueError listing the valid ones."""
    names = list(garments)
    check_garments(names)
    params = {n: sample_garment_params(rng, n) for n in names}
    colors = sample_body_colors(rng)
    for n in names:
        colors[n] = sample_garment_colors(rng, n, colors)
    return Outfit(tuple(names), colors, params, preset)


def sample_outfit(rng: np.random.Generator, preset: str) -> Outfit:
    """A random outfit of a preset: "cape_like" (tight daily clothes) or "4ddress_like"
    (loose: skirts, dresses, coats, hoodies, wide trousers). Unknown presets raise ValueError."""
    if preset not in CLOTHING_PRESETS:
        raise ValueError(f"unknown clothing preset '{preset}'; valid: {list(CLOTHING_PRESETS)}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return make_outfit(rng, _recipe(rng, preset), preset)
