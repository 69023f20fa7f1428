"""Captured NLP instances of the paper's problems (Figs. 2 and 3), for SQP tests and benchmarks.

The only module of the SQP benchmark and tests that touches the walking-robot model (the
models layer is being rewritten: its call sites live here alone). A recording solver wraps
:func:`ntgpy.solve` in a Fig. 2 run (centralized RHC) and a Fig. 3 run (Algorithm 1) and keeps,
per update, the problem, the parameters, the bounds, the initial guess and the previous
multipliers (of the same agent; not time-shifted) with IPOPT's result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import ntgpy
from ntgpy.closed_loop import closed_loop_cost
from ntgpy.distributed import DistributedOptions
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc
from ntgpy.models import chain_linear as cl
from ntgpy.rhc import RHCOptions


_WARM = dict(ntgpy.rhc.WARM_START_IPOPT_OPTIONS)


@dataclass(frozen=True)
class Instance:
    """One captured update: ``solve(problem, guess, params=params, bounds=bounds)``."""

    kind: str               # "centralized" or "agent"
    update: int
    agent: int | None
    problem: ntgpy.OptimalControlProblem
    params: object
    bounds: dict
    guess: np.ndarray
    multipliers: np.ndarray | None  # the previous solve's (same problem), or None
    ipopt: ntgpy.SolveResult       # the run's own solve


class _Recorder:
    def __init__(self, kind):
        self.kind = kind
        self.instances = []
        self.last_mult = {}

    def __call__(self, problem, guess, **kw):
        # as a callable solver this sees exactly what the built-in "ipopt" would: add the
        # controllers' warm-start IPOPT options the same way
        if guess is not None:
            kw["options"] = {**_WARM, **(kw.get("options") or {})}
        agent = None if self.kind == "centralized" else problem.system.name
        res = ntgpy.solve(problem, guess, **kw)
        if guess is not None:
            self.instances.append(Instance(
                self.kind, len(self.instances), agent, problem, kw.get("params"),
                dict(kw.get("bounds") or {}), np.array(guess, dtype=float),
                self.last_mult.get(agent), res))
        if res.success:
            self.last_mult[agent] = res.multipliers
        return res


def capture(n_centralized=67, n_distributed=67):
    """Instances of the first updates of a Fig. 2 and a Fig. 3 run: (centralized, agent)."""
    rc = _Recorder("centralized")
    if n_centralized:
        cr.run_centralized(n_updates=n_centralized, options=RHCOptions(solver=rc))
    ra = _Recorder("agent")
    if n_distributed:
        cr.run_distributed(n_updates=n_distributed, initial=cr.initial_solve(),
                           options=DistributedOptions(solver=ra))
    return rc.instances, ra.instances


class SQPSolver:
    """A solver callable for the RHC loops: SQP warm-started from the previous solve's
    multipliers (per agent); ``options=SQPOptions(fixed_iterations=1)`` is RTI once a
    previous solve exists (the first update of a loop converges)."""

    def __init__(self, options=None, feasibility_tol=1e-6):
        self.options = options
        self.feasibility_tol = feasibility_tol
        self.last_mult = {}
        self.results = []

    def __call__(self, problem, guess, *, options=None, multipliers=None, **kw):
        agent = problem.system.name  # one problem per agent (type): its multipliers
        mult = self.last_mult.get(agent)
        opts = self.options if (guess is not None and mult is not None) else None
        res = ntgpy.solve(problem, guess, solver="sqp", options=opts, multipliers=mult,
                          feasibility_tol=self.feasibility_tol, **kw)
        if res.success:
            self.last_mult[agent] = res.multipliers
        self.results.append(res)
        return res


def closed_loop(kind, solver=None, initial=None):
    """A Fig. 2 (``kind="centralized"``) or Fig. 3 (``"distributed"``) closed loop with the
    default IPOPT (``solver=None``) or a solver callable: ``(time, theta - theta_e, closed-loop
    cost, fallbacks, wall s)``."""
    if kind == "centralized":
        opts = RHCOptions() if solver is None else RHCOptions(solver=solver)
        res = cr.run_centralized(n_updates=67, options=opts)
    else:
        opts = DistributedOptions() if solver is None else DistributedOptions(solver=solver)
        res = cr.run_distributed(n_updates=67, initial=initial, options=opts)
    z, u = np.asarray(res.states), np.asarray(res.inputs)
    data = cl.chain_data(oc.PAPER_CHAIN)
    cost = float(np.sum(closed_loop_cost(res.time, cr.stage_costs(z, u, data))))
    return np.asarray(res.time), z[0::2], cost, int(res.n_fallbacks), float(res.wall_s)


def initial_plan():
    """The t_0 centralized solve of Algorithm 1 (IPOPT), shared by the Fig. 3 loops."""
    return cr.initial_solve()
