"""SMPL-X-layout body models: parameters, skinning, regions, landmarks.

This package depends on nothing else of OmniFit (but :mod:`omnifit_data.lazy`, which imports only the
standard library and builds this front; docs/architecture.md, checked by ``lint-imports``). Its names
load on first use (PEP 562), so importing a torch-free part (``fileio``, ``modelfile``,
``registry.resolve_model_path``) or a command module does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from omnifit_data.lazy import lazy_front

_LAZY = {
    "LandmarkSet": "landmarks",
    "select_landmarks": "landmarks",
    "BodyModel": "model",
    "BodyOutput": "params",
    "BodyParams": "params",
    "REGION_NAMES": "regions",
    "REGION_RULE": "regions",
    "Regions": "regions",
    "OPEN_MODEL_PATH": "registry",
    "load_body_model": "registry",
    "JOINT_NAMES": "skeleton",
    "PARENTS": "skeleton",
}

__all__ = [
    "BodyModel",
    "BodyOutput",
    "BodyParams",
    "JOINT_NAMES",
    "LandmarkSet",
    "OPEN_MODEL_PATH",
    "PARENTS",
    "REGION_NAMES",
    "REGION_RULE",
    "Regions",
    "load_body_model",
    "select_landmarks",
]

if TYPE_CHECKING:
    from omnifit_data.body.landmarks import LandmarkSet, select_landmarks
    from omnifit_data.body.model import BodyModel
    from omnifit_data.body.params import BodyOutput, BodyParams
    from omnifit_data.body.regions import REGION_NAMES, REGION_RULE, Regions
    from omnifit_data.body.registry import OPEN_MODEL_PATH, load_body_model
    from omnifit_data.body.skeleton import JOINT_NAMES, PARENTS

__getattr__, __dir__ = lazy_front(__name__, _LAZY)
