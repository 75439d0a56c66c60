"""`omnifit fit scan` as a user runs it: a Z-up scan without `--up` is fitted upright (the up axis is found), and a
plain cylinder fitted with `--up 0,0,1` is flagged as not a human (exit 3, a warning naming the measure)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from omnifit.cli import main
from omnifit_model.testing.objects import arms_down_body, cylinder_cloud

#: Y-up -> Z-up (x, y, z) -> (x, -z, y): a rotation, the body's up (+Y) goes to +Z
Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _write_ply(path, vertices, faces=None) -> None:
    import trimesh

    if faces is None:
        trimesh.PointCloud(vertices).export(path)
    else:
        trimesh.Trimesh(vertices, faces, process=False).export(path)


def _fitted(out) -> np.ndarray:
    import trimesh

    return np.asarray(trimesh.load(out / "body.obj", process=False).vertices)


def test_a_z_up_scan_without_up_is_fitted_upright(open_model, tmp_path, capsys):
    v = arms_down_body(open_model)
    faces = np.asarray(open_model.faces)
    _write_ply(tmp_path / "yup.ply", v, faces)
    _write_ply(tmp_path / "zup.ply", v @ Y_TO_Z.T, faces)
    assert main(["fit", "scan", str(tmp_path / "yup.ply"), "--out", str(tmp_path / "fy"), "--up", "0,1,0"]) == 0
    assert main(["fit", "scan", str(tmp_path / "zup.ply"), "--out", str(tmp_path / "fz")]) == 0
    s = json.loads((tmp_path / "fz" / "summary.json").read_text())
    assert s["up_axis"]["mode"] == "auto" and np.allclose(s["up_axis"]["used"], [0, 0, 1], atol=1e-6), s["up_axis"]
    assert not s["implausible"] and not any(w.startswith("not a human") for w in s["warnings"]), s["warnings"]
    v2v_y = np.linalg.norm(_fitted(tmp_path / "fy") - v, axis=1).mean()
    v2v_z = np.linalg.norm(_fitted(tmp_path / "fz") - v @ Y_TO_Z.T, axis=1).mean()  # in the scan's own (Z-up) frame
    assert v2v_y < 0.03, v2v_y
    assert abs(v2v_z - v2v_y) < 0.002, (v2v_z, v2v_y)  # metres: within 0.2 cm of the upright fit


def test_a_cylinder_with_its_up_given_is_flagged_not_a_human(tmp_path, capsys):
    cyl = cylinder_cloud(np.random.default_rng(5)) @ Y_TO_Z.T  # 1.75 m tall, Z-up
    np.save(tmp_path / "cylinder.npy", cyl.astype(np.float32))
    code = main(["fit", "scan", str(tmp_path / "cylinder.npy"), "--out", str(tmp_path / "fc"), "--up", "0,0,1"])
    err = capsys.readouterr().err
    assert code == 3, err
    assert "not a human? convex_share" in err, err
    s = json.loads((tmp_path / "fc" / "summary.json").read_text())
    assert s["implausible"] and s["not_human"] and any(w.startswith("not a human? convex_share") for w in s["warnings"])
    assert s["human"]["convex_share"] > 0.9


@pytest.mark.parametrize("up", [None, "0,0,1"])
def test_a_person_scan_is_not_flagged(open_model, tmp_path, capsys, up):
    """The same command on a Z-up body: exit 0 and no not-a-human warning, the up given or found."""
    v = arms_down_body(open_model) @ Y_TO_Z.T
    _write_ply(tmp_path / "body.ply", v, np.asarray(open_model.faces))
    args = ["fit", "scan", str(tmp_path / "body.ply"), "--out", str(tmp_path / "fb")] + (["--up", up] if up else [])
    assert main(args) == 0, capsys.readouterr().err
    s = json.loads((tmp_path / "fb" / "summary.json").read_text())
    assert s["not_human"] is False and s["human"]["convex_share"] < 0.9
