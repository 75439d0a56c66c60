"""Shared fixtures. Add fixtures here; do not rewrite others'."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="session")
def open_model():
    """The shipped open SMPL-X-layout model (float32, shared: do not modify)."""
    from omnifit_data.body import load_body_model

    return load_body_model("open")


@pytest.fixture(scope="session")
def tiny_npz() -> Path:
    return FIXTURES / "tiny_smplx.npz"


@pytest.fixture(scope="session")
def tiny_pkl() -> Path:
    return FIXTURES / "tiny_smplx.pkl"
