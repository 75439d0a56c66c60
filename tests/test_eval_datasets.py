"""Pinned synthetic evaluation splits: bit-for-bit regeneration, refusal of damaged or changed data, variants."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from omnifit_data.body.fileio import sha256_file
from omnifit_eval.datasets import SPLITS, EvalSample, load_split, prepare_split, store, synthetic
from omnifit_eval.datasets.registry import pinned

MINI = "synth-cape-v1-mini"


@pytest.fixture()
def mini_copy(synth_cape_mini, tmp_path):
    """A private copy of the prepared mini family (tests that damage it)."""
    shutil.copytree(synth_cape_mini / MINI, tmp_path / MINI)
    return tmp_path


def test_fresh_process_regeneration_matches_the_pin(synth_cape_mini):
    pin = pinned(MINI)
    assert pin is not None and len(pin) == 64
    assert sha256_file(synth_cape_mini / MINI / store.MANIFEST) == pin
    split = load_split(MINI, root=synth_cape_mini)
    assert split.sha256 == pin and len(split) == 16 and split.source == "synthetic"
    assert split.ids() == [f"{i:06d}" for i in range(16)]


def test_prepare_keeps_a_verified_folder(synth_cape_mini):
    before = {p.name: p.stat().st_mtime_ns for p in (synth_cape_mini / MINI / "samples").iterdir()}
    prepare_split(MINI, root=synth_cape_mini, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (synth_cape_mini / MINI / "samples").iterdir()}
    assert before == after


def test_flipped_byte_in_a_sample_is_refused(mini_copy):
    p = mini_copy / MINI / store.sample_file(5)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=rf"split {MINI}-partial: .*000005\.safetensors does not match its sha256"):
        load_split(MINI + "-partial", root=mini_copy)
    # the manifest-only check still sees the right size; the full check is the default
    assert len(load_split(MINI, root=mini_copy, verify="manifest")) == 16
    before = {q.name: q.stat().st_mtime_ns for q in p.parent.iterdir()}
    prepare_split(MINI, root=mini_copy, progress=False)  # repairs: regenerates only the damaged file
    after = {q.name: q.stat().st_mtime_ns for q in p.parent.iterdir()}
    assert [k for k in after if after[k] != before[k]] == [p.name]
    assert len(load_split(MINI + "-partial", root=mini_copy)) == 16


def test_flipped_byte_in_the_manifest_is_refused(mini_copy):
    p = mini_copy / MINI / store.MANIFEST
    text = p.read_text().replace('"num_samples": 16', '"num_samples": 17')
    p.write_text(text)
    with pytest.raises(ValueError, match=rf"split {MINI}: .*split.json has sha256 .* the pinned one is"):
        load_split(MINI, root=mini_copy)


def test_missing_split_names_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match=rf"split {MINI}-depth is not prepared.*omnifit eval prepare {MINI}-depth"):
        load_split(MINI + "-depth", root=tmp_path)
    with pytest.raises(ValueError, match="unknown split 'synth-cape-v9'"):
        load_split("synth-cape-v9", root=tmp_path)


def test_changed_generator_is_refused(mini_copy, monkeypatch):
    """A generator whose output changed cannot reproduce the pin. The change is simulated (the stored
    sample with its points moved by 1 micrometre) so that the test does not pay for a synthesis."""
    folder = mini_copy / MINI
    (folder / store.MANIFEST).unlink()
    original = folder / store.sample_file(3)
    shutil.move(original, mini_copy / "kept.safetensors")

    def changed(family, index, body_model):
        arrays, meta = store.read_sample(mini_copy / "kept.safetensors")
        arrays["points_full"] = arrays["points_full"] + np.float32(1e-6)
        return arrays, meta

    monkeypatch.setattr(synthetic, "sample_arrays", changed)
    monkeypatch.setattr(synthetic, "_body", lambda: None)
    monkeypatch.setattr(synthetic, "_manifest", lambda fam, entries: {"family": fam.name, "samples": entries})
    with pytest.raises(ValueError, match=rf"split {MINI}: the regenerated data .* does not match the pinned sha256.*bump the split version \(synth-cape-v2-mini\)"):
        prepare_split(MINI, root=mini_copy, progress=False)


def test_interrupted_prepare_resumes(mini_copy):
    folder = mini_copy / MINI
    (folder / store.MANIFEST).unlink()
    for i in (2, 9):
        (folder / store.sample_file(i)).unlink()
    (folder / "samples" / ".000002.safetensors.x.tmp").write_bytes(b"half")
    kept = {p.name: p.stat().st_mtime_ns for p in (folder / "samples").glob("*.safetensors")}
    prepare_split(MINI, root=mini_copy, progress=False)
    assert sha256_file(folder / store.MANIFEST) == pinned(MINI)
    assert not list((folder / "samples").glob(".*.tmp"))
    now = {p.name: p.stat().st_mtime_ns for p in (folder / "samples").glob("*.safetensors")}
    assert {k: now[k] for k in kept} == kept and len(now) == 16


def test_variants_share_bodies_and_differ_in_input(synth_cape_mini):
    base = load_split(MINI, root=synth_cape_mini)[4]
    get = {v: load_split(f"{MINI}-{v}", root=synth_cape_mini)[4] for v in ("pts5k", "pts10k", "pts20k", "partial", "depth", "scaled")}
    assert isinstance(base, EvalSample) and base.joints_kind == "smplx55"
    assert base.points.shape == (5000, 3) and base.points.dtype == np.float32
    assert np.array_equal(get["pts5k"].points, base.points)
    assert get["pts10k"].points.shape == (10000, 3) and get["pts20k"].points.shape == (20000, 3)
    assert np.array_equal(get["pts20k"].points[:10000], get["pts10k"].points)
    assert get["partial"].points.shape == (5000, 3) and get["depth"].points.shape == (5000, 3)
    assert not np.allclose(get["partial"].points, get["depth"].points)
    for s in get.values():
        assert np.array_equal(s.vertices, base.vertices) and np.array_equal(s.joints, base.joints) and s.id == base.id
    sc = get["scaled"]
    assert np.abs(sc.points).max() <= 0.9 + 1e-5 and sc.scale > 0.5
    assert np.allclose(sc.points * sc.scale + sc.center, base.points, atol=2e-6)
    assert base.scale == 1.0 and np.array_equal(base.center, np.zeros(3))


def test_sample_content_is_the_projects_synthesis(synth_cape_mini, open_model):
    """Sample 7 holds make_sample's arrays for its eval seed (view mode) and the depth-mode partial
    cloud of the same seed; its landmarks are the vertices at the split's landmark ids."""
    from omnifit_data.synth.sample import make_sample

    split = load_split(MINI, root=synth_cape_mini)
    s = split[7]
    fam = synthetic.FAMILIES[MINI]
    seed = synthetic.eval_seed("cape_like", 7)
    assert s.meta["seed"] == seed
    ref = make_sample(seed, fam.synth_config(), open_model)
    assert np.array_equal(load_split(MINI + "-pts20k", root=synth_cape_mini)[7].points, ref.points_full)
    assert np.array_equal(s.vertices, ref.vertices) and np.array_equal(s.joints, ref.joints)
    assert all(np.array_equal(s.params[k], v) for k, v in ref.params.items())
    assert np.array_equal(s.surface[0], ref.clothed_mesh[0]) and np.array_equal(s.surface[1], ref.clothed_mesh[1])
    assert np.array_equal(s.landmarks, s.vertices[split.landmark_ids])
    depth = make_sample(seed, fam.synth_config().replace(partial_mode="depth"), open_model)
    assert np.array_equal(load_split(MINI + "-depth", root=synth_cape_mini)[7].points, depth.points_partial)
    assert np.array_equal(load_split(MINI + "-partial", root=synth_cape_mini)[7].points, ref.points_partial)


def test_mini_files_are_the_first_files_of_the_full_family(synth_cape_mini, open_model, tmp_path):
    arrays, meta = synthetic.sample_arrays(synthetic.FAMILIES["synth-cape-v1"], 0, open_model)
    info = store.write_sample(tmp_path / "x.safetensors", arrays, meta)
    assert info["sha256"] == sha256_file(synth_cape_mini / MINI / store.sample_file(0))


def test_eval_seeds_are_disjoint_from_training_seeds():
    from omnifit_data.shards.manifest import sample_seed

    ev = [synthetic.eval_seed(p, i) for p in ("cape_like", "4ddress_like") for i in range(200)]
    assert len(set(ev)) == 400 and min(ev) >= 2**63 and max(ev) < 2**64
    # the training rule's right shift bounds every training seed below 2**63 (any root, any index)
    tr = [sample_seed(root, i) for root in (0, 1, 2, 3, 2**32, 2**62) for i in (0, 1, 7, 10**6)]
    assert max(tr) < 2**63
    with pytest.raises(ValueError, match="unknown preset"):
        synthetic.eval_seed("smpl", 0)


def test_split_names():
    names = set(SPLITS)
    for fam in ("synth-cape-v1", "synth-4ddress-v1"):
        for suffix in ("", "-partial", "-depth", "-scaled", "-pts5k", "-pts10k", "-pts20k"):
            assert fam + suffix in names and fam + "-mini" + suffix in names
    assert SPLITS["synth-4ddress-v1"].num_samples == 200 and SPLITS["synth-4ddress-v1-mini-depth"].num_samples == 16
    assert {"4ddress-test-ratio10", "cape-test"} <= names
