"""The two protocols of the real splits, and the route from a method's body to SMPL topology.

* ``paper``: SMPL-X ground truth (the dataset's SMPL-X fits through the user's SMPL-X model), the
  input cloud sampled from the cleaned scan; comparable with the OmniFit paper's tables, which score
  SMPL-X versions of every method.
* ``etch``: SMPL(-H) ground truth (ETCH's ``smplh/{id}/mesh_smpl_{id}.obj`` and ``info_{id}.npz``),
  5,000 area-uniform points on the *uncleaned* scan (``trimesh.sample.sample_surface(scan, 5000,
  seed=seed + 15)``, as ETCH's ``GT_dataloader.py``), scan and body zero-translated by the SMPL fit's
  translation; comparable with ETCH's tables. A method fits an SMPL-X-layout body, so its vertices
  are carried to SMPL topology by the body-model bridge (:func:`to_smpl_topology`) before V2V;
  MPJPE-22 compares the first 22 joints, which SMPL, SMPL-H and SMPL-X share.

A split's protocol is part of its name (``4ddress-test-ratio10`` is ``paper``,
``4ddress-test-ratio10-etch`` is ``etch``) and every leaderboard row's notes start with it.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["PROTOCOLS", "PROTOCOL_TEXT", "ETCH_SEED_OFFSET", "SMPL_VERTICES", "SmplTemplate", "smpl_template",
           "smpl_regions", "bridge_available", "to_smpl_topology", "etch_points"]

PROTOCOLS = ("paper", "etch")
PROTOCOL_TEXT = {
    "paper": "protocol paper: SMPL-X ground truth, points on the cleaned scan (compare with the OmniFit paper, Table 1)",
    "etch": "protocol etch: SMPL ground truth (ETCH's smplh meshes), 5,000 area-uniform points on the uncleaned scan, "
            "zero-translated by the SMPL fit (compare with ETCH's tables); predictions carried to SMPL topology by the "
            "body-model bridge (omnifit_data.body.correspond.bridge_to_template)",
}
#: ETCH samples with ``seed=args.seed + 15`` (GT_dataloader.py)
ETCH_SEED_OFFSET = 15
SMPL_VERTICES = 6890
#: SMPL joint -> the SMPL-X joint whose region it takes (22 left_hand, 23 right_hand: the hands' first finger joints)
_SMPL_TO_SMPLX = (*range(22), 25, 40)


@dataclasses.dataclass(frozen=True, eq=False)
class SmplTemplate:
    """A SMPL model's rest template: vertices [6890,3] m, faces [F,3], joints [24,3] m (``J_regressor @ v_template``),
    skinning weights [6890,24], and the file it came from."""

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    source: str


@lru_cache(maxsize=4)
def _template(path: str, mtime: float) -> SmplTemplate:
    from omnifit_data.body.modelfile import read_model_file

    a = read_model_file(path)
    v = np.asarray(a["v_template"], np.float64)
    jr = np.asarray(a["J_regressor"], np.float64)
    if v.shape != (SMPL_VERTICES, 3) or jr.shape[0] != 24:
        raise ValueError(f"{path}: not a SMPL model (field 'v_template' {list(v.shape)}, 'J_regressor' {list(jr.shape)}; "
                         f"expected [{SMPL_VERTICES}, 3] and 24 joints)")
    return SmplTemplate(v, np.asarray(a["f"], np.int64), jr @ v, np.asarray(a["weights"], np.float64), path)


def smpl_template(path) -> SmplTemplate:
    """The rest template of the SMPL model file ``path`` (cached per file)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"SMPL model file not found: {p}")
    return _template(str(p), p.stat().st_mtime)


def smpl_regions(template: SmplTemplate):
    """Body / head / hands regions of SMPL vertices by the same rule as SMPL-X's (the dominant skinning joint;
    wrists count as hands): SMPL's 22 body joints are SMPL-X's, its two hand joints count as hands."""
    from omnifit_data.body.regions import compute_regions

    w = np.zeros((len(template.weights), 55))
    w[:, list(_SMPL_TO_SMPLX)] = template.weights[:, :24]
    return compute_regions(w)


def bridge_available() -> str | None:
    """None when the body-model bridge can be imported, else why not (one line)."""
    try:
        from omnifit_data.body.correspond import bridge_to_template  # noqa: F401
    except ImportError as e:
        return f"the body-model bridge is not available ({e})"
    return None


_BRIDGES: dict[tuple, object] = {}


def to_smpl_topology(pred_vertices: np.ndarray, model, template: SmplTemplate) -> np.ndarray:
    """BxVx3 (or Vx3) vertices of ``model`` (an SMPL-X-layout BodyModel) carried to SMPL topology, Bx6890x3 metres.

    The hook of the ``etch`` protocol: the correspondence is the body-model bridge's
    ``bridge_to_template(template vertices, faces, joints, model)``, built once per (model, template).
    """
    from omnifit_data.body.correspond import bridge_to_template

    key = (model.checksum, template.source)
    corr = _BRIDGES.get(key)
    if corr is None:
        # SMPL's first 22 joints are SMPL-X's 0..21; its two hand joints have no SMPL-X twin and are left out
        corr = _BRIDGES[key] = bridge_to_template(template.vertices, template.faces, template.joints[:22], model,
                                                  joint_ids=np.arange(22))
    v = np.asarray(pred_vertices, np.float64)
    single = v.ndim == 2
    out = corr.carry(v[None] if single else v)
    out = np.asarray(out.detach().cpu().numpy() if hasattr(out, "detach") else out, np.float64)
    if out.shape[-2:] != (SMPL_VERTICES, 3):
        raise ValueError(f"the body-model bridge returned {list(out.shape)}, expected [B, {SMPL_VERTICES}, 3]")
    return out[0] if single else out


def etch_points(vertices: np.ndarray, faces: np.ndarray, num_points: int, seed: int) -> np.ndarray:
    """ETCH's input: ``trimesh.sample.sample_surface(scan, num_points, seed=seed + 15)`` on the uncleaned scan, float32."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, int(num_points), seed=int(seed) + ETCH_SEED_OFFSET)
    return np.asarray(pts, np.float32)
