"""Problem 1's per-update data for a group of agents of one type (step_prep.prepare_group):
the numbers of the agent-by-agent path bit for bit (tolerance 0: gathers and copies of the same
floats, and ||z||_P^2 summed in the same order per agent), the general path's errors where its
checks fail; and solve(bound_nlp=...)."""

from dataclasses import dataclass

import numpy as np
import pytest

from ntgpy.distributed.batch import ParamsGroup, StackParams, TrajectoryStack, row_index
from ntgpy.distributed.problem import CONSISTENCY, DEVIATION, local_problem
from ntgpy.distributed.step_prep import bound_rows, pnorm2, prepare_group
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc
from ntgpy.solvers import solve

TAU = np.round(np.arange(601) * 0.01, 12)


@pytest.fixture(scope="module")
def prob():
    ctrl = cr.distributed_rhc(oc.PAPER_CHAIN)
    return local_problem(ctrl.coupled.agents[1])


@dataclass
class _Member:
    index: int
    neighbours: tuple


def _setup(prob, k=5, seed=0):
    """k agents of agent 1's type, each reading the one before and after it on a ring of 2k
    stacked states; random smooth-free data (any floats: only copies and sums are compared)."""
    rng = np.random.default_rng(seed)
    R = 2 * k
    rows = {j: slice(2 * j, 2 * j + 2) for j in range(R)}
    tau = np.union1d(TAU, prob.timepts - prob.timepts[0])
    assumed = TrajectoryStack(1.5, tau, *rng.normal(size=(2, 2 * R, tau.size)), rows)
    members = [_Member(j, ((j - 1) % R, (j + 1) % R)) for j in range(0, R, 2)]
    fstack = TrajectoryStack(1.5, tau, *rng.normal(size=(2, 2 * R, tau.size)), rows)
    items = [(mb, rng.normal(size=2)) for mb in members]
    return items, assumed, fstack


def _by_agent(prob, mb, z, assumed, fstack, a, b):
    """The agent-by-agent numbers (the path before the group's)."""
    P = _P(prob)
    params = StackParams(assumed, row_index(assumed.rows, (*mb.neighbours, mb.index)))
    Zb = fstack.values(prob.timepts)[fstack.rows[mb.index]]
    Zh = params(prob.timepts)[-2:]
    ub9 = pnorm2(P, Zb) + a
    ub10 = pnorm2(P, Zb - Zh) + b
    bounds = {"x0": (z, z), DEVIATION: (-np.inf, ub9), CONSISTENCY: (-np.inf, ub10)}
    return params, ub9, ub10, Zh, bounds


def _P(prob):
    ctrl = cr.distributed_rhc(oc.PAPER_CHAIN)
    return ctrl.coupled.agents[1].terminal.P


def test_group_equals_agent_by_agent(prob):
    items, assumed, fstack = _setup(prob)
    P = _P(prob)
    out = prepare_group(items, prob, bound_rows(prob), fstack, assumed, P, 0.1, 0.2)
    for (mb, z), prep in zip(items, out):
        params, ub9, ub10, Zh, bounds = _by_agent(prob, mb, z, assumed, fstack, 0.1, 0.2)
        np.testing.assert_array_equal(prep.ub9, ub9)
        np.testing.assert_array_equal(prep.ub10, ub10)
        np.testing.assert_array_equal(prep.own, Zh)
        for got, want in zip((prep.cl, prep.cu), prob.constraint_bounds(bounds)):
            np.testing.assert_array_equal(got, want)
        for got, blk in zip(prep.block_params, prob.transcription.blocks):
            np.testing.assert_array_equal(got, prob.params_at(params, blk.times))
        for s in (TAU, prob.timepts):
            np.testing.assert_array_equal(prep.params(s), params(s))
            assert not prep.params(s).flags.writeable
    # the cached construction bounds are not written into
    cl, cu, _ = bound_rows(prob)
    np.testing.assert_array_equal(cl, prob.constraint_bounds()[0])
    np.testing.assert_array_equal(cu, prob.constraint_bounds()[1])


def test_batched_pnorm2_sums_in_the_same_order():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 5):
        A = rng.normal(size=(n, n))
        P = A @ A.T
        for T in (2, 11, 121):
            Z = rng.normal(size=(40, n, T))
            np.testing.assert_array_equal(pnorm2(P, Z), np.stack([pnorm2(P, z) for z in Z]))


@pytest.mark.parametrize("bad", ["nan_state", "inf_state", "nan_ub", "nan_params"])
def test_failed_checks_leave_the_general_path_and_its_error(prob, bad):
    items, assumed, fstack = _setup(prob)
    P = _P(prob)
    mb, z = items[2]
    col = np.searchsorted(fstack.tau, prob.timepts[3])  # a timept of the grid
    if bad == "nan_state":
        z[0] = np.nan
    elif bad == "inf_state":
        z[1] = -np.inf
    elif bad == "nan_ub":
        fstack.x[fstack.rows[mb.index].start, col] = np.nan
    else:
        assumed.x[assumed.rows[mb.index].start, col] = np.nan
    out = prepare_group(items, prob, bound_rows(prob), fstack, assumed, P, 0.1, 0.1)
    for k, prep in enumerate(out):
        if k != 2:  # the others are untouched
            assert prep.cl is not None and prep.block_params is not None
    prep = out[2]
    params, ub9, ub10, Zh, bounds = _by_agent(prob, mb, z, assumed, fstack, 0.1, 0.1)
    with pytest.raises(ValueError):
        if bad == "nan_params":
            assert prep.block_params is None
            [prob.params_at(prep.params, b.times) for b in prob.transcription.blocks]
        else:
            assert prep.cl is None and prep.cu is None
            prob.constraint_bounds(bounds)


def test_params_group_checks_lengths():
    st = TrajectoryStack(0.0, TAU, np.zeros((4, TAU.size)), np.zeros((4, TAU.size)),
                         {0: slice(0, 2), 1: slice(2, 4)})
    with pytest.raises(ValueError, match="of one length"):
        ParamsGroup(st, np.arange(5), 2)


def test_solve_bound_nlp_same_result_and_checks(prob):
    """solve(bound_nlp=nlp) solves the NLP as bound: the same result as the bounds dict."""
    ctrl = cr.distributed_rhc(oc.PAPER_CHAIN)
    p = local_problem(ctrl.coupled.agents[0])
    params = np.zeros((p.system.nparams, p.timepts.size))
    nlp = p.nlp(params=params)
    a = solve(p, solver="sqp", params=params, warn=False)
    b = solve(p, solver="sqp", params=params, bound_nlp=nlp, warn=False)
    assert a.cost == b.cost and a.status == b.status
    np.testing.assert_array_equal(a.coefs, b.coefs)
    with pytest.raises(ValueError, match="bound_nlp"):
        solve(p, solver="sqp", params=params, bound_nlp=nlp, bounds={}, warn=False)
    with pytest.raises(ValueError, match="bound_nlp"):
        solve(p, solver="sqp", params=params, bound_nlp=nlp, reuse_nlp=nlp, warn=False)
    with pytest.raises(ValueError, match="bound_nlp must be an NLP of this problem"):
        solve(prob, solver="sqp", bound_nlp=nlp, warn=False)
