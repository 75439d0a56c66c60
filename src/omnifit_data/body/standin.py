"""Stand-ins for licence-restricted body models, with exact ground truth: for checking the bridge.

SMPL-X and SMPL files cannot be shipped or downloaded here. To check that the bridge
(:mod:`omnifit_data.body.correspond`) and everything on top of it work for a model that shares nothing with the
open model, :func:`make_standin` builds one from the open model:

* **another topology**: a quadric-collapse decimation of the template that keeps vertex positions (every
  stand-in vertex is an open-model vertex, ``kept``), with new faces, about 9,000 vertices for an SMPL-X-like
  stand-in or exactly... close to 6,890 for an SMPL-like one;
* **another mean shape**: its template is the open body at betas ``beta0`` (several centimetres off in places);
* **another shape basis**: its shape directions are the open ones rotated by a random orthogonal ``Q``;
* **joints that mean the same**: a joint regressor on the kept vertices that reproduces the open joints for
  every shape (solved per joint on nearby vertices).

Then the stand-in at coefficients ``Q (beta - beta0)`` (and any pose) equals the open body at ``beta`` on the kept
vertices, to float rounding (:meth:`StandIn.open_betas` / :meth:`StandIn.standin_betas`). The bridge must be computed
from the templates alone: it is never given ``kept``; tests and ``benchmarks/bench_bridge.py`` use it as the truth.

:func:`write_smpl_pkl` writes a stand-in in the SMPL ``.pkl`` layout (24 joints, a scipy-sparse ``J_regressor``,
chumpy-pickled arrays as SMPL v1.0.0 ships them) for the SMPL-topology route.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.body.fileio import atomic_write

__all__ = ["StandIn", "bump_field", "make_standin", "write_smpl_pkl", "smpl_arrays"]


@dataclasses.dataclass(frozen=True)
class StandIn:
    """A stand-in model and its exact relation to the open model.

    Attributes:
        arrays: the SMPL-X-layout model file's fields (write them with
            :func:`omnifit_data.body.modelfile.write_model_npz`, or build ``BodyModel(arrays)``).
        kept: Vs int64 open-model vertex ids of the stand-in's vertices (the truth; never given to the bridge).
        beta0: K float64 open betas of the stand-in's mean shape.
        Q: KxK orthogonal rotation of the shape basis.
        num_betas: K.
    """

    arrays: dict[str, np.ndarray]
    kept: np.ndarray
    beta0: np.ndarray
    Q: np.ndarray
    num_betas: int

    def standin_betas(self, open_betas: np.ndarray) -> np.ndarray:
        """Stand-in coefficients [..., K] of open betas [..., K]: ``Q (beta - beta0)``."""
        return (np.asarray(open_betas) - self.beta0) @ self.Q.T

    def open_betas(self, standin_betas: np.ndarray) -> np.ndarray:
        """Open betas [..., K] of stand-in coefficients [..., K]: ``Q^T c + beta0``."""
        return np.asarray(standin_betas) @ self.Q + self.beta0


def _decimate(vertices: np.ndarray, faces: np.ndarray, target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(kept vertex ids, new faces on them) of a quadric edge collapse that keeps vertex positions."""
    import pymeshlab
    from scipy.spatial import cKDTree

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(2 * target_vertices), optimalplacement=False,
                                                preservetopology=True, preserveboundary=True, qualitythr=0.5,
                                                autoclean=True)
    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix()
    d, kept = cKDTree(vertices).query(v)
    if d.max() > 1e-7:
        raise RuntimeError(f"decimation moved a vertex by {d.max():.2e} m (optimal placement must be off)")
    return kept.astype(np.int64), f.astype(np.int64)


def _regressor(J: np.ndarray, A_full: np.ndarray, A_kept: np.ndarray, pos_kept: np.ndarray, joints: np.ndarray,
               candidates: int = 600) -> np.ndarray:
    """A joint regressor [55, Vs] on the kept vertices with ``R A_kept = J A_full`` (every column: the template's
    coordinates and every shape and expression direction) and rows summing to 1; per joint the min-norm change
    of a start on the ``candidates`` kept vertices nearest the joint."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pos_kept)
    R = np.zeros((J.shape[0], len(pos_kept)))
    target = J @ A_full  # [55, C]
    for j in range(J.shape[0]):
        _, nb = tree.query(joints[j], k=min(candidates, len(pos_kept)))
        A = np.vstack([A_kept[nb].T, np.ones((1, len(nb)))])  # [C+1, n]
        b = np.concatenate([target[j], [1.0]])
        w0 = np.full(len(nb), 1.0 / len(nb))
        w = w0 + np.linalg.lstsq(A, b - A @ w0, rcond=None)[0]
        err = np.abs(A @ w - b).max()
        if err > 1e-6:
            raise RuntimeError(f"stand-in: no regressor on the kept vertices reproduces joint {j} (residual {err:.2e})")
        R[j, nb] = w
    return R


def bump_field(points: np.ndarray, seed: int, amplitude: float, count: int = 16, sigma: float = 0.08) -> np.ndarray:
    """A smooth displacement [N,3] of ``points`` [N,3]: ``count`` Gaussian bumps (width ``sigma`` metres) centred on
    seeded points of the cloud, each with a seeded direction, scaled so the largest displacement is ``amplitude``."""
    rng = np.random.default_rng([seed, 77])
    centres = points[rng.choice(len(points), count, replace=False)]
    dirs = rng.normal(size=(count, 3))
    w = np.exp(-((points[:, None, :] - centres[None]) ** 2).sum(-1) / (2 * sigma**2))  # [N, count]
    f = w @ dirs
    return f * (amplitude / np.linalg.norm(f, axis=1).max())


def make_standin(model, target_vertices: int = 9000, beta0: np.ndarray | None = None, seed: int = 0,
                 max_shift: float = 0.06, bumps: float = 0.0) -> StandIn:
    """A stand-in SMPL-X-layout model built from ``model`` (the open model; see the module doc).

    Args:
        model: the SMPL-X-layout :class:`~omnifit_data.body.model.BodyModel` it is made from.
        target_vertices: about this many vertices.
        beta0: its mean shape in ``model``'s betas (default: a seeded direction in the first 8 components, scaled so
            that the template moves by ``max_shift`` metres where it moves most: 6 cm, about as far as SMPL-X's mean
            body lies from the open model's in places).
        seed: the rotation ``Q`` (and the default ``beta0``).
        bumps: where > 0, the stand-in's mean shape also leaves the open shape space: :func:`bump_field` of this
            amplitude (metres) is added to its template. The exact identity with the open body then holds up to that
            field (``open(beta) + bump_field(open(beta0), seed, bumps)`` at rest); the bridge must find it by its
            non-rigid stage.
    """
    rng = np.random.default_rng(seed)
    K, E = model.num_betas, model.num_expression
    v0 = model.v_template.detach().cpu().double().numpy()
    dirs = model.dirs.detach().cpu().double().numpy()  # [V,3,K+E]
    S, Ex = dirs[..., :K], dirs[..., K:]
    if beta0 is None:  # a seeded direction in the first 8 components, scaled to move the template by max_shift at most
        beta0 = np.zeros(K)
        beta0[: min(8, K)] = rng.normal(size=min(8, K))
        shift = np.linalg.norm(S @ beta0, axis=1).max()
        beta0 *= max_shift / shift
    beta0 = np.asarray(beta0, np.float64)
    Q, _ = np.linalg.qr(rng.normal(size=(K, K)))
    kept, faces = _decimate(v0, np.asarray(model.faces), target_vertices)
    mean = v0 + S @ beta0  # [V,3]
    if bumps > 0:
        mean = mean + bump_field(mean, seed, bumps)
    Sk = S[kept] @ Q.T  # S' = S Q^T: S' Q (beta - beta0) = S (beta - beta0)
    # joints: R [mean_k | S_k | E_k] = J [mean | S | E] for every column
    J = model.J_regressor.detach().cpu().double().numpy()
    cols = lambda v, s, e: np.concatenate([v[..., None], s, e], axis=2).reshape(len(v), -1)  # noqa: E731 - [n, 3(1+K+E)]
    R = _regressor(J, cols(mean, S, Ex), cols(mean[kept], S[kept], Ex[kept]), mean[kept], J @ mean)
    from omnifit_data.body.modelfile import read_model_file
    from omnifit_data.body.registry import OPEN_MODEL_PATH

    src = read_model_file(OPEN_MODEL_PATH) if model.source.endswith(OPEN_MODEL_PATH.name) else {}
    shapedirs = np.zeros((len(kept), 3, 400), np.float32)
    shapedirs[..., :K] = Sk
    shapedirs[..., 300 : 300 + E] = Ex[kept]
    arrays: dict[str, Any] = {
        "v_template": mean[kept].astype(np.float32),
        "f": faces.astype(np.int32),
        "shapedirs": shapedirs,
        "posedirs": np.zeros((len(kept), 3, 486), np.float32),
        "J_regressor": R.astype(np.float32),
        "weights": model.weights.detach().cpu().numpy()[kept].astype(np.float32),
        "kintree_table": np.stack([np.r_[-1, model.parents.cpu().numpy()[1:]], np.arange(55)]).astype(np.int64),
    }
    for k in ("hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr"):
        if k in src:
            arrays[k] = np.asarray(src[k])
    return StandIn(arrays, kept, beta0, Q, K)


def smpl_arrays(standin: StandIn, model) -> dict[str, Any]:
    """A stand-in's fields in the SMPL layout: 24 joints (SMPL-X's 0..21, then the two index-finger bases as the hand
    joints), skinning weights merged into them (face joints into the head, fingers into the hands), 10 betas."""
    a = standin.arrays
    w = a["weights"].astype(np.float64)
    w24 = np.zeros((len(w), 24))
    w24[:, :22] = w[:, :22]
    w24[:, 15] += w[:, 22:25].sum(1)  # jaw, eyes -> head
    w24[:, 22] = w[:, 25:40].sum(1)  # left fingers -> left hand
    w24[:, 23] = w[:, 40:55].sum(1)
    jr = a["J_regressor"].astype(np.float64)
    J24 = np.vstack([jr[:22], jr[25], jr[40]])
    parents = np.r_[-1, model.parents.cpu().numpy()[1:22], 20, 21]
    return {
        "v_template": a["v_template"].astype(np.float64),
        "f": a["f"].astype(np.uint32),
        "J_regressor": J24,
        "weights": w24,
        "kintree_table": np.stack([np.where(parents < 0, 4294967295, parents), np.arange(24)]).astype(np.int64),
        "shapedirs": a["shapedirs"][..., :10].astype(np.float64),
        "posedirs": np.zeros((len(w), 3, 207)),
        "J": J24 @ a["v_template"].astype(np.float64),
    }


def write_smpl_pkl(path: str | os.PathLike, arrays: dict[str, Any]) -> Path:
    """Write SMPL fields as SMPL v1.0.0 ships them: a protocol-2 pickle of a dict whose ``J_regressor`` is a
    ``scipy.sparse.csc_matrix`` and whose ``shapedirs``, ``posedirs``, ``J``, ``weights`` and ``v_template`` are
    chumpy arrays (written through a stand-in ``chumpy.ch.Ch`` class: chumpy need not be installed)."""
    import scipy.sparse as sp

    mod = types.ModuleType("chumpy.ch")

    class Ch:  # the pickled form of chumpy's Ch: class chumpy.ch.Ch with the array in its state 'x'
        def __init__(self, x):
            self.x = x

        def __reduce__(self):
            return (Ch, (), {"x": self.x})

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = Ch
    pkg = sys.modules.get("chumpy")
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    try:
        if pkg is None:
            sys.modules["chumpy"] = types.ModuleType("chumpy")
        sys.modules["chumpy.ch"] = mod
        out = {}
        for k, v in arrays.items():
            if k == "J_regressor":
                out[k] = sp.csc_matrix(v)
            elif k in ("shapedirs", "posedirs", "J", "weights", "v_template"):
                out[k] = Ch(np.asarray(v))
            else:
                out[k] = v
        out["bs_style"], out["bs_type"] = "lbs", "lrotmin"
        with atomic_write(path) as f:
            pickle.dump(out, f, protocol=2)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return Path(path)
