"""Clothing: garments as offset fields on the rest body, posed with the body's skinning (CAPE-style),
plus draped skirts / dresses / coats, hair and shoes.

Modules: :mod:`.garments` (catalogue, presets, :class:`Outfit`, :func:`sample_outfit`),
:mod:`.bodymap` (cached per-model topology and coordinates), :mod:`.fields` (offset fields),
:mod:`.drape` (tubes), :mod:`.colors`, :mod:`.dressing` (:func:`dress`), :mod:`.report`
(:func:`clothing_report`).
"""

from omnifit_data.synth.clothing.dressing import DressLayers, dress, dress_layers
from omnifit_data.synth.clothing.garments import (
    CLOTHING_PRESETS,
    GARMENTS,
    GarmentSpec,
    Outfit,
    make_outfit,
    sample_outfit,
)
from omnifit_data.synth.clothing.report import clothing_report, dressing_stats, measure_preset

__all__ = [
    "CLOTHING_PRESETS",
    "GARMENTS",
    "GarmentSpec",
    "Outfit",
    "DressLayers",
    "sample_outfit",
    "make_outfit",
    "measure_preset",
    "dress",
    "dress_layers",
    "clothing_report",
    "dressing_stats",
]
