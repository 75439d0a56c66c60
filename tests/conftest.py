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


@pytest.fixture(scope="session")
def fake_shards(tmp_path_factory):
    """Shards (10 samples, 3 files) from the light fake generator, made in-process (shard tests)."""
    from omnifit_data.pipeline import generate
    from shards_helpers import fake_config

    out = tmp_path_factory.mktemp("shards") / "fake"
    generate(fake_config(), out, workers=0, progress=False)
    return out


@pytest.fixture(scope="session")
def smoke_shards(tmp_path_factory):
    """configs/data/smoke.yaml generated with the real make_sample by a 1-worker pool (pipeline tests)."""
    from omnifit_data.pipeline import generate
    from shards_helpers import smoke_config

    out = tmp_path_factory.mktemp("smoke") / "w1"
    generate(smoke_config(), out, workers=1, progress=False)
    return out
