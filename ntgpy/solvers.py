"""One ``solve`` for the transcribed optimal control problem, two back ends (layer 4).

* ``solver="ipopt"``: IPOPT through cyipopt with the exact sparse gradient, Jacobian and
  Hessian of the Lagrangian; warm start from given coefficients and, optionally, multipliers.
* ``solver="scipy"``: :func:`scipy.optimize.minimize` with ``method="SLSQP"`` (exact dense
  derivatives, or ``derivatives="finite-difference"``: the analogue of MATLAB's ``fmincon``
  with finite differences that Dunbar (CDC 2006, Section V) used, kept for the Fig. 4
  comparison) or ``method="trust-constr"`` (exact sparse derivatives and Hessians).

Every back end returns a :class:`SolveResult`. Constraints the problem found linear in the
coefficients (e.g. initial conditions) are passed to scipy as ``LinearConstraint``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as so
import scipy.sparse as sp

from .ocp import NLP, OptimalControlProblem

__all__ = ["SolveResult", "solve", "SOLVERS", "DEFAULT_IPOPT_OPTIONS"]

SOLVERS = {"ipopt": (None,), "scipy": ("SLSQP", "trust-constr")}

#: IPOPT options applied unless overridden (quiet, exact Hessian).
DEFAULT_IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "hessian_approximation": "exact",
}


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of one solve (python-control ``flatsys`` style).

    Attributes
    ----------
    success : bool
        The back end reported convergence (IPOPT status 0 "solved" or 1 "solved to
        acceptable level"; scipy's ``success``) *and* the constraints hold within
        ``feasibility_tol`` at the collocation points.
    status : int
        The back end's status code.
    message : str
    cost : float
        Objective value at ``coefs``.
    iterations : int
    solve_wall_s, solve_cpu_s : float
        Wall and process CPU time of the back end's call alone.
    coefs : ndarray (nvars,)
        Stacked spline coefficients.
    max_violation : float
        Largest constraint violation at the collocation points.
    multipliers : ndarray (ncons,)
        Constraint multipliers (for warm starts), zeros where the back end gives none.
    time, states, inputs, outputs : ndarray
        The trajectory at the collocation timepts; :meth:`trajectory` evaluates elsewhere.
    solver, method : str
    """

    success: bool
    status: int
    message: str
    cost: float
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    coefs: np.ndarray
    max_violation: float
    multipliers: np.ndarray
    solver: str
    method: str | None
    problem: OptimalControlProblem = field(repr=False)
    params: object = field(default=None, repr=False)
    bound_multipliers: tuple = field(default=(), repr=False)

    def trajectory(self, times=None):
        """States, inputs and flat outputs on ``times`` (default: the collocation timepts)."""
        return self.problem.trajectory(self.coefs, times, self.params)

    @property
    def _traj(self):
        return self.trajectory()

    time = property(lambda self: self.problem.timepts)
    states = property(lambda self: self._traj.states)
    inputs = property(lambda self: self._traj.inputs)
    outputs = property(lambda self: self._traj.outputs)


def _violation(nlp, g):
    if g.size == 0:
        return 0.0
    return float(max(np.max(nlp.cl - g, initial=0.0), np.max(g - nlp.cu, initial=0.0)))


class _IpoptProblem:
    """cyipopt problem object: the NLP callbacks plus an iteration counter."""

    def __init__(self, nlp):
        self.nlp = nlp
        self.iterations = 0
        self.objective = nlp.objective
        self.gradient = nlp.gradient
        self.constraints = nlp.constraints
        self.jacobian = nlp.jacobian
        self.jacobianstructure = nlp.jacobianstructure
        self.hessian = nlp.hessian
        self.hessianstructure = nlp.hessianstructure

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = int(iter_count)
        return True


def _solve_ipopt(nlp, x0, options, multipliers):
    try:
        import cyipopt
    except ImportError as exc:  # pragma: no cover - installation problem
        raise ImportError("solver='ipopt' needs cyipopt: run `make test` (installs it), or "
                          "`pip install -e '.[ipopt-wheels]'` (pip only) or "
                          "`pip install -e '.[ipopt]'` (builds against a system Ipopt)") from exc
    opts = dict(DEFAULT_IPOPT_OPTIONS)
    opts.update(options)
    if multipliers is not None and "warm_start_init_point" not in options:
        opts.update(warm_start_init_point="yes", warm_start_bound_push=1e-9,
                    warm_start_bound_frac=1e-9, warm_start_slack_bound_frac=1e-9,
                    warm_start_slack_bound_push=1e-9, warm_start_mult_bound_push=1e-9)
    pobj = _IpoptProblem(nlp)
    prob = cyipopt.Problem(n=nlp.n, m=nlp.m, problem_obj=pobj,
                           lb=np.full(nlp.n, -np.inf), ub=np.full(nlp.n, np.inf),
                           cl=nlp.cl, cu=nlp.cu)
    for key, value in opts.items():
        if isinstance(value, bool):
            value = "yes" if value else "no"
        try:
            prob.add_option(key, value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"IPOPT rejected option {key!r}={value!r}: unknown option or "
                             f"invalid value ({exc})") from None
    lam = [] if multipliers is None else np.asarray(multipliers, dtype=float)
    w0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x, info = prob.solve(np.array(x0, dtype=float), lagrange=lam)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    status = int(info["status"])
    msg = info["status_msg"]
    if isinstance(msg, bytes):
        msg = msg.decode(errors="replace")
    return dict(x=np.asarray(x), status=status, ok=status in (0, 1), message=str(msg),
                iterations=pobj.iterations, wall=wall, cpu=cpu,
                multipliers=np.asarray(info["mult_g"], dtype=float))


def _scipy_constraints(nlp, ocp, x0, exact, method):
    """Linear constraints as ``LinearConstraint``, the rest as one ``NonlinearConstraint``."""
    lin_rows = np.zeros(nlp.m, dtype=bool)
    for c in ocp.constraints:
        if c.linear:
            lin_rows[c.rows] = True
    nl_rows = ~lin_rows
    cons = []
    if lin_rows.any():
        A = nlp.jacobian_sparse(x0)[lin_rows]
        # affine g(c) = A c + b: shift the bounds by the offset b
        b = nlp.constraints(x0)[lin_rows] - A @ x0
        A = A.toarray() if method == "SLSQP" else A
        cons.append(so.LinearConstraint(A, nlp.cl[lin_rows] - b, nlp.cu[lin_rows] - b))
    if nl_rows.any():
        idx = np.flatnonzero(nl_rows)
        fun = lambda x: nlp.constraints(x)[idx]
        kw = {}
        if exact:
            if method == "SLSQP":
                kw["jac"] = lambda x: nlp.jacobian_sparse(x)[idx].toarray()
            else:
                kw["jac"] = lambda x: nlp.jacobian_sparse(x)[idx]

                def hess(x, v):
                    lam = np.zeros(nlp.m)
                    lam[idx] = v
                    return nlp.hessian_sparse(x, lam, 0.0)
                kw["hess"] = hess
        else:
            kw["jac"] = "2-point"
            if method == "trust-constr":
                kw["hess"] = so.BFGS()
        cons.append(so.NonlinearConstraint(fun, nlp.cl[idx], nlp.cu[idx], **kw))
    return cons, lin_rows


def _slsqp_constraints(nlp, ocp, x0, exact):
    """SLSQP's own constraint form (dicts), avoiding scipy's per-call conversions.

    Two-sided rows ``cl <= g <= cu`` become ``g − cl >= 0`` and ``cu − g >= 0`` (finite sides
    only), equalities ``g − cl = 0``. Linear rows get their constant Jacobian once. The dense
    Jacobian is filled from the sparse values through fixed indices.
    """
    rows, cols = nlp.jacobianstructure()
    m, n = nlp.m, nlp.n
    lin_rows = np.zeros(m, dtype=bool)
    for c in ocp.constraints:
        if c.linear:
            lin_rows[c.rows] = True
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

    def g(x):
        return nlp.constraints(x)

    cons = []
    if eq.any():
        cons.append({"type": "eq", "fun": lambda x: g(x)[eq] - nlp.cl[eq]})
    ineq_fun = lambda x: np.concatenate([g(x)[lo] - nlp.cl[lo], nlp.cu[hi] - g(x)[hi]])
    if lo.any() or hi.any():
        cons.append({"type": "ineq", "fun": ineq_fun})
    if exact:
        if eq.any():
            cons[0]["jac"] = lambda x: dense_jac(x)[eq]
        if lo.any() or hi.any():
            cons[-1]["jac"] = lambda x: np.vstack([dense_jac(x)[lo], -dense_jac(x)[hi]])
    return cons, (eq, lo, hi)


def _solve_scipy(nlp, ocp, x0, method, options, derivatives):
    exact = derivatives == "exact"
    if method == "SLSQP":
        cons, rowsets = _slsqp_constraints(nlp, ocp, x0, exact)
        lin_rows = None
    else:
        cons, lin_rows = _scipy_constraints(nlp, ocp, x0, exact, method)
    kw = {}
    if exact:
        kw["jac"] = nlp.gradient
        if method == "trust-constr":
            zeros = np.zeros(nlp.m)
            kw["hess"] = lambda x: nlp.hessian_sparse(x, zeros, 1.0)
    elif method == "trust-constr":
        kw["jac"] = "2-point"
        kw["hess"] = so.BFGS()
    opts = {"maxiter": 500}
    if method == "SLSQP":
        opts["ftol"] = 1e-10
    else:
        opts.update(gtol=1e-8, xtol=1e-12)
    opts.update(options)
    w0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = so.minimize(nlp.objective, np.array(x0, dtype=float), method=method,
                              constraints=cons, options=opts, **kw)
        except TypeError as exc:
            raise ValueError(f"scipy method {method!r} rejected options {options}: {exc}") from None
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    mult = np.zeros(nlp.m)
    # SLSQP: scipy does not return its multipliers in all versions; zeros are reported
    if method == "trust-constr" and hasattr(res, "v"):
        k = 0
        for c, rows in zip(cons, [lin_rows, ~lin_rows][: len(cons)] if lin_rows.any()
                           else [~lin_rows]):
            v = np.asarray(res.v[k]) if k < len(res.v) else None
            if v is not None and v.size == rows.sum():
                mult[rows] = -v
            k += 1
    status = int(res.status) if np.isscalar(res.status) else -1
    return dict(x=np.asarray(res.x), status=status, ok=bool(res.success),
                message=str(res.message), iterations=int(getattr(res, "nit", 0) or 0),
                wall=wall, cpu=cpu, multipliers=mult)


def solve(problem, initial_guess=None, solver="ipopt", method=None, *, params=None,
          bounds=None, options=None, multipliers=None, derivatives="exact",
          feasibility_tol=1e-6):
    """Solve an :class:`~ntgpy.ocp.OptimalControlProblem`.

    Parameters
    ----------
    problem : OptimalControlProblem
    initial_guess : array_like (nvars,), optional
        Starting coefficients (a warm start); zeros by default.
    solver : {"ipopt", "scipy"}
    method : str, optional
        For ``solver="scipy"``: ``"SLSQP"`` (default) or ``"trust-constr"``.
    params : array_like or callable, optional
        The flat system's external parameter trajectories, see
        :meth:`OptimalControlProblem.nlp`.
    bounds : dict, optional
        ``{constraint name: (lb, ub)}`` replacing the bounds given at construction.
    options : dict, optional
        Passed to the back end (IPOPT options; ``scipy.optimize.minimize`` options).
    multipliers : array_like (ncons,), optional
        IPOPT: constraint multipliers of a previous solve, for a warm start of the dual
        variables (sets ``warm_start_init_point``).
    derivatives : {"exact", "finite-difference"}
        scipy only: exact derivatives or scipy's finite differences.
    feasibility_tol : float
        ``success`` also requires the constraint violation at the collocation points to be
        below this.

    Returns
    -------
    SolveResult

    Examples
    --------
    Rest-to-rest double integrator on [0, 1]: the optimum is u(t) = 6 − 12t with cost 12.

    >>> from ntgpy import FlatSystem, BSplineBasis, OptimalControlProblem, Constraint
    >>> di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    >>> ocp = OptimalControlProblem(
    ...     di, BSplineBasis.uniform(0, 1, 4, 5, 2), np.linspace(0, 1, 41),
    ...     integral_cost=lambda x, u, p: u[0]**2,
    ...     initial=[Constraint.equality(lambda x, u, p: x, [0, 0])],
    ...     final=[Constraint.equality(lambda x, u, p: x, [1, 0])])
    >>> res = solve(ocp)
    >>> bool(res.success), round(res.cost, 2)
    (True, 12.0)
    """
    if not isinstance(problem, OptimalControlProblem):
        raise TypeError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
    if not isinstance(solver, str) or solver not in SOLVERS:
        raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {solver!r}")
    if solver == "scipy":
        method = "SLSQP" if method is None else method
        if method not in SOLVERS["scipy"]:
            raise ValueError(f"method for solver='scipy' must be one of {SOLVERS['scipy']}, "
                             f"got {method!r}")
    elif method is not None:
        raise ValueError(f"solver='ipopt' takes no method, got method={method!r}")
    if derivatives not in ("exact", "finite-difference"):
        raise ValueError(f"derivatives must be 'exact' or 'finite-difference', got {derivatives!r}")
    if solver == "ipopt" and derivatives != "exact":
        raise ValueError("solver='ipopt' uses exact derivatives; derivatives='finite-difference'"
                         " is for solver='scipy'")
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict, got {type(options).__name__}")
    options = dict(options or {})
    n = problem.nvars
    x0 = np.zeros(n) if initial_guess is None else np.asarray(initial_guess, dtype=float)
    if x0.shape != (n,):
        raise ValueError(f"initial_guess must have shape ({n},), got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("initial_guess must be finite")
    nlp = problem.nlp(params=params, bounds=bounds)
    if multipliers is not None:
        multipliers = np.asarray(multipliers, dtype=float)
        if multipliers.shape != (nlp.m,) or not np.all(np.isfinite(multipliers)):
            raise ValueError(f"multipliers must be a finite array of shape ({nlp.m},), got "
                             f"shape {multipliers.shape}")
    if solver == "ipopt":
        out = _solve_ipopt(nlp, x0, options, multipliers)
    else:
        out = _solve_scipy(nlp, problem, x0, method, options, derivatives)
    x = out["x"]
    if np.all(np.isfinite(x)):
        cost = nlp.objective(x)
        viol = _violation(nlp, nlp.constraints(x))
    else:
        cost, viol = np.inf, np.inf
    ok = bool(out["ok"] and np.isfinite(cost) and viol <= feasibility_tol)
    return SolveResult(success=ok, status=out["status"], message=out["message"], cost=float(cost),
                       iterations=out["iterations"], solve_wall_s=out["wall"],
                       solve_cpu_s=out["cpu"], coefs=x, max_violation=viol,
                       multipliers=out["multipliers"], solver=solver, method=method,
                       problem=problem, params=params)
