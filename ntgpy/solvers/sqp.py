r"""Exact-Hessian SQP on dense QPs solved by DAQP, with real-time iterations (layer 4).

For ``min f(c) s.t. c_l <= g(c) <= c_u`` (the NLP of :class:`ntgpy.ocp.NLP`), iteration k
solves the QP (Nocedal & Wright, *Numerical Optimization*, 2006, eq. (18.11))

.. math::  \min_d \tfrac12 d^\top H_k d + \nabla f_k^\top d \quad\text{s.t.}\quad
           c_l - g_k \le J_k d \le c_u - g_k,

with :math:`H_k = \nabla^2_{cc} L(c_k, \lambda_k)` the exact Hessian of the Lagrangian
:math:`L = f + \lambda^\top g`. DAQP (Arnström, Bemporad & Axehill, IEEE TAC 2022), a dual
active-set method, needs :math:`H_k \succ 0`; when its factorisation fails (DAQP exit -5),
``H_k`` is convexified, in this order:

1. if the reduced Hessian :math:`Z^\top H_k Z` on the null space of the working set
   :math:`J_E = U S Y^\top` (the equality rows and the rows active in the previous QP, or
   in the warm-start multipliers) is positive definite, the range-space shift
   :math:`H_k + \sigma Y Y^\top` with :math:`\sigma` above the least eigenvalue of the Schur
   complement of :math:`Z^\top H_k Z` (so it factors). The QP's minimiser is unchanged
   while the working set stays active (:math:`Y^\top d` is then fixed); the multipliers are
   corrected by :math:`\sigma (J_E J_E^\top)^{-1} J_E d`, which keeps stationarity exact.
2. Otherwise, eigenvalue modification :math:`H_k = V\,\max(|\Lambda|, \delta)\,V^\top`
   (Nocedal & Wright, Section 3.4), :math:`\delta` = ``min_eigenvalue`` × max(1, ‖H_k‖).

Both are counted in the result's ``info``. The first QP is warm-started with the given
multipliers (DAQP's ``dual_start`` sets its initial active set from their signs), later ones
with the previous QP's. A QP DAQP finds infeasible (or cycles on) is replaced by its elastic
(ℓ1-penalty) version, slacks :math:`t \ge 0` on every row (Gill, Murray & Saunders, SNOPT,
SIAM Rev. 2005).
Steps are globalised by the weighted ℓ1 merit function
:math:`\phi = f + \sum_i \nu_i\,{\rm viol}_i(g)`, weights :math:`\nu_i \ge 1.1|\lambda_{QP,i}|`
(Powell's update), with Armijo backtracking and one second-order correction of a rejected
full step against the Maratos effect (N & W Sections 15.4-15.6, 18.3). DAQP runs with
``primal_tol=1e-10`` (its default 1e-6 is coarser than the KKT tolerance) and without
proximal regularisation (``eps_prox=0``), so that a non-convex QP is reported, not regularised.
DAQP is handed only the rows that can matter, the others checked at its solution and added
when violated (:class:`~ntgpy.solvers.qp.DaqpQP`): the QP's minimiser is unchanged, its set-up
shrinks with the rows.

``SQPOptions(fixed_iterations=k)`` takes exactly k full QP steps with no line search and no
convergence test: k = 1 is the real-time iteration of Diehl, Bock & Schlöder (SIAM J. Control
Optim. 2005). This file is written by hand because no maintained Python SQP offers an exact
Hessian, a dense active-set QP with warm-started active sets and a fixed-step mode.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from .qp import DAQP_EXIT, DaqpQP, convexify, violations
from .result import BackendOutput, kkt_residuals, time_budget_message

__all__ = ["SQPOptions", "SQP_STATUS", "solve_sqp"]

_sum = np.add.reduce  # ndarray.sum without its Python wrapper (the same sum)

#: SQP status codes and their meaning.
SQP_STATUS = {
    0: "converged: KKT residuals below tolerance",
    1: "fixed number of SQP iterations taken (real-time iteration)",
    -1: "maximum number of iterations reached",
    -2: "infeasible: the linearised constraints are infeasible (or DAQP cycles on them) and "
        "the elastic QP fails or makes no progress (locally infeasible point)",
    -3: "line search failure: no step decreases the l1 merit function",
    -4: "time budget exceeded",
    -5: "QP solver failure",
    -6: "non-finite value in the objective, constraints or derivatives",
}
#: the real options and their open ranges
_RANGES = (("tol", 0, math.inf), ("constraint_tol", 0, math.inf), ("armijo", 0, 0.5),
           ("backtrack", 0, 1), ("min_step", 0, 1), ("min_eigenvalue", 0, 1),
           ("elastic_weight", 0, math.inf))


def _is_integer(v) -> bool:
    """An integer that is not a bool (``type(v) is int`` first: the ABC check is slow)."""
    return type(v) is int or (not isinstance(v, bool) and isinstance(v, Integral))


def _is_real(v) -> bool:
    """A real number that is not a bool."""
    return type(v) is float or type(v) is int or (not isinstance(v, bool)
                                                    and isinstance(v, Real))


@dataclass(frozen=True)
class SQPOptions:
    """Options of ``solve(..., solver="sqp")`` (also given as a dict of these fields).

    Attributes
    ----------
    max_iterations : int
        Most QPs in a converging solve.
    fixed_iterations : int or None
        Take exactly this many full SQP steps (no line search, no convergence test) and
        report status 1; ``1`` is one real-time iteration. ``None``: iterate to convergence.
    tol : float
        Stationarity ‖∇f + Jᵀλ‖∞ and complementarity tolerance.
    constraint_tol : float
        Primal feasibility tolerance (largest bound violation of g).
    armijo : float
        Sufficient-decrease constant of the merit line search, in (0, 1/2).
    backtrack : float
        Step reduction factor of the line search, in (0, 1).
    min_step : float
        Smallest step length tried before a line search failure.
    second_order_correction : bool
        Try one second-order correction when the full step is rejected.
    min_eigenvalue : float
        Relative floor δ of the eigenvalue modification.
    elastic_weight : float
        Least ℓ1 penalty on the slacks of an elastic QP.
    qp_iter_limit : int
        DAQP's iteration limit per QP.
    """

    max_iterations: int = 100
    fixed_iterations: int | None = None
    tol: float = 1e-8
    constraint_tol: float = 1e-8
    armijo: float = 1e-4
    backtrack: float = 0.5
    min_step: float = 1e-10
    second_order_correction: bool = True
    min_eigenvalue: float = 1e-8
    elastic_weight: float = 1e4
    qp_iter_limit: int = 2000

    def __post_init__(self):
        for name in ("max_iterations", "qp_iter_limit"):
            v = getattr(self, name)
            if not _is_integer(v) or v < 1:
                raise ValueError(f"SQPOptions.{name} must be a positive integer, got {v!r}")
        v = self.fixed_iterations
        if v is not None and (not _is_integer(v) or v < 1):
            raise ValueError(f"SQPOptions.fixed_iterations must be None or a positive integer,"
                             f" got {v!r}")
        for name, lo, hi in _RANGES:
            v = getattr(self, name)
            if not _is_real(v) or not (lo < v < hi):
                raise ValueError(f"SQPOptions.{name} must be a number in ({lo}, {hi}), got {v!r}")
        if not isinstance(self.second_order_correction, bool):
            raise ValueError("SQPOptions.second_order_correction must be a bool, got "
                             f"{self.second_order_correction!r}")

    @classmethod
    def from_value(cls, value) -> SQPOptions:
        """``None`` (defaults), an :class:`SQPOptions`, or a dict of its fields."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(value) - set(names))
        if unknown:
            raise ValueError(f"unknown SQP option(s) {unknown}; valid options: {names}")
        return cls(**value)


def solve_sqp(nlp, x0, options: SQPOptions, multipliers=None, time_budget=None) -> BackendOutput:
    """Run the SQP method of the module docstring on ``nlp`` from ``x0`` (and multipliers)."""
    qp = DaqpQP(nlp.cl, nlp.cu, options.qp_iter_limit)
    w0, c0 = time.perf_counter(), time.process_time()
    deadline = math.inf if time_budget is None else w0 + time_budget
    o = options
    Jd, Hd = np.zeros((nlp.m, nlp.n)), np.zeros((nlp.n, nlp.n))  # filled in place
    cl, cu, keep = nlp.cl, nlp.cu, qp.keep
    every = qp.all_kept  # then the rows DAQP sees are all rows: no masked copies
    x = np.array(x0, dtype=float)
    lam = np.zeros(nlp.m) if multipliers is None else np.array(multipliers, dtype=float)
    dual = lam[keep]
    nu = np.zeros(dual.size)
    no_viol = np.zeros(dual.size)  # the linearisation's violations outside elastic QPs
    fixed = o.fixed_iterations
    info = dict(qp_solves=0, qp_iterations=0, convexified_iterations=0, range_shift=0.0,
                min_hessian_eigenvalue=None, elastic_qps=0, backtracks=0,
                second_order_corrections=0, penalty=0.0, callbacks_s=0.0, qp_s=0.0)
    status, k, detail, r, at = -1, 0, "", None, None
    viol_next = None  # violations at the accepted trial point, the next iterate
    cb = 0.0
    while True:
        t = time.perf_counter()
        f, g, grad = nlp.objective(x), nlp.constraints(x), nlp.gradient(x)
        J = nlp.jacobian_dense(x, Jd)
        cb += time.perf_counter() - t
        at = (x, f, g)  # the values at this x (never written in place: x is rebound below)
        # one sum is finite iff every term is (or overflows: then also reported); J's
        # nonzeros are the sparse Jacobian's values
        if not math.isfinite(f + float(_sum(g)) + float(_sum(grad))
                             + float(_sum(nlp.jacobian(x)))):
            status = -6
            break
        if fixed is None:
            jt_lam = J.T @ lam
            # stationarity first (two operations); the other residuals only when it holds
            if float(np.maximum.reduce(np.abs(grad + jt_lam), initial=0.0)) <= o.tol:
                r = kkt_residuals(grad, jt_lam, g, lam, cl, cu)
                if r.primal_feasibility <= o.constraint_tol and r.complementarity <= o.tol:
                    status = 0
                    detail = f" after {k} iterations"
                    break
        if fixed is None and k >= o.max_iterations:
            break
        if time.perf_counter() > deadline:
            status = -4
            break
        t = time.perf_counter()
        H = nlp.hessian_dense(x, lam, 1.0, Hd)
        cb += time.perf_counter() - t
        if not math.isfinite(float(_sum(H, axis=None))):
            status = -6
            break
        # DAQP factors H itself and reports -5 if it is not positive definite: only then
        # convexify, on the working set (equality rows and those the last QP made active)
        Hc, sigma, C, emin = H, 0.0, None, None
        d, lq, flag = qp.solve(H, grad, J, g, dual)
        if flag == -5:
            work = np.flatnonzero(keep)[qp.eq | (dual != 0)]
            Hc, sigma, C, emin = convexify(H, J[work], o.min_eigenvalue)
            info["convexified_iterations"] += 1
            info["range_shift"] = max(info["range_shift"], sigma)
            if emin is not None:
                prev = info["min_hessian_eigenvalue"]
                info["min_hessian_eigenvalue"] = emin if prev is None else min(prev, emin)
            d, lq, flag = qp.solve(Hc, grad, J, g, dual)
        lin_viol = no_viol
        if flag in (-1, -2):  # infeasible, or cycling (degenerate, typically near-infeasible)
            info["elastic_qps"] += 1
            if sigma:
                Hc, sigma, C, _ = convexify(H, J[work], o.min_eigenvalue, False)
            weight = max(o.elastic_weight, 10.0 * float(np.max(nu, initial=0.0)),
                         10.0 * float(np.max(np.abs(lam), initial=0.0)))
            first = flag
            d, lq, lin_viol, flag = qp.solve_elastic(Hc, grad, J, g, weight)
            if flag <= 0:
                status = -2
                detail = (f" (QP: DAQP {DAQP_EXIT[first]}; elastic QP: DAQP "
                          f"{DAQP_EXIT.get(flag, flag)})")
                break
            if np.sum(lin_viol) > o.constraint_tol and \
                    np.max(np.abs(d), initial=0.0) <= 1e-12 * (1 + np.max(np.abs(x))):
                status = -2
                break
        if flag <= 0:
            status = -5
            detail = f" (DAQP: {DAQP_EXIT.get(flag, flag)})"
            break
        if sigma:
            lam_shift = np.zeros(nlp.m)
            lam_shift[work] = sigma * (C @ (J[work] @ d))
            lq += lam_shift[keep]
        if every:  # lq is a new array on every row
            lam_qp = lq
        else:
            lam_qp = np.zeros(nlp.m)
            lam_qp[keep] = lq
        dual = lq
        k += 1
        if fixed is not None:
            x, lam = x + d, lam_qp
            if k == fixed:  # the caller evaluates the result: no linearisation at x + d
                status = 1
                break
            continue
        # l1 merit line search (Armijo), with one second-order correction; Powell's weights
        # ν_i = max(1.1|λ_i|, (ν_i + 1.1|λ_i|)/2) may decrease (Powell 1978, as in SLSQP)
        a = 1.1 * np.abs(lq)
        nu = np.maximum(a, 0.5 * (nu + a))
        # at an accepted trial point its violations are known (the same g)
        viol0 = viol_next
        if viol0 is None:
            viol0 = violations(qp.cl, qp.cu, g if every else g[keep])
        viol_next, x_next = None, None
        phi0 = f + float(nu @ viol0)
        slope = float(grad @ d) - float(nu @ (viol0 - lin_viol))
        # rounding allowance of φ (as IPOPT's 10 ε |φ| relaxation)
        fuzz = 1e-14 * (1.0 + abs(phi0))
        alpha = 1.0
        # a decrease below rounding of φ cannot be measured: take the (tiny) full step
        accepted = -slope <= fuzz
        while not accepted and alpha >= o.min_step:
            if time.perf_counter() > deadline:
                break
            t = time.perf_counter()
            xt = x + alpha * d
            ft, gt = nlp.objective(xt), nlp.constraints(xt)
            cb += time.perf_counter() - t
            vt = violations(qp.cl, qp.cu, gt if every else gt[keep])
            phit = ft + float(nu @ vt) if math.isfinite(ft) else math.inf
            if phit <= phi0 + o.armijo * alpha * slope + fuzz:
                accepted, viol_next, x_next = True, vt, xt
                break
            if alpha == 1.0 and o.second_order_correction and not np.any(lin_viol) \
                    and math.isfinite(phit):
                # second-order correction (N & W Section 15.6): constraints re-linearised at x + d
                d2, lq2, flag2 = qp.solve(Hc, grad, J, gt - J @ d, lq)
                info["second_order_corrections"] += 1
                if flag2 > 0:
                    t = time.perf_counter()
                    xs = x + d2
                    fs, gs = nlp.objective(xs), nlp.constraints(xs)
                    cb += time.perf_counter() - t
                    vs = violations(qp.cl, qp.cu, gs if every else gs[keep])
                    if math.isfinite(fs) and fs + float(nu @ vs) <= phi0 + o.armijo * slope \
                            + fuzz:
                        d, viol_next, x_next = d2, vs, xs
                        if sigma:
                            lam_shift = np.zeros(nlp.m)
                            lam_shift[work] = sigma * (C @ (J[work] @ d2))
                            lq2 += lam_shift[keep]
                        lam_qp[keep] = dual = lq2
                        accepted = True
                        break
            alpha *= o.backtrack
            info["backtracks"] += 1
        if not accepted:
            status = -4 if time.perf_counter() > deadline else -3
            break
        x = x + alpha * d if x_next is None else x_next  # (the same sum: x + α d)
        lam = lam + alpha * (lam_qp - lam)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    info.update(qp_solves=qp.solves, qp_iterations=qp.iterations, daqp_calls=qp.daqp_calls,
                penalty=float(np.maximum.reduce(nu, initial=0.0)),
                callbacks_s=cb, qp_s=qp.seconds)
    if status == -4:
        message = time_budget_message(wall, time_budget, f"SQP, {k} iterations")
    elif status == 1:
        message = f"{SQP_STATUS[1]}: {k} step(s)"
    else:
        message = SQP_STATUS[status] + detail
    return BackendOutput(x=x, status=status, ok=status in (0, 1), message=message,
                         iterations=k, wall=wall, cpu=cpu, multipliers=lam, info=info,
                         kkt=r if status == 0 else None,
                         values=at if at is not None and at[0] is x else None)
