"""scan-icp gives every sample the same answer in any batch (batch_size 4 against 1, mixed cloud sizes)."""

from __future__ import annotations

import dataclasses

import numpy as np

from omnifit_eval.methods import create_method
from omnifit_eval.runner import load_cached, open_split, run_eval

_FAST = {"steps": [3, 3, 3, 3], "body_vertices": 200, "fine_vertices": 300, "cloud_points": 500, "yaw_candidates": 2}


def test_scan_icp_batch_4_and_1_give_the_same_rows(tmp_path):
    db = tmp_path / "lb.sqlite"
    res = {bs: run_eval("scan-icp", "toy-4", options={**_FAST, "batch_size": bs, "up": [0, 1, 0]}, db=db,
                        work=tmp_path / f"w{bs}", progress=False, log=lambda s: None) for bs in (4, 1)}
    for i in range(4):
        a, b = load_cached(res[4]["cache"], i), load_cached(res[1]["cache"], i)
        np.testing.assert_array_equal(a["vertices"], b["vertices"])
        np.testing.assert_array_equal(a["joints"], b["joints"])
    assert res[4]["summary"]["v2v_all_cm"]["mean"] == res[1]["summary"]["v2v_all_cm"]["mean"]


def test_scan_icp_batch_mates_with_fewer_points_change_nothing(open_model):
    """A batch-mate with a smaller cloud used to cut every cloud of the batch to its size."""
    sp = open_split("toy-3")
    m = create_method("scan-icp", open_model, **_FAST, batch_size=3)
    s0, s1, s2 = (sp[i] for i in range(3))
    small = dataclasses.replace(s1, points=s1.points[:300])
    alone = m.predict([s2], sp)[0]
    mixed = m.predict([s0, small, s2], sp)
    np.testing.assert_array_equal(mixed[2].vertices, alone.vertices)
    np.testing.assert_array_equal(mixed[1].vertices, m.predict([small], sp)[0].vertices)
    assert m.version == "2" and m.config()["version"] == "2"  # a new rule: a new prediction cache
