"""eq. (4) for stacked plans (ntgpy.distributed.batch.assumed_stack): the interpolant evaluated
by its own operations on only the steps that hold the shifted grid gives the numbers of the
whole grid's cubic Hermite ``PPoly`` (tolerance 0: the per-agent executors and the blocks must
agree bit for bit, and Figs. 2–3 must not move)."""

import numpy as np

from ntgpy.distributed.batch import assumed_stack, row_index
from ntgpy.distributed.exchange import LinearResponse
from ntgpy.trajectory import cubic_hermite

TAU = np.arange(601) * 0.01  # the chain's exchange grid


def _reference(x, xdot, rows, t_start, tau, responses, t_next):
    """assumed_stack as it was (main at 40c1f1f): the whole grid's PPoly, value and slope."""
    tglob = t_next + tau
    t_end = t_start + float(tau[-1])
    head = tglob <= t_end + 1e-12
    Z, Zd = np.empty_like(x), np.empty_like(x)
    if head.any():
        S = cubic_hermite(t_start + tau, x, xdot)
        Z[:, head] = S(tglob[head])
        Zd[:, head] = S(tglob[head], 1)
    tail = ~head
    if tail.any():
        s = tglob[tail] - t_end
        cols = np.flatnonzero(tail)
        for j in rows:
            Zt = responses[j].many(x[rows[j], -1][None], s)
            idx = row_index(rows, [j])
            Z[np.ix_(idx, cols)] = Zt.reshape(-1, s.size)
            Zd[np.ix_(idx, cols)] = (responses[j].A @ Zt).reshape(-1, s.size)
    return Z, Zd


def _same(got, want):
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def test_assumed_stack_matches_the_interpolant_bit_for_bit():
    # Magnitudes 1e-8…1e8, signed zeros, the exchange grid, a refined (non-uniform) one and a
    # tiny one; shifts by a multiple of the grid step (times on grid points, or a rounding
    # beside them), between grid points, none, backwards, and beyond the plan (the whole
    # grid in the tail); several agents sharing a response or not.
    rng = np.random.default_rng(11)
    grids = (TAU, np.union1d(TAU, np.linspace(0.0, 6.0, 121) + 1e-4), TAU[:3],
             np.cumsum(rng.uniform(0.001, 0.05, 300)) - 0.001)
    A = (np.array([[0.0, 1.0], [-4.6, -5.2]]), np.array([[0.0, 1.0], [-2.0, -0.3]]))
    resp = [LinearResponse(a) for a in A]
    seen_on = seen_off = 0
    for trial in range(120):
        tau = grids[trial % len(grids)]
        t0 = 0.15 * (trial // 4) if trial % 2 else float(rng.uniform(0.0, 500.0))
        shift = (0.15, 0.15 * 3, float(rng.uniform(0.0, 1.0)), 0.0, tau[rng.integers(tau.size)],
                 float(tau[-1]) + 0.01, -0.02, float(tau[1]) * 1e-9)[trial % 8]
        t_next = t0 + shift
        n_agents = int(rng.integers(1, 6))
        rows = {j: slice(2 * j, 2 * j + 2) for j in range(n_agents)}
        responses = {j: resp[j % 2 if trial % 3 else 0] for j in rows}
        R = 2 * n_agents
        X, Xd = rng.normal(size=(2, R, tau.size)) * 10.0 ** rng.integers(-8, 9, size=(2, R, 1))
        X[0, :7], Xd[0, 3:9] = -0.0, 0.0
        X[-1, ::5] = 0.0
        Xd[-1, ::3] = -0.0
        Z, Zd = assumed_stack(X, Xd, rows, t0, tau, responses, t_next)
        want = _reference(X, Xd, rows, t0, tau, responses, t_next)
        _same(Z, want[0])
        _same(Zd, want[1])
        tq = t_next + tau
        on = np.isin(tq, t0 + tau)
        seen_on += on.any()
        seen_off += (~on).any()
    assert seen_on and seen_off  # both kinds of shifted times were checked


def test_assumed_stack_of_a_subset_of_rows_is_the_same_numbers():
    # A row's numbers do not depend on the rows stacked with it (one agent vs a block).
    rng = np.random.default_rng(2)
    rows = {j: slice(2 * j, 2 * j + 2) for j in range(40)}  # more rows than one pass takes
    resp = LinearResponse(np.array([[0.0, 1.0], [-4.6, -5.2]]))
    responses = {j: resp for j in rows}
    X, Xd = rng.normal(size=(2, 80, TAU.size))
    Z, Zd = assumed_stack(X, Xd, rows, 0.3, TAU, responses, 0.45)
    for j in (0, 17, 39):
        r = rows[j]
        z, zd = assumed_stack(X[r], Xd[r], {j: slice(0, 2)}, 0.3, TAU, responses, 0.45)
        _same(z, Z[r])
        _same(zd, Zd[r])


def test_assumed_stack_with_non_finite_or_huge_samples_is_the_interpolants():
    # Where a coefficient could be infinite or NaN the products at a grid point are not
    # zeros, and the samples are not PPoly's numbers there: evaluated as elsewhere.
    rng = np.random.default_rng(7)
    resp = LinearResponse(np.array([[0.0, 1.0], [-4.6, -5.2]]))
    rows = {0: slice(0, 2), 1: slice(2, 4)}
    for bad in (np.inf, -np.inf, np.nan, 1e306, -1e300):
        X, Xd = rng.normal(size=(2, 4, TAU.size))
        X[1, 40] = bad
        Xd[2, 100] = bad
        for t0, shift in ((0.0, 0.0), (0.15, 0.15), (3.0, 0.37)):
            args = (X, Xd, rows, t0, TAU, {0: resp, 1: resp}, t0 + shift)
            Z, Zd = assumed_stack(*args)
            want = _reference(*args)
            _same(Z, want[0])
            _same(Zd, want[1])
