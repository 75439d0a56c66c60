"""Shard schema, atomic writer, manifest, verify and the corruption paths (fast tests).

Records come from ``tests/shards_fake_generator.py`` (seeded, declared shapes): a storage
layer's tests need correct shapes and dtypes, not real synthesis. Real-sample checks are in
``test_generation.py``.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from omnifit_data.body import load_body_model
from omnifit_data.seeds import sample_seed
from omnifit_data.shards.manifest import load_manifest
from omnifit_data.shards.reader import ShardDataset
from omnifit_data.shards.schema import (
    FIELDS,
    SCHEMA_VERSION,
    SchemaError,
    sample_to_record,
    validate_record,
)
from omnifit_data.shards.verify import verify_dir, verify_shard
from omnifit_data.shards.writer import FILTERS, ShardWriter
from shards_fake_generator import make_sample
from shards_helpers import SYNTH, TINY, copy_dir, flip_in_chunk


@pytest.fixture(scope="session")
def tiny():
    return load_body_model(TINY)


def records(tiny, n, start=0, **synth):
    cfg = {**SYNTH, **synth}
    return [sample_to_record(make_sample(sample_seed(0, i), cfg, tiny), i, sample_seed(0, i)) for i in range(start, start + n)]


# ----------------------------------------------------------------------------- schema

def test_schema_covers_the_sample_contract():
    import dataclasses

    from omnifit_data.synth.sample import Sample

    names = {f.name for f in FIELDS}
    for f in dataclasses.fields(Sample):
        if f.name in ("clothed_mesh", "params"):
            continue
        assert f.name in names, f.name
    assert {n.split("/", 1)[1] for n in names if n.startswith("params/")} == {
        "betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose",
        "reye_pose", "expression", "transl"}
    assert all(f.dtype != "float64" for f in FIELDS)  # float32 on disk


def test_validate_record_names_field_and_size(tiny):
    rec = records(tiny, 1)[0]
    dims = validate_record(rec)
    assert dims == {"N": 600, "Np": 300, "M": 20, "V": tiny.num_vertices, "H": 16, "W": 16,
                    "S": tiny.num_betas, "E": tiny.num_expression}
    bad = dict(rec, points_full=rec["points_full"].astype(np.float64))
    with pytest.raises(SchemaError, match="'points_full' has dtype float64"):
        validate_record(bad)
    bad = dict(rec, normals_full=rec["normals_full"][:-1])
    with pytest.raises(SchemaError, match="'normals_full' has N=599"):
        validate_record(bad)
    with pytest.raises(SchemaError, match="Np=300 differs from the shard's Np=299"):
        validate_record(rec, {**dims, "Np": 299})
    nan = rec["landmarks"].copy()
    nan[3, 1] = np.nan
    with pytest.raises(SchemaError, match="'landmarks' has NaN"):
        validate_record(dict(rec, landmarks=nan))
    with pytest.raises(SchemaError, match=r"missing field\(s\) \['meta'\]"):
        validate_record({k: v for k, v in rec.items() if k != "meta"})
    with pytest.raises(SchemaError, match="'camera' lacks key"):
        validate_record(dict(rec, camera={"center": [0, 0, 0]}))


# ----------------------------------------------------------------------------- writer

@pytest.mark.parametrize("filt", sorted(FILTERS))
def test_writer_roundtrip_bitwise_every_filter(tiny, tmp_path, filt):
    recs = records(tiny, 3)
    with ShardWriter(tmp_path / "s.h5", 3, filter=filt) as w:
        for r in recs:
            w.add(r)
    with h5py.File(tmp_path / "s.h5", "r") as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION and f.attrs["filter"] == filt
        for name in ("points_full", "mask", "image", "params/body_pose", "norm_scale"):
            ds = f[name]
            assert ds.chunks == (1, *ds.shape[1:]) and ds.fletcher32
            np.testing.assert_array_equal(ds[()], np.stack([r[name] for r in recs]))
        assert json.loads(f["meta"][1]) == json.loads(json.dumps(recs[1]["meta"]))
        assert f["index"][()].tolist() == [0, 1, 2]


def test_writer_same_records_same_bytes_and_atomic(tiny, tmp_path):
    recs = records(tiny, 2)
    infos = []
    for name in ("a.h5", "b.h5"):
        with ShardWriter(tmp_path / name, 2) as w:
            for r in recs:
                w.add(r)
        infos.append(w.info)
    assert infos[0].sha256 == infos[1].sha256 and infos[0].bytes == (tmp_path / "a.h5").stat().st_size
    # an error mid-shard leaves neither the shard nor a temporary file
    with pytest.raises(SchemaError, match="'index' is 1, expected 0"):
        with ShardWriter(tmp_path / "c.h5", 2) as w:
            w.add(recs[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5"]
    with pytest.raises(ValueError, match="closed after 1 of 2"):
        with ShardWriter(tmp_path / "d.h5", 2) as w:
            w.add(recs[0])
    assert not (tmp_path / "d.h5").exists() and not list(tmp_path.glob(".*.tmp"))


def test_seed_rule_golden_and_independent():
    assert sample_seed(0, 0) == sample_seed(0, 0)
    seeds = {sample_seed(r, i) for r in range(3) for i in range(200)}
    assert len(seeds) == 600 and all(0 <= s < 2**63 for s in seeds)
    assert sample_seed(0, 5) == int(np.random.SeedSequence([0, 5]).generate_state(1, np.uint64)[0]) >> 1


# ----------------------------------------------------------------------------- verify & corruption

def test_verify_clean_dir(fake_shards):
    man, probs = verify_dir(fake_shards)
    assert probs == []
    assert [s["count"] for s in man["shards"]] == [4, 4, 2] and man["complete"]
    assert man["schema_version"] == SCHEMA_VERSION and len(man["config_hash"]) == 64
    assert man["body_model"]["checksum"] == load_body_model(TINY).checksum
    assert man["generator"]["version"] == "fake-1" and "SeedSequence" in man["seed_rule"]
    assert (fake_shards / "config.yaml").is_file()


@pytest.mark.parametrize("field", ["landmarks", "params/betas", "meta"])
def test_flipped_bytes_named_by_verify_and_refused_by_reader(fake_shards, tmp_path, field):
    d = copy_dir(fake_shards, tmp_path / "d")
    flip_in_chunk(d / "shard-00001.h5", field, 2)
    _, probs = verify_dir(d)
    bad = {(p.file, p.field) for p in probs}
    assert ("shard-00001.h5", field) in bad, probs
    assert all(p.file == "shard-00001.h5" for p in probs)
    ds = ShardDataset(d, fields=("points", "landmarks", "params", "meta"), num_points=64, rotate=None)
    ds[0], ds[5]  # other samples still read
    with pytest.raises(ValueError, match=f"shard-00001.h5: field '{field}' sample 6: cannot be read"):
        ds[6]


def test_truncated_file(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    p = d / "shard-00002.h5"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    _, probs = verify_dir(d)
    assert any(q.file == "shard-00002.h5" and "truncated" in q.message for q in probs)
    ds = ShardDataset(d, num_points=64)
    with pytest.raises(ValueError, match=r"shard-00002.h5: truncated shard \(\d+ bytes, manifest records \d+\)"):
        ds[9]
    # without a manifest entry (raw open) h5py's own truncation error is rephrased
    with pytest.raises(ValueError, match="truncated HDF5 file"):
        from omnifit_data.shards.verify import open_shard

        open_shard(p)


def test_wrong_schema_version(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    with h5py.File(d / "shard-00000.h5", "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    man = json.loads((d / "manifest.json").read_text())
    man["shards"][0]["bytes"] = (d / "shard-00000.h5").stat().st_size
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(SchemaError, match=f"shard-00000.h5: schema_version {SCHEMA_VERSION + 1} is not supported"):
        ShardDataset(d, num_points=64)[0]
    assert any("schema_version" in p.message for p in verify_shard(d / "shard-00000.h5"))
    man["schema_version"] = 99
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(SchemaError, match="manifest.json: schema_version 99 is not supported"):
        load_manifest(d)


def test_missing_field(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    with h5py.File(d / "shard-00000.h5", "r+") as f:
        del f["joints"]
    man = json.loads((d / "manifest.json").read_text())
    man["shards"][0]["bytes"] = (d / "shard-00000.h5").stat().st_size
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(SchemaError, match="shard-00000.h5: field 'joints' is missing"):
        ShardDataset(d, fields=("points", "joints"), num_points=64)[1]
    ShardDataset(d, fields=("points",), num_points=64, rotate=None)[1]  # a reader that does not need it still works
    assert ("shard-00000.h5", "joints") in {(p.file, p.field) for p in verify_dir(d)[1]}


def test_nan_written_after_the_fact_is_refused(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    with h5py.File(d / "shard-00000.h5", "r+") as f:  # rewrites the chunk with a valid checksum
        a = f["joints"][3]
        a[4, 0] = np.inf
        f["joints"][3] = a
    man = json.loads((d / "manifest.json").read_text())
    man["shards"][0]["bytes"] = (d / "shard-00000.h5").stat().st_size
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="field 'joints' sample 3: NaN or inf"):
        ShardDataset(d, fields=("points", "joints"), num_points=64)[3]
    assert ("shard-00000.h5", "joints") in {(p.file, p.field) for p in verify_dir(d)[1]}
    with pytest.raises(ValueError, match="sha256"):
        ShardDataset(d, num_points=64, verify=True)[0]


def test_verify_reports_missing_samples_and_unlisted_files(fake_shards, tmp_path):
    d = copy_dir(fake_shards, tmp_path / "d")
    man = json.loads((d / "manifest.json").read_text())
    man["shards"] = man["shards"][:2]
    (d / "manifest.json").write_text(json.dumps(man))
    msgs = [str(p) for p in verify_dir(d)[1]]
    assert any("2 samples are missing (first: 8)" in m for m in msgs)
    assert any(m.startswith("shard-00002.h5: not listed") for m in msgs)


def test_cli_verify_and_stats_and_inspect(fake_shards, tmp_path, capsys):
    from omnifit.cli import main

    assert main(["data", "verify", str(fake_shards)]) == 0
    assert "OK, 10 samples in 3 shards" in capsys.readouterr().out
    assert main(["data", "stats", str(fake_shards), "--json", str(tmp_path / "st.json")]) == 0
    st = json.loads((tmp_path / "st.json").read_text())["stats"]
    assert sum(st["pose families"].values()) == 10 and sum(st["garments"].values()) == 20
    assert 1.5 <= st["stature [m]"]["min"] <= st["stature [m]"]["max"] <= 1.9
    assert 0.3 < st["visible share"]["mean"] < 0.7
    png = tmp_path / "x.png"
    assert main(["data", "inspect", str(fake_shards), "--index", "7", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    d = copy_dir(fake_shards, tmp_path / "d")
    flip_in_chunk(d / "shard-00000.h5", "points_full", 1)
    assert main(["data", "verify", str(d)]) == 1
    assert "shard-00000.h5 field 'points_full'" in capsys.readouterr().out


def test_stored_fields_are_the_written_arrays(fake_shards):
    """``ShardDataset.stored_fields``: a sample's arrays as written, from the shard that holds it."""
    import h5py

    from omnifit_data.shards.reader import ShardDataset

    ds = ShardDataset(fake_shards, fields=("points", "landmarks"), num_points=16, allow_incomplete=True)
    man = json.loads((fake_shards / "manifest.json").read_text())
    last = man["shards"][-1]
    got = ds.stored_fields(last["start"] + 1, ("points_full", "points_partial"))
    with h5py.File(fake_shards / last["file"], "r") as f:
        np.testing.assert_array_equal(got["points_full"], f["points_full"][1])
        np.testing.assert_array_equal(got["points_partial"], f["points_partial"][1])
    with pytest.raises(IndexError, match="outside 0..9"):
        ds.stored_fields(10, ("points_full",))
    ds.close()
