"""Where the user's licence-restricted body-model files are: SMPL-X per gender, SMPL per gender.

The folder (``body_models=``, default ``$OMNIFIT_BODY_MODELS``) follows the smplx package's layout::

    {folder}/smplx/SMPLX_{MALE,FEMALE,NEUTRAL}.{npz,pkl}      (or the files directly in {folder})
    {folder}/smpl/SMPL_{MALE,FEMALE,NEUTRAL}.pkl              the smplx package's names
    {folder}/smpl/basicModel_f_lbs_10_207_0_v1.0.0.pkl        the SMPL v1.0.0 release (the male file is
    {folder}/smpl/basicmodel_m_lbs_10_207_0_v1.0.0.pkl        spelt lower-case: basicmodel_m_...)
    {folder}/smpl/basicModel_neutral_lbs_10_207_0_v1.0.0.pkl
    {folder}/smpl/{male,female,neutral}/model.pkl             PTF's layout (body_models/smpl/male/model.pkl)

A gendered request falls back to the neutral file only with ``neutral=True`` in the answer, so the
caller can say so in the split's notes.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

__all__ = ["ENV_VAR", "GENDERS", "FoundModel", "body_models_folder", "parse_gender", "find_smplx", "find_smpl"]

ENV_VAR = "OMNIFIT_BODY_MODELS"
GENDERS = ("male", "female", "neutral")


@dataclasses.dataclass(frozen=True)
class FoundModel:
    """A model file found for a gender: ``neutral`` is True where the neutral file stands in for a gendered one."""

    path: Path
    gender: str
    neutral: bool


def body_models_folder(folder=None) -> Path | None:
    """``folder``, else ``$OMNIFIT_BODY_MODELS``, else None."""
    if folder is not None:
        return Path(folder).expanduser()
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else None


def parse_gender(value, path, field: str = "gender") -> str:
    """'male' | 'female' | 'neutral' from a str, bytes, a 0-d array or ETCH's int (0 female, 1 male)."""
    import numpy as np

    v = value
    if isinstance(v, np.ndarray):
        v = v.reshape(-1)[0] if v.size == 1 else v
        v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, bytes | bytearray):
        v = bytes(v).decode("latin1")
    if isinstance(v, bool):
        v = None
    if isinstance(v, int | np.integer):
        v = {0: "female", 1: "male"}.get(int(v), v)
    if isinstance(v, str) and v.strip().lower() in GENDERS:
        return v.strip().lower()
    raise ValueError(f"{path}: field '{field}' must be 'male', 'female' or 'neutral' (str or bytes), got {value!r}")


def _first(cands: list[Path]) -> Path | None:
    return next((c for c in cands if c.is_file()), None)


def find_smplx(folder, gender: str) -> tuple[FoundModel | None, list[Path]]:
    """The SMPL-X file of ``gender`` in ``folder`` (or its neutral stand-in), and every path tried."""
    folder = Path(folder)
    tried: list[Path] = []
    for g in ([gender, "neutral"] if gender != "neutral" else ["neutral"]):
        cands = [d / f"SMPLX_{g.upper()}.{ext}" for d in (folder / "smplx", folder) for ext in ("npz", "pkl")]
        tried += cands
        hit = _first(cands)
        if hit is not None:
            return FoundModel(hit, gender, g != gender), tried
    return None, tried


def _smpl_names(g: str) -> list[str]:
    c = g[0] if g != "neutral" else "neutral"
    return [f"SMPL_{g.upper()}.pkl", f"SMPL_{g.upper()}.npz",
            *(f"basic{m}_{c}_lbs_10_207_0_v{v}.pkl" for v in ("1.0.0", "1.1.0") for m in ("Model", "model")),
            f"{g}/model.pkl", f"{g}/model.npz"]


def find_smpl(location, gender: str) -> tuple[FoundModel | None, list[Path]]:
    """The SMPL file of ``gender``: ``location`` is a file (used for every gender), a folder holding the
    files (or a ``smpl/`` folder); returns the neutral stand-in only marked as such, and every path tried."""
    p = Path(location).expanduser()
    if p.is_file():
        return FoundModel(p, gender, False), [p]
    tried: list[Path] = []
    for g in ([gender, "neutral"] if gender != "neutral" else ["neutral"]):
        cands = [d / n for d in (p, p / "smpl") for n in _smpl_names(g)]
        tried += cands
        hit = _first(cands)
        if hit is not None:
            return FoundModel(hit, gender, g != gender), tried
    return None, tried
