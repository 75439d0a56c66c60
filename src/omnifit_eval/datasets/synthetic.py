"""The pinned synthetic evaluation splits: ``synth-cape-v1`` and ``synth-4ddress-v1`` and their variants.

**Families and variants.** A *family* is a set of generated samples stored once
(``synth-cape-v1``: 200 samples, ``synth-cape-v1-mini``: the first 16 of them, byte-identical
files). A *variant* is one input cloud of the same bodies, so every variant of a family scores
the same ground truth:

=========  ==========================================================================
variant    input cloud (``EvalSample.points``)
=========  ==========================================================================
(none)     full clothed-surface cloud, the first 5,000 of its 20,000 points (ETCH's input size)
-pts5k     the same 5,000 points (named, for the point-count sweep)
-pts10k    the first 10,000 points
-pts20k    all 20,000 points
-partial   5,000 points visible from one viewer (``partial_mode: view``)
-depth     5,000 points of a noisy perspective depth sensor (``partial_mode: depth``)
-scaled    the 5,000 full points renormalised to [-0.9, 0.9] (``scale``/``center`` restore metres)
=========  ==========================================================================

The full cloud's points are i.i.d. area-uniform in random order
(:func:`omnifit_data.synth.surface.sample_surface`), so each prefix is itself an area-uniform
sample; the partial and depth clouds are the samples' own (:func:`~omnifit_data.synth.sample.sample_clothed`
with ``partial_mode`` view / depth on the same clothed mesh, i.e. exactly the ``points_partial`` that
:func:`~omnifit_data.synth.sample.make_sample` gives for either mode).

**Seeds: a namespace disjoint from every training config.** Training data comes from
:func:`omnifit_data.generation.generate`, whose sample seeds are
``sample_seed(root, i) = SeedSequence([root, i]).generate_state(1, uint64)[0] >> 1``: the right
shift makes every training seed, for *any* root seed and index, an integer in ``[0, 2**63)``.
Evaluation sample *i* of a preset gets ``eval_seed = 2**63 + preset_slot * 2**32 + i``
(``preset_slot``: cape_like 0, 4ddress_like 1), which is ``>= 2**63``. So no evaluation seed equals
any training seed, whatever ``configs/data/*.yaml`` says, and every random stream of a sample
(``SeedSequence([seed, stage])`` in :mod:`omnifit_data.synth.sample`) starts from an entropy no
training sample uses. The mix component draw of the training configs (``SeedSequence([root, i, 1])``)
selects a config, not a seed, so it does not enter. The version number does not enter the seed:
``-v2`` after a generator change re-draws the same seeds with the new code.

**Pinning.** A family's pin is ``pins/<family>.json``: the sha256 of its spec (everything
``split.json`` says about how the family is made) and every sample's numeric fingerprint
(:mod:`~omnifit_eval.datasets.fingerprint`); ``pinned.json`` holds that file's sha256, the family's
identity (``Split.sha256``). ``prepare`` regenerates a family (on one machine the same bytes every
time, whatever the number of workers) and refuses, with a message naming the split and the first
samples and arrays that differ, when its spec differs from the pin or a fingerprint lies outside the
tolerances. The sample files' bytes are not pinned: they differ between CPUs in the last bits (and a
partial cloud can be another random subset of the same visible surface), see the fingerprint module.
``split.json`` lists every file's sha256, so loading still refuses a damaged file. A generator change
must bump the version (a new family name) and pin it (``python -m omnifit_eval.datasets.pin``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.body.fileio import sha256_file
from omnifit_eval.datasets import store
from omnifit_eval.datasets.fingerprint import deviations, fingerprint
from omnifit_eval.datasets.types import EvalSample, Split

__all__ = ["EVAL_SEED_BASE", "PRESET_SLOT", "SynthFamily", "Variant", "FAMILIES", "VARIANTS", "eval_seed",
           "sample_arrays", "prepare_family", "open_family", "family_split", "spec_sha256", "load_pin", "pin_problems"]

EVAL_SEED_BASE = 1 << 63
PRESET_SLOT = {"cape_like": 0, "4ddress_like": 1}
SEED_RULE = ("eval_seed_i = 2**63 + preset_slot * 2**32 + i (cape_like 0, 4ddress_like 1); training seeds "
             "(SeedSequence([root, i]).generate_state(1, uint64)[0] >> 1) are all < 2**63")
FULL_POINTS = 20_000
PARTIAL_POINTS = 5_000
PARAM_PREFIX = "param."
#: one pin file per family: its spec's sha256 and every sample's fingerprint
PINS_DIR = Path(__file__).with_name("pins")


def eval_seed(preset: str, index: int) -> int:
    """The seed of evaluation sample ``index`` of ``preset`` (see the module doc); always >= 2**63."""
    if preset not in PRESET_SLOT:
        raise ValueError(f"unknown preset {preset!r}; valid: {sorted(PRESET_SLOT)}")
    if not 0 <= index < (1 << 32):
        raise ValueError(f"evaluation sample index must be in [0, 2**32), got {index}")
    return EVAL_SEED_BASE + (PRESET_SLOT[preset] << 32) + int(index)


@dataclasses.dataclass(frozen=True)
class SynthFamily:
    """A stored set of synthetic evaluation samples.

    Attributes:
        name: ``synth-{cape|4ddress}-v{version}[-mini]``.
        preset: the synthesis preset (``cape_like`` / ``4ddress_like``).
        version: bumped whenever the generator's output changes.
        num_samples: 200 (full) or 16 (``-mini``: the first 16 of the full family).
    """

    name: str
    preset: str
    version: int
    num_samples: int

    def synth_config(self):
        """The :class:`~omnifit_data.synth.sample.SynthConfig` of the samples (view partial mode)."""
        from omnifit_data.synth.sample import SynthConfig

        return SynthConfig(preset=self.preset, num_points=FULL_POINTS, num_partial=PARTIAL_POINTS, render=False,
                           partial_mode="view", num_landmarks=600, return_mesh=True)

    def sample_spec(self) -> dict[str, Any]:
        """How each sample is made: shared by a family and its ``-mini`` (whose files are the same bytes)."""
        from omnifit_data.synth.sample import GENERATOR_VERSION

        cfg = self.synth_config()
        return {"preset": self.preset, "version": self.version,
                "generator": "omnifit_data.synth.sample:make_sample", "generator_version": GENERATOR_VERSION,
                "synth": cfg.to_dict(), "depth_synth": cfg.replace(partial_mode="depth").to_dict(),
                "seed_rule": SEED_RULE}

    def spec_hash(self) -> str:
        import hashlib

        return hashlib.sha256(store.canonical_json(self.sample_spec())).hexdigest()

    def spec(self) -> dict[str, Any]:
        """What the manifest records about how the family was made (no times, no hosts)."""
        return {"family": self.name, "num_samples": self.num_samples, **self.sample_spec()}


@dataclasses.dataclass(frozen=True)
class Variant:
    """One input cloud of a family's samples (see the module table)."""

    suffix: str
    cloud: str  # "full" | "partial" | "depth"
    num_points: int
    scaled: bool
    description: str


VARIANTS: dict[str, Variant] = {v.suffix: v for v in (
    Variant("", "full", 5_000, False, "full cloud, 5,000 points"),
    Variant("pts5k", "full", 5_000, False, "full cloud, 5,000 points"),
    Variant("pts10k", "full", 10_000, False, "full cloud, 10,000 points"),
    Variant("pts20k", "full", 20_000, False, "full cloud, 20,000 points"),
    Variant("partial", "partial", PARTIAL_POINTS, False, "single-view partial cloud, 5,000 points"),
    Variant("depth", "depth", PARTIAL_POINTS, False, "noisy perspective depth-sensor cloud, 5,000 points"),
    Variant("scaled", "full", 5_000, True, "full cloud, 5,000 points, renormalised to [-0.9, 0.9]"),
)}


def _families() -> dict[str, SynthFamily]:
    out = {}
    for short, preset in (("cape", "cape_like"), ("4ddress", "4ddress_like")):
        for suffix, n in (("", 200), ("-mini", 16)):
            f = SynthFamily(f"synth-{short}-v1{suffix}", preset, 1, n)
            out[f.name] = f
    return out


FAMILIES: dict[str, SynthFamily] = _families()


# ---------------------------------------------------------------------------------------------
# one sample (worker side)
# ---------------------------------------------------------------------------------------------
def sample_arrays(family: SynthFamily, index: int, body_model) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The stored arrays and metadata of sample ``index`` of ``family`` (pure function of both).

    The view-mode sample is :func:`~omnifit_data.synth.sample.make_sample` itself; the depth cloud
    runs :func:`~omnifit_data.synth.sample.sample_clothed` in depth mode on the same clothed mesh.
    """
    from omnifit_data.synth.mesh import ClothedMesh
    from omnifit_data.synth.sample import make_sample, sample_clothed

    cfg = family.synth_config()
    seed = eval_seed(family.preset, index)
    s = make_sample(seed, cfg, body_model)
    cv, cf, cc = s.clothed_mesh
    clothed = ClothedMesh(cv, cf, cc, np.zeros(len(cf), np.int16), ())
    depth = sample_clothed(seed, cfg.replace(partial_mode="depth"), clothed, s.params["global_orient"])
    arrays = {
        "points_full": s.points_full, "points_partial": s.points_partial, "points_depth": depth["points_partial"],
        "view_dir": s.view_dir, "vertices": s.vertices, "joints": s.joints, "landmarks": s.landmarks,
        "surface_vertices": cv.astype(np.float32), "surface_faces": cf.astype(np.int32),
        "norm_center": s.norm_center, "norm_scale": np.asarray([s.norm_scale], np.float32),
        **{PARAM_PREFIX + k: v for k, v in s.params.items()},
    }
    info = depth["info"]
    meta = {**s.meta, "depth": {k: info[k] for k in ("visible_share", "partial", "rays")}}
    metadata = {"id": f"{index:06d}", "spec": family.spec_hash(), "meta": store.canonical_json(meta).decode().strip()}
    return {k: np.asarray(v) for k, v in arrays.items()}, metadata


_BODY: dict[str, Any] = {}


def _body():
    if "open" not in _BODY:
        from omnifit_data.body import load_body_model

        _BODY["open"] = load_body_model("open")
    return _BODY["open"]


def _entry(family: SynthFamily, index: int, arrays: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, Any]:
    """A sample's line in ``split.json``: id, file, seed, the file's sha256 and size, the arrays' fingerprint."""
    return {"id": f"{index:06d}", "file": store.sample_file(index), "seed": str(eval_seed(family.preset, index)),
            **info, "fingerprint": fingerprint(arrays)}


def _write_one(family: SynthFamily, root: str, index: int) -> tuple[int, dict[str, Any]]:
    arrays, metadata = sample_arrays(family, index, _body())
    info = store.write_sample(Path(root) / store.sample_file(index), arrays, metadata)
    return index, _entry(family, index, arrays, info)


def _init_worker() -> None:
    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    torch.set_num_threads(1)




# ---------------------------------------------------------------------------------------------
# prepare / open a family (driver side)
# ---------------------------------------------------------------------------------------------
def _manifest(family: SynthFamily, entries: list[dict[str, Any]]) -> dict[str, Any]:
    from omnifit_data.synth.sample import landmark_indices

    body = _body()
    return {"format": store.FORMAT, "schema": store.SCHEMA, **family.spec(), "body_model": "open",
            "body_model_checksum": body.checksum, "landmark_ids": landmark_indices(body, 600).tolist(),
            "samples": entries}


def spec_sha256(manifest: dict[str, Any]) -> str:
    """sha256 of everything a manifest says about how its family was made (all of it but the samples):
    the same on every machine."""
    import hashlib

    return hashlib.sha256(store.canonical_json({k: v for k, v in manifest.items() if k != "samples"})).hexdigest()


def load_pin(family: SynthFamily, pinned: str, split_name: str) -> dict[str, Any]:
    """The pin file of ``family`` (``pins/<family>.json``), checked against its sha256 in ``pinned.json``."""
    path = PINS_DIR / f"{family.name}.json"
    if not path.is_file():
        raise ValueError(f"split {split_name}: {path} is missing (pinned.json pins {family.name} to it)")
    if sha256_file(path) != pinned:
        raise ValueError(f"split {split_name}: {path} has sha256 {sha256_file(path)}, pinned.json says {pinned}")
    return json.loads(path.read_text())


def pin_problems(family: SynthFamily, manifest: dict[str, Any], pin: dict[str, Any], path: Path) -> list[str]:
    """Why the family in ``manifest`` (``path``: its split.json) is not the pinned one (empty: it is): its
    spec differs, or a sample's fingerprint lies outside the tolerances (:mod:`~omnifit_eval.datasets.fingerprint`)."""
    if spec_sha256(manifest) != pin["spec_sha256"]:
        return [f"{path} describes another generator or config (spec sha256 {spec_sha256(manifest)}, "
                f"the pin's {pin['spec_sha256']})"]
    got, ref = manifest.get("samples", []), pin["samples"]
    if len(got) != family.num_samples or len(ref) != family.num_samples:
        return [f"{path}: field 'samples' lists {len(got)} samples, {family.name} has {family.num_samples}"]
    out = []
    for g, r in zip(got, ref):
        if g.get("id") != r["id"] or "fingerprint" not in g:
            out.append(f"{path}: sample {g.get('id')!r} has no fingerprint for pinned sample {r['id']}")
        else:
            out += deviations(r["fingerprint"], g["fingerprint"], f"sample {r['id']}")
    return out


def _verified_manifest(family: SynthFamily, folder: Path, pin: dict[str, Any] | None) -> dict[str, Any] | None:
    """The folder's ``split.json`` where it is the pinned family's (spec and fingerprints), else None."""
    path = folder / store.MANIFEST
    if pin is None or not path.is_file():
        return None
    with contextlib.suppress(ValueError, KeyError, TypeError, FileNotFoundError):
        man = store.read_manifest(folder, family.name)
        if not pin_problems(family, man, pin, path):
            return man
    return None


def _kept(family: SynthFamily, root: Path, trusted: dict[str, Any] | None) -> dict[int, dict[str, Any]]:
    """Finished sample files that can stay: whole (writes are atomic), of this family's spec, and, where a
    manifest that matches the pin is at hand (``trusted``), equal to the file it lists. Others are deleted."""
    for tmp in (root / store.SAMPLES_DIR).glob(".*.tmp"):
        tmp.unlink()
    listed = {s["file"]: s for s in trusted["samples"]} if trusted else {}
    keep: dict[int, dict[str, Any]] = {}
    for i in range(family.num_samples):
        rel = store.sample_file(i)
        p = root / rel
        if not p.is_file():
            continue
        sha = sha256_file(p)
        if rel in listed and listed[rel]["sha256"] == sha:
            keep[i] = listed[rel]
            continue
        try:
            arrays, meta = store.read_sample(p)
        except ValueError:
            arrays, meta = {}, {}
        if meta.get("spec") != family.spec_hash() or meta.get("id") != f"{i:06d}" or rel in listed:
            p.unlink()
            continue
        keep[i] = _entry(family, i, arrays, {"sha256": sha, "bytes": p.stat().st_size})
    return keep


def _generate(family: SynthFamily, root: Path, todo: list[int], workers: int, advance) -> dict[int, dict[str, Any]]:
    """Write the samples ``todo``: in this process (``workers <= 1``) or on a
    :func:`omnifit_data.workers.run_pool` whose fork server warms imports, body model and clothing
    caches once (:mod:`omnifit_data.pool_preload`). Every process runs single-threaded, so both give
    the same bytes."""
    out: dict[int, dict[str, Any]] = {}
    if not todo:
        return out
    if workers <= 1 or len(todo) == 1:
        from omnifit_model.fitting.threads import scoped_threads

        with scoped_threads(1):  # one thread, like the pool workers (same floating-point order)
            for i in todo:
                out[i] = _write_one(family, str(root), i)[1]
                advance(1)
        return out
    from omnifit_data.workers import run_pool

    def done(_: int, result: tuple[int, dict[str, Any]]) -> None:
        out[result[0]] = result[1]
        advance(1)

    run_pool(_write_one, [(family, str(root), i) for i in todo], workers, on_result=done, initializer=_init_worker,
             preload=["omnifit_data.pool_preload"], env={"OMNIFIT_POOL_PRELOAD": "1"})
    return out


def _problem_text(problems: list[str], limit: int = 3) -> str:
    more = f" (and {len(problems) - limit} more)" if len(problems) > limit else ""
    return "; ".join(problems[:limit]) + more


def prepare_family(family: SynthFamily, root: str | os.PathLike, pinned: str | None, split_name: str | None = None,
                   workers: int = 1, progress: bool = True) -> tuple[Path, str]:
    """Generate (or finish, or just verify) ``family`` in ``root/family.name``; returns (folder, sha256 of
    its ``split.json``: these bytes, on this machine).

    A folder that already verifies against ``pinned`` (the sha256 of the family's pin file) is left as
    it is. Otherwise missing or damaged samples are generated (finished files of an interrupted run
    are kept: writes are atomic, so a file that exists is whole; where the folder's ``split.json``
    matches the pin, a file must also match its listed sha256), ``split.json`` is written and compared
    with the pin: the same spec, and every sample's fingerprint within the tolerances
    (:mod:`~omnifit_eval.datasets.fingerprint`); a mismatch raises ValueError naming ``split_name``.
    ``pinned=None`` (a family not pinned yet) skips the comparison.
    """
    name = split_name or family.name
    folder = Path(root) / family.name
    pin = load_pin(family, pinned, name) if pinned is not None else None
    if pin is not None and (folder / store.MANIFEST).is_file():
        with contextlib.suppress(ValueError, FileNotFoundError):
            open_family(family, root, pinned, name, verify="full")
            return folder, sha256_file(folder / store.MANIFEST)
    (folder / store.SAMPLES_DIR).mkdir(parents=True, exist_ok=True)
    keep = _kept(family, folder, _verified_manifest(family, folder, pin))
    todo = [i for i in range(family.num_samples) if i not in keep]
    from omnifit_data.progress import progress as progress_bar

    with progress_bar(family.num_samples, len(keep), f"prepare {name} -> {folder}", enabled=progress) as advance:
        entries = {**keep, **_generate(family, folder, todo, workers, advance)}
    man = _manifest(family, [entries[i] for i in range(family.num_samples)])
    sha = store.write_manifest(folder, man)
    problems = pin_problems(family, man, pin, folder / store.MANIFEST) if pin is not None else []
    if problems:
        bumped = family.name.replace(f"-v{family.version}", f"-v{family.version + 1}")
        kept = (f" ({len(keep)} sample files were kept from an earlier run: if that run used other code, "
                f"delete {folder} and prepare again)") if keep else ""
        raise ValueError(
            f"split {name}: the regenerated data does not match the pin (src/omnifit_eval/datasets/pins/"
            f"{family.name}.json): {_problem_text(problems)}. The generator's output changed, so these are not the "
            f"samples of the pinned {family.name}; a generator change must bump the split version ({bumped}) and "
            f"pin it (python -m omnifit_eval.datasets.pin){kept}")
    return folder, sha


def open_family(family: SynthFamily, root: str | os.PathLike, pinned: str | None, split_name: str,
                verify: str = "full") -> dict[str, Any]:
    """Read and verify a prepared family; returns its manifest.

    The manifest must match the pin (its spec, and every sample's fingerprint within the tolerances)
    and list every sample file's size and sha256. ``verify``: ``"full"`` hashes every sample file;
    ``"manifest"`` checks their sizes only (for worker processes of a run whose driver verified in full).
    """
    if verify not in ("full", "manifest"):
        raise ValueError(f"verify must be 'full' or 'manifest', got {verify!r}")
    folder = Path(root) / family.name
    man = store.read_manifest(folder, split_name)
    if pinned is None:
        raise ValueError(f"split {split_name}: no sha256 is pinned for {family.name} in src/omnifit_eval/datasets/pinned.json")
    problems = pin_problems(family, man, load_pin(family, pinned, split_name), folder / store.MANIFEST)
    if problems:
        raise ValueError(f"split {split_name}: this is not the pinned {family.name}: {_problem_text(problems)} "
                         f"(regenerate it with `omnifit eval prepare {split_name}`)")
    bad = []
    for s in man["samples"]:
        p = folder / s["file"]
        if not p.is_file():
            bad.append(f"{s['file']} is missing")
        elif p.stat().st_size != s["bytes"]:
            bad.append(f"{s['file']} has {p.stat().st_size} bytes, expected {s['bytes']}")
        elif verify == "full" and sha256_file(p) != s["sha256"]:
            bad.append(f"{s['file']} does not match its sha256")
    if bad:
        raise ValueError(f"split {split_name}: {folder}: {_problem_text(bad, 5)}; "
                         f"regenerate it with `omnifit eval prepare {split_name}`")
    return man


def _load_sample(folder: Path, entry: dict[str, Any], variant: Variant, split_name: str, family: SynthFamily,
                 index: int) -> EvalSample:
    arrays, metadata = store.read_sample(folder / entry["file"])
    if metadata.get("id") != entry["id"]:
        raise ValueError(f"split {split_name}: {folder / entry['file']}: metadata 'id' is {metadata.get('id')!r}, "
                         f"split.json says {entry['id']!r}")
    pts = arrays[f"points_{variant.cloud}"][: variant.num_points]
    center, scale = np.zeros(3, np.float32), 1.0
    if variant.scaled:
        center = arrays["norm_center"].astype(np.float32)
        scale = float(arrays["norm_scale"][0])
        pts = ((pts.astype(np.float64) - center) / scale).astype(np.float32)
    meta = json.loads(metadata["meta"])
    meta.update(split=split_name, family=family.name, index=index, input=variant.description)
    params = {k[len(PARAM_PREFIX):]: v for k, v in arrays.items() if k.startswith(PARAM_PREFIX)}
    return EvalSample(
        id=entry["id"], points=np.ascontiguousarray(pts, dtype=np.float32), vertices=arrays["vertices"],
        joints=arrays["joints"], joints_kind="smplx55", landmarks=arrays["landmarks"], params=params,
        surface=(arrays["surface_vertices"], arrays["surface_faces"].astype(np.int64)), scale=scale, center=center,
        meta=meta,
    )


def family_split(split_name: str, family: SynthFamily, variant: Variant, root: str | os.PathLike,
                 pinned: str | None, verify: str = "full") -> Split:
    """The :class:`Split` of one variant of a prepared, verified family."""
    man = open_family(family, root, pinned, split_name, verify=verify)
    folder = Path(root) / family.name
    entries = man["samples"]
    notes = (f"synthetic {family.preset} samples, {family.num_samples} bodies of the open SMPL-X-layout model",
             f"input: {variant.description}",
             "ground truth: SMPL-X vertices, 55 joints, 600 landmarks and the clothed surface")

    def load(i: int) -> EvalSample:
        return _load_sample(folder, entries[i], variant, split_name, family, i)

    return Split(name=split_name, sha256=str(pinned), source="synthetic", body_model=man["body_model"],
                 body_model_checksum=man["body_model_checksum"],
                 landmark_ids=np.asarray(man["landmark_ids"], dtype=np.int64), root=folder, notes=notes,
                 _ids=[e["id"] for e in entries], _load=load)
