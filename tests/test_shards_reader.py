"""ShardDataset / ShardBatchSampler / collate: subsets, mixing, rotation, determinism across workers."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from omnifit_data.body import load_body_model
from omnifit_data.generation import generate
from omnifit_data.shards.reader import (
    ShardBatchSampler,
    ShardDataset,
    collate,
    random_rotation,
    rotate_params,
)
from shards_helpers import TINY, fake_config


@pytest.fixture(scope="module")
def rdir(tmp_path_factory):
    out = tmp_path_factory.mktemp("reader") / "fake"
    generate(fake_config(num_samples=24, samples_per_shard=8), out, workers=0, progress=False)
    return out


def stored(root, index, name):
    k, j = divmod(index, 8)
    with h5py.File(root / f"shard-{k:05d}.h5", "r") as f:
        return f[name][j]


def test_rotate_params_matches_rotated_body():
    m = load_body_model(TINY)
    g = torch.Generator().manual_seed(3)
    p = m.zero_params(1)
    p.global_orient = 0.5 * torch.randn(1, 1, 3, generator=g)
    p.body_pose = 0.3 * torch.randn(1, 21, 3, generator=g)
    p.betas = torch.randn(1, m.num_betas, generator=g)
    p.transl = torch.tensor([[0.2, -0.1, 0.4]])
    out = m(p)
    R = random_rotation(np.random.default_rng(1), "so3")
    go, tr = rotate_params(R, p.global_orient.numpy().reshape(3), p.transl.numpy().reshape(3), out.joints[0, 0].numpy())
    q = m.zero_params(1)
    q.betas, q.body_pose = p.betas, p.body_pose
    q.global_orient, q.transl = torch.from_numpy(go).view(1, 1, 3), torch.from_numpy(tr).view(1, 3)
    out2 = m(q)
    np.testing.assert_allclose(out2.vertices[0].numpy(), out.vertices[0].numpy() @ R.T, atol=2e-6)
    np.testing.assert_allclose(out2.joints[0].numpy(), out.joints[0].numpy() @ R.T, atol=2e-6)


def test_rotations_are_proper():
    rng = np.random.default_rng(0)
    for mode in ("yaw", "so3"):
        R = random_rotation(rng, mode)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    assert random_rotation(rng, "yaw")[1].tolist() == [0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="rotate must be"):
        random_rotation(rng, "roll")


def test_rotation_consistent_across_fields(rdir):
    ds = ShardDataset(rdir, fields=("points", "landmarks", "joints", "vertices", "view_dir", "params"),
                      num_points=100, partial_ratio=0.5, rotate="so3", seed=5)
    for i in (0, 9, 17):
        s = ds[i]
        R = s["rotation"].numpy()
        for name in ("landmarks", "joints", "vertices"):
            np.testing.assert_allclose(s[name].numpy(), stored(rdir, i, name) @ R.T, atol=1e-6)
        src = stored(rdir, i, "points_partial" if s["is_partial"] else "points_full")
        back = s["points"].numpy() @ R  # undo the rotation: rows must be stored points
        d = np.abs(back[:, None, :] - src[None]).max(-1).min(1)
        assert d.max() < 1e-6
        # transl moves with the pelvis: J0' - transl' == J0 - transl (the rest pelvis offset)
        j0, t = stored(rdir, i, "joints")[0], stored(rdir, i, "params/transl")
        np.testing.assert_allclose(s["joints"][0].numpy() - s["params"]["transl"].numpy(), j0 - t, atol=1e-6)


def test_mixing_subsets_and_determinism(rdir):
    ds = ShardDataset(rdir, num_points=(50, 400), partial_ratio=0.5, rotate="yaw", seed=1)
    assert len(ds) == 24
    flags = [bool(ds[(i, 64, 0)]["is_partial"]) for i in range(24)]
    assert 4 <= sum(flags) <= 20  # both kinds occur at ratio 0.5
    a, b = ds[(3, 64, 0)], ds[(3, 64, 0)]
    assert all(torch.equal(a[k], b[k]) for k in ("points", "landmarks", "rotation"))
    c = ds[(3, 64, 1)]  # another epoch: another subset / rotation
    assert not torch.equal(a["points"], c["points"])
    assert ds[(4, 700, 0)]["points"].shape == (700, 3)  # more than stored: with replacement
    full = ShardDataset(rdir, fields=("points", "normals", "colors"), num_points=64, partial_ratio=0.0, rotate=None)
    s = full[2]
    assert not s["is_partial"] and s["normals"].shape == (64, 3) and s["colors"].dtype == torch.uint8
    np.testing.assert_allclose(s["normals"].norm(dim=1).numpy(), 1, atol=1e-5)
    with pytest.raises(ValueError, match="full clouds only"):
        ShardDataset(rdir, fields=("points", "normals"), partial_ratio=0.5)
    with pytest.raises(ValueError, match="unknown field"):
        ShardDataset(rdir, fields=("pointz",))


def test_batch_sampler_one_count_per_batch(rdir):
    ds = ShardDataset(rdir, num_points=(50, 400), seed=2)
    bs = ShardBatchSampler(ds, batch_size=5, shuffle=True)
    batches = list(bs)
    assert len(batches) == 5 and sorted(i for b in batches for i, _, _ in b) == list(range(24))
    counts = [b[0][1] for b in batches]
    assert all(len({c for _, c, _ in b}) == 1 for b in batches) and all(50 <= c <= 400 for c in counts)
    assert len(set(counts)) > 1
    assert list(bs) == batches
    bs.set_epoch(1)
    assert list(bs) != batches
    x = collate([ds[k] for k in batches[0]])
    assert x["points"].shape == (5, counts[0], 3) and x["params"]["body_pose"].shape == (5, 63)
    # plain int indices with a count range: collate trims to the batch's smallest count
    y = collate([ds[0], ds[1], ds[2]])
    assert y["points"].shape[1] == min(ds.sample_count(0, i) for i in range(3))


def test_same_batches_whatever_num_workers(rdir):
    ds = ShardDataset(rdir, fields=("points", "landmarks", "joints", "params", "image", "meta"),
                      num_points=(30, 90), partial_ratio=0.5, rotate="so3", seed=4)
    runs = []
    for nw in (0, 2):
        loader = ds.loader(batch_size=6, shuffle=True, num_workers=nw)
        loader.batch_sampler.set_epoch(3)
        runs.append(list(loader))
    assert len(runs[0]) == 4
    for b0, b1 in zip(*runs):
        for k in ("points", "landmarks", "joints", "image", "rotation", "index", "is_partial"):
            assert torch.equal(b0[k], b1[k]), k
        assert all(torch.equal(b0["params"][k], b1["params"][k]) for k in b0["params"])
        assert b0["meta"] == b1["meta"]
    # a plain DataLoader with the default sampler works too
    ds2 = ShardDataset(rdir, num_points=32)
    b = next(iter(DataLoader(ds2, batch_size=4, num_workers=0, collate_fn=collate)))
    assert b["points"].shape == (4, 32, 3) and b["index"].tolist() == [0, 1, 2, 3]


def test_incomplete_folder_refused(rdir, tmp_path):
    import json
    import shutil

    d = tmp_path / "d"
    shutil.copytree(rdir, d)
    man = json.loads((d / "manifest.json").read_text())
    man["complete"] = False
    man["shards"] = man["shards"][:1]
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="generation is not complete"):
        ShardDataset(d)
    assert len(ShardDataset(d, allow_incomplete=True)) == 8
