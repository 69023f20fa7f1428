"""Problem 1's per-update data for the agents of one type, computed for all of them at once
(Algorithm 1, step 2(c), before the solves; :func:`ntgpy.distributed.update.agents_step`).

For each agent i of a group stepped together, each update needs its parameters ẑ_{−i}, ẑ_i
(eq. (3)) at the collocation timepts, at each transcription block's times and at the exchange
grid; the right-hand sides of (9)–(10) from its feasible pair; and the NLP's bound vectors with
x(t_k) = z_i(t_k), (9) and (10) written in. Done agent by agent, these small array operations
and their checks (with the warm start) cost ~100–140 µs CPU per agent and update at N = 300,
about half an RTI step's back end. :func:`prepare_group` does them for all agents of one type
(one Problem 1, one parameter count) at once, on stacked arrays:

* the parameters are row gathers from the stacked assumed trajectories
  (:class:`~ntgpy.distributed.batch.StackParams` of one
  :class:`~ntgpy.distributed.batch.ParamsGroup`): the same numbers as agent by agent;
* ‖z‖²_P of (9)–(10) is one ``einsum`` over the agents with the same sum order per agent
  (``tests/distributed/test_step_prep.py`` checks the equality, tolerance 0; not so for a
  single time column, where numpy sums in another order: the terminal norms of
  ``update._checks`` stay per agent);
* the bound vectors are one copy of the construction's bounds per agent with the three
  constraints' rows written in: the numbers :meth:`OptimalControlProblem.constraint_bounds`
  writes. An agent whose state or bounds it would reject (a non-finite x(t_k), a NaN or −∞
  upper bound) or whose parameters :meth:`OptimalControlProblem.params_at` would reject (not
  finite, wrong row count) gets ``None`` there: its solve goes the general way, which raises
  that error inside the solve's ``try`` (the agent falls back, as before).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .batch import ParamsGroup, StackParams, rows_of
from .problem import CONSISTENCY, DEVIATION

__all__ = ["PreparedSolve", "prepare_group", "bound_rows", "pnorm2"]


def pnorm2(P, Z) -> np.ndarray:
    """‖z‖²_P of every column of ``Z`` ``(n, T)``, or of every agent's ``(k, n, T)``."""
    if Z.ndim == 3:
        return np.einsum("kin,ij,kjn->kn", Z, P, Z)
    return np.einsum("in,ij,jn->n", Z, P, Z)


def bound_rows(prob):
    """Problem 1's construction bounds ``(cl, cu)`` and, of the constraints whose bounds each
    update sets (x(t_k) = z_i(t_k), (9), (10)), ``(rows, functions, timepts)``."""
    cons = [prob.constraint(name) for name in ("x0", DEVIATION, CONSISTENCY)]
    return (*prob.constraint_bounds(), tuple((c.rows, c.nfun, c.npoints) for c in cons))


class PreparedSolve(NamedTuple):
    """One agent's Problem 1 data at t_k: its parameters, (9)–(10)'s upper bounds, its own
    assumed state at the timepts, and, when the checks passed, the NLP's block parameters and
    bound vectors (else None: the general path, which raises its error). (A named tuple: one
    per agent and update.)"""

    params: StackParams
    ub9: np.ndarray
    ub10: np.ndarray
    own: np.ndarray
    block_params: tuple | None
    cl: np.ndarray | None
    cu: np.ndarray | None


def prepare_group(items, prob, rows, fstack, assumed, P, a, b) -> list:
    """:class:`PreparedSolve` of each item ``(member, z_now)`` (one agent type: Problem 1
    ``prob``, its :func:`bound_rows` ``rows``, terminal weight ``P``), its feasible pair's
    states in ``fstack`` and the assumed trajectories in ``assumed``, (9)–(10) with ``a``,
    ``b``."""
    n = P.shape[0]
    tp = prob.timepts
    npar = prob.system.nparams
    K = len(items)
    idx, ends = rows_of(assumed.rows, [(*mb.neighbours, mb.index) for mb, _ in items])
    fit = bool((np.diff(ends) == npar).all())
    if fit:
        group = ParamsGroup(assumed, idx, K)
        params = group.members
        Zh = group.values(tp)[:, -n:]                      # (k, n, T)
    else:  # some agent's parameter count is wrong: each alone (params_at raises for it)
        params = [StackParams(assumed, idx[ends[k]:ends[k + 1]]) for k in range(K)]
        Zh = np.stack([p(tp)[-n:] for p in params])
    fidx, fends = rows_of(fstack.rows, [(mb.index,) for mb, _ in items])
    if (np.diff(fends) == n).all():  # the feasible pairs' states, one row gather
        Zb = fstack.values(tp)[fidx].reshape(K, n, tp.size)
    else:  # (some state count not the type's: each as it is)
        Zb = np.stack([fstack.values(tp)[fstack.rows[mb.index]] for mb, _ in items])
    ub9 = pnorm2(P, Zb) + a
    ub10 = pnorm2(P, Zb - Zh) + b
    Znow = np.stack([z for _, z in items]) if K else np.zeros((0, n))
    cl0, cu0, ((r0, n0, t0), (r9, n9, t9), (r10, n10, t10)) = rows
    ok = np.zeros(K, dtype=bool)
    if (t0 == 1 and Znow.shape[1:] == (n0,) and n9 == n10 == 1 and ub9.shape[1:] == (t9,)
            and ub10.shape[1:] == (t10,)):
        # what constraint_bounds accepts here: x(t_k) finite (lb = ub), upper bounds not NaN
        # or -inf (lb = -inf)
        ok = (np.isfinite(Znow).all(axis=1) & ~np.isnan(ub9).any(axis=1)
              & ~np.isnan(ub10).any(axis=1) & (ub9 > -np.inf).all(axis=1)
              & (ub10 > -np.inf).all(axis=1))
    CL = CU = np.zeros((K, 0))
    if ok.any():
        CL, CU = np.tile(cl0, (K, 1)), np.tile(cu0, (K, 1))
        CL[:, r0] = CU[:, r0] = Znow
        CL[:, r9], CU[:, r9], CL[:, r10], CU[:, r10] = -np.inf, ub9, -np.inf, ub10
    blocks: list = [None] * K
    if fit:  # every block's parameters gathered for the group; finite ones used as they are
        per_block = [group.values(blk.times) for blk in prob.transcription.blocks]
        finite = np.ones(K, dtype=bool)
        for V in per_block:
            finite &= np.isfinite(V).all(axis=(1, 2))
        blocks = [tuple(V[k] for V in per_block) if finite[k] else None for k in range(K)]
    return [PreparedSolve(params[k], ub9[k], ub10[k], Zh[k], blocks[k],
                          CL[k] if ok[k] else None, CU[k] if ok[k] else None)
            for k in range(K)]
