"""Pinned synthetic evaluation splits: regeneration that matches the pin (bit for bit on one machine, within
the fingerprint tolerances across CPUs), refusal of damaged or changed data, variants."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from omnifit_data.body.fileio import sha256_file
from omnifit_eval.datasets import (
    SPLITS,
    EvalSample,
    fingerprint,
    load_split,
    prepare_split,
    store,
    synthetic,
)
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
    assert sha256_file(synthetic.PINS_DIR / f"{MINI}.json") == pin
    man = store.read_manifest(synth_cape_mini / MINI, MINI)
    fam = synthetic.FAMILIES[MINI]
    assert synthetic.pin_problems(fam, man, synthetic.load_pin(fam, pin, MINI), synth_cape_mini / MINI) == []
    split = load_split(MINI, root=synth_cape_mini)
    assert split.sha256 == pin and len(split) == 16 and split.source == "synthetic"
    assert split.ids() == [f"{i:06d}" for i in range(16)]


def test_pin_files_agree_with_pinned_json_and_with_each_other():
    """Every pinned family has its pin file (pinned.json holds its sha256); a -mini pin is the first 16
    samples of its full family's pin (the same files)."""
    import json

    for name in synthetic.FAMILIES:
        pin = synthetic.load_pin(synthetic.FAMILIES[name], pinned(name), name)
        assert pin["family"] == name and len(pin["samples"]) == synthetic.FAMILIES[name].num_samples
        assert [x["id"] for x in pin["samples"]] == [f"{i:06d}" for i in range(len(pin["samples"]))]
    for full in ("synth-cape-v1", "synth-4ddress-v1"):
        a = json.loads((synthetic.PINS_DIR / f"{full}.json").read_text())["samples"]
        b = json.loads((synthetic.PINS_DIR / f"{full}-mini.json").read_text())["samples"]
        assert a[:16] == b
    with pytest.raises(ValueError, match=rf"split {MINI}: .*{MINI}\.json has sha256 .*pinned\.json says 0+"):
        synthetic.load_pin(synthetic.FAMILIES[MINI], "0" * 64, MINI)


def test_fingerprint_tolerances():
    rng = np.random.default_rng(0)
    arrays = {"points_full": rng.normal(size=(2000, 3)).astype(np.float32), "vertices": rng.normal(size=(50, 3)),
              "surface_faces": np.arange(30, dtype=np.int32).reshape(10, 3), "metadata_json": np.zeros(4, np.uint8)}
    ref = fingerprint.fingerprint(arrays)
    assert set(ref) == {"points_full", "vertices", "surface_faces"} and "nearest" in ref["points_full"]
    assert fingerprint.deviations(ref, ref, "s") == []
    # within tolerance: floating-point noise on the body, a cloud re-drawn from the same surface
    near = dict(arrays, vertices=arrays["vertices"] + 1e-7, points_full=arrays["points_full"] + np.float32(3e-3))
    assert fingerprint.deviations(ref, fingerprint.fingerprint(near), "s") == []
    # outside: a body moved by 0.1 mm, a cloud by 3 cm, a denser or noisier cloud, one face fewer
    for change, what in ((dict(vertices=arrays["vertices"] + 1e-4), "'vertices' mean"),
                         (dict(points_full=arrays["points_full"] + np.float32(0.03)), "'points_full' mean"),
                         (dict(points_full=arrays["points_full"] * np.float32(1.01)), "'points_full' nearest"),
                         (dict(surface_faces=arrays["surface_faces"][:-1]), "'surface_faces' has shape")):
        lines = fingerprint.deviations(ref, fingerprint.fingerprint(dict(arrays, **change)), "sample 000004")
        assert lines and all(x.startswith("sample 000004: ") for x in lines) and what in lines[0], (what, lines)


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
    with pytest.raises(ValueError, match=rf"split {MINI}: this is not the pinned {MINI}: .*split.json describes another generator or config"):
        load_split(MINI, root=mini_copy)


def test_missing_split_names_the_command(tmp_path):
    with pytest.raises(FileNotFoundError, match=rf"split {MINI}-depth is not prepared.*omnifit eval prepare {MINI}-depth"):
        load_split(MINI + "-depth", root=tmp_path)
    with pytest.raises(ValueError, match="unknown split 'synth-cape-v9'"):
        load_split("synth-cape-v9", root=tmp_path)


def _regenerate_sample_3(mini_copy, monkeypatch, change):
    """Prepare the mini family again with sample 3 ``change``d (a simulated generator, so that the test does
    not pay for a synthesis); returns the sample-3 line of the new split.json."""
    folder = mini_copy / MINI
    (folder / store.MANIFEST).unlink()
    shutil.move(folder / store.sample_file(3), mini_copy / "kept.safetensors")
    spec = synthetic._manifest(synthetic.FAMILIES[MINI], [])  # the real header (the body model is not patched yet)

    def changed(family, index, body_model):
        arrays, meta = store.read_sample(mini_copy / "kept.safetensors")
        arrays.pop("metadata_json", None)
        return change(arrays), meta

    monkeypatch.setattr(synthetic, "sample_arrays", changed)
    monkeypatch.setattr(synthetic, "_body", lambda: None)
    monkeypatch.setattr(synthetic, "_manifest", lambda fam, entries: {**spec, "samples": entries})
    prepare_split(MINI, root=mini_copy, progress=False)
    return store.read_manifest(folder, MINI)["samples"][3]


def test_changed_generator_is_refused(mini_copy, monkeypatch):
    """A generator whose output changed cannot reproduce the pin: here sample 3's body is moved by 0.1 mm."""
    def moved(arrays):
        return dict(arrays, vertices=arrays["vertices"] + np.float32(1e-4))

    with pytest.raises(ValueError, match=rf"split {MINI}: the regenerated data does not match the pin .*sample 000003: 'vertices' mean.*bump the split version \(synth-cape-v2-mini\)"):
        _regenerate_sample_3(mini_copy, monkeypatch, moved)


def test_another_cpus_bytes_are_the_pinned_family(mini_copy, monkeypatch):
    """Another CPU's last bits (and a partial cloud re-drawn from the same visible surface) change the file's
    bytes, not the family: prepare accepts it, and the split keeps its pinned identity."""
    before = store.read_manifest(mini_copy / MINI, MINI)["samples"][3]

    def other_cpu(arrays):
        rng = np.random.default_rng(1)  # 10 % of the partial points swapped for others 2 mm off the surface
        part = arrays["points_partial"].copy()
        swap = rng.choice(len(part), len(part) // 10, replace=False)
        part[swap] = part[rng.choice(len(part), len(swap))] + np.float32(2e-3)
        return dict(arrays, vertices=arrays["vertices"] + np.float32(1e-7), points_partial=part)

    line = _regenerate_sample_3(mini_copy, monkeypatch, other_cpu)
    assert line["sha256"] != before["sha256"]
    assert load_split(MINI + "-partial", root=mini_copy).sha256 == pinned(MINI)


def test_interrupted_prepare_resumes(mini_copy):
    folder = mini_copy / MINI
    before = sha256_file(folder / store.MANIFEST)
    (folder / store.MANIFEST).unlink()
    for i in (2, 9):
        (folder / store.sample_file(i)).unlink()
    (folder / "samples" / ".000002.safetensors.x.tmp").write_bytes(b"half")
    kept = {p.name: p.stat().st_mtime_ns for p in (folder / "samples").glob("*.safetensors")}
    prepare_split(MINI, root=mini_copy, progress=False)
    assert sha256_file(folder / store.MANIFEST) == before  # the same bytes again, on one machine
    assert load_split(MINI, root=mini_copy).sha256 == pinned(MINI)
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
    from omnifit_data.seeds import sample_seed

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


def test_an_older_manifest_is_upgraded_without_regenerating(mini_copy):
    """A schema-1 split.json (no fingerprints) is refused by load_split with the command that fixes it; prepare
    keeps every sample file and writes the schema-2 manifest."""
    import json

    folder = mini_copy / MINI
    man = json.loads((folder / store.MANIFEST).read_text())
    man["schema"] = 1
    for s in man["samples"]:
        del s["fingerprint"]
    (folder / store.MANIFEST).write_bytes(store.canonical_json(man))
    with pytest.raises(ValueError, match=rf"field 'schema' is 1, this OmniFit reads 2 \(run `omnifit eval prepare {MINI}`"):
        load_split(MINI, root=mini_copy)
    before = {p.name: p.stat().st_mtime_ns for p in (folder / "samples").iterdir()}
    prepare_split(MINI, root=mini_copy, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (folder / "samples").iterdir()} == before
    assert load_split(MINI, root=mini_copy).sha256 == pinned(MINI)
