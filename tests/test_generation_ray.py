"""The Ray executor: one ray.remote task per shard on a local 2-CPU Ray instance gives the same shards
as the local pool (real make_sample, configs/data/smoke.yaml); the one Ray driver
(:func:`omnifit_data.workers.run_ray`) checks a cluster address before it joins.
"""

from __future__ import annotations

import socket
import time

import pytest

from omnifit_data.generation import generate
from omnifit_data.shards.verify import verify_dir
from shards_helpers import shas, smoke_config

ray = pytest.importorskip("ray")


def test_ray_executor_identical_to_local_pool(smoke_shards, tmp_path):
    out = tmp_path / "ray"
    man = generate(smoke_config(), out, workers=2, executor="ray", progress=False)
    assert man["complete"] and not ray.is_initialized()
    assert shas(out) == shas(smoke_shards)
    assert verify_dir(out)[1] == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_address_is_one_line_for_data_and_eval(tmp_path):
    """One Ray driver for both: an address nobody listens on fails at once, before Ray is started."""
    from omnifit_eval.runner import run_eval

    addr = f"127.0.0.1:{_free_port()}"
    pat = rf"^--address {addr}: no Ray cluster reachable \(.+\); start one with `ray start --head` or leave --address out"
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=pat):
        generate(smoke_config(), tmp_path / "data", workers=1, executor="ray", address=addr, progress=False)
    with pytest.raises(ValueError, match=pat):
        run_eval("mean-body", "toy-12", db=tmp_path / "lb.sqlite", work=tmp_path / "work", progress=False,
                 log=lambda *a, **k: None, workers=1, executor="ray", address=addr)
    assert time.monotonic() - t0 < 60 and not ray.is_initialized()
