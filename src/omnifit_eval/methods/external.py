"""``external``: a folder of someone else's predictions, validated before it is scored.

Layout: one ``.npz`` per sample id, ``PRED_DIR/<id>.npz`` (an id with ``/`` is a sub-folder path),
holding either

* ``vertices`` [V,3] (V = the split's body model's vertex count) and optionally ``joints`` [55,3]
  (computed from the vertices with the model's ``J_regressor`` when absent), or
* SMPL-X parameters with flat keys (``betas``, ``global_orient`` [3], ``body_pose`` [63],
  ``left_hand_pose`` / ``right_hand_pose`` [45], ``jaw_pose``, ``leye_pose``, ``reye_pose``,
  ``expression``, ``transl``), posed with the split's body model.

Everything is in metres. :func:`validate_predictions` checks every id of the split is present,
every array's shape, that values are finite and that the body's extent is plausible in metres
(:data:`EXTENT_RANGE_M`: a millimetre or centimetre submission is caught), and lists every problem
at once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from omnifit_eval.methods.base import Method, Prediction

__all__ = ["ExternalPredictions", "validate_predictions", "load_prediction", "EXTENT_RANGE_M"]

#: the largest side of a body's bounding box, metres (a child crouching .. a tall adult with raised arms)
EXTENT_RANGE_M = (0.3, 3.0)
PARAM_KEYS = ("betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose",
              "leye_pose", "reye_pose", "expression", "transl")


def prediction_path(folder: Path, sample_id: str) -> Path:
    return Path(folder) / f"{sample_id}.npz"


def _read(path: Path) -> dict[str, np.ndarray]:
    from omnifit_data.npz import read_npz

    return read_npz(path)


def _check(sample_id: str, arrays: dict[str, np.ndarray], num_vertices: int) -> list[str]:
    """Problems of one prediction file (empty: fine)."""
    probs = []
    if "vertices" in arrays:
        v = arrays["vertices"]
        if v.shape != (num_vertices, 3):
            probs.append(f"{sample_id}: field 'vertices' has shape {list(v.shape)}, expected [{num_vertices}, 3]")
        elif not np.issubdtype(v.dtype, np.number) or not np.isfinite(v).all():
            probs.append(f"{sample_id}: field 'vertices' contains NaN or infinite values")
        else:
            ext = float((v.max(0) - v.min(0)).max())
            lo, hi = EXTENT_RANGE_M
            if not lo <= ext <= hi:
                unit = " (looks like millimetres)" if ext > 300 else " (looks like centimetres)" if ext > 30 else ""
                probs.append(f"{sample_id}: field 'vertices' spans {ext:.4g} units, expected a body of "
                             f"{lo}-{hi} m{unit}: predictions must be in metres")
        if "joints" in arrays:
            j = arrays["joints"]
            if j.shape != (55, 3):
                probs.append(f"{sample_id}: field 'joints' has shape {list(j.shape)}, expected [55, 3]")
            elif not np.isfinite(j).all():
                probs.append(f"{sample_id}: field 'joints' contains NaN or infinite values")
    elif any(k in arrays for k in PARAM_KEYS):
        from omnifit_data.body.params import BodyParams

        try:
            BodyParams.from_numpy(arrays, source=sample_id)
        except ValueError as e:
            probs.append(str(e))
        t = arrays.get("transl")
        if t is not None and np.isfinite(t).all() and float(np.abs(t).max()) > 100:
            probs.append(f"{sample_id}: field 'transl' is {float(np.abs(t).max()):.4g} from the origin: translations must be in metres")
    else:
        probs.append(f"{sample_id}: no 'vertices' and no SMPL-X parameters (keys: {sorted(arrays)})")
    return probs


def validate_predictions(folder, split, num_vertices: int) -> list[str]:
    """Every problem of a prediction folder against a split (empty list: valid)."""
    folder = Path(folder)
    if not folder.is_dir():
        return [f"{folder}: prediction folder not found"]
    probs = []
    for sid in split.ids():
        p = prediction_path(folder, sid)
        if not p.is_file():
            probs.append(f"{sid}: missing ({p.name} not found)")
            continue
        try:
            arrays = _read(p)
        except Exception as e:  # noqa: BLE001 - any unreadable file is one listed problem
            probs.append(f"{sid}: {e}")
            continue
        probs.extend(_check(sid, arrays, num_vertices))
    return probs


def load_prediction(folder, sample_id: str, body_model) -> Prediction:
    """The Prediction of one (validated) file: vertices given, or the parameters posed."""
    arrays = _read(prediction_path(folder, sample_id))
    if "vertices" in arrays:
        v = arrays["vertices"].astype(np.float32)
        if "joints" in arrays:
            j = arrays["joints"].astype(np.float32)
        else:
            jr = body_model.J_regressor.detach().cpu().double().numpy()
            j = (jr @ v.astype(np.float64)).astype(np.float32)
        return Prediction(v, j, None, float(arrays.get("seconds", 0.0)))
    from omnifit_data.body.params import BodyParams

    p = BodyParams.from_numpy(arrays, body_model.num_betas, body_model.num_expression, source=sample_id, dtype=body_model.dtype)
    with torch.no_grad():
        out = body_model(p)
    return Prediction(out.vertices[0].float().numpy(), out.joints[0].float().numpy(),
                      {k: v[0] for k, v in p.to_numpy().items()}, float(arrays.get("seconds", 0.0)))


class ExternalPredictions(Method):
    """Options: ``folder`` (the predictions), ``label`` (the submission's name)."""

    name = "external"
    version = "1"
    batch_size = 64
    valid_options = ("folder", "label")

    def __init__(self, body_model, folder, label: str = "external", **options):
        super().__init__(body_model, folder=str(folder), label=label, **options)
        self.folder = Path(folder)
        self.name = f"external:{label}" if label != "external" else "external"

    def validate(self, split) -> None:
        """Raise ValueError listing every problem of the folder (nothing when it is valid)."""
        probs = validate_predictions(self.folder, split, self.model.num_vertices)
        if probs:
            lines = "\n  - ".join(probs)
            raise ValueError(f"{self.folder}: {len(probs)} problem(s) in the submission for split {split.name}:\n  - {lines}")

    def config(self):
        from omnifit_data.body.fileio import sha256_file

        cfg = super().config()
        cfg["name"] = self.name
        files = sorted(self.folder.rglob("*.npz"))
        cfg["files_sha256"] = [sha256_file(p)[:16] for p in files]
        return cfg

    def predict(self, samples, split):
        return [load_prediction(self.folder, s.id, self.model) for s in samples]
