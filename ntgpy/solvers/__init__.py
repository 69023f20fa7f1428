"""One ``solve`` for the transcribed optimal control problem, three back ends (layer 4).

* ``solver="ipopt"`` (default, the reference): IPOPT through cyipopt with the exact sparse
  gradient, Jacobian and Hessian of the Lagrangian (:mod:`ntgpy.solvers.ipopt`).
* ``solver="scipy"``: :func:`scipy.optimize.minimize` with ``method="SLSQP"`` or
  ``"trust-constr"`` (:mod:`ntgpy.solvers.scipy_backend`).
* ``solver="sqp"``: exact-Hessian SQP on dense QPs solved by DAQP, with a fixed-iteration
  mode for real-time iterations (:mod:`ntgpy.solvers.sqp`, options :class:`SQPOptions`);
  :class:`RealTimeIteration` splits one such step into preparation and feedback.

Every back end returns a :class:`SolveResult` with KKT residuals, and stops at
``time_budget`` wall seconds with the message "time budget exceeded after ... s".
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

from ..ocp import OptimalControlProblem
from .ipopt import DEFAULT_IPOPT_OPTIONS, solve_ipopt
from .result import KKTResiduals, SolveResult, constraint_violation, kkt_residuals
from .scipy_backend import SCIPY_METHODS, solve_scipy
from .rti import RealTimeIteration
from .sqp import SQP_STATUS, SQPOptions, solve_sqp

__all__ = ["SolveResult", "KKTResiduals", "SQPOptions", "SQP_STATUS", "RealTimeIteration",
           "solve", "SOLVERS", "DEFAULT_IPOPT_OPTIONS"]

SOLVERS = {"ipopt": (None,), "scipy": SCIPY_METHODS, "sqp": (None,)}


def _positive_float(name, value, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name} must be a positive finite number{' or None' * allow_none},"
                         f" got {value!r}")
    return float(value)


def solve(problem, initial_guess=None, solver="ipopt", method=None, *, params=None,
          bounds=None, options=None, multipliers=None, derivatives="exact",
          feasibility_tol=1e-6, time_budget=None):
    """Solve an :class:`~ntgpy.ocp.OptimalControlProblem`.

    Parameters
    ----------
    problem : OptimalControlProblem
    initial_guess : array_like (nvars,), optional
        Starting coefficients (a warm start); zeros by default.
    solver : {"ipopt", "scipy", "sqp"}
    method : str, optional
        For ``solver="scipy"``: ``"SLSQP"`` (default) or ``"trust-constr"``.
    params : array_like or callable, optional
        The flat system's external parameter trajectories, see
        :meth:`OptimalControlProblem.nlp`.
    bounds : dict, optional
        ``{constraint name: (lb, ub)}`` replacing the bounds given at construction.
    options : dict or SQPOptions, optional
        IPOPT options; ``scipy.optimize.minimize`` options (unknown ones are an error listing
        the valid ones); for ``"sqp"`` an :class:`SQPOptions` or a dict of its fields, e.g.
        ``{"fixed_iterations": 1}`` for one real-time iteration.
    multipliers : array_like (ncons,), optional
        Constraint multipliers of a previous solve (IPOPT's sign convention), a warm start of
        the dual variables: IPOPT (sets ``warm_start_init_point``) and SQP (the first QP's
        Hessian, and DAQP's initial active set).
    derivatives : {"exact", "finite-difference"}
        scipy only: exact derivatives or scipy's finite differences.
    feasibility_tol : float
        ``success`` also requires the constraint violation at the collocation points to be
        below this.
    time_budget : float, optional
        Wall seconds the back end may take: IPOPT's ``max_wall_time``, a deadline in scipy's
        callback, SQP's own loop. A solve it stops has ``success=False`` and the message
        "time budget exceeded after ... s".

    Returns
    -------
    SolveResult

    Examples
    --------
    Rest-to-rest double integrator on [0, 1]: the optimum is u(t) = 6 − 12t with cost 12
    (the trapezoid rule on 41 timepts biases the discrete optimum by ~1e-2).

    >>> from ntgpy import FlatSystem, BSplineBasis, OptimalControlProblem, Constraint
    >>> di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    >>> ocp = OptimalControlProblem(
    ...     di, BSplineBasis.uniform(0, 1, 4, 5, 2), np.linspace(0, 1, 41),
    ...     integral_cost=lambda x, u, p: u[0]**2,
    ...     initial=[Constraint.equality(lambda x, u, p: x, [0, 0])],
    ...     final=[Constraint.equality(lambda x, u, p: x, [1, 0])])
    >>> res = solve(ocp)
    >>> bool(res.success), round(res.cost, 1)
    (True, 12.0)
    >>> sqp = solve(ocp, solver="sqp")
    >>> bool(sqp.success), abs(sqp.cost - res.cost) < 1e-8
    (True, True)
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
        raise ValueError(f"solver={solver!r} takes no method, got method={method!r}")
    if derivatives not in ("exact", "finite-difference"):
        raise ValueError(f"derivatives must be 'exact' or 'finite-difference', got {derivatives!r}")
    if solver != "scipy" and derivatives != "exact":
        raise ValueError(f"solver={solver!r} uses exact derivatives; "
                         "derivatives='finite-difference' is for solver='scipy'")
    feasibility_tol = _positive_float("feasibility_tol", feasibility_tol)
    time_budget = _positive_float("time_budget", time_budget, allow_none=True)
    if solver == "sqp":
        if options is not None and not isinstance(options, (dict, SQPOptions)):
            raise TypeError(f"options for solver='sqp' must be an SQPOptions or a dict, got "
                            f"{type(options).__name__}")
        sqp_options = SQPOptions.from_value(options)
    elif options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict, got {type(options).__name__}")
    options = dict(options or {}) if solver != "sqp" else None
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
        out = solve_ipopt(nlp, x0, options, multipliers, time_budget)
    elif solver == "scipy":
        out = solve_scipy(nlp, problem, x0, method, options, derivatives, time_budget)
    else:
        out = solve_sqp(nlp, x0, sqp_options, multipliers, time_budget)
    x = out.x
    kkt = None
    if np.all(np.isfinite(x)):
        cost = nlp.objective(x)
        g = nlp.constraints(x)
        viol = constraint_violation(nlp.cl, nlp.cu, g)
        if out.multipliers is not None and np.isfinite(cost):
            jr, jc = nlp.jacobianstructure()
            jt_lam = np.bincount(jc, weights=nlp.jacobian(x) * out.multipliers[jr],
                                 minlength=nlp.n)
            kkt = kkt_residuals(nlp.gradient(x), jt_lam, g, out.multipliers, nlp.cl, nlp.cu)
    else:
        cost, viol = np.inf, np.inf
    ok = bool(out.ok and np.isfinite(cost) and viol <= feasibility_tol)
    mult = np.zeros(nlp.m) if out.multipliers is None else out.multipliers
    return SolveResult(success=ok, status=out.status, message=out.message, cost=float(cost),
                       iterations=out.iterations, solve_wall_s=out.wall, solve_cpu_s=out.cpu,
                       coefs=x, max_violation=viol, multipliers=mult, solver=solver,
                       method=method, problem=problem, params=params, kkt=kkt,
                       info=dict(out.info))
