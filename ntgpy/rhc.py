"""Centralized receding horizon control: a controller for :func:`ntgpy.closed_loop.run`.

At each update time ``t_k`` (Dunbar, CDC 2006, Section III; Assumption 4's initial solve is
the update at ``t_0``) :class:`CentralizedRHC`

1. fixes the measured state ``x(t_k)`` as the initial condition of the optimal control
   problem over the window ``[t_k, t_k + T]``;
2. solves it, warm-started from the previous prediction shifted by δ (:class:`WarmStart`);
3. returns the *predicted* control ``u^p(·; t_k)`` for ``[t_k, t_k + δ)``, eq. (5) (then the
   terminal controller, if the prediction ends first).

The optimal control problem is time invariant and built once on the local window ``[0, T]``;
only the initial-condition bounds change between updates.

If a solve fails (no convergence, a violated constraint, the time budget exceeded) the
controller falls back to the remainder of the last verified prediction (the centralized
analogue of the feasible control of eq. (7)), beyond whose horizon the terminal controller
takes over, saturated to the input bounds; the record says why.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any, Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike

from .bspline import BSplineProduct
from .closed_loop import ControlSegment, Decision, UpdateRecord
from .integration import IntegratorOptions, integrate
from .results import verdict
from .ocp import OptimalControlProblem
from .solvers import RealTimeIteration, resolve_solver, solve
from .trajectory import SplineTrajectory

__all__ = ["RHCOptions", "CentralizedRHC", "WarmStart", "WARM_START_IPOPT_OPTIONS",
           "BUILTIN_SOLVERS", "input_bounds_of", "check_solver", "frozen_options"]

logger = logging.getLogger("ntgpy.rhc")

#: IPOPT options added to warm-started solves unless the caller sets them: a small initial
#: barrier parameter keeps IPOPT near the (good) warm start instead of re-centring it; on the
#: paper's agent problems this cut the mean iterations from 11.9 to 8.0 (same solutions).
WARM_START_IPOPT_OPTIONS = MappingProxyType({"mu_init": 1e-5})

#: The back ends of :func:`ntgpy.solve` a controller can name.
BUILTIN_SOLVERS = ("ipopt", "scipy", "sqp")


def check_solver(solver: str | Callable) -> str | Callable:
    """``solver`` if it names a built-in back end or is callable, else a ``ValueError``."""
    if not (solver in BUILTIN_SOLVERS or callable(solver)):
        raise ValueError(f"solver must be one of {BUILTIN_SOLVERS} or a callable with "
                         f"ntgpy.solve's signature, got {solver!r}")
    return solver


def frozen_options(options: Mapping | None) -> MappingProxyType | None:
    """Solver options as a read-only mapping (None stays None), else a ``TypeError``."""
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise TypeError(f"solver_options must be a mapping, got {type(options).__name__}")
    return MappingProxyType(dict(options))


@dataclass(frozen=True)
class RHCOptions:
    """Options of :class:`CentralizedRHC`.

    Attributes
    ----------
    solver : str or callable
        ``"auto"`` (default: ``"ipopt"`` when cyipopt is installed, else ``"sqp"`` with a
        :class:`ntgpy.FallbackWarning`, resolved when :class:`CentralizedRHC` is made),
        ``"ipopt"``, ``"scipy"``, ``"sqp"``, or a callable with :func:`ntgpy.solve`'s
        signature (``solver(problem, guess, *, options, params, bounds, multipliers)``), e.g.
        a wrapper that times or injects failures.
    method : str, optional
        Passed to :func:`ntgpy.solve` (``"SLSQP"``, ``"trust-constr"`` with ``"scipy"``).
    solver_options : mapping, optional
    time_budget : float, optional
        Wall seconds per solve; a slower solve is rejected (``fallback_reason="time budget"``).
    warm_start : bool
        Start each solve from the previous prediction shifted by δ (:class:`WarmStart`).
    warm_start_multipliers : bool
        Also pass the previous constraint multipliers.
    initial_constraint : str
        Name of the problem's initial-time constraint ``x(0) = x0``; its bounds are set to the
        measured state at every update.
    real_time_iteration : bool
        With ``solver="sqp"``: one SQP step per update (Diehl et al.'s real-time iteration),
        *prepared* (linearisation, QP set-up) when the previous update is accepted and *fed
        back* with the measured state at the update, so the latency after the measurement is
        one QP (:class:`ntgpy.solvers.RealTimeIteration`). The first update, and any whose
        KKT residual exceeds ``rti_kkt_threshold``, converges fully instead.
    rti_kkt_threshold : float
        Largest KKT residual (∞-norm) accepted from a real-time iteration step.
    """

    solver: str | Callable = "auto"
    method: str | None = None
    solver_options: Mapping | None = None
    time_budget: float | None = None
    warm_start: bool = True
    warm_start_multipliers: bool = False
    initial_constraint: str = "x0"
    real_time_iteration: bool = False
    rti_kkt_threshold: float = 1e-2

    def __post_init__(self) -> None:
        if not (isinstance(self.solver, str) and self.solver == "auto"):
            check_solver(self.solver)
        object.__setattr__(self, "solver_options", frozen_options(self.solver_options))
        if self.real_time_iteration and self.solver != "sqp":
            raise ValueError(f"real_time_iteration=True needs solver='sqp', got "
                             f"{self.solver!r}")
        k = self.rti_kkt_threshold
        if isinstance(k, bool) or not isinstance(k, numbers.Real) or not (0 < k < math.inf):
            raise ValueError(f"rti_kkt_threshold must be a positive finite number, got {k!r}")
        b = self.time_budget
        if b is not None and (isinstance(b, bool) or not isinstance(b, numbers.Real)
                              or not (0 < b < math.inf)):
            raise ValueError(f"time_budget must be None or a positive finite number, got {b!r}")
        if not isinstance(self.initial_constraint, str):
            raise TypeError(f"initial_constraint must be a constraint name, got "
                            f"{self.initial_constraint!r}")


class WarmStart:
    """The previous prediction shifted by δ and re-projected onto the window.

    The remainder ``[t_k + δ, t_k + T]`` comes from the previous spline. The last δ comes from
    the closed loop of the controller's model under the terminal controller, started at the
    predicted terminal state, when both are given; otherwise the flat outputs are continued
    at their final rate (first-order extrapolation), so a moving system keeps moving. The fit
    is least squares at the collocation timepts (a fixed pseudo-inverse, computed once).
    """

    def __init__(self, problem: OptimalControlProblem, model: Callable | None = None,
                 terminal_controller: Callable | None = None,
                 output_map: Callable | None = None,
                 integrator: IntegratorOptions = IntegratorOptions()) -> None:
        self.problem = problem
        self.model = model
        self.kappa = terminal_controller
        self.output_map = output_map
        self.integrator = integrator
        self.tp = problem.timepts
        # one pseudo-inverse for a shared space; one per flat output for a BSplineProduct
        bases = problem.basis.output_bases(problem.system.noutputs)
        shared = not isinstance(problem.basis, BSplineProduct)
        self.pinvs = tuple(np.linalg.pinv(b.collocation(self.tp).toarray())
                           for b in (bases[:1] if shared else bases))
        self.t0 = problem.basis.interval[0]

    def __call__(self, pred: SplineTrajectory, t_next: float) -> np.ndarray:
        tglob = t_next + (self.tp - self.t0)
        Y = pred.outputs(np.minimum(tglob, pred.t_end))
        tail = tglob > pred.t_end + 1e-12
        if tail.any():
            if self.kappa is not None and self.output_map is not None and self.model is not None:
                xT = pred.states(pred.t_end)[:, 0]
                sol = integrate(self.model, (pred.t_end, float(tglob[-1])), xT,
                                lambda t, x: self.kappa(x), self.integrator,
                                t_eval=tglob[tail])
                Y[:, tail] = np.asarray(self.output_map(sol.y), dtype=float)
            else:  # first-order continuation of the flat outputs
                rate = pred.outputs([pred.t_end], deriv=1)
                Y[:, tail] += rate * (tglob[tail] - pred.t_end)
        if len(self.pinvs) == 1:
            return (self.pinvs[0] @ Y.T).T.ravel()
        return np.concatenate([P @ y for P, y in zip(self.pinvs, Y)])


class CentralizedRHC:
    """Receding horizon control with one optimal control problem (Section III, centralized).

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem over the local window; its horizon ``T`` is the basis interval's length.
        Its states must be in the plant's coordinates; ``options.initial_constraint`` names its
        initial-state constraint.
    period : float
        Update period δ, ``0 < δ <= T``.
    options : RHCOptions
    terminal_controller : callable, optional
        ``u = κ(x)``: applied after the prediction's end, and (saturated to ``input_bounds``)
        when no verified prediction is left; with ``model`` and ``output_map`` it also extends
        the warm start's tail.
    model : callable, optional
        The controller's model ``f(t, x, u)`` of the plant, for the warm start's tail.
    output_map : callable, optional
        Flat outputs from states, ``y = h(x)`` (vectorised over columns).
    initial_guess : None, array_like, callable or "hold"
        The first solve's start: spline coefficients (``problem.nvars``), a callable
        ``y(tau) -> (noutputs, len(tau))`` of the flat outputs in local window time, ``"hold"``
        (the flat outputs of the measured state held constant; needs ``output_map``), or None
        (the solver's default start).
    input_bounds : (array_like, array_like), optional
        Bounds of the inputs, checked by the runner on a fine grid before a plan is applied
        (collocation enforces them at the timepts only) and used to saturate fallbacks.
        Default: those of the problem's trajectory constraint on exactly the inputs
        (``Constraint(lambda x, u, p: u, lb, ub)``) when it has one (:func:`input_bounds_of`).
    params : callable, optional
        ``params(t) -> (nparams, len(t))`` in global time, for flat systems with parameters.
    """

    def __init__(self, problem: OptimalControlProblem, period: float, *,
                 options: RHCOptions = RHCOptions(), terminal_controller: Callable | None = None,
                 model: Callable | None = None, output_map: Callable | None = None,
                 initial_guess: ArrayLike | Callable | str | None = None,
                 input_bounds: tuple[ArrayLike, ArrayLike] | None = None,
                 params: Callable | None = None) -> None:
        if not isinstance(problem, OptimalControlProblem):
            raise TypeError(f"problem must be an OptimalControlProblem, got "
                            f"{type(problem).__name__}")
        if not isinstance(options, RHCOptions):
            raise TypeError(f"options must be an RHCOptions, got {type(options).__name__}")
        if isinstance(options.solver, str) and options.solver == "auto":
            options = replace(options, solver=resolve_solver("auto"))
        t_lo, t_hi = problem.basis.interval
        T = t_hi - t_lo
        try:
            period = float(period)
        except (TypeError, ValueError):
            raise TypeError(f"period must be a number, got {period!r}") from None
        if not (0 < period <= T + 1e-12):
            raise ValueError(f"period must satisfy 0 < period <= T={T:g} (the horizon), got "
                             f"{period!r}")
        problem.constraint_slice(options.initial_constraint)  # unknown name: clear error
        for name, f in (("terminal_controller", terminal_controller), ("model", model),
                        ("output_map", output_map), ("params", params)):
            if f is not None and not callable(f):
                raise TypeError(f"{name} must be None or callable, got {type(f).__name__}")
        self.problem = problem
        self.period = period
        self.options = options
        self.terminal_controller = terminal_controller
        self.params = params
        self.nstates = problem.system.nstates
        self.ninputs = problem.system.ninputs
        self.input_bounds = (input_bounds_of(problem) if input_bounds is None
                             else _bounds(input_bounds, self.ninputs))
        self.output_map = output_map
        self._first_guess = self._initial_guess(initial_guess)
        self._shift = WarmStart(problem, model, terminal_controller, output_map)
        self._last = None
        self._mult = None
        self._t_prev: float | None = None
        self._rti = None

    def _initial_guess(self, g):
        p = self.problem
        if g is None or (isinstance(g, str) and g == "hold"):
            if g == "hold" and self.output_map is None:
                raise ValueError("initial_guess='hold' needs output_map (flat outputs from the "
                                 "state)")
            return g
        if callable(g):
            tp = p.timepts
            Y = np.asarray(g(tp), dtype=float)
            if Y.shape != (p.system.noutputs, tp.size):
                raise ValueError(f"initial_guess(tau) must return shape "
                                 f"({p.system.noutputs}, {tp.size}), got {Y.shape}")
            return p.coefs_from_flat_outputs(tp, Y)
        c = np.asarray(g, dtype=float)
        if c.shape != (p.nvars,) or not np.all(np.isfinite(c)):
            raise ValueError(f"initial_guess must be None, 'hold', a callable or {p.nvars} finite"
                             f" coefficients, got shape {c.shape}")
        return c

    # -- the Controller protocol ---------------------------------------------------------------
    def start(self, t0: float, x0: np.ndarray) -> None:
        self._last, self._mult, self._t_prev, self._rti = None, None, None, None

    def __getstate__(self):
        # a prepared real-time iteration holds a DAQP model (not picklable): a checkpoint
        # drops it, and the first resumed update converges fully
        return {**self.__dict__, "_rti": None}

    def _window_params(self, t):
        if self.params is None:
            return None
        t_lo = self.problem.basis.interval[0]
        return lambda tau, tk=t: self.params(tk + tau - t_lo)

    def _guess(self, x):
        if self._last is not None and self.options.warm_start:
            # the time of the previous update plus δ (not the measured t): bit-for-bit the
            # shift of the previous prediction computed when it was made
            return self._shift(self._last, self._t_prev + self.period), True
        g = self._first_guess
        if isinstance(g, str):
            tp = self.problem.timepts
            y = np.asarray(self.output_map(x), dtype=float).reshape(-1, 1)
            return self.problem.coefs_from_flat_outputs(tp, np.repeat(y, tp.size, axis=1)), False
        return g, False

    def _solve(self, t, x):
        """(result, preparation seconds): one real-time iteration step if one is prepared and
        its KKT residual is small, else a full solve."""
        o = self.options
        rti = self._rti  # prepared at the last accept (replaced at the next one)
        if rti is not None:
            res = rti.feedback(x)
            # one step leaves the nonlinear constraints violated to second order: the step is
            # accepted on its KKT residual (primal feasibility included), not on the
            # converged solve's feasibility_tol
            if res.status == 1 and res.kkt is not None and res.kkt.max() <= o.rti_kkt_threshold:
                msg = f"{res.message}; KKT residual {res.kkt.max():.2g}"
                return replace(res, success=True, message=msg), rti.preparation_s
            logger.info("real-time iteration at t=%.6g not accepted (%s); full solve", t,
                        res.message if res.status != 1 else f"KKT {res.kkt.max():.3g}")
        guess, warm = self._guess(x)
        wparams = self._window_params(t)
        opts = dict(o.solver_options or {})
        if warm and o.solver == "ipopt":
            opts = {**WARM_START_IPOPT_OPTIONS, **opts}
        kw = dict(options=opts, params=wparams, bounds={o.initial_constraint: (x, x)})
        if o.warm_start_multipliers and self._mult is not None:
            kw["multipliers"] = self._mult
        if o.solver == "sqp" and self._mult is not None:
            kw["multipliers"] = self._mult  # SQP's Hessian and DAQP's active set
        builtin = o.solver in BUILTIN_SOLVERS
        if builtin:  # the back end is told its budget (IPOPT max_wall_time, ...); a failed
            # solve is reported by the run (a fallback), not by a warning of its own
            kw.update(solver=o.solver, method=o.method, time_budget=o.time_budget, warn=False)
        return (solve if builtin else o.solver)(self.problem, guess, **kw), 0.0

    def update(self, t: float, x: np.ndarray) -> Decision:
        o = self.options
        wparams = self._window_params(t)
        res, prep = self._solve(t, x)
        ok, reason, msg = verdict(res, o.time_budget)
        info = dict(status=int(res.status), iterations=int(res.iterations),
                    solve_wall_s=float(res.solve_wall_s), solve_cpu_s=float(res.solve_cpu_s),
                    max_violation=float(res.max_violation), preparation_s=float(prep),
                    kkt_residual=_kkt(res))
        if not ok:
            dec = self.fallback(t, x, reason, msg)
            return replace(dec, record=replace(dec.record, **info))
        pred = SplineTrajectory(self.problem.system, self.problem.basis, res.coefs, t, wparams)
        rec = UpdateRecord(t=t, state=x, success=True, message=msg, cost=float(res.cost),
                           coefs=np.asarray(res.coefs), predicted_state_next=pred.states(
                               t + self.period)[:, 0], **info)
        return Decision(self._segment(pred), rec, pred, memo=(pred, res.multipliers))

    def fallback(self, t: float, x: np.ndarray, reason: str | None, message: str) -> Decision:
        last = self._last
        rec: dict[str, Any] = dict(t=t, state=x, success=False, fallback=True,
                                   fallback_reason=reason, message=message)
        if last is not None and last.t_end > t:
            return Decision(self._segment(last), UpdateRecord(**rec), last)
        fb = self.safe_feedback()
        if fb is None:
            u0 = np.zeros(self.ninputs) if self.input_bounds is None else np.clip(
                np.zeros(self.ninputs), *self.input_bounds)
            fb = lambda x, u0=u0: u0  # noqa: E731
            rec["message"] += "; no verified prediction and no terminal controller: applied " \
                              "the admissible input nearest zero"
        return Decision(ControlSegment(feedback=fb, switch_time=-math.inf), UpdateRecord(**rec))

    def accept(self, decision: Decision) -> None:
        self._t_prev = decision.record.t
        if decision.memo is not None:
            self._last, self._mult = decision.memo
        if self.options.real_time_iteration and self._last is not None:
            # preparation for the next update, before its state is measured
            t_next = self._t_prev + self.period
            try:
                self._rti = RealTimeIteration(
                    self.problem, self._shift(self._last, t_next),
                    measured=self.options.initial_constraint,
                    params=self._window_params(t_next), multipliers=self._mult)
            except (ValueError, np.linalg.LinAlgError) as exc:
                logger.warning("real-time iteration not prepared (%s): a full solve next", exc)
                self._rti = None

    def safe_feedback(self) -> Callable | None:
        return self.terminal_controller

    def _segment(self, pred):
        if self.terminal_controller is None:
            return ControlSegment(open_loop=pred.inputs)
        return ControlSegment(open_loop=pred.inputs, feedback=self.terminal_controller,
                              switch_time=pred.t_end)


def _kkt(res):
    kkt = getattr(res, "kkt", None)
    return float(kkt.max()) if kkt is not None else math.nan


def input_bounds_of(problem: OptimalControlProblem) -> tuple[np.ndarray, np.ndarray] | None:
    """``(lb, ub)`` of the problem's trajectory constraint that is exactly its inputs
    ``(u_0, ..., u_{m-1})`` with the same bounds at every timept, or None."""
    f = next(f for f in problem.functions if f.location == "trajectory")
    offset = int(f.cost is not None)  # a location's functions: its cost, then its constraints
    u = tuple(problem.input_symbols)
    for c in problem.constraints:
        if c.location != "trajectory":
            continue
        exprs = tuple(f.constraints[c.functions.start - offset:c.functions.stop - offset])
        if (exprs == u and np.all(c.lb == c.lb[:, :1]) and np.all(c.ub == c.ub[:, :1])
                and (np.any(np.isfinite(c.lb)) or np.any(np.isfinite(c.ub)))):
            return c.lb[:, 0].copy(), c.ub[:, 0].copy()
    return None


def _bounds(b, m):
    if b is None:
        return None
    try:
        lb, ub = b
    except (TypeError, ValueError):
        raise ValueError(f"input_bounds must be a pair (lb, ub), got {b!r}") from None
    lb = np.broadcast_to(np.asarray(lb, dtype=float), (m,)).copy()
    ub = np.broadcast_to(np.asarray(ub, dtype=float), (m,)).copy()
    if np.any(np.isnan(lb)) or np.any(np.isnan(ub)) or np.any(lb > ub):
        raise ValueError(f"input_bounds must satisfy lb <= ub without NaN, got {lb}, {ub}")
    return lb, ub
