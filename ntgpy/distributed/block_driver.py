"""The controller's side of a block engine (:class:`BlockDriver`): one update's requests,
replies and fallbacks (:mod:`ntgpy.distributed.engine` has the blocks and the engines).

Per update the driver computes the assumed trajectories (eq. (4)) that cross between blocks,
sends each block its request, takes each reply as it arrives (its plans unstacked, its rows of
the control segment fitted, or copied when the block fitted them itself, while the other
blocks still run), and turns a failed or late block into per-agent fallbacks, rebuilding a
lost one from its copy of the plans.
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import TimeoutError as FuturesTimeout

import numpy as np
from scipy.interpolate import BSpline

from ..trajectory import CubicSplineFit, SampledTrajectory
from .engine import BlockEngine, BlockReply, BlockRequest, BlockSpec, contiguous_blocks
from .exchange import LinearResponse, assumed_trajectory, input_spline
from .update import AgentUpdate, DistributedOptions, error_location

__all__ = ["BlockDriver"]

logger = logging.getLogger("ntgpy.distributed")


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
        offs = coupled.state_offsets  # (a property that visits every agent: once)
        #: each block's states in z (its agents are contiguous: one slice)
        self._zslice = [slice(offs[idx[0]], offs[idx[-1] + 1]) for idx in self.blocks]
        #: eq. (4)'s linear response of each agent another block reads (made once)
        self._responses = {j: LinearResponse(coupled.agents[j].terminal.A_d)
                           for j in set().union(*map(set, self.boundary))}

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
        self.round += 1
        self.segment_spline = None
        A = {j: assumed_trajectory(plans[j], r, t) for j, r in self._responses.items()}
        reqs = [BlockRequest(round=self.round, commit=self.adopted[b], t=t,
                             z=np.array(z[self._zslice[b]], dtype=float),
                             boundary={j: A[j] for j in self.boundary[b]})
                for b in range(len(self.blocks))]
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
                        if rep.input_coefs is None:
                            input_spline(tg, rep.U, fit, coef[:, u0:u1])
                        else:  # fitted by the block (the same numbers)
                            coef[:, u0:u1] = rep.input_coefs()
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
