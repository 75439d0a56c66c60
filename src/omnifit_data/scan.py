"""Deprecated alias of :mod:`omnifit_data.scanprep` (scan preparation); import from there.

Kept because ``from omnifit_data.scan import prepare_scan`` was the documented call; importing this
module warns (DeprecationWarning) and gives the same objects.
"""

from __future__ import annotations

import warnings

from omnifit_data.scanprep import (
    MESH_SUFFIXES,
    SAMPLINGS,
    SCAN_SUFFIXES,
    UNIT_SCALE,
    ScanCloud,
    clean_mesh,
    load_geometry,
    prepare_scan,
    sample_elimination,
)

__all__ = ["UNIT_SCALE", "SAMPLINGS", "MESH_SUFFIXES", "SCAN_SUFFIXES", "ScanCloud", "load_geometry", "clean_mesh",
           "sample_elimination", "prepare_scan"]

warnings.warn("omnifit_data.scan is deprecated: import from omnifit_data.scanprep", DeprecationWarning, stacklevel=2)
