"""Extra views in the synthesis and the shards (schema 2), and version-1 shards still reading."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from omnifit_data.shards.reader import ShardDataset
from omnifit_data.shards.schema import (
    SCHEMA_VERSION,
    SUPPORTED_VERSIONS,
    SchemaError,
    validate_record,
)

VIEWS_CFG = {"name": "views4", "num_samples": 2, "samples_per_shard": 2, "seed": 5, "body_model": "open",  # as conftest's view_shards
             "generator": "omnifit_data.synth.sample:make_sample",
             "synth": {"preset": "cape_like", "num_points": 1024, "num_partial": 512, "image_size": 32,
                       "render_views": 4, "num_landmarks": 600}}


def test_schema_versions():
    assert SCHEMA_VERSION == 2 and SUPPORTED_VERSIONS == (1, 2)


def test_four_views_round_trip(view_shards):
    from omnifit_data.shards.verify import verify_dir
    from omnifit_data.synth.render import front_direction, project

    man = json.loads((view_shards / "manifest.json").read_text())
    assert man["schema_version"] == 2
    assert verify_dir(view_shards, checksum=True)[1] == []
    ds = ShardDataset(view_shards, fields=("points", "image", "mask", "camera", "views", "params", "vertices"),
                      num_points=256, partial_ratio=0.0, rotate=None)
    d = ds[1]
    assert d["views"].shape == (4, 32, 32, 3) and d["views"].dtype == torch.uint8
    assert d["view_masks"].shape == (4, 32, 32) and d["view_masks"].dtype == torch.bool
    assert len(d["view_cameras"]) == 4
    assert torch.equal(d["views"][0], d["image"]) and torch.equal(d["view_masks"][0], d["mask"])  # view 0 = front
    dirs = np.array([c["direction"] for c in d["view_cameras"]])
    front = front_direction(d["params"]["global_orient"].numpy())
    np.testing.assert_allclose(dirs[0], front, atol=1e-6)
    np.testing.assert_allclose(dirs @ dirs[0], [1.0, 0.0, -1.0, 0.0], atol=1e-6)  # yaw-spaced by 90 degrees
    np.testing.assert_allclose(dirs[:, 1], 0.0, atol=1e-9)
    for k in range(4):  # every view sees the body: its vertices project inside the image, onto the mask
        uv = np.floor(project(d["vertices"].numpy(), d["view_cameras"][k])).astype(int)
        assert (uv >= 0).all() and (uv < 32).all()
        assert d["view_masks"][k].numpy()[uv[:, 1], uv[:, 0]].mean() > 0.6  # 32 pixels: fingers fall between pixel centres
        assert d["view_masks"][k].sum() > 30
    assert not torch.equal(d["views"][1], d["views"][3])  # left and right side differ


def test_synth_config_hides_default_views():
    from omnifit_data.synth.sample import SynthConfig

    assert "render_views" not in SynthConfig().to_dict()  # configs and pinned split specs keep their hashes
    assert SynthConfig(render_views=4).to_dict()["render_views"] == 4
    with pytest.raises(ValueError, match="render_views"):
        SynthConfig(render_views=-1)


def test_version_1_shard_still_reads(tmp_path, monkeypatch):
    from omnifit_data import generation
    from omnifit_data.generation import generate, resolve_config
    from omnifit_data.shards import writer

    monkeypatch.setattr(writer, "SCHEMA_VERSION", 1)  # what the previous OmniFit wrote: no optional fields
    monkeypatch.setattr(generation, "SCHEMA_VERSION", 1)
    cfg = {**VIEWS_CFG, "name": "v1", "num_samples": 2, "samples_per_shard": 2,
           "synth": {**VIEWS_CFG["synth"], "render_views": 0, "render": False}}
    generate(resolve_config(cfg), tmp_path / "v1", workers=0, progress=False)
    monkeypatch.undo()
    with h5py.File(tmp_path / "v1" / "shard-00000.h5") as f:
        assert int(f.attrs["schema_version"]) == 1 and "views" not in f
    ds = ShardDataset(tmp_path / "v1", fields=("points", "landmarks", "image", "camera"), num_points=128)
    assert ds[0]["points"].shape == (128, 3) and ds[1]["image"].shape == (32, 32, 3)
    with pytest.raises(SchemaError, match=r"field 'view\w*' is missing \(an optional field.*render_views"):
        ShardDataset(tmp_path / "v1", fields=("points", "views"), num_points=128)[0]


def test_views_come_together():
    from omnifit_data.shards.schema import sample_to_record
    from omnifit_data.synth.sample import Sample

    z = np.zeros
    s = Sample(points_full=z((8, 3), np.float32), normals_full=np.tile(np.float32([0, 0, 1]), (8, 1)),
               colors_full=z((8, 3), np.uint8), points_partial=z((4, 3), np.float32), view_dir=np.float32([0, 0, 1]),
               image=z((4, 4, 3), np.uint8), mask=z((4, 4), bool),
               camera={"center": [0, 0, 0], "half_extent": 1.0, "direction": [0, 0, 1], "up": [0, 1, 0], "resolution": [4, 4]},
               landmarks=z((2, 3), np.float32), joints=z((55, 3), np.float32), vertices=z((5, 3), np.float32),
               params={k: z(n, np.float32) for k, n in [("betas", 3), ("global_orient", 3), ("body_pose", 63),
                                                        ("left_hand_pose", 45), ("right_hand_pose", 45), ("jaw_pose", 3),
                                                        ("leye_pose", 3), ("reye_pose", 3), ("expression", 2), ("transl", 3)]},
               norm_center=z(3, np.float32), norm_scale=np.float32(1.0), meta={})
    rec = sample_to_record(s, 0, 0)
    assert "views" not in rec
    validate_record(rec)
    rec["views"] = z((2, 4, 4, 3), np.uint8)
    with pytest.raises(SchemaError, match=r"\['view_masks', 'view_cameras'\] missing beside \['views'\]"):
        validate_record(rec)
    rec["view_masks"] = z((2, 4, 4), bool)
    rec["view_cameras"] = {"views": [s.camera]}
    with pytest.raises(SchemaError, match="must hold 2 cameras"):
        validate_record(rec)
    rec["view_cameras"] = {"views": [s.camera, {"center": [0, 0, 0]}]}
    with pytest.raises(SchemaError, match="'view_cameras' lacks key"):
        validate_record(rec)
    rec["view_cameras"] = {"views": [s.camera, s.camera]}
    assert validate_record(rec)["R"] == 2
