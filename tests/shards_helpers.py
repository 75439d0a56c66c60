"""Helpers shared by the shard and generation tests (configs, folder copies, byte flips)."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py

from omnifit_data.generation import load_config, resolve_config

TESTS = Path(__file__).parent
ROOT = TESTS.parent
TINY = str(TESTS / "fixtures" / "tiny_smplx.npz")
FAKE = str(TESTS / "shards_fake_generator.py") + ":make_sample"
SYNTH = {"num_points": 600, "num_points_partial": 300, "image_size": 16, "num_landmarks": 20}
SMOKE = ROOT / "configs" / "data" / "smoke.yaml"


def fake_config(**kw) -> dict:
    """10 samples in shards of 4 from the light fake generator on the tiny model."""
    cfg = {"name": "fake", "num_samples": 10, "samples_per_shard": 4, "seed": 7, "body_model": TINY,
           "generator": FAKE, "synth": dict(SYNTH)}
    cfg.update(kw)
    return resolve_config(cfg)


def smoke_config(*overrides: str) -> dict:
    """configs/data/smoke.yaml: the real make_sample on the open model."""
    return load_config(SMOKE, list(overrides))


def copy_dir(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def flip_in_chunk(path: Path, field: str, sample: int) -> None:
    """Invert one byte in the middle of ``field``'s stored chunk for ``sample``."""
    with h5py.File(path, "r") as f:
        info = f[field].id.get_chunk_info(sample)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(1)
        fh.seek(-1, 1)
        fh.write(bytes([b[0] ^ 0xFF]))


def shas(d: Path) -> dict[str, str]:
    from omnifit_data.shards.manifest import load_manifest

    return {s["file"]: s["sha256"] for s in load_manifest(d)["shards"]}
