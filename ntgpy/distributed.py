"""Distributed receding horizon control: Algorithm 1 of Dunbar (CDC 2006) (layer 6).

Agents i = 0..N_a−1 (0-based here; the paper counts from 1) with states z_i ∈ R^n and inputs
u_i ∈ R^m are coupled through their dynamics ż_i = f_i(z_i, z_{−i}, u_i), eq. (1); the
*upstream* neighbours N_i^u are the agents whose states f_i reads (i included), the
*downstream* neighbours N_i^d those that read z_i (Section II). At every update t_k = t_0 + kδ,
all agents, in parallel and synchronously:

* compute their *assumed* trajectory ẑ_i(·; t_k), eq. (4): the remainder of the previous
  prediction, then the decoupled closed-loop linear response ż = A_di z over the last δ, and
  send it downstream (Algorithm 1, steps 1(b)–(c));
* measure z_i(t_k) and compute the *feasible* trajectory z̄_i and control ū_i, eqs. (6)–(7):
  their own dynamics with the neighbours' assumed trajectories, driven by the previous
  control's remainder and then by u_i = −K_i z̄_i (step 2(b));
* solve Problem 1 (their own spline coefficients only; cost J_i; |u_i| ≤ u_max; constraint (9)
  and the consistency constraint (10) at every collocation timept; terminal set Ω_i(ε/2);
  initial condition) (step 2(c)), and apply the predicted control until the next update
  (step 1(d)); eq. (5) gives the true closed loop.

If a solve fails, or exceeds its time budget, the agent applies ū_i (Theorem 1: it is
feasible) and the record says so. At every update the module also checks numerically that
(ū_i, z̄_i) satisfies Problem 1's constraints on a fine grid (Theorem 1's claim, checked, not
assumed) and records the largest violation.

The per-agent solves are a map over a :class:`concurrent.futures.Executor`: in-process by
default (deterministic), a ``ProcessPoolExecutor``, or a ``dask.distributed`` client's
executor. Only plain data crosses to a worker: the agent's (small, picklable) specification,
its measured state, its previous plan and the assumed trajectories of its upstream neighbours,
sampled on a fixed grid (what a network would carry). Each worker builds an agent's problem
once and keeps it (:func:`_agent_model`'s cache).
"""

from __future__ import annotations

import functools
import math
import numbers
import sys
import time as _time
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline, make_interp_spline

from .flat import FlatSystem
from .ocp import Constraint, OptimalControlProblem
from .rhc import (WARM_START_IPOPT_OPTIONS, IntegratorOptions, PredictedTrajectory,
                  closed_loop_cost, integrate)
from .solvers import solve

__all__ = ["AgentModel", "AgentSpec", "CoupledAgents", "Plan", "AgentUpdate",
           "DistributedResult", "problem1", "assumed_trajectory", "feasible_trajectory",
           "simulate_distributed", "InProcessExecutor"]


# ---------------------------------------------------------------------------------------------
# specifications
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AgentModel:
    """What one agent knows about itself (built on the worker from an :class:`AgentSpec`).

    Attributes
    ----------
    system : FlatSystem
        The agent's flat system; its states are z_i, its inputs u_i, and its ``nparams``
        parameters are the states of its upstream neighbours other than itself, stacked in
        ``upstream`` order (n each).
    dynamics : callable
        ``f_i(z_i, z_others, u_i) -> ż_i`` (numpy; ``z_others`` stacked like the parameters;
        arrays may carry a trailing time axis), eq. (1).
    A_d, K, P, Q, R : ndarray
        A_di = A_ii − B_i K_i (Hurwitz), the terminal gain (u_i = −K_i z_i), P_i of the
        Lyapunov equation, and the cost weights.
    u_max : float or ndarray
        Input bound, |u_i| ≤ u_max (the set U of Assumption 1).
    terminal_radius : float
        Radius of Ω_i(ε/2), ε/(2√N_a), eq. (8).
    output_map : callable
        Flat outputs from states (columns), for warm starts.
    basis, timepts :
        The window's spline space and collocation timepts (local time [0, T]).
    dynamics_symbolic : callable, optional
        ``f(z, z_others, u) -> list`` of SymPy expressions of ż_i (the same dynamics on
        symbols). When given, eq. (6) is integrated by a compiled RK4 (:mod:`ntgpy._rk4`,
        ~60 µs per window instead of ~35 ms of Python calls).
    upstream : tuple of int, optional
        N_i^u (including the agent), only to cross-check the graph of :class:`CoupledAgents`.
        A model holds no other global index, so identical agents (e.g. the knees of a
        chain) share one model, one Problem 1 and one cache entry.
    """

    system: FlatSystem
    dynamics: object
    A_d: np.ndarray
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    u_max: object
    terminal_radius: float
    output_map: object
    basis: object
    timepts: np.ndarray
    upstream: tuple | None = None
    dynamics_symbolic: object = None
    problem: OptimalControlProblem | None = field(default=None, repr=False)
    rk4: object = field(default=None, repr=False)

    @property
    def n(self):
        return self.A_d.shape[0]

    @property
    def m(self):
        return self.K.shape[0]

    @property
    def n_others(self):
        """Number of upstream neighbours other than the agent (its parameters / n)."""
        return self.system.nparams // self.n


@dataclass(frozen=True)
class AgentSpec:
    """A picklable recipe for an :class:`AgentModel`: ``builder(*args)``.

    ``builder`` must be importable by name (a module-level function) so the spec can be sent to
    worker processes; the model is built once per worker and cached.
    """

    builder: object
    args: tuple = ()


@functools.lru_cache(maxsize=256)
def _agent_model(spec):
    """Build (once per process) the agent model and its Problem 1.

    A per-process cache is the point here: building Problem 1 (symbolic derivatives, sparse
    assembly) costs far more than one solve, and workers see the same spec at every update.
    The cached objects are never mutated (every solve makes its own NLP).
    """
    model = spec.builder(*spec.args)
    if not isinstance(model, AgentModel):
        raise TypeError(f"AgentSpec.builder must return an AgentModel, got {type(model).__name__}")
    if model.problem is None:
        object.__setattr__(model, "problem", problem1(model))
    if model.rk4 is None and model.dynamics_symbolic is not None:
        import sympy

        from .codegen import compile_rk4

        z = sympy.symbols(f"z0:{model.n}", real=True)
        zo = sympy.symbols(f"w0:{model.n * model.n_others}", real=True) if model.n_others else ()
        u = sympy.symbols(f"u0:{model.m}", real=True)
        exprs = model.dynamics_symbolic(z, zo, u)
        object.__setattr__(model, "rk4", compile_rk4(exprs, z, zo, u, model.K))
    return model


@dataclass(frozen=True, eq=False)
class CoupledAgents:
    """N_a coupled agents and their true coupled dynamics.

    Parameters
    ----------
    agents : sequence of AgentSpec
    plant : callable
        The true dynamics ``ż = f(z, u)`` of all agents, ``plant(t, z, u)``, with z and u
        agent-major (eq. (2)).
    upstream : sequence of sequence of int
        N_i^u for every agent (0-based; i must be in its own set). Checked against ``plant``
        by perturbation: an agent whose dynamics read a state its graph omits is an error.
    """

    agents: tuple
    plant: object
    upstream: tuple

    def __post_init__(self):
        agents = tuple(self.agents)
        if not agents or not all(isinstance(a, AgentSpec) for a in agents):
            raise TypeError("agents must be a non-empty sequence of AgentSpec")
        object.__setattr__(self, "agents", agents)
        N = len(agents)
        ups = []
        for i, up in enumerate(self.upstream):
            up = tuple(int(j) for j in up)
            for j in up:
                if not 0 <= j < N:
                    raise ValueError(f"upstream[{i}] names unknown agent {j}; agents are "
                                     f"0..{N - 1}")
            if i not in up:
                raise ValueError(f"upstream[{i}] must contain agent {i} itself (Section II)")
            ups.append(tuple(sorted(set(up))))
        if len(ups) != N:
            raise ValueError(f"upstream must have one entry per agent ({N}), got {len(ups)}")
        object.__setattr__(self, "upstream", tuple(ups))
        if not callable(self.plant):
            raise TypeError("plant must be a callable plant(t, z, u) -> dz/dt")

    @property
    def n_agents(self):
        return len(self.agents)

    @property
    def downstream(self):
        """N_j^d = {i : j ∈ N_i^u}."""
        return tuple(tuple(i for i, up in enumerate(self.upstream) if j in up)
                     for j in range(self.n_agents))

    def models(self):
        return [_agent_model(a) for a in self.agents]


# ---------------------------------------------------------------------------------------------
# Problem 1
# ---------------------------------------------------------------------------------------------
def _quad(v, M):
    n = len(v)
    return sum(M[r, c] * v[r] * v[c] for r in range(n) for c in range(n))


def problem1(model):
    """Problem 1 of the paper for one agent, as an :class:`OptimalControlProblem`.

    Decision variables: the agent's own spline coefficients (27 in the paper). The flat
    system's parameters are its upstream neighbours' assumed states ẑ_{−i} followed by its own
    assumed state ẑ_i (for the consistency constraint). Constraints, by name:

    * ``"x0"``: z_i^p(t_k; t_k) = z_i(t_k) (bounds set per update);
    * ``"u"``: |u_i| ≤ u_max at every timept (U of Assumption 1);
    * ``"c9"``: ‖z_i^p(t)‖²_{P_i} ≤ ‖z̄_i(t)‖²_{P_i} + a, constraint (9) (upper bounds set per
      update);
    * ``"c10"``: ‖z_i^p(t) − ẑ_i(t)‖²_{P_i} ≤ ‖z̄_i(t) − ẑ_i(t)‖²_{P_i} + b, the consistency
      constraint (10) (upper bounds set per update);
    * ``"terminal"``: z_i^p(t_k + T) ∈ Ω_i(ε/2), i.e. ‖z‖²_{P_i} ≤ (ε/(2√N_a))², eq. (8).

    Cost J_i = ∫ ‖z_i^p‖²_{Q_i} + ‖u_i^p‖²_{R_i} ds + ‖z_i^p(t_k + T)‖²_{P_i} (Section III).
    """
    s = model.system
    n, m = model.n, model.m
    if s.nstates != n or s.ninputs != m:
        raise ValueError(f"agent {s.name!r}: system has {s.nstates} states and {s.ninputs}"
                         f" inputs, but A_d is {n}x{n} and K is {m}x{n}")
    if s.nparams % n:
        raise ValueError(
            f"agent {s.name!r}: its flat system reads {s.nparams} parameters, not a multiple "
            f"of the state dimension n={n} (one state per upstream neighbour)")
    ext = FlatSystem(states=lambda y, p: list(s.state_exprs),
                     inputs=lambda y, p: list(s.input_exprs),
                     nderivs=s.nderivs, nparams=s.nparams + n, name=f"{s.name} (Problem 1)")
    own = ext.param_symbols[s.nparams:]
    P, Q, R = model.P, model.Q, np.atleast_2d(model.R)
    r2 = float(model.terminal_radius) ** 2
    T = ext.param_symbols  # noqa: F841 (documentation: parameters are ẑ_{-i}, then ẑ_i)
    return OptimalControlProblem(
        ext, model.basis, model.timepts,
        integral_cost=lambda x, u, p: _quad(x, Q) + _quad(u, R),
        terminal_cost=lambda x, u, p: _quad(x, P),
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(n), name="x0")],
        trajectory=[
            Constraint(lambda x, u, p: list(u), -np.asarray(model.u_max) * np.ones(m),
                       np.asarray(model.u_max) * np.ones(m), name="u"),
            Constraint(lambda x, u, p: [_quad(x, P)], -np.inf, np.inf, name="c9"),
            Constraint(lambda x, u, p: [_quad([x[k] - own[k] for k in range(n)], P)],
                       -np.inf, np.inf, name="c10")],
        final=[Constraint(lambda x, u, p: [_quad(x, P)], -np.inf, r2, name="terminal")])


# ---------------------------------------------------------------------------------------------
# trajectories on a sample grid (what agents exchange)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Plan:
    """An agent's trajectory over one window, sampled on the local grid ``tau``.

    Used for predictions (z^p, u^p), assumed trajectories (ẑ, no inputs) and feasible ones
    (z̄, ū). ``zdot`` (the state derivative) makes state interpolation cubic Hermite, exact
    to O(h⁴) and continuous across the switch to the linear tail.
    """

    t_start: float
    tau: np.ndarray
    z: np.ndarray
    zdot: np.ndarray
    u: np.ndarray | None = None
    coefs: np.ndarray | None = None

    @property
    def t_end(self):
        return self.t_start + float(self.tau[-1])

    def state_interpolant(self):
        return CubicHermiteSpline(self.t_start + self.tau, self.z, self.zdot, axis=1)

    def input_interpolant(self):
        return make_interp_spline(self.t_start + self.tau, self.u, k=3, axis=1)


def assumed_trajectory(plan, A_d, delta):
    """ẑ_i(·; t_{k+1}) of eq. (4) from the plan of update t_k.

    On [t_{k+1}, t_k + T] the remainder of the prediction z_i^p(·; t_k); on
    [t_k + T, t_{k+1} + T] the response of ż = A_di z from z_i^p(t_k + T; t_k), in closed form
    (``scipy.linalg.expm``).
    """
    tau = plan.tau
    T = float(tau[-1])
    t_next = plan.t_start + delta
    tglob = t_next + tau
    head = tglob <= plan.t_end + 1e-12
    Z = np.empty((plan.z.shape[0], tau.size))
    Zd = np.empty_like(Z)
    if head.any():
        S = plan.state_interpolant()
        Z[:, head] = S(tglob[head])
        Zd[:, head] = S(tglob[head], 1)
    tail = ~head
    if tail.any():
        zT = plan.z[:, -1]
        s = tglob[tail] - plan.t_end
        Z[:, tail] = _linear_response(A_d, zT, s)
        Zd[:, tail] = A_d @ Z[:, tail]
    return Plan(t_next, tau, Z, Zd)


def _linear_response(A, z0, s):
    """exp(A s_k) z0 for all s_k, shape (n, len(s)): ż = A z in closed form.

    By eigendecomposition when A is diagonalisable with a well-conditioned eigenbasis (one
    small solve for all times), else ``scipy.linalg.expm`` per time.
    """
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e8:
        c = np.linalg.solve(V, z0.astype(complex))
        return np.real(V @ (np.exp(np.outer(lam, s)) * c[:, None]))
    return np.array([scipy.linalg.expm(A * si) @ z0 for si in s]).T


def _others_interp(assumed, others):
    """Callable t -> stacked assumed states of the given neighbours, (n·l, len(t))."""
    interps = [assumed[j].state_interpolant() for j in others]

    def f(t):
        t = np.atleast_1d(t)
        if not interps:
            return np.zeros((0, t.size))
        return np.vstack([S(t) for S in interps])

    return f


def feasible_trajectory(model, others, z_now, t_now, prev_plan, assumed, delta, integrator=None):
    """z̄_i and ū_i of eqs. (6)–(7) over [t_k, t_k + T], sampled on the plan grid.

    ū_i = u_i^p(·; t_{k−1}) on [t_k, t_{k−1} + T], then ū_i = −K_i z̄_i; z̄_i integrates agent
    i's own dynamics with the upstream neighbours' assumed trajectories ẑ_{−i}(·; t_k) from
    the measured z_i(t_k). ``others`` lists the upstream neighbours other than i, in the order
    of the model's parameters; ``assumed`` maps each of them to its assumed :class:`Plan`.
    Returns a :class:`Plan` with ``u`` filled.

    Integration is classical fourth-order Runge–Kutta on the sample grid (step h = 0.01 s for
    the paper), with the forcing (ẑ_{−i} and the previous control) evaluated at every stage
    time in one vectorised call. Written here rather than with ``solve_ivp`` because the
    forcing is a piecewise polynomial with a knot at every grid point: an adaptive solver
    keeps shrinking its step at the knots (measured ~1,700 steps per window with RK23 at
    rtol 1e-8, 0.5 s per agent and update), while RK4 aligned with the knots is fourth-order
    accurate (global error ~h⁴ ≈ 1e-8) at 4 right-hand-side calls per grid step. The switch
    to −K_i z̄_i at t_{k−1} + T lies on the grid (the driver puts it there).
    """
    tau = prev_plan.tau
    others = _others_interp(assumed, others)
    Uprev = prev_plan.input_interpolant()
    switch = prev_plan.t_end
    K = model.K
    tg = t_now + tau
    tm = 0.5 * (tg[:-1] + tg[1:])
    Og, Om = others(tg), others(tm)
    head_g = tg <= switch + 1e-9
    head_m = tm <= switch + 1e-9
    Ug = np.zeros((K.shape[0], tg.size))
    Um = np.zeros((K.shape[0], tm.size))
    Ug[:, head_g] = Uprev(tg[head_g])
    Um[:, head_m] = Uprev(tm[head_m])
    f = model.dynamics
    if model.rk4 is not None:  # the same RK4 loop, compiled (ntgpy._rk4)
        Z = model.rk4(np.asarray(z_now, dtype=float), tg, np.ascontiguousarray(Og),
                      np.ascontiguousarray(Om), Ug, Um, np.ascontiguousarray(head_m))
    else:
        Z = _rk4_loop(f, K, z_now, tg, Og, Om, Ug, Um, head_m)
    U = np.where(head_g, Ug, -K @ Z)
    Zd = np.asarray(f(Z, Og, U))
    return Plan(t_now, tau, Z, Zd, U)


def _rk4_loop(f, K, z_now, tg, Og, Om, Ug, Um, head_m):
    """The RK4 loop of :func:`feasible_trajectory` in Python (no symbolic dynamics given)."""
    N = tg.size
    Z = np.empty((K.shape[1], N))
    z = np.asarray(z_now, dtype=float).copy()
    Z[:, 0] = z
    h = np.diff(tg)
    for j in range(N - 1):
        # stage inputs: the previous control on the first part, the terminal law after
        if head_m[j]:
            u0, um, u1 = Ug[:, j], Um[:, j], Ug[:, j + 1]
            k1 = f(z, Og[:, j], u0)
            k2 = f(z + 0.5 * h[j] * k1, Om[:, j], um)
            k3 = f(z + 0.5 * h[j] * k2, Om[:, j], um)
            k4 = f(z + h[j] * k3, Og[:, j + 1], u1)
        else:
            k1 = f(z, Og[:, j], -K @ z)
            y2 = z + 0.5 * h[j] * k1
            k2 = f(y2, Om[:, j], -K @ y2)
            y3 = z + 0.5 * h[j] * k2
            k3 = f(y3, Om[:, j], -K @ y3)
            y4 = z + h[j] * k3
            k4 = f(y4, Og[:, j + 1], -K @ y4)
        z = z + (h[j] / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        Z[:, j + 1] = z
    return Z


def _pnorm2(model, Z):
    return np.einsum("in,ij,jn->n", Z, model.P, Z)


# ---------------------------------------------------------------------------------------------
# one agent's update (runs on a worker)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AgentUpdate:
    """Record of one agent's solve at one update (JSON-ready through :meth:`as_dict`).

    ``feasible_violation`` is the largest violation by the feasible pair (ū_i, z̄_i) of
    eqs. (6)–(7) of Problem 1's constraints on the fine grid (|u| ≤ u_max, terminal set;
    (9) and (10) hold by construction); ``feasible_violation_timepts`` the same at the
    collocation timepts, where the solver enforced the bounds. Theorem 1 says both are 0.
    """

    cost: float
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    status: int
    success: bool
    fallback: bool
    feasible_violation: float
    feasible_violation_timepts: float
    feasible_max_abs_u: float
    feasible_terminal_norm: float
    message: str = ""

    def as_dict(self):
        f = lambda v: (float(v) if math.isfinite(float(v)) else None)
        return {"cost": f(self.cost), "iterations": self.iterations,
                "solve_wall_s": self.solve_wall_s, "solve_cpu_s": self.solve_cpu_s,
                "status": self.status, "success": self.success, "fallback": self.fallback,
                "feasible_violation": f(self.feasible_violation),
                "feasible_violation_timepts": f(self.feasible_violation_timepts),
                "feasible_max_abs_u": f(self.feasible_max_abs_u),
                "feasible_terminal_norm": f(self.feasible_terminal_norm)}


def _plan_from_coefs(model, coefs, t_start, tau, params_fn):
    prob = model.problem
    traj = prob.trajectory(coefs, tau, params_fn)
    return traj


def _agent_update(task):
    """Algorithm 1, step 2 for one agent: measure, feasible trajectory, Problem 1, plan.

    ``task`` is a plain tuple (picklable): (spec, index, others (N_i^u without i, in parameter
    order), t_now, z_now, prev_plan, assumed (dict j -> Plan for j in N_i^u), options dict).
    """
    spec, i, others_idx, t_now, z_now, prev_plan, assumed, opt = task
    model = _agent_model(spec)
    prob = model.problem
    integ = opt["integrator"]
    delta = opt["delta"]
    # step 2(b): the feasible pair (eqs. (6)-(7))
    feas = feasible_trajectory(model, others_idx, z_now, t_now, prev_plan, assumed, delta, integ)
    tp = prob.timepts
    zhat_i = assumed[i].state_interpolant()
    others = _others_interp(assumed, others_idx)

    def params(tau):
        tau = np.atleast_1d(tau)
        return np.vstack([others(t_now + tau), zhat_i(t_now + tau)])

    Zb = feas.state_interpolant()(t_now + tp)
    Zh = zhat_i(t_now + tp)
    ub9 = _pnorm2(model, Zb) + opt["a"]
    ub10 = _pnorm2(model, Zb - Zh) + opt["b"]
    # Theorem 1, checked: the feasible pair meets |u| <= u_max and the terminal constraint on
    # the fine grid ((9) and (10) hold with equality by construction).
    umax = np.asarray(model.u_max, dtype=float).reshape(-1, 1)
    fe_u = float(np.max(np.abs(feas.u) / umax))
    fe_T = float(np.sqrt(_pnorm2(model, feas.z[:, -1:])[0]))
    fe_viol = max(0.0, float(np.max(np.abs(feas.u) - umax)), fe_T - model.terminal_radius)
    # ... and at the collocation timepts only: ū inherits u^p(·; t_{k−1}), which collocation
    # bounds at the timepts but not between them
    itp = np.clip(np.searchsorted(feas.tau, tp - tp[0] - 1e-12), 0, feas.tau.size - 1)
    fe_viol_tp = max(0.0, float(np.max(np.abs(feas.u[:, itp]) - umax)),
                     fe_T - model.terminal_radius)
    # step 2(c): Problem 1, warm-started from the agent's own assumed trajectory
    guess = opt.get("guess_override")
    if guess is None:
        Y = np.asarray(model.output_map(Zh), dtype=float).reshape(prob.system.noutputs, -1)
        guess = prob.coefs_from_flat_outputs(tp, Y)
    sopts = opt["solver_options"]
    if opt["solver"] == "ipopt":  # warm-started from ẑ_i: see rhc.WARM_START_IPOPT_OPTIONS
        sopts = {**WARM_START_IPOPT_OPTIONS, **(sopts or {})}
    kw = dict(solver=opt["solver"], method=opt["method"], options=sopts,
              params=params, bounds={"x0": (z_now, z_now), "c9": (-np.inf, ub9),
                                     "c10": (-np.inf, ub10)})
    solve_fn = opt.get("solve_fn") or solve
    if solve_fn is not solve:
        kw["agent"] = i
        kw["t"] = t_now
    res = solve_fn(prob, guess, **kw)
    ok = bool(res.success)
    budget = opt.get("time_budget")
    if ok and budget is not None and res.solve_wall_s > budget:
        ok = False
    if ok:
        tr = prob.trajectory(res.coefs, prev_plan.tau, params)
        Zd = np.asarray(model.dynamics(tr.states, others(t_now + prev_plan.tau), tr.inputs))
        plan = Plan(t_now, prev_plan.tau, tr.states, Zd, tr.inputs, res.coefs)
    else:
        plan = feas  # never apply an unverified control: ū_i (Theorem 1)
    rec = AgentUpdate(cost=res.cost if ok else np.nan, iterations=res.iterations,
                      solve_wall_s=res.solve_wall_s, solve_cpu_s=res.solve_cpu_s,
                      status=res.status, success=ok, fallback=not ok,
                      feasible_violation=fe_viol, feasible_violation_timepts=fe_viol_tp,
                      feasible_max_abs_u=fe_u, feasible_terminal_norm=fe_T,
                      message=res.message)
    return plan, rec


class InProcessExecutor(Executor):
    """Run tasks one after another in the calling thread (deterministic; the default)."""

    def submit(self, fn, /, *args, **kwargs):
        from concurrent.futures import Future

        fut = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            fut.set_exception(exc)
        return fut

    def map(self, fn, *iterables, timeout=None, chunksize=1):
        return [fn(*args) for args in zip(*iterables)]


# ---------------------------------------------------------------------------------------------
# Algorithm 1
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class DistributedResult:
    """Closed loop of a distributed RHC run (Algorithm 1).

    Attributes
    ----------
    time, states, inputs : ndarray
        Fine grid and the true closed loop (agent-major states and inputs), eq. (5).
    update_times : ndarray
    updates : list of list of AgentUpdate
        ``updates[k][i]``: agent i at update k ≥ 1 (update 0 is the centralized solve of
        Assumption 4, in ``initial``).
    initial : object
        The t_0 solve (a :class:`ntgpy.solvers.SolveResult`).
    dual_mode_time : float or None
        When the terminal controllers took over (if ``dual_mode``).
    max_abs_input_between_timepts : float
    wall_s : float
    """

    time: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    update_times: np.ndarray
    updates: list
    initial: object = field(repr=False)
    dual_mode_time: float | None = None
    max_abs_input_between_timepts: float = np.nan
    wall_s: float = np.nan

    @property
    def n_fallbacks(self):
        return sum(r.fallback for up in self.updates for r in up)

    @property
    def max_feasible_violation(self):
        """Largest violation of Problem 1 by a feasible pair (ū, z̄) on the fine grid."""
        v = [r.feasible_violation for up in self.updates for r in up]
        return max(v) if v else 0.0

    @property
    def max_feasible_violation_timepts(self):
        """The same at the collocation timepts."""
        v = [r.feasible_violation_timepts for up in self.updates for r in up]
        return max(v) if v else 0.0


def _check_nonneg(name, v):
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    return float(v)


def _verify_graph(system, models, z0, rng_seed=0):
    """Raise if agent i's true dynamics read a state outside N_i^u (perturbation test)."""
    N = system.n_agents
    ns = [m.n for m in models]
    offs = np.concatenate([[0], np.cumsum(ns)])
    ms = [m.m for m in models]
    rng = np.random.default_rng(rng_seed)
    u = np.zeros(sum(ms))
    for trial in range(2):
        z = np.asarray(z0, dtype=float) + 0.1 * rng.normal(size=offs[-1])
        f0 = np.asarray(system.plant(0.0, z, u), dtype=float)
        owner = np.repeat(np.arange(N), ns)
        reads = [set(up) for up in system.upstream]
        for j in range(N):
            dz = z.copy()
            dz[offs[j]:offs[j + 1]] += 0.05 * (1 + rng.random(ns[j]))
            df = np.asarray(system.plant(0.0, dz, u), dtype=float) - f0
            for i in np.unique(owner[np.abs(df) > 1e-12]):
                if j not in reads[i]:
                    raise ValueError(
                        f"agent {i}'s dynamics read the state of agent {j}, but the graph omits"
                        f" it (upstream[{i}] = {system.upstream[i]}); add {j} to upstream[{i}]")


def simulate_distributed(system, z0, initial, *, delta, n_updates, a=0.1, b=0.1,
                         executor=None, solver="ipopt", method=None, solver_options=None,
                         time_budget=None, dual_mode=False, epsilon=None, P_full=None,
                         integrator=IntegratorOptions(), dt=0.01, progress=None,
                         solve_fn=None):
    """Run Algorithm 1 and simulate the closed loop.

    Parameters
    ----------
    system : CoupledAgents
    z0 : array_like
        Initial state (agent-major).
    initial : SolveResult, PredictedTrajectory, or any object with ``t_start``,
        ``states(t)`` and ``inputs(t)``
        The t_0 solution of Assumption 4 (the centralized solve in the paper) for the
        concatenated system: states and inputs agent-major.
    delta : float
        Update period δ.
    n_updates : int
        Number of update periods simulated (update 0 applies ``initial``).
    a, b : float
        Right-hand-side constants of constraints (9) and (10): the paper ran a = b = 0.1; the
        theory's values (≈1e−7) come from :func:`ntgpy.theory.constraint_constants`.
    executor : concurrent.futures.Executor, optional
        Where the agents' solves run (default: :class:`InProcessExecutor`).
    solver, method, solver_options : as for :func:`ntgpy.solve`.
    time_budget : float, optional
        Wall seconds per agent solve; a slower solve is rejected (the agent applies ū_i).
    dual_mode : bool
        Algorithm 1, step 1(a): switch to u_i = −K_i z_i once ‖z‖_P ≤ ε (needs ``epsilon`` and
        ``P_full``). Off by default, as in the paper's figures.
    integrator : IntegratorOptions
    dt : float
        Step of the recorded fine grid.
    solve_fn : callable, optional
        Replaces :func:`ntgpy.solve` (called with extra keywords ``agent`` and ``t``), for
        fault injection.

    Returns
    -------
    DistributedResult
    """
    if not isinstance(system, CoupledAgents):
        raise TypeError(f"system must be CoupledAgents, got {type(system).__name__}")
    a = _check_nonneg("a", a)
    b = _check_nonneg("b", b)
    delta = float(delta)
    if not (delta > 0 and math.isfinite(delta)):
        raise ValueError(f"delta must be positive and finite, got {delta}")
    if isinstance(n_updates, bool) or not isinstance(n_updates, numbers.Integral) or n_updates < 1:
        raise ValueError(f"n_updates must be a positive integer, got {n_updates!r}")
    if dual_mode and (epsilon is None or P_full is None):
        raise ValueError("dual_mode needs epsilon and P_full")
    models = system.models()
    for i, mdl in enumerate(models):
        if mdl.upstream is not None and tuple(mdl.upstream) != system.upstream[i]:
            raise ValueError(f"agent {i}'s model has upstream {mdl.upstream}, the system "
                             f"{system.upstream[i]}")
        n_up = len(system.upstream[i]) - 1
        if mdl.system.nparams != mdl.n * n_up:
            raise ValueError(
                f"agent {i}: its flat system reads {mdl.system.nparams} parameters, but its "
                f"{n_up} upstream neighbour(s) other than itself carry {mdl.n * n_up} states "
                f"(n={mdl.n} each); the graph and the system disagree")
    ns = [m.n for m in models]
    ms = [m.m for m in models]
    offs = np.concatenate([[0], np.cumsum(ns)])
    uoffs = np.concatenate([[0], np.cumsum(ms)])
    z = np.asarray(z0, dtype=float)
    if z.shape != (offs[-1],):
        raise ValueError(f"z0 must have shape ({offs[-1]},) (sum of the agents' state "
                         f"dimensions {ns}), got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z0 must be finite")
    T = float(models[0].timepts[-1] - models[0].timepts[0])
    if delta > T:
        raise ValueError(f"delta={delta} exceeds the horizon T={T}")
    _verify_graph(system, models, z)
    executor = InProcessExecutor() if executor is None else executor
    if hasattr(initial, "states") and callable(initial.states) and hasattr(initial, "t_start"):
        pred0 = initial  # a PredictedTrajectory (or anything with t_start, states, inputs)
    elif hasattr(initial, "problem") and hasattr(initial, "coefs"):
        pred0 = PredictedTrajectory(initial.problem, initial.coefs, 0.0)
    else:
        raise TypeError("initial must be a SolveResult or a PredictedTrajectory of the t_0 "
                        f"solve (Assumption 4), got {type(initial).__name__}")
    t0 = pred0.t_start
    # sample grid: collocation timepts refined so that δ and dt are (near) multiples of it
    tp = models[0].timepts
    h = min(dt, delta, float(np.min(np.diff(tp))))
    tau = np.union1d(tp - tp[0], np.linspace(0.0, T, int(math.ceil(T / h - 1e-9)) + 1))
    tau = np.union1d(tau, [T - delta])  # eq. (7)'s switch to −K z̄ lies on the grid
    tau = tau[np.concatenate([[True], np.diff(tau) > 1e-9 * T])]  # merge near-duplicates
    # update 0: the centralized prediction, split per agent (Assumption 4)
    Zc = pred0.states(t0 + tau)
    Uc = pred0.inputs(t0 + tau)
    # ż from the true coupled dynamics along the centralized prediction (z^p(·; t_0) is a
    # solution of the full system, Assumption 4); evaluated once for all agents
    F = np.array([system.plant(t0 + s, Zc[:, k], Uc[:, k]) for k, s in enumerate(tau)]).T
    plans = [Plan(t0, tau, Zc[offs[i]:offs[i + 1]].copy(), F[offs[i]:offs[i + 1]].copy(),
                  Uc[uoffs[i]:uoffs[i + 1]].copy()) for i in range(len(models))]
    opt = dict(integrator=integrator, delta=delta, a=a, b=b, solver=solver, method=method,
               solver_options=solver_options, time_budget=time_budget, solve_fn=solve_fn)
    T_out, X_out, U_out, records, tk_list = [], [], [], [], []
    dual_t = None
    bar = None
    if progress or (progress is None and sys.stderr.isatty() and n_updates > 20):
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=n_updates, desc="distributed RHC", leave=False)
        except ImportError:  # pragma: no cover
            bar = None
    w0 = _time.perf_counter()
    for k in range(n_updates):
        tk = t0 + k * delta
        tk_list.append(tk)
        tn = tk + delta
        # all agents' controls as one interpolant (the same as each plan's: same grid, data)
        same_grid = all(p.tau is plans[0].tau or np.array_equal(p.tau, plans[0].tau)
                        for p in plans)
        if same_grid and all(p.t_start == plans[0].t_start for p in plans):
            Uall = make_interp_spline(plans[0].t_start + plans[0].tau,
                                      np.vstack([p.u for p in plans]), k=3, axis=1)
            Uint = [Uall]
        else:
            Uint = [p.input_interpolant() for p in plans]
        if dual_t is None and dual_mode and float(np.sqrt(z @ P_full @ z)) <= epsilon:
            dual_t = tk
        if dual_t is not None:
            def control(t, zz):
                return np.concatenate([-models[i].K @ zz[offs[i]:offs[i + 1]]
                                       for i in range(len(models))])
        else:
            def control(t, zz, Uint=Uint):
                return np.concatenate([U(t) for U in Uint])
        # step 1(d): apply u^p(·; t_k) on [t_k, t_{k+1}), eq. (5)
        nfine = max(int(math.floor(delta / dt + 1e-9)), 1)
        te = tk + dt * np.arange(nfine + 1)
        te = te[te < tn - 1e-9]
        sol = integrate(system.plant, (tk, tn), z, control, integrator,
                        t_eval=np.append(te, tn))
        keep = sol.y.shape[1] if k == n_updates - 1 else sol.y.shape[1] - 1
        T_out.append(sol.t[:keep])
        X_out.append(sol.y[:, :keep])
        U_out.append(np.array([control(t, sol.y[:, j]) for j, t in enumerate(sol.t[:keep])]).T)
        z = sol.y[:, -1]
        if k == n_updates - 1:
            break
        if dual_t is not None:
            records.append([])
            continue
        # steps 1(b)-(c): assumed trajectories, exchanged with the neighbours (eq. (4))
        assumed = [assumed_trajectory(p, m.A_d, delta) for p, m in zip(plans, models)]
        tasks = []
        for i, mdl in enumerate(models):
            ups = {j: assumed[j] for j in system.upstream[i]}
            others_i = tuple(j for j in system.upstream[i] if j != i)
            tasks.append((system.agents[i], i, others_i, tn, z[offs[i]:offs[i + 1]].copy(),
                          plans[i], ups, opt))
        # step 2: all agents at t_{k+1}, in parallel
        out = list(executor.map(_agent_update, tasks))
        plans = [o[0] for o in out]
        records.append([o[1] for o in out])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    U = np.concatenate(U_out, axis=1)
    return DistributedResult(
        time=np.concatenate(T_out), states=np.concatenate(X_out, axis=1), inputs=U,
        update_times=np.array(tk_list), updates=records, initial=initial,
        dual_mode_time=dual_t, max_abs_input_between_timepts=float(np.max(np.abs(U))),
        wall_s=_time.perf_counter() - w0)
