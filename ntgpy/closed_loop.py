"""One closed-loop runner for every receding horizon controller (layer 5).

At each update time ``t_k = t_0 + kδ`` (Dunbar, CDC 2006, Section III) the runner

1. measures the plant's state ``x(t_k)`` and asks the controller for a decision
   (:meth:`Controller.update`: plan, and the control until the next update);
2. checks that control before applying it: finite, and within the input bounds on a fine
   grid *between* the collocation timepts too, up to a stated tolerance; a decision that fails
   the check, or an update that raised, is answered by the controller's fallback
   (:meth:`Controller.fallback`), and when that fails too, by the saturated terminal feedback
   (or the input nearest zero);
3. applies it to the plant on ``[t_k, t_k + δ)`` (``scipy.integrate.solve_ivp``), eq. (5);
   the integration is guarded (finite states, a cap on right-hand-side evaluations) so that it
   never hangs;
4. records the update (:class:`UpdateRecord`) and tells the controller what was applied
   (:meth:`Controller.accept`).

Nothing ends a run but the user: an exception at one update is recorded (type, message,
where) and answered by the fallback (``on_error="raise"`` keeps the strict behaviour for
debugging). Ctrl-C stops at the current update and raises ``KeyboardInterrupt`` with the
finished part of the run attached as ``exc.result``. Only a plant whose integration fails
(non-finite values, or the step cap) stops a run early, with ``status="plant failed"``:
there is then no state to measure.

The controllers are :class:`ntgpy.rhc.CentralizedRHC` and
:class:`ntgpy.distributed.DistributedRHC`; the split of model (the plant), controller and
simulator (this runner) follows do-mpc's.
"""

from __future__ import annotations

import logging
import math
import numbers
import os
import pickle
import sys
import time as _time
import traceback
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from concurrent.futures import Executor
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike

from .integration import ODE23_DEFAULTS, IntegratorOptions, integrate, positive_number
from .quadrature import trapezoid_weights
from .results import FALLBACK_REASONS, ClosedLoopResult, UpdateRecord
from .solvers import FallbackWarning

__all__ = ["IntegratorOptions", "ODE23_DEFAULTS", "RunOptions", "ControlSegment", "Decision",
           "UpdateRecord", "Controller", "ClosedLoopResult", "run", "integrate",
           "closed_loop_cost", "FALLBACK_REASONS", "resume"]

logger = logging.getLogger("ntgpy.closed_loop")
fallback_log = logging.getLogger("ntgpy.fallback")


@dataclass(frozen=True)
class RunOptions:
    """Options of :func:`run`.

    Attributes
    ----------
    dt : float
        Step of the recorded grid (the plant is integrated adaptively in between).
    integrator : IntegratorOptions
    progress : bool or None
        tqdm progress bar; None: on for runs of more than 50 updates attached to a terminal.
    on_error : {"fallback", "raise"}
        What an exception at an update does: recorded and answered by the fallback (default),
        or raised (debugging).
    input_tolerance : float
        Inter-sample tolerance of the input check, relative to the bound's magnitude (an input
        bound ``|u| <= 1`` accepts up to ``1 + input_tolerance``). Collocation enforces input
        bounds at the timepts only; between them a spline input overshoots slightly (1.0098
        for the paper's problem), hence the default 0.02.
    check_points : int
        Points of the fine grid on which each update's control is checked before it is applied.
    checkpoint : str or path, optional
        A file that the run's state (controller, state, finished updates) is pickled to every
        ``checkpoint_every`` updates, atomically; :func:`resume` continues from it.
    checkpoint_every : int
    warn : bool
        At the end of a run in which updates fell back (or the plant failed), issue one
        :class:`ntgpy.FallbackWarning` saying how many, when first and why (default True).
        Each fallback is also logged on ``ntgpy.fallback`` (INFO) whatever this says.
    """

    dt: float = 0.01
    integrator: IntegratorOptions = IntegratorOptions()
    progress: bool | None = None
    on_error: str = "fallback"
    input_tolerance: float = 0.02
    check_points: int = 61
    checkpoint: str | os.PathLike | None = None
    checkpoint_every: int = 1
    warn: bool = True

    def __post_init__(self):
        positive_number("dt", self.dt)
        if not isinstance(self.warn, bool):
            raise TypeError(f"warn must be True or False, got {self.warn!r}")
        if not isinstance(self.integrator, IntegratorOptions):
            raise TypeError(f"integrator must be an IntegratorOptions, got "
                            f"{type(self.integrator).__name__}")
        if self.progress not in (None, True, False):
            raise ValueError(f"progress must be None, True or False, got {self.progress!r}")
        if self.on_error not in ("fallback", "raise"):
            raise ValueError(f"on_error must be 'fallback' or 'raise', got {self.on_error!r}")
        t = self.input_tolerance
        if isinstance(t, bool) or not isinstance(t, numbers.Real) or not (0 <= t < math.inf):
            raise ValueError(f"input_tolerance must be a finite number >= 0, got {t!r}")
        n = self.check_points
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 2:
            raise ValueError(f"check_points must be an integer >= 2, got {self.check_points!r}")
        e = self.checkpoint_every
        if isinstance(e, bool) or not isinstance(e, numbers.Integral) or e < 1:
            raise ValueError(f"checkpoint_every must be an integer >= 1, got {e!r}")
        if self.checkpoint is not None and not isinstance(self.checkpoint, (str, os.PathLike)):
            raise TypeError(f"checkpoint must be None or a file path, got "
                            f"{type(self.checkpoint).__name__}")


@dataclass(frozen=True, eq=False)
class ControlSegment:
    """The control applied between two updates: open loop, then (optionally) a feedback law.

    ``u(t, x) = open_loop(t)`` for ``t <= switch_time`` and ``feedback(x)`` after (the
    prediction's remainder, then the terminal controller: eq. (7)'s structure). A feedback law
    is saturated to the input bounds by the runner.

    Parameters
    ----------
    open_loop : callable, optional
        ``open_loop(t) -> (ninputs, len(t))`` for an array of global times.
    feedback : callable, optional
        ``feedback(x) -> (ninputs,)`` for a 1-D state.
    switch_time : float
        Global time after which ``feedback`` applies (default: never; ``-inf``: always).
    """

    open_loop: Callable | None = None
    feedback: Callable | None = None
    switch_time: float = math.inf

    def __post_init__(self):
        if self.open_loop is None and self.feedback is None:
            raise ValueError("a ControlSegment needs open_loop or feedback")
        if self.open_loop is None and self.switch_time > -math.inf:
            object.__setattr__(self, "switch_time", -math.inf)
        if self.feedback is None and self.switch_time < math.inf:
            object.__setattr__(self, "switch_time", math.inf)


@dataclass(frozen=True, eq=False)
class Decision:
    """A controller's answer at one update: the control to apply, its record and its plan.

    ``memo`` is the controller's own bookkeeping for :meth:`Controller.accept` (e.g. the new
    prediction and multipliers), opaque to the runner.
    """

    control: ControlSegment
    record: UpdateRecord
    plan: Any = None
    memo: Any = None


class Controller(Protocol):
    """What :func:`run` needs of a receding horizon controller.

    ``update`` and ``fallback`` must not change the controller's state: the runner applies
    one decision per update and passes it to ``accept``.
    """

    period: float
    nstates: int
    ninputs: int
    input_bounds: tuple | None

    def start(self, t0: float, x0: np.ndarray) -> None: ...

    def update(self, t: float, x: np.ndarray) -> Decision: ...

    def fallback(self, t: float, x: np.ndarray, reason: str, message: str) -> Decision: ...

    def accept(self, decision: Decision) -> None: ...

    def safe_feedback(self) -> Callable | None: ...


def closed_loop_cost(time: ArrayLike, values: ArrayLike) -> np.ndarray:
    """Trapezoid integral over ``time`` of stage costs ``values`` (k, N) → (k,).

    For the closed loop of a run, e.g. per agent ``∫ ‖z_i‖²_{Q_i} + R_i u_i² dt``.
    """
    return np.asarray(values, dtype=float) @ trapezoid_weights(time)


def _where(exc):
    tb = traceback.extract_tb(exc.__traceback__)
    if not tb:
        return f"{type(exc).__name__}: {exc}"
    f = tb[-1]
    return f"{type(exc).__name__}: {exc} ({f.filename.rsplit('/', 1)[-1]}:{f.lineno} in {f.name})"


def _saturate(u, bounds):
    if bounds is None:
        return u
    return np.clip(u, bounds[0], bounds[1])


def _apply(segment, bounds):
    """``u(t, x)`` of a segment, its feedback part saturated to the bounds."""
    ol, fb, ts = segment.open_loop, segment.feedback, segment.switch_time

    def control(t, x):
        if t <= ts:
            return np.asarray(ol(t), dtype=float).reshape(-1)
        return _saturate(np.asarray(fb(x), dtype=float).reshape(-1), bounds)

    return control


def _check(segment, t0, t1, bounds, tol, npts, ninputs):
    """(reason, message) if the open-loop part on [t0, t1] is not finite or out of bounds."""
    if segment.open_loop is None or segment.switch_time < t0:
        return None
    tt = np.linspace(t0, min(t1, segment.switch_time), npts)
    try:
        U = np.asarray(segment.open_loop(tt), dtype=float).reshape(ninputs, npts)
    except Exception as exc:  # noqa: BLE001 - a plan that cannot be evaluated is not applied
        return "exception", f"the planned control could not be evaluated: {_where(exc)}"
    if not np.all(np.isfinite(U)):
        return "not finite", f"the planned control is not finite on [{t0:.6g}, {t1:.6g}]"
    if bounds is not None:
        lb, ub = bounds
        slack_u = np.where(np.isfinite(ub), tol * np.maximum(np.abs(ub), 1e-300), np.inf)
        slack_l = np.where(np.isfinite(lb), tol * np.maximum(np.abs(lb), 1e-300), np.inf)
        outside = (U > (ub + slack_u)[:, None]) | (U < (lb - slack_l)[:, None])
        if np.any(outside):
            i = int(np.flatnonzero(outside.any(axis=1))[0])
            excess = float(np.max(np.maximum(U[i] - ub[i], lb[i] - U[i])))
            return "bound violated", (
                f"planned input {i} leaves [{lb[i]:.6g}, {ub[i]:.6g}] by {excess:.3g} "
                f"(tolerance {tol:g} relative) on [{t0:.6g}, {t1:.6g}]")
    return None


def _last_resort(controller, t, x, reason, message, bounds):
    """The saturated terminal feedback, or the admissible input nearest zero."""
    fb = controller.safe_feedback()
    if fb is None:
        u0 = _saturate(np.zeros(controller.ninputs), bounds)
        fb = lambda x, u0=u0: u0  # noqa: E731
        what = "the admissible input nearest zero"
    else:
        what = "the saturated terminal feedback"
    rec = UpdateRecord(t=t, state=np.array(x), success=False, fallback=True,
                       fallback_reason=reason, message=f"{message}; applied {what}")
    return Decision(ControlSegment(feedback=fb, switch_time=-math.inf), rec)


def _progress(total, enabled, desc):
    if enabled is None:
        enabled = total > 50 and sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False)


def _check_times(t0, n_updates, t_final, period):
    if isinstance(t0, bool) or not isinstance(t0, numbers.Real) or not math.isfinite(t0):
        raise ValueError(f"t0 must be a finite number, got {t0!r}")
    if (t_final is None) == (n_updates is None):
        raise ValueError("give exactly one of n_updates and t_final")
    if n_updates is None:
        if (isinstance(t_final, bool) or not isinstance(t_final, numbers.Real)
                or not math.isfinite(t_final) or not t_final > t0):
            raise ValueError(f"t_final must be a finite number > t0={t0}, got {t_final!r}")
        n_updates = int(math.ceil((t_final - t0) / period - 1e-9))
    if isinstance(n_updates, bool) or not isinstance(n_updates, numbers.Integral) or n_updates < 1:
        raise ValueError(f"n_updates must be a positive integer, got {n_updates!r}")
    return float(t0), int(n_updates)


def run(controller: Controller, plant: Callable, x0: ArrayLike, *, t0: float = 0.0,
        n_updates: int | None = None, t_final: float | None = None,
        options: RunOptions = RunOptions()) -> ClosedLoopResult:
    """Run a receding horizon controller on ``plant`` and simulate the closed loop.

    Parameters
    ----------
    controller : Controller
        :class:`ntgpy.rhc.CentralizedRHC` or :class:`ntgpy.distributed.DistributedRHC`.
    plant : callable
        True dynamics ``plant(t, x, u) -> ẋ`` (1-D arrays).
    x0 : array_like (nstates,)
        State at ``t0``.
    t0 : float
    n_updates, t_final : int or float
        Exactly one: the number of update periods, or the end time
        (``n_updates = ceil((t_final − t0)/δ)``).
    options : RunOptions

    Returns
    -------
    ClosedLoopResult
    """
    if not callable(plant):
        raise TypeError(f"plant must be a callable plant(t, x, u) -> dx/dt, got "
                        f"{type(plant).__name__}")
    if not isinstance(options, RunOptions):
        raise TypeError(f"options must be a RunOptions, got {type(options).__name__}")
    for name in ("start", "update", "fallback", "accept", "safe_feedback"):
        if not callable(getattr(controller, name, None)):
            raise TypeError(f"controller must implement the Controller protocol (no "
                            f"{name}()), got {type(controller).__name__}")
    delta = float(controller.period)
    t0, n_updates = _check_times(t0, n_updates, t_final, delta)
    x = np.asarray(x0, dtype=float)
    if x.shape != (controller.nstates,):
        raise ValueError(f"x0 must have shape ({controller.nstates},) (the controller's "
                         f"states), got {np.shape(x0)}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be finite, got {x}")
    controller.start(t0, x)
    state = _RunState(t0=t0, n_updates=n_updates, k=0, x=x, options=options,
                      controller=controller)
    return _loop(state, plant, _time.perf_counter())


@dataclass(eq=False)
class _RunState:
    """Everything a run carries from one update to the next (what a checkpoint holds)."""

    t0: float
    n_updates: int
    k: int
    x: np.ndarray
    options: RunOptions
    controller: object
    records: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    T_out: list = field(default_factory=list)
    X_out: list = field(default_factory=list)
    U_out: list = field(default_factory=list)
    wall_s: float = 0.0


def resume(checkpoint: str | os.PathLike, plant: Callable, *,
           executor: Executor | Callable[[], Executor] | None = None) -> ClosedLoopResult:
    """Continue a run from its checkpoint file (``RunOptions.checkpoint``).

    The file holds the controller (its predictions, the agents' plans and multipliers), the
    state and every finished update; the run goes on from the next update exactly as it
    would have. A distributed controller's executor is not saved: pass ``executor=`` (else
    the updates run in-process). A prepared real-time iteration is not saved either: the
    first resumed update of such a run converges fully.
    """
    if not callable(plant):
        raise TypeError(f"plant must be a callable plant(t, x, u) -> dx/dt, got "
                        f"{type(plant).__name__}")
    path = Path(checkpoint)
    if not path.is_file():
        raise ValueError(f"checkpoint must be an existing checkpoint file, got {checkpoint!r}")
    with path.open("rb") as f:
        state = pickle.load(f)
    if not isinstance(state, _RunState):
        raise ValueError(f"{checkpoint!r} is not a checkpoint of ntgpy.closed_loop.run")
    if executor is not None:
        if not hasattr(state.controller, "executor"):
            raise TypeError(f"executor= given, but a {type(state.controller).__name__} "
                            "runs no executor")
        state.controller.executor = executor
    return _loop(state, plant, _time.perf_counter() - state.wall_s)


def _write_checkpoint(state, w0):
    """Atomically (a temporary file, then ``os.replace``) pickle the run's state."""
    path = Path(state.options.checkpoint)
    state.wall_s = _time.perf_counter() - w0
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except Exception as exc:  # noqa: BLE001 - a failed checkpoint never ends the run
        tmp.unlink(missing_ok=True)
        logger.warning("checkpoint to %s failed: %s", path, _where(exc))


def _loop(state, plant, w0):
    """The update loop from ``state.k`` on (Section III; eq. (5) between updates)."""
    controller, options = state.controller, state.options
    delta = float(controller.period)
    dt = options.dt
    bounds = controller.input_bounds
    m = controller.ninputs
    strict = options.on_error == "raise"
    n_updates = state.n_updates
    records, plans, T_out, X_out, U_out = (state.records, state.plans, state.T_out,
                                           state.X_out, state.U_out)
    x = state.x
    status, message = "completed", ""
    bar = _progress(n_updates - state.k, options.progress, type(controller).__name__)
    try:
        for k in range(state.k, n_updates):
            tk = state.t0 + k * delta
            tn = tk + delta
            dec = _decide(controller, tk, tn, x, bounds, options, strict, m)
            if dec.record.n_fallbacks:
                fallback_log.info("update at t=%.6g: %d fallback(s) (%s: %s)", tk,
                                  dec.record.n_fallbacks, *dec.record.fallback_cause)
            control = _apply(dec.control, bounds)
            nfine = max(int(math.floor(delta / dt + 1e-9)), 1)
            te = tk + dt * np.arange(nfine + 1)
            te = te[te < tn - 1e-9]
            try:
                sol = integrate(plant, (tk, tn), x, control, options.integrator,
                                t_eval=np.append(te, tn))
            except RuntimeError as exc:
                if strict:
                    raise
                records.append(replace(dec.record, message=f"{dec.record.message}; {exc}"))
                plans.append(dec.plan)
                status, message = "plant failed", f"at update {k} (t={tk:.6g}): {exc}"
                logger.error("run stopped: %s", message)
                break
            controller.accept(dec)
            keep = sol.y.shape[1] if k == n_updates - 1 else sol.y.shape[1] - 1
            Xf, tf = sol.y[:, :keep], sol.t[:keep]
            Uf = np.array([control(t, Xf[:, i]) for i, t in enumerate(tf)]).T.reshape(m, -1)
            T_out.append(tf)
            X_out.append(Xf)
            U_out.append(Uf)
            records.append(dec.record)
            plans.append(dec.plan)
            x = sol.y[:, -1]
            state.k, state.x = k + 1, x
            if options.checkpoint is not None and (
                    state.k % options.checkpoint_every == 0 or state.k == n_updates):
                _write_checkpoint(state, w0)
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt as exc:
        status, message = "interrupted", f"interrupted after {len(T_out)} updates"
        exc.result = _result(T_out, X_out, U_out, records, plans, bounds, w0, status, message,
                             controller.nstates, m)
        raise
    finally:
        if bar is not None:
            bar.close()
    result = _result(T_out, X_out, U_out, records, plans, bounds, w0, status, message,
                     controller.nstates, m)
    summary = result.fallback_summary()
    if options.warn and summary:  # stacklevel 3: the caller of run() or resume()
        warnings.warn(f"{summary} (ClosedLoopResult.updates has every record; "
                      "RunOptions(warn=False) silences this)", FallbackWarning, stacklevel=3)
    return result


def _decide(controller, tk, tn, x, bounds, options, strict, m):
    """The controller's decision at t_k, checked; its fallback or the last resort otherwise."""
    dec, reason, msg, err = None, None, "", None
    try:
        dec = controller.update(tk, x.copy())
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # noqa: BLE001 - nothing ends a run but the user
        if strict:
            raise
        reason, msg, err = "exception", _where(exc), _where(exc)
    solved = {}  # a rejected plan's solve statistics stay in the record
    if dec is not None:
        bad = _check(dec.control, tk, tn, bounds, options.input_tolerance, options.check_points,
                     m)
        if bad is None:
            return dec
        solved = {k: getattr(dec.record, k) for k in ("status", "iterations", "solve_wall_s",
                                                      "solve_cpu_s", "max_violation")}
        if strict:
            raise RuntimeError(f"update at t={tk:.6g}: {bad[1]}")
        reason, msg = bad
    try:
        fb = controller.fallback(tk, x.copy(), reason, msg)
        bad = _check(fb.control, tk, tn, bounds, options.input_tolerance, options.check_points,
                     m)
        if bad is None:
            return replace(fb, record=replace(fb.record, error=err, **solved))
        msg = f"{msg}; the fallback was rejected too: {bad[1]}"
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # noqa: BLE001
        msg = f"{msg}; the fallback raised {_where(exc)}"
    last = _last_resort(controller, tk, x, reason, msg, bounds)
    return replace(last, record=replace(last.record, error=err, **solved))


def _result(T_out, X_out, U_out, records, plans, bounds, w0, status, message, n, m):
    if T_out:
        time, X, U = (np.concatenate(T_out), np.concatenate(X_out, axis=1),
                      np.concatenate(U_out, axis=1))
    else:
        time, X, U = np.zeros(0), np.zeros((n, 0)), np.zeros((m, 0))
    return ClosedLoopResult(time=time, states=X, inputs=U, updates=tuple(records),
                            plans=tuple(plans), input_bounds=bounds,
                            wall_s=_time.perf_counter() - w0, status=status, message=message)
