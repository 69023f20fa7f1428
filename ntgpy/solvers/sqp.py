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
with the previous QP's. A QP DAQP finds infeasible is replaced by its elastic (ℓ1-penalty)
version, slacks :math:`t \ge 0` on every row (Gill, Murray & Saunders, SNOPT, SIAM Rev. 2005).
Steps are globalised by the weighted ℓ1 merit function
:math:`\phi = f + \sum_i \nu_i\,{\rm viol}_i(g)`, weights :math:`\nu_i \ge 1.1|\lambda_{QP,i}|`
(Powell's update), with Armijo backtracking and one second-order correction of a rejected
full step against the Maratos effect (N & W Sections 15.4-15.6, 18.3). DAQP runs with
``primal_tol=1e-10`` (its default 1e-6 is coarser than the KKT tolerance) and without
proximal regularisation (``eps_prox=0``), so that a non-convex QP is reported, not regularised.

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

from .result import BackendOutput, kkt_residuals, time_budget_message

__all__ = ["SQPOptions", "SQP_STATUS", "solve_sqp"]

#: SQP status codes and their meaning.
SQP_STATUS = {
    0: "converged: KKT residuals below tolerance",
    1: "fixed number of SQP iterations taken (real-time iteration)",
    -1: "maximum number of iterations reached",
    -2: "infeasible: the linearised constraints are infeasible and the elastic QP makes no "
        "progress (locally infeasible point)",
    -3: "line search failure: no step decreases the l1 merit function",
    -4: "time budget exceeded",
    -5: "QP solver failure",
    -6: "non-finite value in the objective, constraints or derivatives",
}
_DAQP_EXIT = {1: "optimal", 2: "soft optimal", 4: "optimal (inexact)", -1: "infeasible",
              -2: "cycling", -3: "unbounded", -4: "iteration limit", -5: "non-convex",
              -6: "overdetermined initial active set", -7: "time limit"}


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
            if isinstance(v, bool) or not isinstance(v, Integral) or v < 1:
                raise ValueError(f"SQPOptions.{name} must be a positive integer, got {v!r}")
        v = self.fixed_iterations
        if v is not None and (isinstance(v, bool) or not isinstance(v, Integral) or v < 1):
            raise ValueError(f"SQPOptions.fixed_iterations must be None or a positive integer,"
                             f" got {v!r}")
        ranges = {"tol": (0, math.inf), "constraint_tol": (0, math.inf), "armijo": (0, 0.5),
                  "backtrack": (0, 1), "min_step": (0, 1), "min_eigenvalue": (0, 1),
                  "elastic_weight": (0, math.inf)}
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Real) or not (lo < v < hi):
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


class _Dense:
    """Dense Jacobian and Hessian of the Lagrangian from the NLP's sparse callbacks, through
    index arrays fixed once per solve (duplicates in a structure are summed)."""

    def __init__(self, nlp):
        n, m = nlp.n, nlp.m
        self.nlp, self.n, self.m = nlp, n, m
        jr, jc = nlp.jacobianstructure()
        self.jidx = np.asarray(jr) * n + np.asarray(jc)
        hr, hc = (np.asarray(a) for a in nlp.hessianstructure())
        off = hr != hc
        self.hoff = off
        self.hidx = np.concatenate([hr * n + hc, hc[off] * n + hr[off]])

    def jacobian(self, x):
        return np.bincount(self.jidx, weights=self.nlp.jacobian(x), minlength=self.m * self.n
                           ).astype(float, copy=False).reshape(self.m, self.n)

    def hessian(self, x, lam):
        v = self.nlp.hessian(x, lam, 1.0)
        return np.bincount(self.hidx, weights=np.concatenate([v, v[self.hoff]]),
                           minlength=self.n * self.n).astype(float, copy=False
                                                             ).reshape(self.n, self.n)


def _convexify(H, Je, min_eigenvalue, allow_range_shift=True):
    """``(H', sigma, C, min_eig)``: H' = H if it factors, else the modification of the
    module docstring. ``sigma`` > 0 for the range-space shift H + σ Y Yᵀ, whose QP has the
    same minimiser while the rows of ``Je`` stay active, and multipliers λ_E = λ'_E + σ C J_E d
    on them (C = (J_E J_Eᵀ)⁺); ``min_eig`` when eigenvalues were modified."""
    try:
        np.linalg.cholesky(H)
        return H, 0.0, None, None
    except np.linalg.LinAlgError:
        pass
    scale = max(1.0, float(np.max(np.abs(H))))
    if allow_range_shift and Je.shape[0]:
        U, sv, Vt = np.linalg.svd(Je)
        r = int(np.sum(sv > 1e-12 * sv[0])) if sv.size else 0
        Y, Z = Vt[:r].T, Vt[r:].T
        HZ = H @ Z
        try:
            L = np.linalg.cholesky(Z.T @ HZ)          # reduced Hessian positive definite
            B = np.linalg.solve(L, HZ.T @ Y)          # L⁻¹ Zᵀ H Y
            S = Y.T @ H @ Y - B.T @ B                 # Schur complement of ZᵀHZ
            sigma = 1.5 * max(0.0, -float(np.linalg.eigvalsh(S)[0])) + 1e-4 * scale
            Hs = H + sigma * (Y @ Y.T)
            np.linalg.cholesky(Hs)
            Ur = U[:, :r]
            return Hs, sigma, (Ur / sv[:r] ** 2) @ Ur.T, None
        except np.linalg.LinAlgError:
            pass
    w, V = np.linalg.eigh(H)
    wm = np.maximum(np.abs(w), min_eigenvalue * scale)
    return (V * wm) @ V.T, 0.0, None, float(w[0])


def _violations(lo, up, r):
    """dist(r_i, [lo_i, up_i]) per row: the terms of the ℓ1 merit function."""
    return np.maximum(lo - r, 0.0) + np.maximum(r - up, 0.0)


class _QP:
    """The QPs of one solve on DAQP: the rows with a finite bound, warm-started duals."""

    def __init__(self, cl, cu, qp_iter_limit):
        import daqp  # imported here: solve_sqp turns its absence into a clear message
        self.daqp = daqp
        self.keep = np.isfinite(cl) | np.isfinite(cu)
        self.all_kept = bool(self.keep.all())
        self.cl, self.cu = cl[self.keep], cu[self.keep]
        self.eq = self.cl == self.cu
        self.sense = np.where(self.eq, 5, 0).astype(np.int32)
        self.iter_limit = int(qp_iter_limit)
        self.iterations = 0
        self.solves = 0
        self.seconds = 0.0

    def solve(self, H, grad, J, g, dual_start):
        """The QP at (grad, J, g): ``(d, λ on the kept rows, DAQP exit flag)``."""
        A, gk = (J, g) if self.all_kept else (np.ascontiguousarray(J[self.keep]), g[self.keep])
        t0 = time.perf_counter()
        d, _, flag, info = self.daqp.solve(H, grad, A, self.cu - gk, self.cl - gk, self.sense,
                                           dual_start=dual_start, iter_limit=self.iter_limit,
                                           primal_tol=1e-10, eps_prox=0.0)
        self.seconds += time.perf_counter() - t0
        self.iterations += int(info["iterations"])
        self.solves += 1
        return np.asarray(d), np.asarray(info["lam"]), int(flag)

    def solve_elastic(self, H, grad, J, g, weight):
        """Elastic QP: min ½dᵀHd + ∇fᵀd + w Σt + ½εtᵀt s.t. lo − t ≤ Jd ≤ up + t, t ≥ 0.

        Variables are ordered (t, d) so that t ≥ 0 are DAQP's simple bounds; ε = 1e-8 w keeps
        the Hessian positive definite. Returns ``(d, λ, t, flag)``.
        """
        A = J[self.keep]
        gk = g[self.keep]
        lo, up = self.cl - gk, self.cu - gk
        mk, n = A.shape
        eps = 1e-8 * weight
        Hel = np.zeros((mk + n, mk + n))
        Hel[:mk, :mk] = eps * np.eye(mk)
        Hel[mk:, mk:] = H
        f = np.concatenate([np.full(mk, weight), grad])
        eye = np.eye(mk)
        Ael = np.ascontiguousarray(np.block([[eye, A], [-eye, A]]))
        inf = np.full(mk, np.inf)
        bl = np.concatenate([np.zeros(mk), lo, -inf])
        bu = np.concatenate([inf, inf, up])
        t0 = time.perf_counter()
        z, _, flag, info = self.daqp.solve(Hel, f, Ael, bu, bl, iter_limit=10 * self.iter_limit,
                                           primal_tol=1e-10, eps_prox=0.0)
        self.seconds += time.perf_counter() - t0
        self.iterations += int(info["iterations"])
        self.solves += 1
        lam = np.asarray(info["lam"])
        return np.asarray(z[mk:]), lam[mk:2 * mk] + lam[2 * mk:], np.asarray(z[:mk]), int(flag)


def solve_sqp(nlp, x0, options: SQPOptions, multipliers=None, time_budget=None) -> BackendOutput:
    """Run the SQP method of the module docstring on ``nlp`` from ``x0`` (and multipliers)."""
    try:
        qp = _QP(nlp.cl, nlp.cu, options.qp_iter_limit)
    except ImportError as exc:  # pragma: no cover - installation problem
        raise ImportError("solver='sqp' needs DAQP: `pip install daqp`") from exc
    w0, c0 = time.perf_counter(), time.process_time()
    deadline = math.inf if time_budget is None else w0 + time_budget
    o = options
    dense = _Dense(nlp)
    cl, cu, keep = nlp.cl, nlp.cu, qp.keep
    x = np.array(x0, dtype=float)
    lam = np.zeros(nlp.m) if multipliers is None else np.array(multipliers, dtype=float)
    dual = lam[keep]
    nu = np.zeros(keep.sum())
    fixed = o.fixed_iterations
    info = dict(qp_solves=0, qp_iterations=0, convexified_iterations=0, range_shift=0.0,
                min_hessian_eigenvalue=None, elastic_qps=0, backtracks=0,
                second_order_corrections=0, penalty=0.0, callbacks_s=0.0, qp_s=0.0)
    status, k, detail = -1, 0, ""
    cb = 0.0
    while True:
        t = time.perf_counter()
        f, g, grad = nlp.objective(x), nlp.constraints(x), nlp.gradient(x)
        J = dense.jacobian(x)
        cb += time.perf_counter() - t
        # one sum is finite iff every term is (or overflows: then also reported)
        if not math.isfinite(f + float(g.sum()) + float(grad.sum()) + float(J.sum())):
            status = -6
            break
        if fixed is None:
            r = kkt_residuals(grad, J.T @ lam, g, lam, cl, cu)
            if r.stationarity <= o.tol and r.primal_feasibility <= o.constraint_tol \
                    and r.complementarity <= o.tol:
                status = 0
                detail = f" after {k} iterations"
                break
        if fixed is None and k >= o.max_iterations:
            break
        if time.perf_counter() > deadline:
            status = -4
            break
        t = time.perf_counter()
        H = dense.hessian(x, lam)
        cb += time.perf_counter() - t
        if not math.isfinite(float(H.sum())):
            status = -6
            break
        # DAQP factors H itself and reports -5 if it is not positive definite: only then
        # convexify, on the working set (equality rows and those the last QP made active)
        Hc, sigma, C, emin = H, 0.0, None, None
        d, lq, flag = qp.solve(H, grad, J, g, dual)
        if flag == -5:
            work = np.flatnonzero(keep)[qp.eq | (dual != 0)]
            Hc, sigma, C, emin = _convexify(H, J[work], o.min_eigenvalue)
            info["convexified_iterations"] += 1
            info["range_shift"] = max(info["range_shift"], sigma)
            if emin is not None:
                prev = info["min_hessian_eigenvalue"]
                info["min_hessian_eigenvalue"] = emin if prev is None else min(prev, emin)
            d, lq, flag = qp.solve(Hc, grad, J, g, dual)
        lin_viol = np.zeros(keep.sum())
        if flag == -1:
            info["elastic_qps"] += 1
            if sigma:
                Hc, sigma, C, _ = _convexify(H, J[work], o.min_eigenvalue, False)
            weight = max(o.elastic_weight, 10.0 * float(np.max(nu, initial=0.0)),
                         10.0 * float(np.max(np.abs(lam), initial=0.0)))
            d, lq, lin_viol, flag = qp.solve_elastic(Hc, grad, J, g, weight)
            if flag > 0 and np.sum(lin_viol) > o.constraint_tol and \
                    np.max(np.abs(d), initial=0.0) <= 1e-12 * (1 + np.max(np.abs(x))):
                status = -2
                break
        if flag <= 0:
            status = -5
            detail = f" (DAQP: {_DAQP_EXIT.get(flag, flag)})"
            break
        if sigma:
            lam_shift = np.zeros(nlp.m)
            lam_shift[work] = sigma * (C @ (J[work] @ d))
            lq += lam_shift[keep]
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
        nu = np.maximum(1.1 * np.abs(lq), 0.5 * (nu + 1.1 * np.abs(lq)))
        gk = g[keep]
        viol0 = _violations(qp.cl, qp.cu, gk)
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
            phit = ft + float(nu @ _violations(qp.cl, qp.cu, gt[keep])) if math.isfinite(ft) \
                else math.inf
            if phit <= phi0 + o.armijo * alpha * slope + fuzz:
                accepted = True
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
                    if math.isfinite(fs) and fs + float(nu @ _violations(qp.cl, qp.cu, gs[keep])) \
                            <= phi0 + o.armijo * slope + fuzz:
                        d = d2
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
        x = x + alpha * d
        lam = lam + alpha * (lam_qp - lam)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    info.update(qp_solves=qp.solves, qp_iterations=qp.iterations,
                penalty=float(np.max(nu, initial=0.0)),
                callbacks_s=cb, qp_s=qp.seconds)
    if status == -4:
        message = time_budget_message(wall, time_budget, f"SQP, {k} iterations")
    elif status == 1:
        message = f"{SQP_STATUS[1]}: {k} step(s)"
    else:
        message = SQP_STATUS[status] + detail
    return BackendOutput(x=x, status=status, ok=status in (0, 1), message=message,
                         iterations=k, wall=wall, cpu=cpu, multipliers=lam, info=info)
