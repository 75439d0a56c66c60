"""The landmark fit at the landmarks' own scale (metres): the start, the solver and the result.

:func:`fit_fixed_scale` is :func:`~omnifit_model.fitting.api.fit_to_landmarks` without ``solve_scale``;
:mod:`~omnifit_model.fitting.global_scale` calls it for every candidate scale and the entry point
(:mod:`~omnifit_model.fitting.api`) for the rest, so neither imports the other back.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyOutput, BodyParams
from omnifit_data.body.surface import SurfacePoints, points_at
from omnifit_model.fitting import kernels
from omnifit_model.fitting.inputs import check_landmark_inputs
from omnifit_model.fitting.jacobian import NUM_JOINTS, PoseState, SubsetKinematics, unpack_params
from omnifit_model.fitting.lm import LMOptions, levenberg_marquardt
from omnifit_model.fitting.paper import fit_paper
from omnifit_model.fitting.priors import Priors
from omnifit_model.fitting.result import FitResult
from omnifit_model.fitting.starts import rigid_alignment, rigid_params, segment_init_with_state
from omnifit_model.fitting.threads import scoped_threads

__all__ = ["METHODS", "fit_fixed_scale"]

METHODS = ("fast", "paper")


def fit_fixed_scale(body_model: BodyModel, landmarks, landmark_ids, weights=None, method: str = "fast",
                    priors: Priors | None = None, options: LMOptions | None = None, init: str = "segments") -> FitResult:
    """:func:`~omnifit_model.fitting.api.fit_to_landmarks` at the landmarks' own scale (its arguments but ``solve_scale``)."""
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
    kernel of :mod:`~omnifit_model.fitting.kernels`."""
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
    :func:`~omnifit_model.fitting.kernels.skin` (its layout cached on the model)."""
    lay = model.__dict__.get("_omnifit_skin_layout")
    if lay is None:
        lay = model._omnifit_skin_layout = kernels.skin_layout(*(a.detach().numpy() for a in (model.v_template, model.dirs, model.weights)))
    xn = x.numpy()
    verts = kernels.skin(lay, xn[:, 3 + 3 * NUM_JOINTS :], xn[:, :3], transforms[2].numpy())
    joints = transforms[1] + x[:, None, :3]
    return BodyOutput(vertices=torch.from_numpy(verts), joints=joints.to(model.dtype))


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
