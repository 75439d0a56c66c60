"""Public fitting entry points: landmarks -> SMPL-X (``fast`` / ``paper``, at the landmarks' scale or with one
global scale per body).

The fit at the landmarks' own scale is :mod:`~omnifit_model.fitting.fixed_scale`, the global scale
:mod:`~omnifit_model.fitting.global_scale`, the input checks :mod:`~omnifit_model.fitting.inputs`; this
module is above all three (docs/architecture.md).
"""

from __future__ import annotations

from omnifit_data.body.model import BodyModel
from omnifit_model.fitting.fixed_scale import fit_fixed_scale
from omnifit_model.fitting.global_scale import fit_with_global_scale
from omnifit_model.fitting.inputs import check_landmark_inputs
from omnifit_model.fitting.lm import LMOptions
from omnifit_model.fitting.priors import Priors
from omnifit_model.fitting.result import FitResult

__all__ = ["fit_to_landmarks", "check_landmark_inputs"]


def fit_to_landmarks(
    body_model: BodyModel,
    landmarks,
    landmark_ids,
    weights=None,
    method: str = "fast",
    priors: Priors | None = None,
    options: LMOptions | None = None,
    init: str = "segments",
    solve_scale: bool = False,
) -> FitResult:
    """Fit SMPL-X parameters to landmark positions.

    Args:
        body_model: any SMPL-X-layout model (open, real SMPL-X, the tiny fixture).
        landmarks: BxMx3 (or Mx3) target positions, metres, finite.
        landmark_ids: what the landmarks are on the body: M vertex ids, or
            :class:`~omnifit_data.body.surface.SurfacePoints` (M points inside triangles: a face's corners and
            barycentric weights, e.g. landmarks carried over from another body model by
            :func:`omnifit_data.body.correspond.bridge`). Vertex ids are the special case; both run the same solver
            (a surface point is skinned with its corners' interpolated template, shape and skinning rows) and the
            returned residuals are the exact distances to the points on the posed mesh.
        weights: optional BxM (or M) non-negative weights; 0 ignores a landmark
            (partial views), fractional values express confidence.
        method: ``"fast"`` (Levenberg-Marquardt on the landmark subset, analytic
            Jacobian, Kabsch start) or ``"paper"`` (the published Adam schedule).
        priors: weak priors for ``fast`` (default :class:`Priors`: noise-scaled priors that vanish
            on exact landmarks); ignored by ``paper``.
        options: solver settings for ``fast`` (default :class:`LMOptions`: a Geman-McClure data term
            at 5 cm, which makes far-off landmarks count little; ``LMOptions(robust="none")`` for
            plain least squares; one thread inside the call, the caller's settings restored after).
        init: ``fast`` start: ``"segments"`` (default: per body, the better of a per-segment
            Kabsch start and a rigid one) or ``"rigid"`` (one Kabsch of the whole rest-pose
            landmark set).
        solve_scale: also solve one global scale ``s`` per body, ``landmarks ~ s * body(params)``
            (landmarks of unknown units or size; see :mod:`~omnifit_model.fitting.global_scale`):
            the result's ``scale`` [B] is ``s`` and its body is the metric one (``landmarks / s``).
    Returns:
        FitResult with residuals = landmark distances [B,M] in metres.
    """
    if solve_scale:
        return fit_with_global_scale(body_model, landmarks, landmark_ids, weights, method=method, priors=priors,
                                     options=options, init=init)
    return fit_fixed_scale(body_model, landmarks, landmark_ids, weights, method=method, priors=priors, options=options,
                           init=init)
