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
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..trajectory import SampledTrajectory
from .batch import TrajectoryStack, assumed_stack, row_index
from .exchange import LinearResponse
from .executors import LocalProblemCache
from .update import (AgentUpdate, DistributedOptions, StepMember, agents_step, built_problem,
                     error_location)

__all__ = ["contiguous_blocks", "BlockSpec", "BlockRequest", "BlockReply", "AgentBlock",
           "BlockEngine", "LocalBlocks"]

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
    worker's other threads). ``input_coefs``: when the engine has them, a function returning
    ``U``'s :func:`~ntgpy.distributed.exchange.input_spline` coefficients ``(len(time), rows)``
    (the block fitted them after replying), else None.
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
    input_coefs: Callable | None = None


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
        #: ``(U, spline)``: a reply's inputs ``U`` and their spline on its grid, when the block
        #: fitted it (:class:`~ntgpy.distributed.shared_reply.SharedReplyBlock`); passed to
        #: the next step while ``U`` is the block's (the same numbers, not fitted again)
        self.input_fit: tuple | None = None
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
                fit = self.input_fit
                res = agents_step(members, t, prev, assumed, self.options, self.cache,
                                  fit[1] if fit is not None and fit[0] is prev.u else None)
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
