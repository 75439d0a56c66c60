"""Several shard folders read as one set (omnifit_data.shards.concat)."""

import numpy as np
import pytest
import torch

from omnifit_data.shards.concat import ShardConcat, concat_data_id
from omnifit_data.shards.reader import ShardBatchSampler, ShardDataset


@pytest.fixture(scope="module")
def two_folders(tmp_path_factory):
    from omnifit_data.generation import generate, resolve_config

    out = []
    for name, seed, n in (("a", 99, 6), ("b", 97, 4)):
        cfg = resolve_config({"name": name, "num_samples": n, "samples_per_shard": 3, "seed": seed, "body_model": "open",
                              "generator": "omnifit_data.synth.sample:make_sample",
                              "synth": {"preset": "cape_like", "num_points": 600, "num_partial": 500, "render": False,
                                        "num_landmarks": 600}})
        root = tmp_path_factory.mktemp("concat") / name
        generate(cfg, root, workers=0, progress=False)
        out.append(root)
    return out


def _open(root, seed=3):
    return ShardDataset(root, fields=("points", "landmarks"), num_points=(64, 128), seed=seed)


def test_concat_maps_indices_onto_the_folders_in_order(two_folders):
    a, b = two_folders
    cat = ShardConcat([_open(a), _open(b)])
    assert len(cat) == 10 and cat.roots == [a, b]
    assert [p.seed for p in cat.parts] == [3, 4]  # the second folder draws its own streams
    # sample 6 is folder b's sample 0, read with b's seed (3 + 1), its index the concatenation's
    s = cat[(6, 100, 2)]
    own = _open(b, seed=4)[(0, 100, 2)]
    assert torch.equal(s["points"], own["points"]) and torch.equal(s["landmarks"], own["landmarks"])
    assert int(s["index"]) == 6 and int(own["index"]) == 0
    first = _open(a)[(5, 100, 2)]
    assert torch.equal(cat[(5, 100, 2)]["points"], first["points"])  # the first folder reads as on its own
    assert sorted(int(cat[(i, 64, 0)]["index"]) for i in range(10)) == list(range(10))
    with pytest.raises(IndexError, match="out of range"):
        cat[(10, 64, 0)]
    man = cat.manifest
    assert len(man["config_hash"]) == 2 and man["config_hash"][0] != man["config_hash"][1]
    assert len(man["shards"]) == 4 and man["complete"]


def test_concat_batches_are_the_same_for_the_same_seed(two_folders):
    a, b = two_folders
    keys = list(ShardBatchSampler(ShardConcat([_open(a), _open(b)]), 4, shuffle=True))
    assert len(keys) == 3 and sorted(i for batch in keys for i, _, _ in batch) == list(range(10))
    c1, c2 = ShardConcat([_open(a), _open(b)]), ShardConcat([_open(a), _open(b)])
    for batch in keys:
        for k in batch:
            assert np.array_equal(c1[k]["points"].numpy(), c2[k]["points"].numpy())


def test_concat_refuses_folders_read_differently(two_folders):
    a, b = two_folders
    with pytest.raises(ValueError, match="two or more"):
        ShardConcat([_open(a)])
    other = ShardDataset(b, fields=("points", "landmarks"), num_points=(64, 256), seed=3)
    with pytest.raises(ValueError, match="points_range"):
        ShardConcat([_open(a), other])


def test_concat_data_id():
    assert concat_data_id(["x"]) == "x"
    assert concat_data_id(["x", "y"]) != concat_data_id(["y", "x"])
    assert len(concat_data_id(["x", "y"])) == 64
