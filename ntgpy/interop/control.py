"""python-control's ``flatsys`` names and argument conventions, solved by ntgpy.

A python-control user's calls run unchanged with ``fs`` replaced by this module::

    import control.flatsys as fs                    import ntgpy.interop.control as fs
    traj = fs.point_to_point(vehicle_flat, timepts, x0, u0, xf, uf, cost=traj_cost,
                             constraints=constraints, basis=fs.BSplineFamily([0, 2, 4], 6))
    xd, ud = traj.eval(T)

* Systems: a :class:`control.flatsys.FlatSystem` (or :class:`~control.flatsys.LinearFlatSystem`)
  whose ``reverse(zflag, params)`` is traced once on SymPy symbols (:func:`flat_system`): its
  numpy calls (``np.zeros``, ``np.arctan2``, ...) are rebound to SymPy's for that call
  (``ntgpy.interop.control_trace``), and a map that still cannot be traced gets a clear
  ``TypeError`` naming its line; or an :class:`ntgpy.FlatSystem` with a python-control style
  ``forward(x, u, params)``.
* Costs and constraints: python-control's own (``control.optimal.quadratic_cost``,
  ``input_range_constraint``, ``(NonlinearConstraint, fun, lb, ub)`` tuples) or this module's
  equivalents, which need no python-control; they are traced the same way.
* Bases: :func:`BSplineFamily` (a degree and smoothness per flat output), python-control's
  ``BSplineFamily`` and ``PolyFamily`` (the same spline or polynomial space).
* Boundary conditions on the whole flag (:func:`flag_equality`): python-control's
  ``forward(x0, u0)`` at the ends, so the flat outputs' derivatives beyond the states are
  fixed as python-control fixes them.
* Start: the least-norm coefficients meeting the boundary flags (:func:`minimum_norm_guess`),
  python-control's own particular solution; an all-zero start would mean zero speed, where the
  car's flat map is singular.
* ``cost_sum="control"``: python-control's rectangle sums
  (``point_to_point``: :math:`\\sum_{k=1}^{T-2} L(t_k)(t_k - t_{k-1})`; ``solve_flat_ocp``:
  :math:`\\sum_{k=0}^{T-2} L(t_k)(t_{k+1} - t_k)`) and its constraint points (interior
  timepts for ``point_to_point``); the default ``"trapezoid"`` is NTG's rule.

The NLP is ntgpy's (IPOPT, exact sparse derivatives). python-control itself is imported only by
:func:`time_response` and ``SystemTrajectory.response``. The bases, costs and constraints
are in ``ntgpy.interop.control_terms``, the results in ``ntgpy.interop.control_results``;
everything is importable from here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.optimize as opt
from numpy.typing import ArrayLike

from ..flat import FlatSystem, as_expressions, flag_symbols, symbolic_call_error
from ..nlp import flag_collocation_matrix
from ..ocp import Constraint, OptimalControlProblem
from ..solvers import solve
from .control_terms import (BSplineFamily, as_basis, input_range_constraint, quadratic_cost,
                            state_range_constraint)
from .control_results import SystemTrajectory, time_response
from .control_trace import expression_list, symbol_array, with_sympy_numpy

__all__ = ["BSplineFamily", "as_basis", "flat_system", "flag_equality", "minimum_norm_guess",
           "point_to_point", "solve_flat_ocp", "solve_flat_optimal", "quadratic_cost",
           "input_range_constraint", "state_range_constraint", "SystemTrajectory",
           "time_response", "COST_SUMS"]

COST_SUMS = ("trapezoid", "control")
_ALIASES = {"x0": "initial_state", "u0": "initial_input", "xf": "final_state",
            "uf": "final_input", "T0": "initial_time", "cost": "integral_cost",
            "constraints": "trajectory_constraints"}


def _traced_list(label, value):
    return as_expressions(label, expression_list(value))


# -- systems ---------------------------------------------------------------------------------
def flat_system(sys: Any, params: dict | None = None, nderivs: Sequence[int] | None = None,
                codegen: str | None = None) -> FlatSystem:
    """An :class:`ntgpy.FlatSystem` from a :class:`control.flatsys.FlatSystem`.

    ``sys.reverse(zflag, params)`` is called once with ``zflag[i]`` an array of SymPy symbols
    (output ``i`` and its derivatives); its states and inputs become the expressions that
    ntgpy differentiates exactly.

    Parameters
    ----------
    sys : control.flatsys.FlatSystem
        Its ``reverse`` is called on SymPy symbols, with the numpy names of its own module
        rebound to SymPy's functions and object arrays
        (``ntgpy.interop.control_trace.with_sympy_numpy``): ``+ - * / **``, numpy's or
        SymPy's elementary functions and ``np.zeros`` work; ``math`` functions, branches on
        values and numpy calls in helpers of other modules do not.
    params : dict, optional
        Passed to ``forward``/``reverse``; default ``sys.params``. Their values are constants
        of the returned system.
    nderivs : sequence of int, optional
        Highest derivative of each flat output; default from ``len(zflag[i]) - 1`` of
        ``sys.forward`` at zero state and input.
    codegen : {None, "auto", "c", "numpy"}

    Raises
    ------
    TypeError
        ``sys`` has no ``forward``/``reverse``, or ``reverse`` fails on SymPy symbols (the
        message names the failing line and what to use instead).
    """
    if not (callable(getattr(sys, "reverse", None)) and callable(getattr(sys, "forward", None))
            and hasattr(sys, "nstates") and hasattr(sys, "ninputs")):
        raise TypeError(f"sys must be a control.flatsys.FlatSystem (forward, reverse, nstates, "
                        f"ninputs), got {type(sys).__name__}")
    params = getattr(sys, "params", {}) if params is None else params
    if nderivs is None:
        try:
            zflag = sys.forward(np.zeros(sys.nstates), np.zeros(sys.ninputs), params)
        except Exception as exc:
            raise ValueError(f"sys.forward(0, 0, params) failed ({type(exc).__name__}: {exc});"
                             f" pass nderivs (the flag length of each output minus 1)") from exc
        nderivs = [len(z) - 1 for z in zflag]
    flag = flag_symbols(nderivs)
    try:
        x, u = with_sympy_numpy(sys.reverse)([symbol_array(f) for f in flag], params)
    except (TypeError, AttributeError, ValueError) as exc:
        msg = str(symbolic_call_error(f"reverse(zflag, params) of {sys.name!r}", exc))
        if "float" in str(exc):
            msg = msg.replace("it calls a math function on a symbol: use the sympy function of "
                              "that name", "it stores a symbol into a float array (np.zeros, "
                              "np.empty) or calls a math function on one: return lists or "
                              "np.array([...]) of expressions, and use sympy functions")
        raise TypeError(msg) from None
    states, inputs = _traced_list("reverse (x)", x), _traced_list("reverse (u)", u)
    if (len(states), len(inputs)) != (sys.nstates, sys.ninputs):
        raise ValueError(f"reverse(zflag, params) of {sys.name!r} returned {len(states)} states "
                         f"and {len(inputs)} inputs, expected {sys.nstates} and {sys.ninputs}")
    names = {k: tuple(getattr(sys, f"{k}_labels", ()) or ()) or None
             for k in ("state", "input")}
    return FlatSystem(states=states, inputs=inputs, nderivs=list(nderivs), name=sys.name,
                      state_names=names["state"], input_names=names["input"], codegen=codegen)


def _resolve_system(sys, forward, params):
    """``(ntgpy system, forward(x, u) -> flag vector or None, python-control system or None)``."""
    if isinstance(sys, FlatSystem):
        if sys.nparams:
            raise ValueError(f"sys reads nparams={sys.nparams} parameter trajectories; these "
                             "helpers solve problems without parameters")
        if forward is not None and not callable(forward):
            raise TypeError(f"forward must be a callable (x, u, params) -> zflag, got "
                            f"{forward!r}")
        fwd = None if forward is None else (lambda x, u: forward(x, u, params))
        return sys, fwd, None
    if forward is not None:
        raise TypeError("forward is for an ntgpy FlatSystem; a python-control FlatSystem "
                        "brings its own")
    params = getattr(sys, "params", {}) if params is None else params
    return flat_system(sys, params), (lambda x, u: sys.forward(x, u, params)), sys


def _flag_vector(system, zflag, label):
    """A python-control ``zflag`` (one array per output) as a vector in flag order."""
    try:
        parts = [np.asarray(z, dtype=float).ravel() for z in zflag]
    except (TypeError, ValueError):
        raise TypeError(f"{label} must return one array per flat output, got {zflag!r}") from None
    lens = [r + 1 for r in system.nderivs]
    if [p.size for p in parts] != lens:
        raise ValueError(f"{label} returned flags of lengths {[p.size for p in parts]}, but the "
                         f"system's flag lengths are {lens} (nderivs + 1)")
    return np.concatenate(parts)


def _vector(name, value, n):
    v = np.asarray(value, dtype=float)
    v = np.full(n, float(v)) if v.ndim == 0 else v.ravel()
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a scalar or {n} finite values, got {value!r}")
    return v


# -- costs and constraints -------------------------------------------------------------------
def _cost(label, fun):
    """A python-control ``cost(x, u)`` as an ntgpy ``L(x, u, p)``."""
    if fun is None:
        return None
    if not callable(fun):
        raise TypeError(f"{label} must be a callable cost(x, u), got {fun!r}")

    fun = with_sympy_numpy(fun)

    def traced(x, u, p):
        value = fun(symbol_array(x), symbol_array(u))
        return value.item() if isinstance(value, np.ndarray) and value.size == 1 else value

    return traced


def _constraints(trajectory_constraints, system, T, interior_only):
    """python-control's constraint tuples as ntgpy trajectory :class:`Constraint` objects."""
    cons = trajectory_constraints
    if cons is None:
        return []
    if isinstance(cons, tuple):
        cons = [cons]
    if not isinstance(cons, list):
        raise TypeError(f"trajectory_constraints must be a list of tuples, got {cons!r}")
    out = []
    for k, c in enumerate(cons):
        if not (isinstance(c, tuple) and len(c) == 4):
            raise TypeError(f"trajectory_constraints[{k}] must be a tuple (LinearConstraint, A, "
                            f"lb, ub) or (NonlinearConstraint, fun, lb, ub), got {c!r}")
        kind, fun, lb, ub = c
        if kind is opt.LinearConstraint:
            A = np.atleast_2d(np.asarray(fun, dtype=float))
            if A.shape[1] != system.nstates + system.ninputs:
                raise ValueError(f"trajectory_constraints[{k}]: A must have nstates + ninputs ="
                                 f" {system.nstates + system.ninputs} columns, got {A.shape}")
            g = (lambda x, u, p, A=A: list(A @ np.concatenate([symbol_array(x), symbol_array(u)])))
        elif kind is opt.NonlinearConstraint:
            if not callable(fun):
                raise TypeError(f"trajectory_constraints[{k}]: fun must be callable, got {fun!r}")
            g = (lambda x, u, p, f=with_sympy_numpy(fun): _traced_list(
                f"trajectory_constraints[{k}]", f(symbol_array(x), symbol_array(u))))
        else:
            raise TypeError(f"trajectory_constraints[{k}]: the type must be "
                            f"scipy.optimize.LinearConstraint or NonlinearConstraint, got {kind!r}")
        nrow = len(g(system.state_exprs, system.input_exprs, ()))
        lb = np.broadcast_to(np.asarray(lb, dtype=float).reshape(-1, 1), (nrow, T)).copy()
        ub = np.broadcast_to(np.asarray(ub, dtype=float).reshape(-1, 1), (nrow, T)).copy()
        if interior_only:  # python-control's point_to_point skips the end points
            lb[:, [0, -1]], ub[:, [0, -1]] = -np.inf, np.inf
        out.append(Constraint(g, lb, ub, name=f"trajectory_constraints[{k}]"))
    return out


def flag_equality(system: FlatSystem, flag: ArrayLike, name: str | None = None) -> Constraint:
    """The whole flag equal to ``flag`` (at the location the constraint is placed at).

    Parameters
    ----------
    system : FlatSystem
    flag : array_like (nflag,) or sequence of array_like
        In :attr:`~ntgpy.flat.FlatSystem.flag_index` order, or python-control's ``zflag`` (one
        array per output).

    Notes
    -----
    The function returns the flag symbols themselves, which the problem evaluates on the
    splines' flag, whatever ``x``, ``u``; so it constrains the derivatives of the flat outputs
    that the states and inputs do not fix (the car's tangential acceleration), as
    python-control's ``point_to_point`` does.
    """
    if not isinstance(system, FlatSystem):
        raise TypeError(f"system must be an ntgpy FlatSystem, got {type(system).__name__}")
    zflag = isinstance(flag, (list, tuple)) and len(flag) > 0 and np.ndim(flag[0]) == 1
    value = (_flag_vector(system, flag, "flag") if zflag
             else _vector("flag", flag, system.nflag))
    return Constraint.equality(lambda x, u, p: list(system.flag_variables), value, name)


def minimum_norm_guess(problem: OptimalControlProblem, flags: dict,
                       start: ArrayLike | None = None) -> np.ndarray:
    """Coefficients closest to ``start`` (default 0: of least norm) meeting flag conditions.

    Solves :math:`\\min \\|c - c_s\\|` s.t. :math:`M c = Z`, where :math:`M` stacks the flag
    collocation matrices at the given times and :math:`Z` the flags there; python-control's
    particular solution (``lstsq(M, Z)``), and with ``start`` its projection of a fitted guess.

    Parameters
    ----------
    problem : OptimalControlProblem
    flags : dict
        ``{time: flag vector (nflag,)}``.
    start : array_like (nvars,), optional
    """
    if not isinstance(flags, dict) or not flags:
        raise TypeError(f"flags must be a non-empty dict {{time: flag}}, got {flags!r}")
    s = problem.system
    M = flag_collocation_matrix(problem.basis, s, list(flags)).toarray()
    # rows of M are flag entry-major, time-minor
    Z = np.array([_vector("flags", f, s.nflag) for f in flags.values()]).T.ravel()
    c0 = np.zeros(problem.nvars) if start is None else _vector("start", start, problem.nvars)
    return c0 + np.linalg.lstsq(M, Z - M @ c0, rcond=None)[0]


# -- problems --------------------------------------------------------------------------------
def _arguments(kwargs, values):
    """python-control's aliases (``x0``, ``cost``, ...) and its ``minimize_*`` keywords."""
    for alias, name in _ALIASES.items():
        if alias in kwargs:
            if values.get(name) is not None and not np.array_equal(values[name], 0):
                raise TypeError(f"{name} given twice (also as {alias})")
            values[name] = kwargs.pop(alias)
    solver = {"solver": kwargs.pop("solver", "auto"), "options": kwargs.pop("options", None),
              "warn": kwargs.pop("warn", True)}
    if "minimize_method" in kwargs or "minimize_options" in kwargs:  # scipy, as python-control
        solver.update(solver="scipy", method=kwargs.pop("minimize_method", None),
                      options=kwargs.pop("minimize_options", None))
    if kwargs:
        raise TypeError(f"unrecognized keywords: {sorted(kwargs)}")
    return values, solver


def _timepts(timepts, t0):
    tp = np.atleast_1d(np.asarray(timepts, dtype=float))
    if tp.ndim != 1 or tp.size < 1:
        raise ValueError(f"timepts must be a final time or a 1-D array, got {timepts!r}")
    return np.array([float(t0), tp[0]]) if tp.size == 1 else tp


def _weights(cost_sum, tp, interior):
    if cost_sum not in COST_SUMS:
        raise ValueError(f"cost_sum must be one of {COST_SUMS}, got {cost_sum!r}")
    if cost_sum == "trapezoid":
        return "trapezoid"
    w = np.zeros(tp.size)
    if interior:   # point_to_point: sum_{k=1}^{T-2} L(t_k) (t_k - t_{k-1})
        w[1:-1] = np.diff(tp)[:-1]
    else:          # solve_flat_ocp: sum_{k=0}^{T-2} L(t_k) (t_{k+1} - t_k)
        w[:-1] = np.diff(tp)
    return w


def _taylor_outputs(problem, flag, t0):
    """Flat outputs continuing the flag at ``t0`` as its Taylor polynomial, at the timepts."""
    s, tau = problem.system, problem.timepts - t0
    rows = iter(flag)
    return np.array([sum(next(rows) * tau**d / math.factorial(d) for d in range(r + 1))
                     for r in s.nderivs])


def _solve(problem, flags, initial_guess, solver, csys, params):
    if initial_guess is None and len(flags) == 1:
        # only the initial flag: the least-norm coefficients would bring the outputs to rest
        # (zero speed, where the car's map is singular); continue the initial motion instead
        ((t0, Z0),) = flags.items()
        guess = minimum_norm_guess(problem, flags, problem.coefs_from_flat_outputs(
            problem.timepts, _taylor_outputs(problem, Z0, t0)))
    elif initial_guess is None:
        guess = minimum_norm_guess(problem, flags)
    else:
        g = np.asarray(initial_guess, dtype=float)
        if g.shape == (problem.system.noutputs, problem.timepts.size):
            # python-control's convention: flat outputs at timepts, fitted, then projected
            # onto the boundary conditions
            g = minimum_norm_guess(problem, flags, problem.coefs_from_flat_outputs(
                problem.timepts, g))
        elif g.shape != (problem.nvars,):
            raise ValueError(f"initial_guess must be flat outputs at timepts, shape "
                             f"({problem.system.noutputs}, {problem.timepts.size}), or "
                             f"coefficients ({problem.nvars},), got {g.shape}")
        guess = g
    # a failed solve warns (ntgpy.solve's SolveWarning, as python-control warns) unless warn=False
    return SystemTrajectory(problem, solve(problem, guess, **solver), csys, params)


def point_to_point(sys: Any, timepts: ArrayLike, initial_state: ArrayLike = 0,
                   initial_input: ArrayLike = 0, final_state: ArrayLike = 0,
                   final_input: ArrayLike = 0, initial_time: float = 0,
                   integral_cost: Callable | None = None, basis: Any = None,
                   trajectory_constraints: list | tuple | None = None,
                   initial_guess: ArrayLike | None = None, params: dict | None = None, *,
                   forward: Callable | None = None, cost_sum: str = "trapezoid",
                   **kwargs: Any) -> SystemTrajectory:
    """python-control's ``point_to_point``: from ``(x0, u0)`` at ``timepts[0]`` to
    ``(xf, uf)`` at ``timepts[-1]``, optionally minimising ``integral_cost`` subject to
    ``trajectory_constraints``.

    The whole flag is fixed at both ends (``forward(x0, u0)``, ``forward(xf, uf)``,
    :func:`flag_equality`); the start is the least-norm solution of those conditions
    (:func:`minimum_norm_guess`).

    Parameters
    ----------
    sys : control.flatsys.FlatSystem or ntgpy.FlatSystem
        An ntgpy system needs ``forward``.
    timepts : float or array_like
        Collocation timepts (or the final time, for a problem without cost).
    initial_state, initial_input, final_state, final_input : array_like or float
        Also ``x0``, ``u0``, ``xf``, ``uf``.
    initial_time : float
        Also ``T0``; used when ``timepts`` is a float.
    integral_cost : callable ``cost(x, u)``, optional
        Also ``cost``.
    basis : BSplineBasis, BSplineProduct or python-control basis, optional
        Default: polynomials of degree ``2 (nstates + ninputs) - 1`` (python-control's).
    trajectory_constraints : list of tuple, optional
        Also ``constraints``; python-control's ``(LinearConstraint, A, lb, ub)`` or
        ``(NonlinearConstraint, fun, lb, ub)``.
    initial_guess : array_like, optional
        Flat outputs at ``timepts`` ``(noutputs, T)`` or coefficients ``(nvars,)``.
    params : dict, optional
        For python-control's ``forward``/``reverse``.
    forward : callable ``forward(x, u, params) -> zflag``, optional
        For an ntgpy system.
    cost_sum : {"trapezoid", "control"}
        ``"control"``: python-control's sum and constraint points (module doc).
    **kwargs
        ``solver``, ``options``, ``warn`` (:func:`ntgpy.solve`), or python-control's
        ``minimize_method``/``minimize_options`` (then scipy solves).

    Returns
    -------
    SystemTrajectory
    """
    v, solver = _arguments(kwargs, dict(
        initial_state=initial_state, initial_input=initial_input, final_state=final_state,
        final_input=final_input, initial_time=initial_time, integral_cost=integral_cost,
        trajectory_constraints=trajectory_constraints))
    system, fwd, csys = _resolve_system(sys, forward, params)
    if fwd is None:
        raise TypeError("point_to_point of an ntgpy FlatSystem needs forward(x, u, params) "
                        "for the boundary flags")
    tp = _timepts(timepts, v["initial_time"])
    n, m = system.nstates, system.ninputs
    Z0 = _flag_vector(system, fwd(_vector("initial_state", v["initial_state"], n),
                                  _vector("initial_input", v["initial_input"], m)), "forward")
    Zf = _flag_vector(system, fwd(_vector("final_state", v["final_state"], n),
                                  _vector("final_input", v["final_input"], m)), "forward")
    problem = OptimalControlProblem(
        system, as_basis(basis, system, tp[0], tp[-1]), tp,
        integral_cost=_cost("integral_cost", v["integral_cost"]),
        initial=[flag_equality(system, Z0, "initial flag")],
        final=[flag_equality(system, Zf, "final flag")],
        trajectory=_constraints(v["trajectory_constraints"], system, tp.size,
                                interior_only=cost_sum == "control"),
        quadrature=_weights(cost_sum, tp, interior=True))
    return _solve(problem, {tp[0]: Z0, tp[-1]: Zf}, initial_guess, solver, csys, params)


def solve_flat_ocp(sys: Any, timepts: ArrayLike, initial_state: ArrayLike = 0,
                   initial_input: ArrayLike = 0, integral_cost: Callable | None = None,
                   basis: Any = None, terminal_cost: Callable | None = None,
                   trajectory_constraints: list | tuple | None = None,
                   initial_guess: ArrayLike | None = None, params: dict | None = None, *,
                   forward: Callable | None = None, cost_sum: str = "trapezoid",
                   **kwargs: Any) -> SystemTrajectory:
    """python-control's ``solve_flat_ocp`` (``solve_flat_optimal``): from ``(x0, u0)``,
    minimise ``integral_cost`` plus ``terminal_cost`` at ``timepts[-1]``.

    The whole flag is fixed at ``timepts[0]``; trajectory constraints hold at every timept.
    The default start continues the initial flag (each output's Taylor polynomial), fitted
    and projected onto the initial condition (python-control starts from ones in its null
    space; the least-norm solution alone would bring the outputs to rest); an
    ``initial_guess`` of flat outputs is fitted and projected likewise, as python-control
    does. Parameters as :func:`point_to_point`; ``cost_sum="control"`` gives python-control's
    left rectangle sum.

    Returns
    -------
    SystemTrajectory
    """
    v, solver = _arguments(kwargs, dict(
        initial_state=initial_state, initial_input=initial_input, integral_cost=integral_cost,
        trajectory_constraints=trajectory_constraints))
    if v["integral_cost"] is None and terminal_cost is None:
        raise TypeError("solve_flat_ocp needs integral_cost and/or terminal_cost")
    system, fwd, csys = _resolve_system(sys, forward, params)
    if fwd is None:
        raise TypeError("solve_flat_ocp of an ntgpy FlatSystem needs forward(x, u, params) "
                        "for the initial flag")
    tp = _timepts(timepts, 0.0)
    Z0 = _flag_vector(system, fwd(_vector("initial_state", v["initial_state"], system.nstates),
                                  _vector("initial_input", v["initial_input"], system.ninputs)),
                      "forward")
    problem = OptimalControlProblem(
        system, as_basis(basis, system, tp[0], tp[-1]), tp,
        integral_cost=_cost("integral_cost", v["integral_cost"]),
        terminal_cost=_cost("terminal_cost", terminal_cost),
        initial=[flag_equality(system, Z0, "initial flag")],
        trajectory=_constraints(v["trajectory_constraints"], system, tp.size, False),
        quadrature=_weights(cost_sum, tp, interior=False))
    return _solve(problem, {tp[0]: Z0}, initial_guess, solver, csys, params)


solve_flat_optimal = solve_flat_ocp
