"""Stacked trajectories (ntgpy.distributed.batch): values off the grid from the interpolant of
only the steps that hold them are the full interpolant's numbers (tolerance 0)."""

import numpy as np

from ntgpy.distributed.batch import TrajectoryStack, row_index, rows_of

TAU = np.arange(601) * 0.01  # the chain's exchange grid


def test_values_between_grid_points_match_the_full_interpolant():
    # A few times (the collocation timepts) need a few grid steps: the same coefficients of
    # those steps, measured from the same breakpoints, so the same numbers as the whole grid's
    # cubic Hermite interpolant; times on a step's end, just beside it and beyond the ends too.
    rng = np.random.default_rng(3)
    for trial in range(60):
        t0 = 0.15 * trial if trial % 2 else float(rng.uniform(0.0, 50.0))
        X, Xd = rng.normal(size=(2, 12, TAU.size))
        s = np.sort(np.concatenate((rng.uniform(-0.1, 6.1, size=rng.integers(1, 40)),
                                    TAU[rng.integers(0, TAU.size, 4)] + 1e-15,
                                    [6.0 - 1e-15, 3e-16, -1e-3, 6.2])))
        few = TrajectoryStack(t0, TAU, X, Xd, {0: slice(0, 12)}).values(s)
        full = TrajectoryStack(t0, TAU, X, Xd, {0: slice(0, 12)})
        full.hermite  # built first: values() evaluates it
        np.testing.assert_array_equal(few, full.values(s))
        np.testing.assert_array_equal(full.hermite(t0 + s), few)


def test_row_index():
    rows = {0: slice(0, 2), 1: slice(2, 5), 2: slice(5, 6)}
    np.testing.assert_array_equal(row_index(rows, (2, 0)), [5, 0, 1])
    assert row_index(rows, ()).dtype == np.intp and row_index(rows, ()).size == 0
    lists = [(2, 0), (), (1,), (0, 1, 2), (2,)]
    index, ends = rows_of(rows, lists)
    assert index.dtype == np.intp and ends.size == len(lists) + 1
    for k, a in enumerate(lists):
        np.testing.assert_array_equal(index[ends[k]:ends[k + 1]], row_index(rows, a))
    for lists in ([], [()], [(), ()]):
        index, ends = rows_of(rows, lists)
        assert index.size == 0 and ends.tolist() == [0] * (len(lists) + 1)


def test_midpoint_values_match_the_interpolant():
    # The midpoints' values by the interpolant's own operations, without building it: the
    # same numbers as the cubic Hermite PPoly evaluated there (tolerance 0), on the exchange
    # grid from several starts, on a refined (non-uniform) grid, with signed zeros and
    # huge/tiny values.
    rng = np.random.default_rng(5)
    grids = (TAU, np.union1d(TAU, np.linspace(0.0, 6.0, 121) + 1e-4), TAU[:3])
    for trial in range(40):
        tau = grids[trial % len(grids)]
        t0 = 0.15 * trial if trial % 2 else float(rng.uniform(0.0, 500.0))
        X, Xd = rng.normal(size=(2, 9, tau.size)) * 10.0 ** rng.integers(-8, 8, size=(9, 1))
        X[0, :5], Xd[0, :5] = -0.0, 0.0
        st = TrajectoryStack(t0, tau, X, Xd, {0: slice(0, 9)})
        mid = st.mid
        t = t0 + tau
        want = TrajectoryStack(t0, tau, X, Xd, {0: slice(0, 9)}).hermite(0.5 * (t[:-1] + t[1:]))
        np.testing.assert_array_equal(mid, want)
        assert np.array_equal(np.signbit(mid), np.signbit(want))


def test_values_at_grid_points_without_the_grid():
    # values() at grid points (the last one included) before and after the grid is built
    rng = np.random.default_rng(7)
    X, Xd = rng.normal(size=(2, 6, TAU.size))
    s = TAU[[0, 5, 100, 600, 600, 599]]
    a = TrajectoryStack(0.3, TAU, X, Xd, {0: slice(0, 6)})
    b = TrajectoryStack(0.3, TAU, X, Xd, {0: slice(0, 6)})
    b.grid  # built first
    np.testing.assert_array_equal(a.values(s), b.values(s))
    np.testing.assert_array_equal(a.values(s), b.grid[:, [0, 5, 100, 600, 600, 599]])
    mixed = np.array([0.0, 0.005, 6.0])
    np.testing.assert_array_equal(a.values(mixed), b.values(mixed))
    np.testing.assert_array_equal(a.values(TAU.copy()), b.grid)
    shuffled = TAU.copy()
    shuffled[[3, 4]] = shuffled[[4, 3]]  # all grid points, not the grid
    np.testing.assert_array_equal(a.values(shuffled), b.grid[:, np.argsort(np.argsort(shuffled))])
