"""The block's per-solve bounds of Problem 1 (update._nlp_bounds) and solve(bound_nlp=...)."""

import numpy as np
import pytest

from ntgpy.distributed import update
from ntgpy.distributed.problem import CONSISTENCY, DEVIATION, local_problem
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc
from ntgpy.solvers import solve


@pytest.fixture(scope="module")
def prob():
    ctrl = cr.distributed_rhc(oc.PAPER_CHAIN)
    return local_problem(ctrl.coupled.agents[1])


def _bounds(prob, z, ub9, ub10):
    return {"x0": (z, z), DEVIATION: (-np.inf, ub9), CONSISTENCY: (-np.inf, ub10)}


def test_fast_bounds_equal_constraint_bounds(prob):
    """The same numbers as the general path, bit for bit (tolerance 0: both only copy the
    given floats into the same positions)."""
    rng = np.random.default_rng(0)
    rows = update._bound_rows(prob)
    T9 = prob.constraint(DEVIATION).npoints
    T10 = prob.constraint(CONSISTENCY).npoints
    for _ in range(5):
        b = _bounds(prob, rng.normal(size=2), rng.uniform(0, 1, T9), rng.uniform(0, 1, T10))
        for got, want in zip(update._nlp_bounds(prob, rows, b), prob.constraint_bounds(b)):
            np.testing.assert_array_equal(got, want)
        # the cached construction bounds are not written into
        np.testing.assert_array_equal(rows[0], prob.constraint_bounds()[0])
        np.testing.assert_array_equal(rows[1], prob.constraint_bounds()[1])


@pytest.mark.parametrize("bad", ["nan_state", "nan_ub", "minus_inf_ub", "shape"])
def test_fast_bounds_bad_input_raises_as_general_path(prob, bad):
    rows = update._bound_rows(prob)
    T9 = prob.constraint(DEVIATION).npoints
    T10 = prob.constraint(CONSISTENCY).npoints
    z, u9, u10 = np.zeros(2), np.ones(T9), np.ones(T10)
    if bad == "nan_state":
        z[0] = np.nan
    elif bad == "nan_ub":
        u9[3] = np.nan
    elif bad == "minus_inf_ub":
        u10[0] = -np.inf
    else:
        u9 = np.ones(T9 + 1)
    b = _bounds(prob, z, u9, u10)
    with pytest.raises(ValueError) as general:
        prob.constraint_bounds(b)
    with pytest.raises(ValueError) as fast:
        update._nlp_bounds(prob, rows, b)
    assert str(fast.value) == str(general.value)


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
