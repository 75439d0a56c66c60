"""Batched Levenberg-Marquardt on the landmark subset, with the analytic LBS Jacobian.

Cost per body (packed parameters ``x``, see :mod:`omnifit_model.fitting.jacobian`):

    C(x) = sum_i w_i rho(|v_i(x) - y_i|^2) / sum_i w_i  +  priors(x)

``rho`` is the robust kernel of :mod:`omnifit_model.fitting.robust` (``LMOptions.robust``, by default
Geman-McClure at ``robust_scale``), minimised by iteratively reweighted least squares inside the LM:
every linearisation weighs landmark i by ``w_i rho'(r_i^2)`` (a landmark far off, a prediction on the
wrong finger, counts little), and every accept/reject test compares the robust costs themselves.
On exact landmarks the residuals go to zero, the IRLS weights to one, and the fit is the
least-squares one. The noise-scaled priors (:mod:`omnifit_model.fitting.priors`) get their weights
from the data cost of the same linearisation.

Each iteration builds the normal equations ``H = J^T W J``, ``g = J^T W r``
(accumulated in ``SubsetKinematics.ne_dtype``, float32 by default; the cost stays float64)
with the pose in world-frame increments (no left Jacobian of the axis-angles), solves
``(H + mu * (diag H + eps)) dx = -g`` by a Cholesky factorisation per body (LAPACK on the
host; ``LMOptions.solve_dtype``, float32 by default: an inexact step only, the cost and the
acceptance test stay float64) and maps the pose increments back to axis-angle changes.
A step is kept for a body when it lowers that body's cost (then ``mu`` shrinks),
otherwise ``mu`` grows and the old linearisation is reused; the exception is the start's
least-squares linearisation: when its step fails the robust test (outliers pulled it), the body is
linearised again at the same point with the robust weights (the priors still off), ``mu`` unchanged.
Bodies stop once an accepted step from a robust linearisation lowers their cost by less than ``tol``
times the cost itself (on noisy landmarks the cost levels off at the noise floor, which no absolute
tolerance reaches; a least-squares step can gain little on the robust cost while the robust steps
still gain much, so it never ends a fit on this test), or their cost falls below ``abs_tol`` (exact
landmarks); the loop ends when every body has stopped or after ``max_iters``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.linalg import lapack

from omnifit_model.fitting import robust as rk
from omnifit_model.fitting.jacobian import SubsetKinematics, numpy_dtype
from omnifit_model.fitting.priors import Priors, add_priors, noise_level, noise_precision

__all__ = ["LMOptions", "LMOutput", "levenberg_marquardt"]


@dataclasses.dataclass(frozen=True)
class LMOptions:
    """Solver settings.

    Attributes:
        max_iters: iteration cap.
        tol: stop a body when an accepted step lowers its cost by less than this fraction of the
            cost, or when a step is rejected although the quadratic model promised less than
            that. 3e-2, measured in ``benchmarks/bench_fitting.py`` (the sweep of BENCHMARKS.md): on
            noisy landmarks the later steps only fit the noise; against 1e-2 it saves about one
            iteration in five at sigma = 1 cm (batch 1: 4.0 -> 3.25 on average) for a V2V 0.002 cm
            higher, and 0.005 cm higher with 20 % outliers (the least-squares start no longer stops
            a fit early: 0.765 cm before that rule); exact landmarks end at the same 0.006 cm.
        abs_tol: stop a body when its cost (weighted mean squared distance, m^2) is below
            this (1e-8: 0.1 mm rms; on exact landmarks the last step then typically lands at
            10-60 micrometres rms, a V2V of about 0.006 cm).
        step_tol: stop a body when no parameter moved more than this in an accepted step.
        mu0: initial damping.
        eps: absolute floor of the damped diagonal (keeps unobserved parameters fixed).
        floor: relative floor of the damped diagonal (times its mean), so that weakly
            observed parameters (expression, eyes, finger twists) cannot take huge steps.
            With ``mu0 = 1e-6`` and ``floor = 0.1`` well-observed parameters take nearly
            Gauss-Newton steps from the first iteration (5 instead of 6-7 iterations on
            exact landmarks) while weakly observed ones stay damped (one-sided inputs).
        max_step: optional cap (radians) on any non-root joint's axis-angle change per step.
        chunk: bodies solved together by :func:`~omnifit_model.fitting.api.fit_to_landmarks`
            (larger batches are cut into chunks of this many): the solver's intermediates of
            16 bodies stay in the CPU caches (about 1.1x faster per body than one chunk of 64
            and than chunks of 8, whose per-iteration overhead weighs more).
        solve_dtype: dtype of the damped factorisation and solve. float32 (about twice as
            fast) only makes each step slightly inexact: the cost and the acceptance test
            stay float64, so a step is only kept when it truly lowers the cost.
        robust: robust kernel of the data term, one of :data:`omnifit_model.fitting.robust.KERNELS`
            (``"none"``: plain least squares).
        robust_scale: the kernel's scale in metres: landmarks much closer than this count as in
            least squares, much farther ones hardly at all (Geman-McClure).
        threads: threads of torch and of the BLAS / LAPACK pools while the fit runs (set inside
            the call and restored after it); ``None`` leaves the process's settings alone. The solver
            works on many small arrays, where more threads only add synchronisation: one thread is
            the fastest at every batch size measured (``benchmarks/bench_fitting.py``).
    """

    max_iters: int = 30
    tol: float = 3e-2
    abs_tol: float = 1e-8
    step_tol: float = 1e-7
    mu0: float = 1e-6
    eps: float = 1e-9
    floor: float = 0.1
    max_step: float | None = None
    chunk: int = 16
    solve_dtype: torch.dtype = torch.float32
    robust: str = "geman_mcclure"
    robust_scale: float = 0.05
    threads: int | None = 1

    def __post_init__(self) -> None:
        rk.check_kernel(self.robust, self.robust_scale)
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1):
            raise ValueError(f"LMOptions.threads must be None or a positive integer, got {self.threads!r}")
        for f in ("max_iters", "chunk"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"LMOptions.{f} must be a positive integer, got {v!r}")
        if self.solve_dtype not in (torch.float32, torch.float64):
            raise ValueError(f"LMOptions.solve_dtype must be torch.float32 or torch.float64, got {self.solve_dtype!r}")
        for f in ("tol", "abs_tol", "step_tol", "mu0", "eps", "floor"):
            v = getattr(self, f)
            if not (isinstance(v, int | float) and 0 <= v < float("inf")):
                raise ValueError(f"LMOptions.{f} must be a finite non-negative number, got {v!r}")


@dataclasses.dataclass
class LMOutput:
    """x: BxP solution; cost: B final costs; iterations: iterations run; converged: B bools;
    transforms: the forward kinematics of ``x`` (local rotations Bx55x3x3, posed joints Bx55x3
    without translation, rest-to-posed transforms Bx55x3x4: the arguments of
    ``BodyModel.forward_with_transforms``)."""

    x: torch.Tensor
    cost: torch.Tensor
    iterations: int
    converged: torch.Tensor
    transforms: tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def levenberg_marquardt(
    kin: SubsetKinematics,
    targets: torch.Tensor,
    weights: torch.Tensor,
    x0: torch.Tensor,
    priors: Priors | None = None,
    options: LMOptions | None = None,
    state0=None,
) -> LMOutput:
    """Fit packed parameters to landmark targets.

    Only bodies still running are evaluated: converged bodies leave the working set,
    and a rejected step costs one forward pass (the normal equations are rebuilt
    only where a step was accepted).

    Args:
        kin: subset kinematics of the landmark vertices.
        targets: BxMx3 landmark positions, metres.
        weights: BxM non-negative per-landmark weights (zero: ignore that landmark).
        x0: BxP initial packed parameters.
        priors: weak priors.
        options: solver settings.
        state0: optional ``kin.pose_state(x0)`` when the caller already has it.
    """
    priors = priors if priors is not None else Priors()
    options = options if options is not None else LMOptions()
    x = x0.clone()
    B, P = x.shape
    w = weights.clamp_min(0)
    norm = w.sum(1).clamp_min(1e-12)
    tg = kin.to_slots(targets.to(kin.dtype))
    sw = kin.to_slots((w / norm[:, None]).sqrt().to(kin.dtype), pad_zero=True)  # cost = weighted mean
    wn = sw.double().square().numpy()  # BxL normalised weights, slot order (padding: 0)
    kernel, scale = options.robust, options.robust_scale
    prec = noise_precision(priors, kin.num_betas, kin.num_expression).to(x.dtype) if priors.noise_active else None
    observed = (w > 0).sum(1).to(torch.float64).numpy()
    data = np.zeros(B)  # the data part of each body's cost at its linearisation (abs_tol applies to it alone)

    def data_cost(state, idx, everyone):
        """B robust data costs and the BxL squared residuals of a pose state."""
        r2 = kin.squared_residuals(state, _take(tg, idx, everyone))
        return (wn[idx.numpy()] * rk.rho(kernel, r2, scale)).sum(1), r2

    def linearise(idx, xs, state, first=False, robust=None, known=None):
        """The normal equations of bodies ``idx``: ``first``: at the start (no noise-scaled priors yet);
        ``robust``: with the IRLS weights (default: not at the start); ``known``: ``data_cost`` of ``state``
        when the caller has it."""
        everyone = idx.numel() == B
        c, r2 = data_cost(state, idx, everyone) if known is None else known
        swl = _take(sw, idx, everyone)
        # IRLS: each landmark weighed by rho'(r^2) at this linearisation; the first step (from the start, whose
        # misfit is not noise) takes the least-squares weights, the accept test the robust cost all the same
        if kernel != "none" and (not first if robust is None else robust):
            swl = torch.from_numpy(np.sqrt(wn[idx.numpy()] * rk.irls_weight(kernel, r2, scale))).to(kin.dtype)
        _, H, g, Minv = kin.normal_equations_slots(xs, _take(tg, idx, everyone), swl, state)
        c = torch.from_numpy(c)
        data[idx.numpy()] = c.numpy()
        # the start's misfit is not noise either: the noise-scaled priors join from the first relinearisation on
        D = None if prec is None else torch.from_numpy(noise_level(c.numpy(), observed[idx.numpy()], priors.noise_floor))[:, None].to(x.dtype) * (prec * 0.0 if first else prec)
        if _priors_act(priors, D):
            c = c + add_priors(xs, priors, H, g, Minv, D)
        return c, H, g, Minv, D

    all_idx = torch.arange(B, device=x.device)
    state = state0 if state0 is not None else kin.pose_state(x)
    fk = [state.rot.clone(), state.P.clone(), state.rel.clone()]  # forward kinematics of x, kept in step with it
    cost_t, H, g, Minv, D = linearise(all_idx, x, state, first=True)
    # the per-body bookkeeping (costs, damping, decisions) is a handful of numbers: kept in numpy,
    # which costs a fraction of the same logic in small torch ops
    cost = cost_t.detach().double().cpu().numpy().copy()
    mu = np.full(B, options.mu0)
    done = data < options.abs_tol
    lsq = np.full(B, kernel != "none")  # the body's linearisation is the start's least-squares one (not the robust one)
    it = 0
    for it in range(1, options.max_iters + 1):
        act_np = np.flatnonzero(~done)
        if act_np.size == 0:
            it -= 1
            break
        everyone = act_np.size == B
        act = all_idx if everyone else torch.from_numpy(act_np).to(x.device)
        mua = mu[act_np]
        ga, Ha = _take(g, act, everyone), _take(H, act, everyone)
        sw_ = _damped_solve(Ha, ga, mua, options, options.solve_dtype)  # BxP, world-frame pose increments
        step = kin.params_step(sw_.to(x.dtype), _take(Minv, act, everyone))  # -> axis-angle changes
        if options.max_step is not None:
            big = step[:, 6:168].abs().amax(1) / options.max_step
            step = step / big.clamp_min(1.0)[:, None]
        x_new = _take(x, act, everyone) + step
        st_new = kin.pose_state(x_new)
        dn, r2n = data_cost(st_new, act, everyone)
        c_new = torch.from_numpy(dn).to(x.dtype)
        Da = None if D is None else _take(D, act, everyone)
        if _priors_act(priors, Da):
            c_new = c_new + add_priors(x_new, priors, diag=Da)
        cn, smax = torch.stack([c_new, step.abs().amax(1)]).double().cpu().numpy()
        ca = cost[act_np]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(cn) & (cn < ca)
        rel = (ca - np.where(ok, cn, ca)) / np.maximum(ca, 1e-300)
        lsa = lsq[act_np]
        # a small decrease only ends the fit after a robust linearisation: the start's least-squares step
        # can gain little on the robust cost (outliers pull it) while the robust steps still gain much
        fin = ok & (((rel < options.tol) & ~lsa) | (dn < options.abs_tol) | (smax < options.step_tol))
        # a rejected least-squares step: linearise again at the same point with the robust weights
        redo = ~ok & lsa
        # a rejected step whose promised decrease is already below tol: nothing left to gain (the
        # noise floor of noisy landmarks, where a float32 step cannot improve the float64 cost)
        flat = np.zeros_like(ok)
        if not ok.all():
            flat = ~ok & ~redo & (_predicted_decrease(Ha, ga, sw_) < options.tol * ca)
        full = ok & ~fin
        nok, nfull = int(ok.sum()), int(full.sum())
        if nok == B:  # every body took its step: no scatter
            x = x_new
            fk = [st_new.rot, st_new.P, st_new.rel]
        elif nok:
            okt = torch.from_numpy(ok).to(x.device)
            oi = act[okt]
            x[oi] = x_new[okt]
            for buf, new in zip(fk, (st_new.rot, st_new.P, st_new.rel)):
                buf[oi] = new[okt]
        if nfull == B:
            cost_t, H, g, Minv, D = linearise(all_idx, x, st_new, known=(dn, r2n))
            cost = cost_t.detach().double().cpu().numpy().copy()
        elif nfull:
            fullt = torch.from_numpy(full).to(x.device)
            fi = act[fullt]
            c2, H2, g2, M2, D2 = linearise(fi, x[fi], st_new if nfull == act_np.size else st_new.select(fullt), known=(dn[full], r2n[full]))
            cost[act_np[full]] = c2.detach().double().cpu().numpy()
            H[fi], g[fi], Minv[fi] = H2, g2, M2
            if D is not None:
                D[fi] = D2
        if redo.any():
            rt = torch.from_numpy(redo).to(x.device)
            ri = act[rt]
            # still no priors: their weights follow the data cost, and the start's misfit is not noise
            c2, H2, g2, M2, D2 = linearise(ri, x[ri], kin.pose_state(x[ri], fk[0][ri]), first=True, robust=True)
            cost[act_np[redo]] = c2.detach().double().cpu().numpy()
            H[ri], g[ri], Minv[ri] = H2, g2, M2
            if D is not None:
                D[ri] = D2
        lsq[act_np[full | redo]] = False
        cost[act_np[fin]] = cn[fin]
        mu[act_np] = np.where(full, np.maximum(mua / 3.0, 1e-12), np.where(ok | redo, mua, mua * 4.0))
        done[act_np] = fin | flat | (mu[act_np] > 1e12)
    return LMOutput(x=x, cost=torch.from_numpy(cost).to(device=x.device, dtype=x.dtype), iterations=it,
                    converged=torch.from_numpy(done).to(x.device), transforms=tuple(fk))


def _priors_act(priors: Priors, D: torch.Tensor | None) -> bool:
    """Whether any prior term is non-zero: a fixed prior, or a noise-scaled weight ``D`` [B,P] above 0 (on exact
    landmarks every body is below the noise floor, and adding zero terms would only cost time)."""
    return priors.active or (D is not None and bool(D.numpy().any()))


def _take(a: torch.Tensor, idx: torch.Tensor, everyone: bool) -> torch.Tensor:
    """``a[idx]`` along the batch dimension, without a copy when ``idx`` is every body in order."""
    return a if everyone else a[idx]


def _predicted_decrease(H: torch.Tensor, g: torch.Tensor, s: torch.Tensor) -> np.ndarray:
    """B decreases ``-g.s - s^T H s / 2`` that the quadratic model promises for steps ``s`` [B,P]."""
    s64, g64 = s.double(), g.double()
    Hs = (H.double() @ s64.unsqueeze(-1)).squeeze(-1)
    return (-(g64 * s64).sum(1) - 0.5 * (s64 * Hs).sum(1)).cpu().numpy()


def _damped_solve(H: torch.Tensor, g: torch.Tensor, mu: np.ndarray, options: LMOptions, dtype=None) -> torch.Tensor:
    """Steps ``s`` [B,P] with ``(H + mu * (max(diag H, floor * mean diag H) + eps)) s = -g``.

    ``H`` BxPxP symmetric positive semi-definite, ``g`` BxP (host tensors), ``mu`` B damping (numpy).
    Where a matrix is not numerically positive definite its damped diagonal is raised by ten times
    the damped diagonal (up to 20 times). ``dtype``: factorisation dtype, float32 or float64
    (default: that of ``H``). The matrices go to LAPACK one at a time (``potrf``/``potrs``: about 1.5x
    faster at 16 x 194 x 194 than torch's batched Cholesky, which also clears each factor's upper
    triangle, and as fast for one matrix)."""
    nd = numpy_dtype(dtype or H.dtype)
    Hn = H.numpy()
    diag = np.diagonal(Hn, axis1=-2, axis2=-1)
    dd = np.maximum(diag, options.floor * diag.mean(1, keepdims=True)) + options.eps  # BxP
    A = Hn.astype(nd)  # a copy
    A.reshape(A.shape[0], -1)[:, :: A.shape[-1] + 1] += (mu[:, None] * dd).astype(nd)
    return _lapack_solve(A, -g.numpy().astype(nd), (dd * 10.0).astype(nd))


_LAPACK = {np.dtype(np.float32): ("spotrf", "spotrs"), np.dtype(np.float64): ("dpotrf", "dpotrs")}


def _lapack_solve(An: np.ndarray, bn: np.ndarray, en: np.ndarray) -> torch.Tensor:
    """Cholesky solves of the batch ``An`` [B,P,P] with right-hand sides [B,P] (numpy);
    a matrix that is not positive definite gets ``en`` [B,P] added to its diagonal (up to 20 times)."""
    potrf, potrs = (getattr(lapack, n) for n in _LAPACK[An.dtype])
    out = np.empty_like(bn)
    for b in range(An.shape[0]):
        a = An[b].T  # symmetric: its Fortran-ordered view is the same matrix
        for k in range(21):  # not positive definite: damp harder until it is
            c, info = potrf(a if k == 0 else a + np.diag(k * en[b]), lower=1, clean=0)
            if info == 0:
                break
        out[b] = potrs(c, bn[b], lower=1)[0]
    return torch.from_numpy(out)
