"""Centralized receding horizon control and closed-loop simulation (layer 5).

At each update time ``t_k = t_0 + kδ`` (Dunbar, CDC 2006, Section III; Assumption 4's initial
solve is the update at ``t_0``):

1. measure the state ``x(t_k)`` and fix it as the initial condition of the optimal control
   problem over the window ``[t_k, t_k + T]``;
2. solve it (warm-started from the previous prediction shifted by δ);
3. apply the *predicted* control ``u^p(·; t_k)`` on ``[t_k, t_k + δ)`` to the true dynamics
   (``scipy.integrate.solve_ivp``; the paper used MATLAB's ``ode23``, hence ``RK23``), eq. (5).

The optimal control problem is time invariant and built once on the local window ``[0, T]``;
only the initial-condition bounds change between updates.

If a solve fails (the back end does not converge, or its solution violates a constraint), the
loop does not stop and never applies the unverified solution: it applies the remainder of the
last successful prediction (the centralized analogue of the feasible control of eq. (7)),
beyond whose horizon the terminal controller takes over, and records the fallback.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline

from .ocp import OptimalControlProblem
from .solvers import SolveResult, solve

#: IPOPT options added to warm-started solves unless the caller sets them: a small initial
#: barrier parameter keeps IPOPT near the (good) warm start instead of re-centring it; on the
#: paper's agent problems this cut the mean iterations from 11.9 to 8.0 (same solutions).
WARM_START_IPOPT_OPTIONS = {"mu_init": 1e-5}

__all__ = ["WARM_START_IPOPT_OPTIONS", "IntegratorOptions", "PredictedTrajectory", "RHCUpdate", "RHCResult", "simulate_rhc",
           "integrate", "closed_loop_cost", "ODE23_DEFAULTS"]


@dataclass(frozen=True)
class IntegratorOptions:
    """Options of ``scipy.integrate.solve_ivp`` for the closed loop, eq. (5).

    Defaults are tight enough that no figure depends on them (``RK23`` as MATLAB's ``ode23``,
    rtol 1e-8, atol 1e-10). :data:`ODE23_DEFAULTS` holds MATLAB's ode23 defaults.
    """

    method: str = "RK23"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float = np.inf

    def __post_init__(self):
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol and atol must be positive, got rtol={self.rtol}, "
                             f"atol={self.atol}")


#: MATLAB ``ode23`` defaults (RelTol 1e-3, AbsTol 1e-6), the paper's integrator settings.
ODE23_DEFAULTS = IntegratorOptions(method="RK23", rtol=1e-3, atol=1e-6)


class PredictedTrajectory:
    """A solved window's flat outputs as a function of global time.

    Evaluates states and inputs through the flat maps from :class:`scipy.interpolate.BSpline`
    objects of every flat output and derivative (fast enough to be called inside an ODE
    right-hand side). Times outside the window are clipped to it.

    Parameters
    ----------
    problem : OptimalControlProblem
    coefs : ndarray (nvars,)
    t_start : float
        Global time of the window's start.
    params : None or callable
        ``params(tau) -> (nparams, len(tau))`` in *local* window time.
    """

    def __init__(self, problem, coefs, t_start, params=None):
        self.problem = problem
        self.coefs = np.asarray(coefs, dtype=float)
        self.t_start = float(t_start)
        self.params = params
        basis = problem.basis
        sys_ = problem.system
        C = self.coefs.reshape(sys_.noutputs, basis.ncoef).T
        base = BSpline(basis.knots, C, basis.degree, extrapolate=False)
        self._splines = [base] + [base.derivative(d) if d <= basis.smoothness + 1 else None
                                  for d in range(1, max(sys_.nderivs) + 1)]
        self._basis = basis
        self._rows = [(j, d) for j, d in sys_.flag_index]
        self.t0, self.t1 = basis.interval

    @property
    def t_end(self):
        return self.t_start + (self.t1 - self.t0)

    def flag(self, t):
        """Flag ``(nflag, len(t))`` at global times ``t``."""
        tau = np.clip(np.atleast_1d(np.asarray(t, dtype=float)) - self.t_start + self.t0,
                      self.t0, self.t1)
        vals = {}
        for d, spl in enumerate(self._splines):
            if spl is None:  # derivative beyond C^{s+1}: piecewise evaluation
                full = BSpline(self._basis.knots, self._splines[0].c, self._basis.degree)
                vals[d] = full(tau, nu=d)
            else:
                vals[d] = spl(tau)
        return np.array([vals[d][:, j] for j, d in self._rows])

    def _maps(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        F = self.flag(t)
        tau = np.clip(t - self.t_start + self.t0, self.t0, self.t1)
        P = self.problem.params_at(self.params, tau) if self.problem.system.nparams else None
        return self.problem.system.maps.value(F, P)

    def states(self, t):
        """States ``(nstates, len(t))`` at global times ``t``."""
        return self._maps(t)[: self.problem.system.nstates]

    def inputs(self, t):
        """Inputs ``(ninputs, len(t))`` at global times ``t``."""
        return self._maps(t)[self.problem.system.nstates:]

    def outputs(self, t):
        """Flat outputs ``(noutputs, len(t))`` at global times ``t``."""
        F = self.flag(t)
        rows0 = [k for k, (j, d) in enumerate(self._rows) if d == 0]
        return F[rows0]


def integrate(plant, t_span, x0, control, options=IntegratorOptions(), t_eval=None):
    """Integrate ``ẋ = plant(t, x, control(t, x))`` over ``t_span`` (eq. (5)).

    Parameters
    ----------
    plant : callable
        ``plant(t, x, u) -> ẋ`` with 1-D ``x`` and ``u``.
    t_span : (float, float)
    x0 : ndarray
    control : callable
        ``control(t, x) -> u`` (1-D).
    options : IntegratorOptions
    t_eval : ndarray, optional

    Returns
    -------
    scipy.integrate.OdeResult
    """
    fun = lambda t, x: plant(t, x, control(t, x))
    sol = solve_ivp(fun, t_span, np.asarray(x0, dtype=float), method=options.method,
                    rtol=options.rtol, atol=options.atol, max_step=options.max_step,
                    t_eval=t_eval)
    if sol.status < 0:
        raise RuntimeError(f"integration failed on {t_span}: {sol.message}")
    return sol


@dataclass(frozen=True)
class RHCUpdate:
    """Record of one receding horizon update.

    Attributes
    ----------
    t : float
        Update time ``t_k``.
    state : ndarray
        Measured state ``x(t_k)``.
    coefs : ndarray
        Predicted flat outputs' spline coefficients (NaN if the solve failed).
    cost : float
        Predicted cost ``J(x(t_k), u^p(·; t_k))`` (NaN on failure).
    status : int
    success : bool
    fallback : bool
        True when the applied control was the last successful prediction's remainder (or the
        terminal controller) because this update's solve failed.
    iterations : int
    solve_wall_s, solve_cpu_s : float
    max_violation : float
    message : str
    """

    t: float
    state: np.ndarray
    coefs: np.ndarray
    cost: float
    status: int
    success: bool
    fallback: bool
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    max_violation: float
    message: str = ""
    predicted_state_next: np.ndarray | None = field(default=None, repr=False)

    def as_dict(self):
        """JSON-ready summary (numbers and strings)."""
        return {"t": self.t, "cost": _num(self.cost), "iterations": self.iterations,
                "solve_wall_s": self.solve_wall_s, "solve_cpu_s": self.solve_cpu_s,
                "status": self.status, "success": self.success, "fallback": self.fallback,
                "max_violation": _num(self.max_violation)}


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class RHCResult:
    """Closed-loop trajectory of a receding horizon run.

    Attributes
    ----------
    time : ndarray (N,)
        Fine time grid (step ``dt``), update times included.
    states : ndarray (nstates, N)
    inputs : ndarray (ninputs, N)
        The applied control (right-continuous at the update times).
    updates : list of RHCUpdate
    predictions : list of PredictedTrajectory or None
        The prediction applied at each update (None where the terminal controller was).
    max_abs_input_between_timepts : float
        Largest ``|u|`` of the applied control on the fine grid: collocation enforces input
        bounds at the timepts only, this checks between them.
    wall_s : float
        Wall time of the whole run (solves and simulation).
    """

    time: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    updates: list
    predictions: list = field(repr=False)
    max_abs_input_between_timepts: float = np.nan
    wall_s: float = np.nan

    @property
    def success(self):
        return all(u.success for u in self.updates)

    @property
    def n_fallbacks(self):
        return sum(u.fallback for u in self.updates)

    @property
    def update_times(self):
        return np.array([u.t for u in self.updates])


def closed_loop_cost(time, values):
    """Trapezoid integral over ``time`` of stage costs ``values`` (k, N) → (k,).

    For the closed loop of a run, e.g. per agent ``∫ ‖z_i‖²_{Q_i} + R_i u_i² dt``.
    """
    from .ocp import trapezoid_weights

    return np.asarray(values, dtype=float) @ trapezoid_weights(time)


def _progress(total, enabled, desc):
    if enabled is None:
        enabled = total * 0.02 > 1.0 and sys.stderr.isatty()
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, leave=False)


def _check_state(x0, n, name="x0"):
    x = np.asarray(x0, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) (the problem's states), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {x}")
    return x


class _Shifter:
    """Warm start: the previous prediction shifted by δ and re-projected onto the window.

    The remainder ``[t_k + δ, t_k + T]`` comes from the previous spline; the last δ from the
    closed loop under the terminal controller started at the predicted terminal state (when a
    terminal controller and a state-to-flat-output map are given), else the flat outputs are
    held constant. The fit is least squares at the collocation timepts (a fixed
    pseudo-inverse, computed once).
    """

    def __init__(self, problem, delta, plant, terminal_controller, output_map, integrator):
        self.problem = problem
        self.delta = delta
        self.plant = plant
        self.kappa = terminal_controller
        self.output_map = output_map
        self.integrator = integrator
        tp = problem.timepts
        self.tp = tp
        self.pinv = np.linalg.pinv(problem.basis.collocation(tp).toarray())
        self.t0, self.t1 = problem.basis.interval

    def __call__(self, pred, t_next):
        tau = self.tp - self.t0
        tglob = t_next + tau
        Y = pred.outputs(np.minimum(tglob, pred.t_end))
        tail = tglob > pred.t_end + 1e-12
        if tail.any() and self.kappa is not None and self.output_map is not None:
            xT = pred.states(pred.t_end)[:, 0]
            sol = integrate(self.plant, (pred.t_end, float(tglob[-1])), xT,
                            lambda t, x: self.kappa(x), self.integrator, t_eval=tglob[tail])
            Y[:, tail] = np.asarray(self.output_map(sol.y), dtype=float)
        return (self.pinv @ Y.T).T.ravel()


def simulate_rhc(problem, plant, x0, *, delta, t_final=None, n_updates=None, t0=0.0,
                 initial_constraint="x0", solver="ipopt", method=None, solver_options=None,
                 warm_start=True, warm_start_multipliers=False, terminal_controller=None,
                 output_map=None, integrator=IntegratorOptions(), dt=0.01, progress=None,
                 params=None):
    """Run receding horizon control on ``plant`` and simulate the closed loop.

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem over the local window; its horizon ``T`` is the basis interval's length.
        Its states must be in the plant's coordinates.
    plant : callable
        True dynamics ``plant(t, x, u) -> ẋ`` (1-D arrays).
    x0 : array_like (nstates,)
        State at ``t0``.
    delta : float
        Update period δ, ``0 < δ <= T``.
    t_final : float, optional
        End of the run (``n_updates = ceil((t_final − t0)/δ)``); or give ``n_updates``.
    initial_constraint : str
        Name of the problem's initial-time constraint ``x(0) = x0``; its bounds are set to the
        measured state at every update.
    solver : str or callable
        ``"ipopt"``/``"scipy"``, or a callable with :func:`ntgpy.solve`'s signature (e.g. a
        wrapper that injects failures in tests).
    method, solver_options : passed to the solver.
    warm_start : bool
        Start each solve from the previous prediction shifted by δ (see ``_Shifter``).
    warm_start_multipliers : bool
        Also pass the previous constraint multipliers (IPOPT).
    terminal_controller : callable, optional
        ``u = κ(x)``: extends the warm start's tail and is applied when no prediction is
        available (first solve failed, or a fallback outlived the last prediction's horizon).
    output_map : callable, optional
        Flat outputs from states, ``y = h(x)`` (vectorised over columns), for the warm
        start's tail.
    integrator : IntegratorOptions
    dt : float
        Step of the recorded fine time grid (the closed loop is integrated adaptively).
    progress : bool or None
        tqdm progress bar; None: on for runs of more than a few updates when attached to a
        terminal.
    params : callable, optional
        ``params(t) -> (nparams, len(t))`` in global time, for flat systems with parameters.

    Returns
    -------
    RHCResult
    """
    import time as _time

    if not isinstance(problem, OptimalControlProblem):
        raise TypeError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
    if not callable(plant):
        raise TypeError("plant must be a callable plant(t, x, u) -> dx/dt")
    t_lo, t_hi = problem.basis.interval
    T = t_hi - t_lo
    try:
        delta = float(delta)
    except (TypeError, ValueError):
        raise TypeError(f"delta must be a number, got {delta!r}") from None
    if not (delta > 0) or not math.isfinite(delta):
        raise ValueError(f"delta must be positive and finite, got {delta}")
    if delta > T + 1e-12:
        raise ValueError(f"delta={delta} exceeds the horizon T={T}; need 0 < delta <= T")
    n = problem.system.nstates
    x = _check_state(x0, n)
    problem._get_constraint(initial_constraint)
    if (t_final is None) == (n_updates is None):
        raise ValueError("give exactly one of t_final and n_updates")
    if n_updates is None:
        if not t_final > t0:
            raise ValueError(f"t_final must exceed t0={t0}, got {t_final}")
        n_updates = int(math.ceil((t_final - t0) / delta - 1e-9))
    if isinstance(n_updates, bool) or not isinstance(n_updates, (int, np.integer)) or n_updates < 1:
        raise ValueError(f"n_updates must be a positive integer, got {n_updates!r}")
    if not (dt > 0):
        raise ValueError(f"dt must be positive, got {dt}")
    if not isinstance(integrator, IntegratorOptions):
        raise TypeError("integrator must be an IntegratorOptions")
    solve_fn = solve if solver in ("ipopt", "scipy") else solver
    if not callable(solve_fn):
        raise ValueError(f"solver must be 'ipopt', 'scipy' or a callable, got {solver!r}")
    solver_kw = {} if solve_fn is not solve else {"solver": solver, "method": method}
    shifter = _Shifter(problem, delta, plant, terminal_controller, output_map, integrator)
    ninputs = problem.system.ninputs

    updates, predictions = [], []
    T_out, X_out, U_out = [], [], []
    last_ok = None        # last successful PredictedTrajectory
    guess = None
    mult = None
    bar = _progress(n_updates, progress, "RHC")
    w_start = _time.perf_counter()
    for k in range(n_updates):
        tk = t0 + k * delta
        tnext = tk + delta
        wparams = None if params is None else (lambda tau, tk=tk: params(tk + tau - t_lo))
        kw = dict(solver_kw)
        opts = solver_options
        if guess is not None and solver == "ipopt":
            opts = {**WARM_START_IPOPT_OPTIONS, **(solver_options or {})}
        kw.update(bounds={initial_constraint: (x, x)}, options=opts, params=wparams)
        if warm_start_multipliers and mult is not None:
            kw["multipliers"] = mult
        res = solve_fn(problem, guess, **kw)
        ok = bool(res.success)
        if ok:
            pred = PredictedTrajectory(problem, res.coefs, tk, wparams)
            last_ok = pred
            applied = pred
            mult = res.multipliers
        else:
            applied = last_ok if (last_ok is not None and last_ok.t_end > tk) else None
        # control on [t_k, t_k + δ): the prediction where it covers, then the terminal law
        if applied is not None:
            def control(t, xx, pred=applied):
                if t <= pred.t_end or terminal_controller is None:
                    return pred.inputs(t)[:, 0]
                return np.asarray(terminal_controller(xx), dtype=float)
        elif terminal_controller is not None:
            control = lambda t, xx: np.asarray(terminal_controller(xx), dtype=float)
        else:
            control = lambda t, xx: np.zeros(ninputs)
        kfine = int(math.floor(delta / dt + 1e-9))
        t_eval = tk + dt * np.arange(max(kfine, 1) + 1)
        t_eval = t_eval[t_eval < tnext - 1e-9]
        # one integration per interval; the fine grid comes from solve_ivp's dense output
        sol = integrate(plant, (tk, tnext), x, control, integrator,
                        t_eval=np.append(t_eval, tnext))
        keep = sol.y.shape[1] if k == n_updates - 1 else sol.y.shape[1] - 1
        Xf = sol.y[:, :keep]
        tf = sol.t[:keep]
        Uf = np.array([control(t, Xf[:, i]) for i, t in enumerate(tf)]).T.reshape(ninputs, -1)
        T_out.append(tf)
        X_out.append(Xf)
        U_out.append(Uf)
        x_next = sol.y[:, -1]
        pred_next = applied.states(tnext)[:, 0] if (ok and applied is not None) else None
        updates.append(RHCUpdate(
            t=tk, state=x.copy(), coefs=res.coefs if ok else np.full(problem.nvars, np.nan),
            cost=res.cost if ok else np.nan, status=res.status, success=ok, fallback=not ok,
            iterations=res.iterations, solve_wall_s=res.solve_wall_s,
            solve_cpu_s=res.solve_cpu_s, max_violation=res.max_violation,
            message=res.message, predicted_state_next=pred_next))
        predictions.append(applied)
        x = x_next
        if warm_start and last_ok is not None:
            guess = shifter(last_ok, tnext)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    wall = _time.perf_counter() - w_start
    time = np.concatenate(T_out)
    U = np.concatenate(U_out, axis=1)
    return RHCResult(time=time, states=np.concatenate(X_out, axis=1), inputs=U,
                     updates=updates, predictions=predictions,
                     max_abs_input_between_timepts=float(np.max(np.abs(U))), wall_s=wall)
