"""The Ray executor: one ray.remote task per shard on a local 2-CPU Ray instance gives the same shards."""

from __future__ import annotations

import pytest

from omnifit_data.pipeline import generate
from omnifit_data.shards.verify import verify_dir
from test_pipeline import shas
from test_shards import fake_config, fake_dir  # noqa: F401

ray = pytest.importorskip("ray")


def test_ray_executor_identical_to_local(fake_dir, tmp_path):  # noqa: F811
    out = tmp_path / "ray"
    man = generate(fake_config(), out, workers=2, executor="ray", progress=False)
    assert man["complete"] and not ray.is_initialized()
    assert shas(out) == shas(fake_dir)
    assert verify_dir(out)[1] == []
