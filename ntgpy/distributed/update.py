"""One agent's update, Algorithm 1 step 2 (runs on a worker): measure, feasible pair, Problem 1.

:func:`agent_step` takes an :class:`AgentTask` (plain, picklable data: the agent's state, its
previous plan and the assumed trajectories of its upstream neighbours) and returns the agent's
new plan and an :class:`AgentUpdate` record. A failed, late or non-finite solve returns the
feasible pair (ū_i, z̄_i) of eqs. (6)–(7) instead (Theorem 1), and the record says why.
"""

from __future__ import annotations

import math
import numbers
import time as _time
import traceback
from dataclasses import asdict, dataclass, field, replace
from typing import Callable, Mapping

import numpy as np

from ..codegen import compile_rk4
from ..rhc import BUILTIN_SOLVERS, WARM_START_IPOPT_OPTIONS, check_solver, frozen_options
from ..results import verdict
from ..solvers import solve
from ..trajectory import CubicSplineFit, SampledTrajectory, SplineTrajectory
from .exchange import feasible_trajectory
from .executors import WORKER_CACHE, LocalProblemCache
from .problem import CONSISTENCY, DEVIATION, local_problem

__all__ = ["DistributedOptions", "AgentTask", "AgentUpdate", "agent_step", "built_problem",
           "error_location"]

def _nonneg(name, v):
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (0 <= v < math.inf):
        raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class DistributedOptions:
    """Options of :class:`~ntgpy.distributed.DistributedRHC` (Algorithm 1).

    Attributes
    ----------
    deviation_bound : float
        a in constraint (9). The paper ran a = 0.1; the theory's value (≈1e−7 for the paper's
        example) is :func:`ntgpy.theory.constraint_constants`.
    consistency_bound : float
        b in constraint (10) (the paper ran 0.1).
    solver : str or callable
        ``"ipopt"``, ``"scipy"``, ``"sqp"`` (warm-started from each agent's previous
        multipliers; ``solver_options={"fixed_iterations": 1}`` is one SQP step per update),
        or a callable with :func:`ntgpy.solve`'s signature.
    method : str, optional
    solver_options : mapping, optional
    time_budget : float, optional
        Wall seconds per agent solve; a slower solve is rejected (the agent applies ū_i).
    update_timeout : float, optional
        Wall seconds the controller waits for all agents of one update; a late agent applies
        its previous plan's remainder (ū_i's first part). Default: ``time_budget × N + 1`` when a
        budget is set, else no limit.
    dual_mode : bool
        Algorithm 1, step 1(a): switch every agent to u_i = −K_i z_i once
        ‖z‖_P ≤ ``dual_mode_radius`` (P = diag(P_i)). Off by default, as in the paper's figures.
    dual_mode_radius : float, optional
        ε of the dual-mode switch (required with ``dual_mode``).
    sample_step : float
        Step of the grid on which trajectories are exchanged and eq. (6) is integrated (it is
        refined to contain the collocation timepts and T − δ).
    rti_kkt_threshold : float
        With ``solver="sqp"`` and ``solver_options={"fixed_iterations": k}`` (k = 1: one
        real-time iteration per update): the largest KKT residual (∞-norm) at which such a
        step, which leaves the nonlinear constraints violated to second order, is used; a step
        with a larger residual falls back (ū_i) like a failed solve. As
        :attr:`ntgpy.rhc.RHCOptions.rti_kkt_threshold`.
    """

    deviation_bound: float = 0.1
    consistency_bound: float = 0.1
    solver: str | Callable = "ipopt"
    method: str | None = None
    solver_options: Mapping | None = None
    time_budget: float | None = None
    update_timeout: float | None = None
    dual_mode: bool = False
    dual_mode_radius: float | None = None
    sample_step: float = 0.01
    rti_kkt_threshold: float = 1e-2

    def __post_init__(self):
        object.__setattr__(self, "deviation_bound", _nonneg("deviation_bound",
                                                            self.deviation_bound))
        object.__setattr__(self, "consistency_bound", _nonneg("consistency_bound",
                                                              self.consistency_bound))
        check_solver(self.solver)
        object.__setattr__(self, "solver_options", frozen_options(self.solver_options))
        for name in ("time_budget", "update_timeout", "dual_mode_radius"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real)
                                  or not (0 < v < math.inf)):
                raise ValueError(f"{name} must be None or a positive finite number, got {v!r}")
        if self.dual_mode and self.dual_mode_radius is None:
            raise ValueError("dual_mode=True needs dual_mode_radius (the ε of step 1(a))")
        for name in ("sample_step", "rti_kkt_threshold"):
            h = getattr(self, name)
            if isinstance(h, bool) or not isinstance(h, numbers.Real) or not (0 < h < math.inf):
                raise ValueError(f"{name} must be a positive finite number, got {h!r}")


@dataclass(frozen=True)
class AgentUpdate:
    """Record of one agent at one update (JSON-ready through :meth:`as_dict`).

    ``feasible_violation`` is the largest violation of Problem 1's constraints (input bounds,
    terminal set; (9) and (10) hold by construction) by the feasible pair (ū_i, z̄_i) of
    eqs. (6)–(7) on the exchange grid, ``feasible_violation_timepts`` the same at the
    collocation timepts, where the solver enforced the bounds. Theorem 1 says both are 0.
    """

    cost: float
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    status: int
    success: bool
    fallback: bool
    feasible_violation: float = math.nan
    feasible_violation_timepts: float = math.nan
    feasible_max_abs_u: float = math.nan
    feasible_terminal_norm: float = math.nan
    fallback_reason: str | None = None
    message: str = ""
    error: str | None = field(default=None)

    def as_dict(self) -> dict:
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[k] = v
        return out


@dataclass(frozen=True, eq=False)
class AgentTask:
    """What one agent's update needs, as plain picklable data (what a network carries)."""

    key: str
    payload: object
    index: int
    neighbours: tuple
    t_now: float
    z_now: np.ndarray
    prev_plan: SampledTrajectory
    assumed: dict
    options: DistributedOptions
    multipliers: np.ndarray | None = None


def _build(agent):
    """Problem 1 and the compiled RK4 of eq. (6) for one agent (once per process)."""
    prob = local_problem(agent)
    z, zo, u = agent.symbols
    rk4 = compile_rk4(agent.dynamics, z, zo, u, agent.terminal.K)
    return agent, prob, rk4


def _fits(_):
    return {}


def _input_spline(plan, cache):
    """``plan.input_interpolant``, the same numbers, from a :class:`CubicSplineFit` of the plan's
    global grid shared by the agents of one process (their plans share one grid per update)."""
    if plan.u is None or plan.tau.size < 8:
        return None
    fits = cache.get("/cubic-spline-fits", None, _fits)
    key = plan.time.tobytes()
    fit = fits.get(key)
    if fit is None:
        fit = fits[key] = CubicSplineFit(plan.time)
        while len(fits) > 2:  # this update's grid and the last one's
            fits.pop(next(iter(fits)), None)
    return fit(plan.u)


def _nlp_pool(prob):
    """The NLPs of Problem 1 no solve of this agent is using (:func:`agent_step`)."""
    return []


def _fit_operator(prob):
    """The least-squares (pseudo-inverse) map from flat outputs at the timepts to spline
    coefficients (the warm start's fit, :meth:`OptimalControlProblem.coefs_from_flat_outputs`
    with one matrix product instead of a least-squares solve per update)."""
    return np.linalg.pinv(prob.basis.collocation(prob.timepts).toarray())


class _GridParams:
    """Stacked states of sampled trajectories (one exchange grid, one ``t_start``) at local
    times: the samples themselves at grid points, where each cubic Hermite interpolant equals
    its sample exactly (its constant coefficient), except at the grid's last point, where the
    interpolant evaluates a cubic: that column is evaluated once, here; the interpolants
    elsewhere. Problem 1's parameters ẑ_{−i}, ẑ_i (eq. (3)) as ``params(tau)``: the same values
    as the interpolants', without interpolating. One step asks for the same times several
    times (NLP, sampling, records): each answer is kept (read-only) for its times."""

    def __init__(self, trajs, t_now):
        self.trajs, self.t_now = trajs, t_now
        self.tau = trajs[0].tau
        self.same = all(a.t_start == t_now and (a.tau is self.tau or np.array_equal(a.tau,
                                                                                 self.tau))
                        for a in trajs)
        self.G = None
        if self.same:
            last = t_now + self.tau[-1:]
            self.G = np.hstack([np.vstack([a.x[:, :-1] for a in trajs]),
                                np.vstack([a.state_interpolant(last) for a in trajs])])
        self.answers = {}

    def __call__(self, s):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        key = s.tobytes()
        out = self.answers.get(key)
        if out is None:
            out = self.answers[key] = self._values(s)
            out.setflags(write=False)
        return out

    def _values(self, s):
        hit = np.zeros(s.shape, dtype=bool)
        if self.same:
            idx = np.minimum(np.searchsorted(self.tau, s), self.tau.size - 1)
            hit = self.tau[idx] == s
            if hit.all():
                return self.G[:, idx]
        out = np.empty((sum(a.x.shape[0] for a in self.trajs), s.size))
        if hit.any():
            out[:, hit] = self.G[:, idx[hit]]
        t = self.t_now + s[~hit]
        out[:, ~hit] = np.vstack([a.state_interpolant(t) for a in self.trajs])
        return out


def _pnorm2(P, Z):
    return np.einsum("in,ij,jn->n", Z, P, Z)


def error_location(exc: BaseException) -> str:
    """``"Type: message (file:line in function)"`` of an exception, for a record."""
    tb = traceback.extract_tb(exc.__traceback__)
    f = tb[-1] if tb else None
    loc = f" ({f.filename.rsplit('/', 1)[-1]}:{f.lineno} in {f.name})" if f else ""
    return f"{type(exc).__name__}: {exc}{loc}"


def built_problem(key: str, payload, cache: LocalProblemCache = WORKER_CACHE) -> tuple:
    """``(agent, Problem 1, compiled RK4 of eq. (6))`` of the agent ``payload`` (the agent or
    its pickle), built once per ``key`` in ``cache`` (default: this process's)."""
    return cache.get(key, payload, _build)


def agent_step(task: AgentTask, cache: LocalProblemCache = WORKER_CACHE):
    """Algorithm 1, step 2 for one agent at t_k: feasible pair (2(b)), Problem 1 (2(c)).

    Returns ``(plan, AgentUpdate, multipliers)``: the new prediction as a
    :class:`SampledTrajectory` on the exchange grid, or the feasible pair (ū_i, z̄_i) when the
    solve fails; the solve's constraint multipliers (None when it failed). The agent's built
    problem comes from ``cache`` (:func:`built_problem`).
    """
    agent, prob, rk4 = built_problem(task.key, task.payload, cache)
    opt = task.options
    i, nbrs, t_now, z_now = task.index, task.neighbours, task.t_now, task.z_now
    prev = task.prev_plan
    assumed = task.assumed
    # step 2(b): the feasible pair, eqs. (6)-(7)
    feas = feasible_trajectory(agent, rk4, nbrs, z_now, t_now, prev, assumed,
                               _input_spline(prev, cache))
    tp = prob.timepts
    params = _GridParams([assumed[j] for j in nbrs] + [assumed[i]], t_now)
    P = agent.terminal.P
    Zb = _GridParams([feas], t_now)(tp)
    Zh = params(tp)[-agent.n:]
    ub9 = _pnorm2(P, Zb) + opt.deviation_bound
    ub10 = _pnorm2(P, Zb - Zh) + opt.consistency_bound
    # Theorem 1, checked: the feasible pair meets the input bounds and the terminal set on the
    # exchange grid ((9) and (10) hold with equality by construction) ...
    lb, ub = (b.reshape(-1, 1) for b in agent.input_bounds)
    fe_u = float(np.max(np.abs(feas.u)))
    fe_T = float(np.sqrt(_pnorm2(P, feas.x[:, -1:])[0]))
    r = agent.terminal.radius

    def viol(U):
        return max(0.0, float(np.max(U - ub)), float(np.max(lb - U)), fe_T - r)

    # ... and at the collocation timepts only: ū inherits u^p(·; t_{k−1}), which collocation
    # bounds at the timepts but not between them
    itp = np.clip(np.searchsorted(feas.tau, tp - tp[0] - 1e-12), 0, feas.tau.size - 1)
    fe = dict(feasible_violation=viol(feas.u), feasible_violation_timepts=viol(feas.u[:, itp]),
              feasible_max_abs_u=fe_u, feasible_terminal_norm=fe_T)
    # step 2(c): Problem 1, warm-started from the agent's own assumed trajectory
    guess = None
    if agent.output_map is not None:
        Y = np.asarray(agent.output_map(Zh), dtype=float).reshape(prob.system.noutputs, -1)
        guess = (cache.get(task.key + "/fit", prob, _fit_operator) @ Y.T).T.ravel()
    elif prev.coefs is not None:
        Y = SplineTrajectory(prob.system, prob.basis, prev.coefs, prev.t_start).outputs(t_now + tp)
        guess = prob.coefs_from_flat_outputs(tp, Y)
    builtin = opt.solver in BUILTIN_SOLVERS
    sopts = dict(opt.solver_options or {})
    if opt.solver == "ipopt":
        sopts = {**WARM_START_IPOPT_OPTIONS, **sopts}
    kw = dict(options=sopts, params=params,
              bounds={"x0": (z_now, z_now), DEVIATION: (-np.inf, ub9),
                      CONSISTENCY: (-np.inf, ub10)})
    if builtin:  # the back end is told its budget (IPOPT max_wall_time, ...)
        kw.update(solver=opt.solver, method=opt.method, time_budget=opt.time_budget, warn=False)
    if opt.solver == "sqp" and task.multipliers is not None:
        kw["multipliers"] = task.multipliers  # the agent's previous solve's
    solve_fn = solve if builtin else opt.solver
    pool = free = None
    if builtin:  # the agent's own NLPs, rebound per solve; one per solve in flight (a late
        # solve still running in another thread keeps its own), list.pop being atomic
        pool = cache.get(task.key + "/nlp", prob, _nlp_pool)
        try:
            free = pool.pop()
        except IndexError:
            free = prob.nlp(params=params, bounds=kw["bounds"])
        kw["reuse_nlp"] = free
    w0 = _time.perf_counter()
    try:
        res = solve_fn(prob, guess, **kw)
    except Exception as exc:  # noqa: BLE001 - a failed solve applies ū_i (Theorem 1)
        rec = AgentUpdate(cost=math.nan, iterations=-1, solve_wall_s=_time.perf_counter() - w0,
                          solve_cpu_s=math.nan, status=-1, success=False, fallback=True,
                          fallback_reason="exception", message=error_location(exc),
                          error=error_location(exc),
                          **fe)
        return feas, rec, None
    finally:
        if pool is not None and len(pool) < 2:
            pool.append(free)
    if (opt.solver == "sqp" and not res.success and res.status == 1 and res.kkt is not None
            and res.kkt.max() <= opt.rti_kkt_threshold):
        # a fixed number of SQP steps (real-time iteration), accepted on its KKT residual
        res = replace(res, success=True,
                      message=f"{res.message}; KKT residual {res.kkt.max():.2g}")
    ok, reason, msg = verdict(res, opt.time_budget)
    plan = feas
    if ok:
        coefs = np.asarray(res.coefs, dtype=float)
        cand = SplineTrajectory(prob.system, prob.basis, coefs, t_now, params).sample(prev.tau)
        X, U = cand.x, cand.u
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            ok, reason, msg = False, "not finite", "the predicted trajectory is not finite"
        else:
            Zd = agent.dynamics_value(X, params(prev.tau)[:-agent.n], U)
            plan = SampledTrajectory(t_now, prev.tau, X, Zd, U, coefs=coefs)
    rec = AgentUpdate(cost=float(res.cost) if ok else math.nan, iterations=int(res.iterations),
                      solve_wall_s=float(res.solve_wall_s), solve_cpu_s=float(res.solve_cpu_s),
                      status=int(res.status), success=ok, fallback=not ok,
                      fallback_reason=reason, message=msg, **fe)
    return plan, rec, (np.asarray(res.multipliers) if ok else None)
