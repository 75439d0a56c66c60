"""``toy-<N>`` splits: N posed bodies of the open model with noisy points on their skin.

No clothing and no synthesis (made in a second from the body model alone), for smoke tests and
benchmarks of the harness itself (scoring speed, report building, executors); they are never
benchmark results. Sample *i* comes from seed ``(seed, i)`` only; the split's sha256 is the hash
of its arrays.
"""

from __future__ import annotations

import functools
import re

import numpy as np

__all__ = ["TOY_PATTERN", "is_toy", "toy_split"]

TOY_PATTERN = re.compile(r"^toy-(\d+)$")
NUM_POINTS = 2000


def is_toy(name: str) -> bool:
    return bool(TOY_PATTERN.match(name))


@functools.lru_cache(maxsize=4)
def _arrays(n: int, seed: int):
    import torch

    from omnifit_data.body import load_body_model
    from omnifit_data.body.fileio import sha256_arrays

    model = load_body_model("open")
    rng = np.random.default_rng([seed, n])
    p = model.zero_params(n)
    dt = model.dtype
    p.betas = torch.as_tensor(rng.normal(size=(n, model.num_betas)).clip(-2, 2), dtype=dt)
    p.body_pose = torch.as_tensor(rng.normal(scale=0.15, size=(n, 21, 3)), dtype=dt)
    p.global_orient = torch.as_tensor(np.stack([np.zeros(n), rng.uniform(-np.pi, np.pi, n), np.zeros(n)], 1)[:, None], dtype=dt)
    p.transl = torch.as_tensor(rng.normal(scale=0.3, size=(n, 3)), dtype=dt)
    with torch.no_grad():
        out = model(p)
    verts = out.vertices.float().numpy()
    joints = out.joints.float().numpy()
    ids = model.landmarks(600).indices.astype(np.int64)
    pts = np.stack([verts[b, rng.choice(verts.shape[1], NUM_POINTS, replace=False)] for b in range(n)])
    pts = (pts + rng.normal(scale=0.003, size=pts.shape)).astype(np.float32)
    params = p.to_numpy()
    arrays = {"points": pts, "vertices": verts, "joints": joints, "landmarks": verts[:, ids], **params}
    return model.checksum, ids, arrays, sha256_arrays(arrays)


def toy_split(name: str, seed: int = 0):
    """The :class:`~omnifit_eval.datasets.Split` ``toy-<N>`` (see the module docstring)."""
    from pathlib import Path

    from omnifit_eval.datasets.types import EvalSample, Split

    m = TOY_PATTERN.match(name)
    if not m or int(m.group(1)) < 1:
        raise ValueError(f"toy split name must be 'toy-<N>' with N >= 1, got {name!r}")
    n = int(m.group(1))
    checksum, ids, a, sha = _arrays(n, seed)
    keys = ("betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose", "leye_pose",
            "reye_pose", "expression", "transl")

    def load(i: int) -> EvalSample:
        return EvalSample(id=f"{i:06d}", points=a["points"][i], vertices=a["vertices"][i], joints=a["joints"][i],
                          joints_kind="smplx55", landmarks=a["landmarks"][i], params={k: a[k][i] for k in keys},
                          surface=None, meta={"toy": True, "seed": seed})

    return Split(name=name, sha256=sha, source="synthetic", body_model="open", body_model_checksum=checksum,
                 landmark_ids=ids, root=Path("."), notes=("toy split: bodies without clothing, for tests",),
                 _ids=[f"{i:06d}" for i in range(n)], _load=load)
