"""Agents batched on long-lived workers: one call per worker per update (Algorithm 1, step 2).

With the SQP back end an agent's update takes ~0.5–5 ms, while a task on a distributed
scheduler costs 1–3 ms (Dask: ~1.4 ms per actor call, more per plain task), so one task per
agent and update cannot scale. Here the agents are partitioned into *blocks*
(:func:`contiguous_blocks`); each block is an :class:`AgentBlock`, a long-lived object on one
worker holding its agents' built Problems 1 (the process's cache), their current plans and
their solvers' multipliers (the warm start). Per update the driver sends each block ONE
request (:class:`BlockRequest`): the block's measured states, the assumed trajectories (eq. (4))
of the agents *outside* the block that its agents read (the only exchanged data that changed
and that the block cannot compute itself), and whether the driver adopted the block's last
reply. The block computes its own agents' assumed trajectories, runs
:func:`~ntgpy.distributed.agent_step` for each agent (the same function, hence the same
arithmetic, as the per-agent executors), and returns the new plans in one
:class:`BlockReply`: a few contiguous arrays rather than N small objects (measured with Dask:
1000 plans as separate arrays ≈ 0.3 s per update, stacked ≈ 0.04 s).

Engines: :class:`LocalBlocks` (in the calling process, deterministic) and
:class:`~ntgpy.distributed.dask_engine.DaskBlocks` (one Dask actor per block, each pinned to a
worker). Failures never end a run: an agent whose
step raises keeps its previous plan (eq. (7)'s first part, as with the executors); a block
that raises, dies with its worker or misses the deadline gives every agent of the block the
same fallback, recorded with the reason; a lost block is rebuilt on a live worker from the
driver's copy of the plans (its multipliers are lost: its next SQP solves start cold).
"""

from __future__ import annotations

import abc
import logging
import math
import time
from concurrent.futures import TimeoutError as FuturesTimeout
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

from ..trajectory import CubicSplineFit, SampledTrajectory
from .batch import TrajectoryStack, assumed_stack, row_index
from .exchange import LinearResponse, assumed_trajectory, input_spline
from .executors import LocalProblemCache
from .update import (AgentUpdate, DistributedOptions, StepMember, agents_step, built_problem,
                     error_location)

__all__ = ["contiguous_blocks", "BlockSpec", "BlockRequest", "BlockReply", "AgentBlock",
           "BlockEngine", "LocalBlocks", "BlockDriver"]

logger = logging.getLogger("ntgpy.distributed")


def contiguous_blocks(n_agents: int, n_blocks: int) -> tuple:
    """Agents ``0..n_agents−1`` in ``n_blocks`` contiguous, near-equal blocks.

    Contiguous because the chain's agents read only their neighbours (N_i^u ⊂ {i−1, i, i+1}):
    a block of consecutive agents reads at most two agents of other blocks, so the data
    exchanged per update is O(blocks), not O(N); equal sizes because the agents' solves cost
    about the same. Empty blocks are dropped (``n_blocks > n_agents``).

    Examples
    --------
    >>> contiguous_blocks(5, 2)
    ((0, 1, 2), (3, 4))
    """
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)) or n_agents < 1:
        raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
    if isinstance(n_blocks, bool) or not isinstance(n_blocks, (int, np.integer)) or n_blocks < 1:
        raise ValueError(f"n_blocks must be a positive integer, got {n_blocks!r}")
    return tuple(tuple(int(i) for i in b) for b in np.array_split(np.arange(n_agents), n_blocks)
                 if b.size)


@dataclass(frozen=True, eq=False)
class BlockSpec:
    """What a block is built from (sent once, and again when a lost block is rebuilt).

    ``agents[k]``, ``neighbours[k]`` and ``upstream[k]`` belong to agent ``indices[k]``;
    ``plans`` and ``multipliers`` map agent index → its current plan / multipliers (or None).
    """

    indices: tuple
    agents: tuple
    neighbours: tuple
    upstream: tuple
    options: DistributedOptions
    plans: dict
    multipliers: dict


@dataclass(frozen=True, eq=False)
class BlockRequest:
    """One block's part of one update.

    ``commit`` is the round of the block's last reply if the driver adopted it (the block
    makes those plans current), else None (the block keeps its previous plans: its reply was
    late, or the update was rejected). ``z`` holds the block's agents' measured states,
    agent-major; ``boundary`` maps each agent outside the block that an agent of the block reads
    to its assumed trajectory ẑ_j(·; t) (eq. (4)).
    """

    round: int
    commit: int | None
    t: float
    z: np.ndarray
    boundary: dict


@dataclass(frozen=True, eq=False)
class BlockReply:
    """One block's results for one update, stacked.

    For the agents with a new plan (``new``; agent-major rows): states ``X``, derivatives
    ``Xdot`` and inputs ``U`` on the exchange grid from ``t``, and ``coefs`` (None for a
    feasible pair); for every agent its :class:`AgentUpdate` in ``records``. An agent without a
    new plan keeps its previous one (its step raised). ``busy_s`` and ``cpu_s``: the wall and
    CPU seconds of the block's step on its worker (the CPU of the thread that ran it, not the
    worker's other threads).
    """

    round: int
    t: float
    new: tuple
    X: np.ndarray
    Xdot: np.ndarray
    U: np.ndarray
    coefs: tuple
    records: tuple
    busy_s: float = math.nan
    cpu_s: float = math.nan


class AgentBlock:
    """The long-lived state of a block of agents on one worker, and its update.

    Holds the agents, their current plans (stacked: states, derivatives and inputs as a few
    arrays, agent-major rows) and multipliers, and their built Problems 1 (built here, once,
    in the block's own cache: one entry per distinct agent, however many). :meth:`step` is
    Algorithm 1, steps 1(b) and 2, for all its agents at once
    (:func:`~ntgpy.distributed.update.agents_step`).
    """

    def __init__(self, spec: BlockSpec):
        self.indices = tuple(spec.indices)
        self.agents = dict(zip(self.indices, spec.agents))
        # one linear response per distinct A_di (eq. (4)), shared by the agents of a type
        by_key: dict = {}
        self.responses = {i: by_key.setdefault(a.key, LinearResponse(a.terminal.A_d))
                          for i, a in self.agents.items()}
        self.neighbours = dict(zip(self.indices, spec.neighbours))
        self.upstream = dict(zip(self.indices, spec.upstream))
        self.options = spec.options
        self.multipliers = dict(spec.multipliers)
        plans = [spec.plans[i] for i in self.indices]
        self.tau = plans[0].tau
        self.rows, self.urows, r, q = {}, {}, 0, 0
        for i, p in zip(self.indices, plans):
            self.rows[i] = slice(r, r + p.x.shape[0])
            self.urows[i] = slice(q, q + p.u.shape[0])
            r, q = r + p.x.shape[0], q + p.u.shape[0]
        self.X = np.vstack([p.x for p in plans])
        self.Xd = np.vstack([p.xdot for p in plans])
        self.U = np.vstack([p.u for p in plans])
        self.t0 = {i: p.t_start for i, p in zip(self.indices, plans)}
        self.coefs = {i: p.coefs for i, p in zip(self.indices, plans)}
        # (round, new plans (X, Xd, U, t, coefs, which agents), multipliers) of the last reply
        self.tentative: tuple | None = None
        keys = {a.key: a for a in spec.agents}
        # per agent key: problem, warm-start fit, NLPs; and the shared spline fits
        self.cache = LocalProblemCache(maxsize=3 * len(keys) + 1)
        for key, a in keys.items():
            built_problem(key, a, self.cache)

    def _commit(self, tent):
        _, (X, Xd, U, t, coefs, new), mults = tent
        self.multipliers.update(mults)
        if all(new):
            self.X, self.Xd, self.U = X, Xd, U
            for i in self.indices:
                self.t0[i] = t
            self.coefs.update(coefs)
            return
        # new arrays: the current ones may be shared with the driver's plans (LocalBlocks)
        self.X, self.Xd, self.U = self.X.copy(), self.Xd.copy(), self.U.copy()
        for i, is_new in zip(self.indices, new):
            if is_new:
                r, q = self.rows[i], self.urows[i]
                self.X[r], self.Xd[r], self.U[q] = X[r], Xd[r], U[q]
                self.t0[i], self.coefs[i] = t, coefs[i]

    def _assumed(self, t, boundary):
        """Step 1(b): the block's own assumed trajectories (eq. (4), stacked, per group of
        plans from one t_start) and the boundary's (from the request) in one stack."""
        own = self.X.shape[0]
        extra = [(j, boundary[j]) for j in boundary]
        R = own + sum(a.x.shape[0] for _, a in extra)
        Z = np.empty((R, self.tau.size))
        Zd = np.empty_like(Z)
        rows = dict(self.rows)
        for t0, idx in self._by_start().items():
            if len(idx) == len(self.indices):
                Z[:own], Zd[:own] = assumed_stack(self.X, self.Xd, self.rows, t0, self.tau,
                                                  self.responses, t)
                continue
            ri = row_index(self.rows, idx)
            sub = {}
            r = 0
            for i in idx:
                n = self.rows[i].stop - self.rows[i].start
                sub[i] = slice(r, r + n)
                r += n
            Z[ri], Zd[ri] = assumed_stack(self.X[ri], self.Xd[ri], sub, t0, self.tau,
                                          self.responses, t)
        r = own
        for j, a in extra:
            n = a.x.shape[0]
            Z[r:r + n], Zd[r:r + n] = a.x, a.xdot
            rows[j] = slice(r, r + n)
            r += n
        return TrajectoryStack(t, self.tau, Z, Zd, rows)

    def _by_start(self):
        groups = {}
        for i in self.indices:
            groups.setdefault(self.t0[i], []).append(i)
        return groups

    def step(self, request: BlockRequest) -> BlockReply:
        """Commit or drop the last reply's plans, then update every agent of the block."""
        w0, c0 = time.perf_counter(), time.thread_time()  # this thread: the block's own CPU
        tent, self.tentative = self.tentative, None
        if tent is not None and request.commit == tent[0]:
            self._commit(tent)
        t = float(request.t)
        assumed = self._assumed(t, request.boundary)
        out: dict = {}
        for t0, idx in self._by_start().items():
            members = []
            off = 0
            for i in self.indices:
                a = self.agents[i]
                if i in idx:
                    members.append(StepMember(a.key, a, i, self.neighbours[i],
                                              np.array(request.z[off:off + a.n], dtype=float),
                                              self.multipliers[i]))
                off += a.n
            if len(idx) == len(self.indices):
                prev = TrajectoryStack(t0, self.tau, self.X, self.Xd, self.rows, self.U,
                                       self.urows, self.coefs)
            else:
                prev = TrajectoryStack.of({i: self._plan(i) for i in idx})
            try:
                res = agents_step(members, t, prev, assumed, self.options, self.cache)
            except Exception as exc:  # noqa: BLE001 - each agent keeps its previous plan
                res = [exc] * len(members)
            out.update(zip(idx, res))
        X, Xd, U = np.empty_like(self.X), np.empty_like(self.Xd), np.empty_like(self.U)
        records, new, coefs, mults = [], [], {}, {}
        for i in self.indices:
            o = out[i]
            if isinstance(o, Exception):  # this agent keeps its previous plan
                msg = f"the agent's update raised {error_location(o)}"
                records.append(AgentUpdate.no_solve("exception", msg, msg))
                new.append(False)
                continue
            r, q = self.rows[i], self.urows[i]
            X[r], Xd[r], U[q], coefs[i], rec, mult = o
            if mult is not None:
                mults[i] = mult
            records.append(rec)
            new.append(True)
        self.tentative = (request.round, (X, Xd, U, t, coefs, new), mults)
        if all(new):
            Xr, Xdr, Ur = X, Xd, U
        else:
            keep = [i for i, n in zip(self.indices, new) if n]
            Xr, Xdr = (A[row_index(self.rows, keep)] for A in (X, Xd))
            Ur = U[row_index(self.urows, keep)]
        return BlockReply(round=request.round, t=t, new=tuple(new), X=Xr, Xdot=Xdr, U=Ur,
                          coefs=tuple(coefs[i] for i, n in zip(self.indices, new) if n),
                          records=tuple(records), busy_s=time.perf_counter() - w0,
                          cpu_s=time.thread_time() - c0)

    def _plan(self, i):
        r, q = self.rows[i], self.urows[i]
        return SampledTrajectory(self.t0[i], self.tau, self.X[r], self.Xd[r], self.U[q],
                                 coefs=self.coefs[i])


class BlockEngine(abc.ABC):
    """Where the blocks live (an abstract base: :class:`LocalBlocks`,
    :class:`~ntgpy.distributed.dask_engine.DaskBlocks`).

    :meth:`open` builds them, :meth:`step` runs one update on all of them (one call per
    block), :meth:`reopen` rebuilds a failed one. Subclasses set :attr:`n_blocks` (the blocks
    the agents are partitioned into).
    """

    n_blocks: int = 1

    @abc.abstractmethod
    def open(self, specs: list) -> None:
        """Build one block per :class:`BlockSpec`."""

    @abc.abstractmethod
    def step(self, requests: list, timeout: float | None) -> list:
        """Each block's :class:`BlockReply`, or the exception its call raised (a
        ``TimeoutError`` for a block that missed ``timeout`` wall seconds)."""

    def arrivals(self, requests: list, timeout: float | None):
        """``(block, reply)`` pairs, each as soon as that block's reply is in (so the driver
        can work on it while the others still run), every block once: :meth:`step`'s
        replies, in block order here; an engine whose blocks run in parallel yields them
        in arrival order."""
        yield from enumerate(self.step(requests, timeout))

    @abc.abstractmethod
    def reopen(self, b: int, spec: BlockSpec) -> None:
        """Rebuild block ``b`` from ``spec`` (after its call failed)."""

    def close(self) -> None:
        """Release the blocks (the engine can be opened again)."""


class LocalBlocks(BlockEngine):
    """Blocks in the calling process, updated one after another (deterministic; no timeout).

    Parameters
    ----------
    n_blocks : int
        Number of blocks (1: all agents in one).
    """

    def __init__(self, n_blocks: int = 1):
        if isinstance(n_blocks, bool) or not isinstance(n_blocks, int) or n_blocks < 1:
            raise ValueError(f"n_blocks must be a positive integer, got {n_blocks!r}")
        self.n_blocks = n_blocks
        self.blocks: list[AgentBlock] = []

    def open(self, specs):
        self.blocks = [AgentBlock(s) for s in specs]

    def step(self, requests, timeout=None):
        out = []
        for blk, req in zip(self.blocks, requests):
            try:
                out.append(blk.step(req))
            except Exception as exc:  # noqa: BLE001 - recorded per agent by the driver
                out.append(exc)
        return out

    def reopen(self, b, spec):
        self.blocks[b] = AgentBlock(spec)

    def close(self):
        self.blocks = []

    def __getstate__(self):
        return {"n_blocks": self.n_blocks, "blocks": []}


class BlockDriver:
    """The controller's side of a :class:`BlockEngine` (used by
    :class:`~ntgpy.distributed.DistributedRHC` when given an engine).

    Keeps every agent's current plan (the blocks return them stacked), computes the assumed
    trajectories that cross between blocks, and turns a failed block into per-agent fallbacks.
    """

    def __init__(self, engine: BlockEngine, coupled, options: DistributedOptions):
        self.engine = engine
        self.coupled = coupled
        self.options = options
        self.blocks = contiguous_blocks(coupled.n_agents, engine.n_blocks)
        self.owner = np.empty(coupled.n_agents, dtype=int)
        for b, idx in enumerate(self.blocks):
            self.owner[list(idx)] = b
        # agents of other blocks each block reads (the chain: at most two per block)
        self.boundary = tuple(tuple(sorted({j for i in idx for j in coupled.upstream[i]
                                            if self.owner[j] != b}))
                              for b, idx in enumerate(self.blocks))
        self.sizes = [(a.n, a.m) for a in coupled.agents]
        self.round = 0
        self.adopted = [None] * len(self.blocks)
        self.pending = None
        #: (wall, CPU) seconds of each block's step at the last update, as its worker measured
        self.last_busy = ()
        #: ``(time, spline)``: the last update's plans' inputs on the grid ``time`` as one
        #: interpolant when every agent has a new plan from ``t``
        #: (:func:`~ntgpy.distributed.exchange.input_spline`, each block's rows fitted as its
        #: reply arrived), else None
        self.segment_spline = None
        self._uoffs = np.concatenate([[0], np.cumsum([a.m for a in coupled.agents])])

    def spec(self, b, plans, multipliers):
        c = self.coupled
        idx = self.blocks[b]
        return BlockSpec(indices=idx, agents=tuple(c.agents[i] for i in idx),
                         neighbours=tuple(c.neighbours(i) for i in idx),
                         upstream=tuple(c.upstream[i] for i in idx), options=self.options,
                         plans={i: plans[i] for i in idx},
                         multipliers={i: multipliers[i] for i in idx})

    def open(self, plans, multipliers):
        self.engine.open([self.spec(b, plans, multipliers) for b in range(len(self.blocks))])
        self.adopted = [None] * len(self.blocks)

    def update(self, t, z, plans, timeout):
        """Every agent's ``(plan, AgentUpdate)`` for the update at ``t`` (lists by agent)."""
        c = self.coupled
        offs = c.state_offsets
        self.round += 1
        self.segment_spline = None
        A = {j: assumed_trajectory(plans[j], c.agents[j].terminal.A_d, t)
             for j in set().union(*map(set, self.boundary))}
        reqs = [BlockRequest(round=self.round, commit=self.adopted[b], t=t,
                             z=np.concatenate([z[offs[i]:offs[i + 1]] for i in idx]),
                             boundary={j: A[j] for j in self.boundary[b]})
                for b, idx in enumerate(self.blocks)]
        replies: list = [None] * len(self.blocks)
        new_plans, recs = list(plans), [None] * c.n_agents
        ok = [False] * len(self.blocks)
        lost = []
        fit, coef, fitted = None, None, 0  # fitted: -1 once a block's rows cannot be
        for b, rep in self.engine.arrivals(reqs, timeout):
            replies[b] = rep
            idx = self.blocks[b]
            if isinstance(rep, BlockReply) and rep.round == self.round:
                ok[b] = True
                self._unstack(rep, idx, new_plans, recs)
                if not all(rep.new):
                    fitted = -1
                elif fitted == 0:  # this block's rows of the control segment, fitted while
                    try:  # the other blocks still run (same numbers as one fit of all rows)
                        if fit is None:
                            tg = new_plans[idx[0]].time
                            fit = CubicSplineFit(tg)
                            coef = np.empty((tg.size, self._uoffs[-1]))
                        u0, u1 = self._uoffs[idx[0]], self._uoffs[idx[-1] + 1]
                        input_spline(tg, rep.U, fit, coef[:, u0:u1])
                    except Exception:  # noqa: BLE001 - the controller fits all rows again
                        fitted = -1
                continue
            fitted = -1
            self._failed(b, rep, recs, lost)
        for b in [b for b, r in enumerate(replies) if r is None]:  # never came: as late
            fitted, replies[b] = -1, FuturesTimeout()
            self._failed(b, replies[b], recs, lost)
        self.segment_spline = ((tg, BSpline.construct_fast(fit.knots, coef, 3, axis=1))
                               if fitted == 0 and fit is not None and all(ok) else None)
        self.pending = (self.round, ok)
        self.last_busy = tuple((r.busy_s, r.cpu_s) if isinstance(r, BlockReply)
                               else (math.nan, math.nan) for r in replies)
        for b in lost:  # rebuild from the driver's plans (the multipliers are lost)
            try:
                self.engine.reopen(b, self.spec(b, plans, {i: None for i in self.blocks[b]}))
            except Exception as exc:  # noqa: BLE001 - it fails again, and is retried, next time
                logger.warning("could not rebuild block %d (%s); retrying next update", b, exc)
        return new_plans, recs

    def _failed(self, b, rep, recs, lost):
        """Block ``b``'s call failed or was late (``rep``): every agent of it falls back."""
        late = isinstance(rep, FuturesTimeout)
        why = (error_location(rep) if isinstance(rep, BaseException)
               else f"a reply of another round ({type(rep).__name__})")
        msg = ("no reply from the agent's block before the update's deadline" if late else
               f"the agent's block (worker call) failed: {why}")
        for i in self.blocks[b]:
            recs[i] = AgentUpdate(cost=math.nan, iterations=-1, solve_wall_s=0.0,
                                  solve_cpu_s=0.0, status=-1, success=False, fallback=True,
                                  fallback_reason="time budget" if late else "exception",
                                  message=msg, error=None if late else msg)
        if not late:
            lost.append(b)

    def accept(self, adopted: bool):
        """The last update's plans were adopted (or not): tell each block at its next call."""
        if self.pending is None:
            return
        rnd, ok = self.pending
        self.pending = None
        self.adopted = [rnd if adopted and o is True else None for o in ok]

    def _unstack(self, rep, idx, new_plans, recs):
        tau = new_plans[idx[0]].tau  # every plan is on the exchange grid
        rows, urows, fresh = [], [], []
        xo = uo = 0
        for i, is_new, rec in zip(idx, rep.new, rep.records):
            recs[i] = rec
            if not is_new:
                continue
            n, m = self.sizes[i]
            rows.append(slice(xo, xo + n))
            urows.append(slice(uo, uo + m))
            fresh.append(i)
            xo, uo = xo + n, uo + m
        if fresh:
            plans = SampledTrajectory.split(rep.t, tau, rep.X, rep.Xdot, rep.U, rows, urows,
                                            rep.coefs)
            for i, p in zip(fresh, plans):
                new_plans[i] = p
