"""Algorithm 1 of Dunbar (CDC 2006) as a receding horizon controller.

At every update t_k = t_0 + kδ all agents, in parallel and synchronously (Section III):

* step 1(a) (optional dual mode): once ‖z(t_k)‖_P ≤ ε, every agent switches to its terminal
  law u_i = −K_i z_i;
* steps 1(b)–(c): compute the assumed trajectory ẑ_i(·; t_k), eq. (4), and send it to the
  downstream neighbours;
* step 2: measure z_i(t_k), compute the feasible pair (z̄_i, ū_i), eqs. (6)–(7), solve
  Problem 1 (:func:`~ntgpy.distributed.local_problem`) and plan; the runner applies the plans
  until the next update (step 1(d), eq. (5)).

:class:`DistributedRHC` is the controller; :func:`ntgpy.closed_loop.run` runs it. The agents'
updates are tasks on any ``concurrent.futures.Executor``, or are batched in blocks held by
long-lived workers (:mod:`ntgpy.distributed.engine`: one call per block and update; the same
arithmetic, the same results). An agent whose solve fails applies
ū_i (Theorem 1); one whose task raised, or missed the update's deadline, applies its previous
plan's remainder (the first part of ū_i, eq. (7)); a broken executor is replaced (when given
as a factory) or the update is retried in-process, once.
"""

from __future__ import annotations

import logging
import math
import pickle
from concurrent.futures import BrokenExecutor, Executor, ThreadPoolExecutor, wait
from concurrent.futures import TimeoutError as FuturesTimeout

import numpy as np
import scipy.sparse
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline

from ..closed_loop import ControlSegment, Decision, UpdateRecord
from ..solvers import SolveResult
from ..trajectory import SampledTrajectory, SplineTrajectory, Trajectory
from .agents import AgentsPlant, CoupledAgents
from .batch import TrajectoryStack, assumed_stack, row_index
from .block_driver import BlockDriver
from .engine import BlockEngine
from .exchange import LinearResponse, assumed_trajectory, input_spline
from .executors import InProcessExecutor
from .update import AgentTask, AgentUpdate, DistributedOptions, StepMember, agent_step, agents_step

__all__ = ["DistributedRHC", "saturated_terminal_plan"]

logger = logging.getLogger("ntgpy.distributed")


def saturated_terminal_plan(coupled: CoupledAgents, z0, t0, T, dt=0.01):
    """An initial plan for Algorithm 1 without a centralized solve.

    The true coupled dynamics (eq. (2)) from z(t_0) under the terminal laws saturated to the
    input bounds, u_i = sat(−K_i z_i), over one horizon [t_0, t_0 + T] (``DOP853``, rtol 1e-10).
    It is a solution of the coupled system with admissible inputs, so every agent's previous
    plan, assumed and feasible trajectories are consistent; unlike the centralized optimum of
    Assumption 4 it need not reach the terminal sets: the returned ``terminal_norms``
    (‖z_i(t_0 + T)‖_{P_i}) say how far it is.

    Returns
    -------
    (SampledTrajectory, ndarray)
    """
    lb = np.concatenate([a.input_bounds[0] for a in coupled.agents])
    ub = np.concatenate([a.input_bounds[1] for a in coupled.agents])
    K = _block_gain(coupled)

    def control(z):
        u = -(K @ z)
        return np.clip(u, lb[:, None] if u.ndim > 1 else lb, ub[:, None] if u.ndim > 1 else ub)

    t = np.linspace(0.0, T, int(round(T / dt)) + 1)
    sol = solve_ivp(lambda tt, z: coupled.plant(t0 + tt, z, control(z)), (0.0, T),
                    np.asarray(z0, dtype=float), method="DOP853", t_eval=t, rtol=1e-10,
                    atol=1e-12)
    if sol.status != 0:
        raise RuntimeError(f"the saturated terminal-law initial plan failed: {sol.message}")
    Z = sol.y
    U = control(Z)
    Zd = np.array([coupled.plant(t0 + tk, Z[:, k], U[:, k]) for k, tk in enumerate(t)]).T
    offs = coupled.state_offsets
    norms = np.array([math.sqrt(Z[offs[i]:offs[i + 1], -1] @ a.terminal.P
                                @ Z[offs[i]:offs[i + 1], -1])
                      for i, a in enumerate(coupled.agents)])
    return SampledTrajectory(t0, t, Z, Zd, U), norms


class DistributedRHC:
    """Algorithm 1 as a controller for :func:`ntgpy.closed_loop.run`.

    Parameters
    ----------
    coupled : CoupledAgents
    period : float
        Update period δ, 0 < δ ≤ T / 2 (eq. (7) needs the previous plan to cover the next
        period).
    options : DistributedOptions
    initial : trajectory or SolveResult, optional
        The plan at t_0 (Assumption 4) for all agents together, states and inputs
        agent-major: any :class:`ntgpy.trajectory.Trajectory` (e.g. a centralized solve's
        ``result.trajectory()``), or a centralized :class:`ntgpy.SolveResult`. Default:
        :func:`saturated_terminal_plan` (no centralized problem is built).
    executor : concurrent.futures.Executor, callable or BlockEngine, optional
        Where the agents' updates run (default :class:`InProcessExecutor`): one task per agent
        and update on an executor (a zero-argument callable returning one lets a broken pool be
        replaced), or, with a :class:`~ntgpy.distributed.engine.BlockEngine` (e.g.
        :class:`~ntgpy.distributed.dask_engine.DaskBlocks`), agents held in contiguous blocks by
        long-lived workers, one call per block and update. Same arithmetic, same results.
    """

    def __init__(self, coupled: CoupledAgents, period: float, *,
                 options: DistributedOptions = DistributedOptions(), initial=None,
                 executor=None):
        if not isinstance(coupled, CoupledAgents):
            raise TypeError(f"coupled must be CoupledAgents, got {type(coupled).__name__}")
        if not isinstance(options, DistributedOptions):
            raise TypeError(f"options must be a DistributedOptions, got "
                            f"{type(options).__name__}")
        self.coupled = coupled
        self.options = options
        a0 = coupled.agents[0]
        self.T = float(a0.timepts[-1] - a0.timepts[0])
        for i, a in enumerate(coupled.agents):
            Ti = float(a.timepts[-1] - a.timepts[0])
            if abs(Ti - self.T) > 1e-12 or not np.array_equal(a.timepts, a0.timepts):
                raise ValueError(f"agent {i}'s timepts differ from agent 0's: Algorithm 1 needs "
                                 "one horizon T and one collocation grid for all agents")
        try:
            period = float(period)
        except (TypeError, ValueError):
            raise TypeError(f"period must be a number, got {period!r}") from None
        if not (0 < period <= self.T / 2 + 1e-12):
            raise ValueError(f"period must satisfy 0 < period <= T/2 = {self.T / 2:g} (the "
                             f"previous plan must cover the next period), got {period!r}")
        self.period = period
        if not (initial is None or isinstance(initial, Trajectory)
                or isinstance(initial, SolveResult)):
            raise TypeError("initial must be None, a trajectory (t_start, states(t), inputs(t))"
                            f" or a centralized SolveResult, got {type(initial).__name__}")
        self.initial = initial
        self._driver = None
        self.executor = executor  # the setter: an executor, a factory or a BlockEngine
        self.nstates = coupled.nstates
        self._gain = _block_gain(coupled)  # diag(K_i), once (a segment per update uses it)
        self.ninputs = coupled.ninputs
        self.input_bounds = (np.concatenate([a.input_bounds[0] for a in coupled.agents]),
                             np.concatenate([a.input_bounds[1] for a in coupled.agents]))
        self._plans = None
        self.initial_plan = None
        self.initial_terminal_norms = None

    @property
    def executor(self):
        """Where the agents' updates run (:class:`InProcessExecutor` when a
        :attr:`engine` holds them). Set it to an executor, a factory returning one, or a
        :class:`~ntgpy.distributed.engine.BlockEngine` (e.g. after
        :func:`ntgpy.closed_loop.resume`, whose ``executor=`` lands here: an engine is opened
        with the current plans at the next update)."""
        return self._executor

    @executor.setter
    def executor(self, executor):
        self._factory = None
        self.engine = None
        if isinstance(executor, BlockEngine):
            self.engine, executor = executor, InProcessExecutor()
        if executor is None:
            executor = InProcessExecutor()
        elif not isinstance(executor, Executor):
            if callable(executor):
                self._factory = executor
                executor = executor()
            if not isinstance(executor, Executor):
                raise TypeError(f"executor must be a concurrent.futures.Executor, a factory "
                                f"returning one or a BlockEngine, got "
                                f"{type(executor).__name__}")
        self._executor = executor
        self._driver = None  # (re)opened with the current plans at the next update
        self._blobs = {}  # what a task carries of each agent, for this executor
        for i, a in enumerate(self.coupled.agents):
            if a.key not in self._blobs:
                self._blobs[a.key] = self._payload(i, a)

    def _payload(self, i, agent):
        """What a task carries of its agent: the object in-process, else its pickle (sent with
        every task, unpickled once per worker process)."""
        if isinstance(self.executor, (InProcessExecutor, ThreadPoolExecutor)):
            return agent  # same process: nothing to pickle
        try:
            return pickle.dumps(agent)
        except Exception as exc:  # noqa: BLE001 - say which agent and why
            raise TypeError(
                f"agent {i} ({agent.name!r}) cannot be pickled for {type(self.executor).__name__}"
                f" ({exc}); give it a picklable output_map (a module-level function or a class "
                "instance), or use the in-process executor") from None

    def __getstate__(self):
        # executors and engines do not pickle (a checkpoint, ntgpy.closed_loop.resume):
        # in-process after a resume unless one is given (an engine's blocks kept the SQP
        # multipliers: the first resumed solves start without them)
        return {**self.__dict__, "_executor": InProcessExecutor(), "_factory": None,
                "engine": None, "_driver": None}

    # -- the Controller protocol ---------------------------------------------------------------
    def start(self, t0, z0):
        z0 = np.asarray(z0, dtype=float)
        c = self.coupled
        if not isinstance(c.plant, AgentsPlant):
            c.verify_graph(z0)
        tp = c.agents[0].timepts
        T, delta = self.T, self.period
        # exchange grid: the timepts refined so that δ and the sample step are (near) multiples
        h = min(self.options.sample_step, delta, float(np.min(np.diff(tp))))
        tau = np.union1d(tp - tp[0], np.linspace(0.0, T, int(math.ceil(T / h - 1e-9)) + 1))
        tau = np.union1d(tau, [T - delta])  # eq. (7)'s switch to −K z̄ lies on the grid
        tau = tau[np.concatenate([[True], np.diff(tau) > 1e-9 * T])]  # merge near-duplicates
        self.tau = tau
        init = self.initial
        if init is None:
            init, self.initial_terminal_norms = saturated_terminal_plan(c, z0, t0, T)
        elif isinstance(init, SolveResult):
            init = _spline_from_result(init, t0)
        if init.t_start > t0 + 1e-12 or init.t_end < t0 + T - 1e-9:
            raise ValueError(f"the initial plan covers [{init.t_start:g}, {init.t_end:g}], not "
                             f"the first window [{t0:g}, {t0 + T:g}] (Assumption 4)")
        self.initial_plan = init
        Zc = init.states(t0 + tau)
        Uc = init.inputs(t0 + tau)
        if Zc.shape != (self.nstates, tau.size) or Uc.shape != (self.ninputs, tau.size):
            raise ValueError(f"the initial plan gives states {Zc.shape} and inputs {Uc.shape}; "
                             f"expected ({self.nstates}, T) and ({self.ninputs}, T)")
        # ż from the true coupled dynamics along the initial plan (Assumption 4: a solution of
        # the full system), once for all agents
        F = np.array([c.plant(t0 + s, Zc[:, k], Uc[:, k]) for k, s in enumerate(tau)]).T
        offs, uoffs = c.state_offsets, c.input_offsets
        self._plans = [SampledTrajectory(t0, tau, Zc[offs[i]:offs[i + 1]].copy(),
                                         F[offs[i]:offs[i + 1]].copy(),
                                         Uc[uoffs[i]:uoffs[i + 1]].copy())
                       for i in range(c.n_agents)]
        self._started = False
        self._dual = False
        self._P = [a.terminal.P for a in c.agents]
        self._responses = [LinearResponse(a.terminal.A_d) for a in c.agents]
        # one response per agent type for the stacked eq. (4) (the same numbers)
        by_key = {}
        self._group_responses = {i: by_key.setdefault(a.key, r) for i, (a, r)
                                 in enumerate(zip(c.agents, self._responses))}
        self._mult = [None] * c.n_agents
        self._input_fit = None  # (plans, their control segment's spline), for agents_step
        self._driver = None
        self._open_engine()

    def _open_engine(self):
        """With an engine and no open driver: open the blocks with the current plans and
        multipliers (at :meth:`start`, or at the first update after the engine was set)."""
        if self.engine is not None and self._driver is None:
            self._driver = BlockDriver(self.engine, self.coupled, self.options)
            self._driver.open(self._plans, self._mult)

    def update(self, t, z):
        if not self._started:
            msg = "initial plan (Assumption 4)"
            if self.initial_terminal_norms is not None:
                msg += (f"; saturated terminal laws, terminal norms "
                        f"{np.round(self.initial_terminal_norms, 4).tolist()}")
            rec = UpdateRecord(t=t, state=z, success=True, message=msg, kind="initial")
            return Decision(self._segment(self._plans), rec, memo=("initial", self._plans))
        o = self.options
        if self._dual or (o.dual_mode and self._pnorm(z) <= o.dual_mode_radius):
            rec = UpdateRecord(t=t, state=z, success=True, kind="dual mode",
                               message="dual mode: u_i = -K_i z_i (Algorithm 1, step 1(a))")
            return Decision(ControlSegment(feedback=self.safe_feedback(), switch_time=-math.inf),
                            rec, memo=("dual", None))
        plans, recs, mults = self._agents_update(t, z)
        ok = [r.success for r in recs]
        costs = [r.cost for r in recs]
        rec = UpdateRecord(
            t=t, state=z, success=all(ok), fallback=not all(ok),
            fallback_reason=None if all(ok) else next(r.fallback_reason for r in recs
                                                      if not r.success),
            message="; ".join(f"agent {i}: {r.message}" for i, r in enumerate(recs)
                              if not r.success),
            status=max(r.status for r in recs), iterations=max(r.iterations for r in recs),
            cost=float(np.sum(costs)) if all(ok) else math.nan,
            solve_wall_s=max(r.solve_wall_s for r in recs),
            solve_cpu_s=float(np.nansum([r.solve_cpu_s for r in recs])), agents=tuple(recs))
        pre = None if self._driver is None else self._driver.segment_spline
        return Decision(self._segment(plans, pre), rec, memo=("plans", (plans, mults)))

    def fallback(self, t, z, reason, message):
        recs = tuple(AgentUpdate(cost=math.nan, iterations=-1, solve_wall_s=0.0,
                                 solve_cpu_s=0.0, status=-1, success=False, fallback=True,
                                 fallback_reason=reason, message=message)
                     for _ in self.coupled.agents)
        rec = UpdateRecord(t=t, state=z, success=False, fallback=True, fallback_reason=reason,
                           message=f"{message}; every agent applies its previous plan's "
                                   "remainder (eq. (7))", agents=recs)
        return Decision(self._segment(self._plans), rec, memo=None)

    def accept(self, decision):
        self._started = True
        if self._driver is not None:  # the blocks commit (or drop) their last plans
            self._driver.accept(decision.memo is not None and decision.memo[0] == "plans")
        if decision.memo is None:
            return
        kind, data = decision.memo
        if kind == "dual":
            self._dual = True
        elif kind == "initial":
            self._plans = data
        else:
            self._plans, mults = data
            self._mult = [m if m is not None else old for m, old in zip(mults, self._mult)]
        if kind != "dual":  # these plans' inputs, fitted for the segment: not fitted again
            self._input_fit = (self._plans, decision.control.open_loop)

    def safe_feedback(self):
        K = self._gain
        return lambda z: -(K @ z)  # u_i = -K_i z_i for every agent (sparse, O(N))

    # -- internals -----------------------------------------------------------------------------
    def _pnorm(self, z):
        offs = self.coupled.state_offsets
        return math.sqrt(sum(float(z[offs[i]:offs[i + 1]] @ P @ z[offs[i]:offs[i + 1]])
                             for i, P in enumerate(self._P)))

    def _segment(self, plans, pre=None):
        """All agents' planned controls as one interpolant (the same as each plan's);
        ``pre``: the engine's ``(time, spline)`` of these plans' inputs, fitted block by
        block as the replies arrived (the same numbers)."""
        p0 = plans[0]
        if pre is not None and np.array_equal(pre[0], p0.time):
            # the engine gives it only when every plan is new from one t on one grid: no
            # check of each plan's grid, and the end is p0's
            return ControlSegment(open_loop=pre[1], feedback=self.safe_feedback(),
                                  switch_time=p0.t_end)
        if all(p.t_start == p0.t_start and (p.tau is p0.tau or np.array_equal(p.tau, p0.tau))
               for p in plans):
            ol = input_spline(p0.time, np.vstack([p.u for p in plans]))
        else:
            its = [p.input_interpolant for p in plans]

            def ol(t):
                return np.concatenate([U(t) for U in its])
        end = min(p.t_end for p in plans)
        return ControlSegment(open_loop=ol, feedback=self.safe_feedback(), switch_time=end)

    @property
    def block_times(self) -> tuple:
        """With an engine: ``(wall, CPU)`` seconds of each block's work at the last update, as
        measured on its worker (the rest of the update's wall is the engine's and the
        driver's); empty otherwise."""
        return () if self._driver is None else self._driver.last_busy

    @property
    def plans(self) -> tuple:
        """Every agent's current plan (a :class:`SampledTrajectory`), after :meth:`start`."""
        return tuple(self._plans)

    def tasks(self, t, z) -> list:
        """The agents' tasks for an update at ``t`` with measured ``z`` (Algorithm 1, steps
        1(b)–(c): the assumed trajectories of eq. (4), exchanged along the graph)."""
        c = self.coupled
        offs = c.state_offsets
        # steps 1(b)-(c): assumed trajectories, exchanged with the neighbours (eq. (4))
        assumed = [assumed_trajectory(p, r, t) for p, r in zip(self._plans, self._responses)]
        tasks = []
        for i, a in enumerate(c.agents):
            ups = {j: assumed[j] for j in c.upstream[i]}
            tasks.append(AgentTask(a.key, self._blobs[a.key], i, c.neighbours(i), t,
                                   z[offs[i]:offs[i + 1]].copy(), self._plans[i], ups,
                                   self.options, self._mult[i]))
        return tasks

    def _timeout(self, n_tasks):
        opt = self.options
        if opt.update_timeout is None and opt.time_budget is not None:
            return opt.time_budget * n_tasks + 1.0
        return opt.update_timeout

    def _agents_update(self, t, z):
        self._open_engine()
        if self._driver is not None:
            plans, recs = self._driver.update(t, z, self._plans,
                                              self._timeout(self.coupled.n_agents))
            return plans, recs, [None] * len(plans)  # the blocks keep the multipliers
        if type(self._executor) is InProcessExecutor:
            return self._in_process_update(t, z)
        tasks = self.tasks(t, z)
        out = self._run_tasks(tasks)
        redo = [k for k, o in enumerate(out) if isinstance(o, BrokenExecutor)]
        if redo:  # the executor died: replace it (or run in-process) and retry once
            logger.warning("the executor broke (%s); %s and retrying the update once",
                           out[redo[0]], "replacing it" if self._factory else
                           "running in-process")
            # (not the property's setter: the factory stays, the payloads are still valid)
            self._executor = self._factory() if self._factory else InProcessExecutor()
            for k, o in zip(redo, self._run_tasks([tasks[k] for k in redo])):
                out[k] = o
        plans, recs, mults = [], [], []
        for i, o in enumerate(out):
            if isinstance(o, tuple):
                plans.append(o[0])
                recs.append(o[1])
                mults.append(o[2])
                continue
            mults.append(None)
            # the task raised or was late: the previous plan's remainder (eq. (7))
            late = isinstance(o, FuturesTimeout)
            msg = ("no result before the update's deadline" if late
                   else f"the agent's update raised {type(o).__name__}: {o}")
            plans.append(self._plans[i])
            recs.append(AgentUpdate(cost=math.nan, iterations=-1, solve_wall_s=0.0,
                                    solve_cpu_s=0.0, status=-1, success=False, fallback=True,
                                    fallback_reason="time budget" if late else "exception",
                                    message=msg, error=None if late else msg))
        return plans, recs, mults

    def _in_process_update(self, t, z):
        """The default executor's update: all agents as one group
        (:func:`~ntgpy.distributed.update.agents_step`, the arithmetic of
        :func:`~ntgpy.distributed.agent_step` agent by agent, which is a group of one; the
        same results, the work around the solves done once for all agents)."""
        c = self.coupled
        offs = c.state_offsets
        starts = {}  # the plans by t_start (one group unless an agent kept an older plan)
        for i, p in enumerate(self._plans):
            starts.setdefault(p.t_start, []).append(i)
        prevs = {t0: TrajectoryStack.of({i: self._plans[i] for i in idx})
                 for t0, idx in starts.items()}
        # steps 1(b)-(c): every agent's assumed trajectory (eq. (4)), one stack
        Z = np.empty((self.nstates, self.tau.size))
        Zd = np.empty_like(Z)
        rows = {i: slice(offs[i], offs[i + 1]) for i in range(c.n_agents)}
        for t0, prev in prevs.items():
            idx = row_index(rows, starts[t0])
            Z[idx], Zd[idx] = assumed_stack(prev.x, prev.xdot, prev.rows, t0, prev.tau,
                                            self._group_responses, t)
        assumed = TrajectoryStack(t, self.tau, Z, Zd, rows)
        out = {}
        fit = self._input_fit  # the segment's spline of these plans' inputs, in agent order
        fit = (fit[1] if fit is not None and fit[0] is self._plans and len(starts) == 1
               and isinstance(fit[1], BSpline) else None)
        for t0, idx in starts.items():
            members = [StepMember(c.agents[i].key, c.agents[i], i, c.neighbours(i),
                                  z[offs[i]:offs[i + 1]].copy(), self._mult[i]) for i in idx]
            out.update(zip(idx, agents_step(members, t, prevs[t0], assumed, self.options,
                                            input_fit=fit)))
        plans, recs, mults = [], [], []
        for i in range(c.n_agents):
            o = out[i]
            if isinstance(o, Exception):  # the previous plan's remainder (eq. (7))
                msg = f"the agent's update raised {type(o).__name__}: {o}"
                plans.append(self._plans[i])
                recs.append(AgentUpdate.no_solve("exception", msg, msg))
                mults.append(None)
                continue
            X, Xd, U, coefs, rec, mult = o
            plans.append(SampledTrajectory.split(t, self.tau, X, Xd, U, [slice(None)],
                                                 [slice(None)], [coefs])[0])
            recs.append(rec)
            mults.append(mult)
        return plans, recs, mults

    def _run_tasks(self, tasks):
        """Each task's ``(plan, record)``, or the exception it raised (a ``TimeoutError``
        when it missed the update's deadline, a ``BrokenExecutor`` when the executor died)."""
        timeout = self._timeout(len(tasks))
        try:
            futs = [self.executor.submit(agent_step, task) for task in tasks]
        except (BrokenExecutor, RuntimeError) as exc:  # a dead or shut-down executor
            return [BrokenExecutor(str(exc))] * len(tasks)
        wait(futs, timeout=timeout)
        out = []
        for f in futs:
            if not f.done():
                f.cancel()  # a late result is discarded
                out.append(FuturesTimeout())
                continue
            try:
                out.append(f.result())
            except Exception as exc:  # noqa: BLE001 - recorded per agent
                out.append(exc)
        return out


def _block_gain(coupled):
    """diag(K_1, ..., K_N) as a sparse matrix: u = -K z for all agents in one product."""
    return scipy.sparse.block_diag([a.terminal.K for a in coupled.agents], format="csr")


def _spline_from_result(res, t0):
    return SplineTrajectory(res.problem.system, res.problem.basis, res.coefs, t_start=t0)
