"""`omnifit body ...` commands, run in-process through the real entry point."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from omnifit.cli import main


def test_info_json(capsys):
    assert main(["body", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] == 13718 and info["joints"] == 55
    assert set(info["region_vertices"]) == {"body", "head", "hands"}
    assert 1.6 <= info["stature_zero_shape_m"] <= 1.8 and len(info["checksum"]) == 64


def test_info_table_and_missing_model(capsys, tmp_path):
    assert main(["body", "info"]) == 0
    assert "hand_vertices" in capsys.readouterr().out
    assert main(["body", "info", str(tmp_path / "nope.npz")]) == 2
    assert "not found" in capsys.readouterr().err


def test_landmarks_and_export(tmp_path, open_model):
    out = tmp_path / "lmk.json"
    assert main(["body", "landmarks", "--count", "60", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["count"] == 60 and d["model_checksum"] == open_model.checksum
    assert main(["body", "landmarks", "--count", "10", "--allocation", "{bad", "--out", str(out)]) == 2

    p = open_model.zero_params(2)
    p.body_pose[:, 15, 2] = 1.0  # left shoulder down
    p.transl[1, 0] = 1.0
    p.save_npz(tmp_path / "p.npz")
    assert main(["body", "export", "--params", str(tmp_path / "p.npz"), "--out", str(tmp_path / "b.obj")]) == 0
    m0 = trimesh.load(tmp_path / "b_000.obj", process=False)
    m1 = trimesh.load(tmp_path / "b_001.obj", process=False)
    assert m0.vertices.shape == (13718, 3)
    np.testing.assert_allclose(m1.vertices - m0.vertices, np.tile([1.0, 0, 0], (13718, 1)), atol=1e-5)
    ref = open_model(p).vertices[0].numpy()
    np.testing.assert_allclose(m0.vertices, ref, atol=1e-5)
