"""The Ray executor: one ray.remote task per shard on a local 2-CPU Ray instance gives the same shards
as the local pool (real make_sample, configs/data/smoke.yaml)."""

from __future__ import annotations

import pytest

from omnifit_data.pipeline import generate
from omnifit_data.shards.verify import verify_dir
from shards_helpers import shas, smoke_config

ray = pytest.importorskip("ray")


def test_ray_executor_identical_to_local_pool(smoke_shards, tmp_path):
    out = tmp_path / "ray"
    man = generate(smoke_config(), out, workers=2, executor="ray", progress=False)
    assert man["complete"] and not ray.is_initialized()
    assert shas(out) == shas(smoke_shards)
    assert verify_dir(out)[1] == []
