"""Stacked trajectories (ntgpy.distributed.batch): values off the grid from the interpolant of
only the steps that hold them are the full interpolant's numbers (tolerance 0)."""

import numpy as np

from ntgpy.distributed.batch import TrajectoryStack, row_index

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
