"""Public fitting entry points: landmarks -> SMPL-X (``fast`` / ``paper``) and point clouds -> SMPL-X."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyOutput, BodyParams
from omnifit_data.body.surface import SurfacePoints, points_at
from omnifit_model.fitting import compiled as kernels
from omnifit_model.fitting.init import rigid_alignment, rigid_params, segment_init_with_state
from omnifit_model.fitting.jacobian import NUM_JOINTS, PoseState, SubsetKinematics, unpack_params
from omnifit_model.fitting.lm import LMOptions, levenberg_marquardt
from omnifit_model.fitting.paper import fit_paper
from omnifit_model.fitting.priors import Priors
from omnifit_model.fitting.result import FitResult
from omnifit_model.fitting.threads import scoped_threads

__all__ = ["fit_to_landmarks", "check_landmark_inputs"]

METHODS = ("fast", "paper")


def check_landmark_inputs(model: BodyModel, landmarks, landmark_ids, weights=None):
    """Validate and convert inputs; returns (targets BxMx3 float64, ids, weights BxM float64), ``ids`` a LongTensor [M]
    of vertex ids or, where ``landmark_ids`` are :class:`~omnifit_data.body.surface.SurfacePoints`, those."""
    if not isinstance(model, BodyModel):
        raise ValueError(f"body_model must be a BodyModel, got {type(model).__name__}")
    lm = _host_numpy(landmarks)  # the checks run in numpy (a fraction of torch's per-call cost)
    if lm.ndim == 2:
        lm = lm[None]
    if lm.ndim != 3 or lm.shape[-1] != 3:
        raise ValueError(f"landmarks must have shape [B, M, 3] (or [M, 3]), got {list(lm.shape)}")
    if lm.shape[0] == 0:
        raise ValueError("landmarks: the batch is empty (B = 0); give at least one body")
    if not (np.issubdtype(lm.dtype, np.floating) or lm.dtype in (np.int32, np.int64)):
        raise ValueError(f"landmarks must be numeric, got dtype {lm.dtype}")
    lm = lm.astype(np.float64)
    finite = np.isfinite(lm)
    if not finite.all():
        bad = int((~finite).any(-1).sum())
        raise ValueError(f"landmarks contain NaN or infinite values ({bad} landmark(s)); drop them or give them weight 0 with a finite placeholder")
    if isinstance(landmark_ids, SurfacePoints):
        if len(landmark_ids) != lm.shape[1]:
            raise ValueError(f"landmarks has {lm.shape[1]} points per body but the surface points are {len(landmark_ids)}; they must match")
        if len(landmark_ids) == 0:
            raise ValueError("landmark_ids is empty: need at least 3 landmarks")
        if landmark_ids.corners.min() < 0 or landmark_ids.max_index() >= model.num_vertices:
            raise ValueError(f"landmark surface points use vertices outside [0, {model.num_vertices}): they belong to another "
                             "body model (carry them over with omnifit_data.body.correspond.bridge)")
        ids = landmark_ids
    else:
        ids = np.asarray(landmark_ids.detach().cpu() if isinstance(landmark_ids, torch.Tensor) else landmark_ids)
        if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"landmark_ids must be a 1-D integer array, got shape {list(ids.shape)} dtype {ids.dtype}")
        if ids.size != lm.shape[1]:
            raise ValueError(f"landmarks has {lm.shape[1]} points per body but landmark_ids has {ids.size} ids; they must match")
        if ids.size == 0:
            raise ValueError("landmark_ids is empty: need at least 3 landmarks")
        if ids.min() < 0 or ids.max() >= model.num_vertices:
            raise ValueError(f"landmark_ids must lie in [0, {model.num_vertices}), got range [{ids.min()}, {ids.max()}]")
    B, M = lm.shape[:2]
    if weights is None:
        w = np.ones((B, M))
    else:
        w = _host_numpy(weights).astype(np.float64)
        if w.ndim == 1 and w.shape[0] == M:
            w = np.broadcast_to(w, (B, M)).copy()
        if tuple(w.shape) != (B, M):
            raise ValueError(f"weights must have shape [{B}, {M}] (or [{M}]), got {list(w.shape)}")
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError("weights must be finite and non-negative")
        if ((w > 0).sum(1) < 3).any():
            raise ValueError("weights: every body needs at least 3 landmarks with positive weight")
    dev = model.device
    if not isinstance(ids, SurfacePoints):
        ids = torch.from_numpy(ids.astype(np.int64)).to(dev)
    return torch.from_numpy(lm).to(dev), ids, torch.from_numpy(w).to(dev)


def _host_numpy(a) -> np.ndarray:
    """An array-like or tensor (any device, half precision too) as a numpy array."""
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu()
        if a.is_floating_point() and a.dtype not in (torch.float32, torch.float64):
            a = a.double()
        return a.numpy()
    return np.asarray(a)


def _kinematics(model: BodyModel, ids) -> SubsetKinematics:
    """SubsetKinematics for (model, ids), cached on the model (its set-up costs a few ms); ``ids`` a LongTensor of
    vertex ids or :class:`~omnifit_data.body.surface.SurfacePoints`."""
    cache = model.__dict__.setdefault("_omnifit_fit_kin", {})
    surface = isinstance(ids, SurfacePoints)
    key = b"s" + ids.key() if surface else ids.cpu().numpy().tobytes()
    kin = cache.get(key)
    if kin is None:
        if len(cache) > 8:
            cache.clear()
        kin = cache[key] = SubsetKinematics(model, ids if surface else ids.cpu().numpy())
    return kin


def _better_start(kin: SubsetKinematics, targets, w, xa: torch.Tensor, sta: PoseState, good_rms: float = 0.1):
    """Per body, whichever fits the landmarks better: the segment start ``xa`` [B,P] (already posed,
    ``sta``) or the rigid start (rest pose, one Kabsch; ties keep the rigid one). Where every body's
    segment start is already within ``good_rms`` metres rms of its landmarks (a rest-pose body cannot
    do much better) the rigid start is not even computed.
    Returns (x0 [B,P], its pose state); the rigid start is only posed where it wins."""
    tg = kin.to_slots(targets.to(kin.dtype))
    sw = kin.to_slots(w.to(kin.dtype).sqrt(), pad_zero=True)
    cost_a = kin.cost(sta, tg, sw)  # weighted sums of squares
    if bool((cost_a.numpy() <= good_rms**2 * w.numpy().sum(1)).all()):
        return xa, sta
    R, t, vb = rigid_alignment(kin, targets, w)
    better = cost_a < ((vb - targets).square().sum(-1) * w).sum(1).to(kin.dtype)
    if bool(better.all()):
        return xa, sta
    xb = rigid_params(kin, R, t)
    return torch.where(better[:, None], xa, xb), sta.where(better, kin.pose_state(xb))


def _finish(model: BodyModel, params: BodyParams, targets, ids, iterations, t0, method, converged=None, transforms=None,
            kin: SubsetKinematics | None = None, x: torch.Tensor | None = None) -> FitResult:
    """The FitResult of ``params``; with ``transforms`` (the solver's float64 forward kinematics of
    ``params``, ``LMOutput.transforms``) only the skinning runs on the full body: with ``kin`` and the
    packed ``x`` of a compiled solver (a model on the host without pose correctives), in the compiled
    kernel of :mod:`~omnifit_model.fitting.compiled`."""
    params = params.to(dtype=model.dtype, device=model.device)
    targets = targets.to(model.device)
    with torch.no_grad():
        if transforms is None:
            out = model(params)
        elif kin is not None and kin.compiled and model.posedirs is None and model.device.type == "cpu":
            out = _skin_compiled(model, x, transforms)
        else:
            out = model.forward_with_transforms(params, *transforms)
        res = (points_at(out.vertices, ids).to(targets.dtype) - targets).norm(dim=-1)
    converged = None if converged is None else converged.to(model.device)
    return FitResult(params, out.vertices, out.joints, res, iterations, time.perf_counter() - t0, method, converged)


def _skin_compiled(model: BodyModel, x: torch.Tensor, transforms) -> BodyOutput:
    """``model.forward_with_transforms`` of packed parameters ``x`` [B,P] (the solver's layout) by
    :func:`~omnifit_model.fitting.compiled.skin` (its layout cached on the model)."""
    lay = model.__dict__.get("_omnifit_skin_layout")
    if lay is None:
        lay = model._omnifit_skin_layout = kernels.skin_layout(*(a.detach().numpy() for a in (model.v_template, model.dirs, model.weights)))
    xn = x.numpy()
    verts = kernels.skin(lay, xn[:, 3 + 3 * NUM_JOINTS :], xn[:, :3], transforms[2].numpy())
    joints = transforms[1] + x[:, None, :3]
    return BodyOutput(vertices=torch.from_numpy(verts), joints=joints.to(model.dtype))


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
        from omnifit_model.fitting.global_scale import fit_with_global_scale

        return fit_with_global_scale(body_model, landmarks, landmark_ids, weights, method=method, priors=priors,
                                     options=options, init=init)
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if init not in ("segments", "rigid"):
        raise ValueError(f"init must be 'segments' or 'rigid', got {init!r}")
    targets, ids, w = check_landmark_inputs(body_model, landmarks, landmark_ids, weights)
    t0 = time.perf_counter()
    if method == "paper":
        with torch.enable_grad():
            params, steps = fit_paper(body_model, targets, ids, w)
        return _finish(body_model, params, targets, ids, steps, t0, "paper", torch.ones(targets.shape[0], dtype=torch.bool))
    priors = priors or Priors()
    options = options or LMOptions()
    with scoped_threads(options.threads):  # the caller's thread settings are restored on return
        return _fit_fast(body_model, targets, ids, w, priors, options, init, t0)


def _fit_fast(body_model, targets, ids, w, priors: Priors, options: LMOptions, init: str, t0: float) -> FitResult:
    """The ``fast`` method on checked inputs (see :func:`fit_to_landmarks`)."""
    kin = _kinematics(body_model, ids)
    targets, w = targets.cpu(), w.cpu()  # the solver runs on the host (numpy; see SubsetKinematics)
    parts = []
    for s in range(0, targets.shape[0], options.chunk):  # small chunks: the solver's working set stays in cache
        tg, wc = targets[s : s + options.chunk], w[s : s + options.chunk]
        # inference mode: no autograd bookkeeping at all (less per-op overhead than no_grad); the
        # full-body skinning runs outside it and _concat copies what is left into ordinary tensors
        with torch.inference_mode():
            if init == "segments":
                x0, state0 = _better_start(kin, tg, wc, *segment_init_with_state(kin, tg, wc))
            else:
                x0, state0 = rigid_params(kin, *rigid_alignment(kin, tg, wc)[:2]), None
            sol = levenberg_marquardt(kin, tg, wc, x0, priors, options, state0)
        parts.append(_finish(body_model, unpack_params(sol.x, kin.num_betas), tg, ids, sol.iterations, t0, "fast", sol.converged, sol.transforms,
                             kin, sol.x))
    return _concat(parts, t0)


def _concat(parts: list[FitResult], t0: float) -> FitResult:
    """One FitResult of the chunks' results (iterations: the most any chunk ran)."""
    if len(parts) == 1:
        p = parts[0]
        own = lambda t: t.clone() if t.is_inference() else t  # noqa: E731 - the solver's tensors come from inference mode
        return FitResult(BodyParams(**{f.name: own(getattr(p.params, f.name)) for f in dataclasses.fields(BodyParams)}),
                         own(p.vertices), own(p.joints), own(p.residuals), p.iterations, time.perf_counter() - t0,
                         p.method, own(p.converged))
    cat = torch.cat
    params = BodyParams(**{f.name: cat([getattr(p.params, f.name) for p in parts]) for f in dataclasses.fields(BodyParams)})
    return FitResult(params, cat([p.vertices for p in parts]), cat([p.joints for p in parts]), cat([p.residuals for p in parts]),
                     max(p.iterations for p in parts), time.perf_counter() - t0, parts[0].method, cat([p.converged for p in parts]))
