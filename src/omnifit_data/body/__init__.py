"""SMPL-X-layout body models: parameters, skinning, regions, landmarks.

This package depends on nothing else of OmniFit.
"""

from omnifit_data.body.landmarks import LandmarkSet, select_landmarks
from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyOutput, BodyParams
from omnifit_data.body.regions import REGION_NAMES, REGION_RULE, Regions
from omnifit_data.body.registry import OPEN_MODEL_PATH, load_body_model
from omnifit_data.body.skeleton import JOINT_NAMES, PARENTS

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
