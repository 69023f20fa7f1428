"""scipy back ends (layer 4): :func:`scipy.optimize.minimize` with ``method="SLSQP"`` (exact
dense derivatives, or ``derivatives="finite-difference"``: the analogue of MATLAB's ``fmincon``
with finite differences that Dunbar (CDC 2006, Section V) used, kept for the Fig. 4
comparison) or ``method="trust-constr"`` (exact sparse derivatives and Hessians).

Constraints the problem found linear in the coefficients (e.g. initial conditions) are passed
to trust-constr as ``LinearConstraint``. A ``time_budget`` is a deadline checked in scipy's
``callback`` (which stops the solve by raising ``StopIteration``), so a solve overruns it by at
most one iteration.
"""

from __future__ import annotations

import inspect
import numbers
import re
import time
import warnings
from typing import Any

import numpy as np
import scipy.optimize as so

from ..nlp import NLP
from ..ocp import OptimalControlProblem
from .result import BackendOutput, time_budget_message

__all__ = ["SCIPY_METHODS", "solve_scipy", "scipy_option_names"]

SCIPY_METHODS = ("SLSQP", "trust-constr")


def scipy_option_names(method: str) -> list[str]:
    """The options :func:`scipy.optimize.minimize` documents for ``method`` (from
    :func:`scipy.optimize.show_options`, scipy's public list)."""
    text = inspect.cleandoc(so.show_options("minimize", method, disp=False))
    head = "Options\n-------" if "Options\n-------" in text else "Parameters\n----------"
    block = text.split(head, 1)[-1].split("Returns\n-------", 1)[0]
    return sorted({m.group(1) for m in re.finditer(r"^(\w+)\s*:", block, flags=re.M)})


def _linear_rows(ocp, m):
    rows = np.zeros(m, dtype=bool)
    for c in ocp.constraints:
        if c.linear:
            rows[c.rows] = True
    return rows


def _trust_constr_constraints(nlp, ocp, x0, exact):
    """Linear constraints as ``LinearConstraint``, the rest as one ``NonlinearConstraint``."""
    lin_rows = _linear_rows(ocp, nlp.m)
    nl_rows = ~lin_rows
    cons, blocks = [], []
    if lin_rows.any():
        A = nlp.jacobian_sparse(x0)[lin_rows]
        # affine g(c) = A c + b: shift the bounds by the offset b
        b = nlp.constraints(x0)[lin_rows] - A @ x0
        cons.append(so.LinearConstraint(A, nlp.cl[lin_rows] - b, nlp.cu[lin_rows] - b))
        blocks.append(lin_rows)
    if nl_rows.any():
        idx = np.flatnonzero(nl_rows)
        kw = {}
        if exact:
            kw["jac"] = lambda x: nlp.jacobian_sparse(x)[idx]

            def hess(x, v):
                lam = np.zeros(nlp.m)
                lam[idx] = v
                return nlp.hessian_sparse(x, lam, 0.0)
            kw["hess"] = hess
        else:
            kw["jac"] = "2-point"
            kw["hess"] = so.BFGS()
        cons.append(so.NonlinearConstraint(lambda x: nlp.constraints(x)[idx], nlp.cl[idx],
                                           nlp.cu[idx], **kw))
        blocks.append(nl_rows)
    return cons, blocks


def _slsqp_constraints(nlp, exact):
    """SLSQP's own constraint form (dicts), avoiding scipy's per-call conversions.

    Two-sided rows ``cl <= g <= cu`` become ``g − cl >= 0`` and ``cu − g >= 0`` (finite sides
    only), equalities ``g − cl = 0``. The dense Jacobian is filled from the sparse values
    through fixed indices.
    """
    rows, cols = nlp.jacobianstructure()
    m, n = nlp.m, nlp.n
    eq = nlp.cl == nlp.cu
    lo = ~eq & np.isfinite(nlp.cl)
    hi = ~eq & np.isfinite(nlp.cu)
    cache = {}

    def dense_jac(x):
        if cache.get("x") is None or not np.array_equal(cache["x"], x):
            J = np.zeros((m, n))
            J[rows, cols] = nlp.jacobian(x)
            cache["x"], cache["J"] = np.array(x), J
        return cache["J"]

    g = nlp.constraints
    cons = []
    if eq.any():
        cons.append({"type": "eq", "fun": lambda x: g(x)[eq] - nlp.cl[eq]})
        if exact:
            cons[-1]["jac"] = lambda x: dense_jac(x)[eq]
    if lo.any() or hi.any():
        def ineq(x):
            gx = g(x)
            return np.concatenate([gx[lo] - nlp.cl[lo], nlp.cu[hi] - gx[hi]])
        cons.append({"type": "ineq", "fun": ineq})
        if exact:
            cons[-1]["jac"] = lambda x: np.vstack([dense_jac(x)[lo], -dense_jac(x)[hi]])
    return cons, (eq, lo, hi)


def _slsqp_multipliers(res, m, rowsets):
    """SLSQP's multipliers μ (L = f − μᵀc, equalities first) in IPOPT's convention."""
    mu = getattr(res, "multipliers", None)
    eq, lo, hi = rowsets
    if mu is None or np.size(mu) != eq.sum() + lo.sum() + hi.sum():
        return None
    mu = np.asarray(mu, dtype=float)
    lam = np.zeros(m)
    ne, nl = int(eq.sum()), int(lo.sum())
    lam[eq] = -mu[:ne]           # c = g − cl
    lam[lo] -= mu[ne:ne + nl]    # c = g − cl >= 0
    lam[hi] += mu[ne + nl:]      # c = cu − g >= 0
    return lam


def solve_scipy(nlp: NLP, ocp: OptimalControlProblem, x0: np.ndarray, method: str,
                options: dict, derivatives: str, time_budget: float | None = None
                ) -> BackendOutput:
    """One :func:`scipy.optimize.minimize` solve; unknown ``options`` raise ``ValueError``."""
    exact = derivatives == "exact"
    if method == "SLSQP":
        cons, rowsets = _slsqp_constraints(nlp, exact)
    else:
        cons, blocks = _trust_constr_constraints(nlp, ocp, x0, exact)
    kw: dict[str, Any] = {}
    if exact:
        kw["jac"] = nlp.gradient
        if method == "trust-constr":
            zeros = np.zeros(nlp.m)
            kw["hess"] = lambda x: nlp.hessian_sparse(x, zeros, 1.0)
    elif method == "trust-constr":
        kw["jac"] = "2-point"
        kw["hess"] = so.BFGS()
    opts: dict[str, Any] = {"maxiter": 500}
    if method == "SLSQP":
        opts["ftol"] = 1e-10
    else:
        opts.update(gtol=1e-8, xtol=1e-12)
    opts.update(options)
    w0, c0 = time.perf_counter(), time.process_time()
    deadline = None if time_budget is None else w0 + time_budget
    stopped = []

    def callback(*args):
        if time.perf_counter() > deadline:
            stopped.append(True)
            raise StopIteration

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # scipy warns (OptimizeWarning) about unknown options before it starts: an error here
        warnings.filterwarnings("error", message="Unknown solver options",
                                category=so.OptimizeWarning)
        try:
            res = so.minimize(nlp.objective, np.array(x0, dtype=float), method=method,
                              constraints=cons, options=opts,
                              callback=None if deadline is None else callback, **kw)
        except so.OptimizeWarning as exc:
            raise ValueError(f"{exc} for scipy method {method!r}; valid options: "
                             f"{scipy_option_names(method)}") from None
        except TypeError as exc:
            raise ValueError(f"scipy method {method!r} rejected options {options}: {exc}; "
                             f"valid options: {scipy_option_names(method)}") from None
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if method == "SLSQP":
        mult = _slsqp_multipliers(res, nlp.m, rowsets)
    else:
        mult = np.zeros(nlp.m)
        for k, rows in enumerate(blocks):
            v = np.asarray(res.v[k]) if k < len(res.v) else None
            if v is not None and v.size == rows.sum():
                mult[rows] = v
    status = int(res.status) if isinstance(res.status, numbers.Integral) else -1
    message = str(res.message)
    if stopped and time_budget is not None:  # only a budget stops the callback
        message = time_budget_message(wall, time_budget, f"scipy {method}")
    return BackendOutput(x=np.asarray(res.x), status=status, ok=bool(res.success) and not stopped,
                         message=message, iterations=int(getattr(res, "nit", 0) or 0),
                         wall=wall, cpu=cpu, multipliers=mult)
