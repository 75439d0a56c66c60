"""External submissions: validated before scoring, every problem listed at once."""

from __future__ import annotations

import numpy as np
import pytest

from omnifit_eval.methods.external import validate_predictions
from omnifit_eval.runner import open_split, run_eval


@pytest.fixture(scope="module")
def toy():
    return open_split("toy-5")


def _write(folder, sample_id, **arrays):
    p = folder / f"{sample_id}.npz"
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **arrays)


def test_every_problem_is_listed(toy, tmp_path, open_model):
    ids = toy.ids()
    g = [toy[i] for i in range(len(toy))]
    _write(tmp_path, ids[0], vertices=g[0].vertices)  # fine
    bad = g[1].vertices.copy()
    bad[7, 1] = np.nan
    _write(tmp_path, ids[1], vertices=bad)  # a NaN
    _write(tmp_path, ids[2], vertices=g[2].vertices * 1000.0)  # millimetres
    _write(tmp_path, ids[3], vertices=g[3].vertices[:-10])  # wrong vertex count
    # ids[4] missing
    probs = validate_predictions(tmp_path, toy, open_model.num_vertices)
    assert len(probs) == 4, probs
    text = "\n".join(probs)
    assert f"{ids[4]}: missing" in text
    assert f"{ids[1]}: field 'vertices' contains NaN" in text
    assert f"{ids[2]}: field 'vertices' spans" in text and "millimetres" in text
    assert f"{ids[3]}: field 'vertices' has shape [{open_model.num_vertices - 10}, 3]" in text
    with pytest.raises(ValueError) as e:
        run_eval("external:bad", "toy-5", options={"folder": str(tmp_path), "label": "bad"}, db=tmp_path / "lb.sqlite",
                 work=tmp_path / "work", progress=False, log=lambda s: None)
    assert "4 problem(s)" in str(e.value) and all(p in str(e.value) for p in probs)
    assert not (tmp_path / "lb.sqlite").exists()  # refused before anything is recorded


def test_params_and_vertex_submissions_score(toy, tmp_path):
    vdir, pdir = tmp_path / "v", tmp_path / "p"
    for i, sid in enumerate(toy.ids()):
        s = toy[i]
        _write(vdir, sid, vertices=s.vertices, joints=s.joints)
        _write(pdir, sid, **s.params)
    kw = {"db": tmp_path / "lb.sqlite", "work": tmp_path / "work", "progress": False, "log": lambda s: None}
    rv = run_eval("external:verts", "toy-5", options={"folder": str(vdir), "label": "verts"}, **kw)
    rp = run_eval("external:params", "toy-5", options={"folder": str(pdir), "label": "params"}, **kw)
    assert rv["summary"]["v2v_all_cm"]["mean"] == 0.0 and rv["summary"]["mpjpe_all_cm"]["mean"] == 0.0
    assert rp["summary"]["v2v_all_cm"]["mean"] < 1e-4  # posed again by the same model (float32)
    probs = validate_predictions(pdir, toy, 10)
    assert probs == []  # parameters do not depend on the vertex count


def test_bad_params_and_missing_folder(toy, tmp_path, open_model):
    for i, sid in enumerate(toy.ids()):
        p = dict(toy[i].params)
        if i == 0:
            p["body_pose"] = p["body_pose"][:30]
        if i == 1:
            p["transl"] = p["transl"] * 1000 + 500.0
        _write(tmp_path, sid, **p)
    probs = validate_predictions(tmp_path, toy, open_model.num_vertices)
    assert len(probs) == 2
    assert "field 'body_pose' has 30 values" in probs[0] and "field 'transl'" in probs[1] and "metres" in probs[1]
    assert validate_predictions(tmp_path / "nope", toy, 1)[0].endswith("prediction folder not found")
