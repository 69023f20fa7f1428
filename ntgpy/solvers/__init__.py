"""One ``solve`` for the transcribed optimal control problem, three back ends (layer 4).

* ``solver="auto"`` (default): IPOPT when cyipopt is installed, else SQP with a
  :class:`FallbackWarning` naming the pip command that adds IPOPT.
* ``solver="ipopt"`` (the reference of the paper's figures): IPOPT through cyipopt with the
  exact sparse gradient, Jacobian and Hessian of the Lagrangian (:mod:`ntgpy.solvers.ipopt`).
* ``solver="scipy"``: :func:`scipy.optimize.minimize` with ``method="SLSQP"`` or
  ``"trust-constr"`` (:mod:`ntgpy.solvers.scipy_backend`).
* ``solver="sqp"``: exact-Hessian SQP on dense QPs solved by DAQP, with a fixed-iteration
  mode for real-time iterations (:mod:`ntgpy.solvers.sqp`, options :class:`SQPOptions`);
  :class:`RealTimeIteration` splits one such step into preparation and feedback.

Every back end returns a :class:`SolveResult` with KKT residuals, and stops at
``time_budget`` wall seconds with the message "time budget exceeded after ... s".

A solve that does not succeed issues a :class:`SolveWarning` (``warnings.warn``, as
python-control's ``solve_ocp`` does), unless ``warn=False``; every solve is logged on the
logger ``ntgpy.solve`` (DEBUG: back end, status, iterations, time; INFO: a failure).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import warnings
from collections.abc import Callable, Mapping
from numbers import Real

import numpy as np
from numpy.typing import ArrayLike

from ..nlp import NLP
from ..ocp import OptimalControlProblem
from .ipopt import DEFAULT_IPOPT_OPTIONS, IPOPT_INSTALL_HINT, solve_ipopt
from .result import (FallbackWarning, KKTResiduals, SolveResult, SolveWarning,
                     constraint_violation, kkt_residuals)
from .scipy_backend import SCIPY_METHODS, solve_scipy
from .rti import RealTimeIteration
from .sqp import SQP_STATUS, SQPOptions, solve_sqp

__all__ = ["SolveResult", "KKTResiduals", "SQPOptions", "SQP_STATUS", "RealTimeIteration",
           "solve", "SOLVERS", "DEFAULT_IPOPT_OPTIONS", "SolveWarning", "FallbackWarning",
           "ipopt_available", "resolve_solver"]

#: The back ends of :func:`solve` and their methods ("auto" picks "ipopt" or "sqp").
SOLVERS = {"auto": (None,), "ipopt": (None,), "scipy": SCIPY_METHODS, "sqp": (None,)}

_all = np.logical_and.reduce  # ndarray.all of a vector without its Python wrapper

log = logging.getLogger("ntgpy.solve")
fallback_log = logging.getLogger("ntgpy.fallback")


def ipopt_available() -> bool:
    """Whether the ``cyipopt`` module (IPOPT's binding) can be imported."""
    return importlib.util.find_spec("cyipopt") is not None


def _positive_float(name: str, value: object, allow_none: bool = False) -> float:
    """``value`` as a positive finite float, else a ``ValueError`` (saying "or None" when
    None is allowed: the caller passes None through)."""
    if not (type(value) is float or (not isinstance(value, bool) and isinstance(value, Real))) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number{' or None' * allow_none},"
                         f" got {value!r}")
    return float(value)


def solve(problem: OptimalControlProblem, initial_guess: ArrayLike | None = None,
          solver: str = "auto", method: str | None = None, *,
          params: ArrayLike | Callable | None = None,
          bounds: Mapping[str, tuple] | None = None,
          options: dict | SQPOptions | None = None,
          multipliers: ArrayLike | None = None, derivatives: str = "exact",
          feasibility_tol: float = 1e-6, time_budget: float | None = None,
          warn: bool = True, reuse_nlp: NLP | None = None,
          bound_nlp: NLP | None = None) -> SolveResult:
    """Solve an :class:`~ntgpy.ocp.OptimalControlProblem`.

    Parameters
    ----------
    problem : OptimalControlProblem
    initial_guess : array_like (nvars,), optional
        Starting coefficients (a warm start); zeros by default.
    solver : {"auto", "ipopt", "scipy", "sqp"}
        ``"auto"``: ``"ipopt"`` when cyipopt is installed, else ``"sqp"`` with a
        :class:`FallbackWarning` that names the pip command adding IPOPT (``options`` are then
        IPOPT options, and giving some without cyipopt is an ``ImportError``). IPOPT is the
        reference of the paper's figures; SQP (DAQP, a core dependency) converges to the same
        optima on the test problems. ``"ipopt"`` without cyipopt is an ``ImportError`` with
        that pip command.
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
    warn : bool
        Issue a :class:`SolveWarning` when the solve does not succeed, and a
        :class:`FallbackWarning` when ``"auto"`` falls back to SQP (default True). The
        controllers pass False and report through their run instead.
    reuse_nlp : ntgpy.nlp.NLP, optional
        An NLP of ``problem`` (from :meth:`~ntgpy.ocp.OptimalControlProblem.nlp`) that no
        other solve is using: rebound to this solve's ``params`` and ``bounds``
        (:meth:`ntgpy.nlp.NLP.rebind`) instead of building a new one. The agents of
        :class:`~ntgpy.distributed.DistributedRHC` keep theirs.
    bound_nlp : ntgpy.nlp.NLP, optional
        An NLP of ``problem`` already bound to this solve's parameters and bounds (built by
        :meth:`~ntgpy.ocp.OptimalControlProblem.nlp` or rebound by its caller), solved as it
        is: ``params`` is then only recorded in the result, and ``bounds`` and ``reuse_nlp``
        must be None. For callers that set many solves' bounds faster than the general
        ``bounds`` dict does (the agents of a block, :mod:`ntgpy.distributed.update`).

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
    if not isinstance(warn, bool):
        raise TypeError(f"warn must be True or False, got {warn!r}")
    if solver == "auto":
        if options and not ipopt_available():
            raise ImportError(f"solver='auto' was given IPOPT options, but cyipopt is not "
                              f"installed: {IPOPT_INSTALL_HINT}; or pass solver='sqp' with "
                              f"SQPOptions")
        solver = resolve_solver(solver, warn)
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
    if time_budget is not None:
        time_budget = _positive_float("time_budget", time_budget, allow_none=True)
    if solver == "sqp":
        if options is not None and not isinstance(options, (dict, SQPOptions)):
            raise TypeError(f"options for solver='sqp' must be an SQPOptions or a dict, got "
                            f"{type(options).__name__}")
        sqp_options = SQPOptions.from_value(options)
    elif options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict, got {type(options).__name__}")
    backend_options = dict(options) if isinstance(options, dict) else {}
    n = problem.nvars
    x0 = np.zeros(n) if initial_guess is None else np.asarray(initial_guess, dtype=float)
    if x0.shape != (n,):
        raise ValueError(f"initial_guess must have shape ({n},), got {x0.shape}")
    if not _all(np.isfinite(x0)):
        raise ValueError("initial_guess must be finite")
    if bound_nlp is not None:
        if reuse_nlp is not None or bounds is not None:
            raise ValueError("bound_nlp is solved as it is bound: pass neither reuse_nlp nor "
                             "bounds with it")
        if not isinstance(bound_nlp, NLP) or bound_nlp.transcription is not problem.transcription:
            raise ValueError("bound_nlp must be an NLP of this problem (from problem.nlp())")
        nlp = bound_nlp
    elif reuse_nlp is None:
        nlp = problem.nlp(params=params, bounds=bounds)
    else:  # the caller's NLP of this problem, rebound (the same NLP as problem.nlp's)
        if not isinstance(reuse_nlp, NLP) or reuse_nlp.transcription is not problem.transcription:
            raise ValueError("reuse_nlp must be an NLP of this problem (from problem.nlp())")
        nlp = reuse_nlp.rebind([problem.params_at(params, b.times)
                                for b in problem.transcription.blocks],
                               *problem.constraint_bounds(bounds))
    out, cost, viol, kkt = _run(nlp, problem, solver, method, x0, backend_options,
                                sqp_options if solver == "sqp" else None, multipliers,
                                derivatives, time_budget)
    m, x = nlp.m, out.x
    ok = bool(out.ok and math.isfinite(cost) and viol <= feasibility_tol)
    mult = np.zeros(m) if out.multipliers is None else out.multipliers
    log.debug("solver=%s: status %s (%s), %d iterations, %.4g s, cost %.10g, violation %.3g",
              solver, out.status, out.message, out.iterations, out.wall, cost, viol)
    if not ok and (warn or log.isEnabledFor(logging.INFO)):  # (the reason said only if heard)
        if not out.ok:
            why = f"status {out.status}: {out.message}"
        elif not math.isfinite(cost):
            why = f"{out.message}, but the cost is not finite"
        else:
            why = (f"{out.message}, but the constraint violation {viol:.3g} exceeds "
                   f"feasibility_tol={feasibility_tol:g}")
        log.info("solver=%s failed: %s", solver, why)
        if warn:
            warnings.warn(f"unable to solve the optimal control problem (solver={solver!r}): "
                          f"{why}", SolveWarning, stacklevel=2)
    return SolveResult(success=ok, status=out.status, message=out.message, cost=float(cost),
                       iterations=out.iterations, solve_wall_s=out.wall, solve_cpu_s=out.cpu,
                       coefs=x, max_violation=viol, multipliers=mult, solver=solver,
                       method=method, problem=problem, params=params, kkt=kkt,
                       info=dict(out.info))


def _run(nlp: NLP, problem: OptimalControlProblem, solver: str, method: str | None,
         x0: np.ndarray, backend_options: dict, sqp_options: SQPOptions | None,
         multipliers: ArrayLike | None, derivatives: str, time_budget: float | None) -> tuple:
    """One back end's solve of ``nlp`` and the checks of its result at the collocation points:
    ``(backend output, cost, constraint violation, KKT residuals or None)``."""
    if multipliers is not None:
        multipliers = np.asarray(multipliers, dtype=float)
        if multipliers.shape != (nlp.m,) or not _all(np.isfinite(multipliers)):
            raise ValueError(f"multipliers must be a finite array of shape ({nlp.m},), got "
                             f"shape {multipliers.shape}")
    if solver == "ipopt":
        out = solve_ipopt(nlp, x0, backend_options, multipliers, time_budget)
    elif solver == "scipy":
        out = solve_scipy(nlp, problem, x0, method or "SLSQP", backend_options, derivatives,
                          time_budget)
    else:
        out = solve_sqp(nlp, x0, sqp_options or SQPOptions(), multipliers, time_budget)
    x = out.x
    kkt = None
    if _all(np.isfinite(x)):
        if out.values is not None and out.values[0] is x:
            # the back end's own evaluation at this very array (BackendOutput.values)
            cost, g = out.values[1], out.values[2]
        else:
            cost, g = nlp.objective(x), nlp.constraints(x)
        if out.kkt is not None:  # the back end's own final check, at this x and multipliers
            kkt = out.kkt
        elif out.multipliers is not None and np.isfinite(cost):
            kkt = kkt_residuals(nlp.gradient(x), nlp.jacobian_transpose(x, out.multipliers), g,
                                out.multipliers, nlp.cl, nlp.cu)
        # the KKT check's primal feasibility is this very violation (same g and bounds)
        viol = constraint_violation(nlp.cl, nlp.cu, g) if kkt is None else kkt.primal_feasibility
    else:
        cost, viol = np.inf, np.inf
    return out, cost, viol, kkt


def resolve_solver(solver: str, warn: bool = True) -> str:
    """``solver`` with ``"auto"`` replaced by ``"ipopt"`` when cyipopt imports, else by
    ``"sqp"``, announced by a :class:`FallbackWarning` (unless ``warn=False``) and on the
    logger ``ntgpy.fallback``; any other name is returned as it is."""
    if solver != "auto" or ipopt_available():
        return "ipopt" if solver == "auto" else solver
    msg = f"cyipopt is not installed: solving with solver='sqp' instead; {IPOPT_INSTALL_HINT}"
    fallback_log.info(msg)
    if warn:  # stacklevel 3: the caller of solve() or of the controller's constructor
        warnings.warn(msg, FallbackWarning, stacklevel=3)
    return "sqp"
