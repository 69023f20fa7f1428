"""The control segment's fit over all agents' rows (``exchange.input_spline``)."""

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

from ntgpy.distributed.exchange import SPLINE_CHUNK, input_spline
from ntgpy.trajectory import CubicSplineFit


@pytest.mark.parametrize("rows", [1, 7, SPLINE_CHUNK, SPLINE_CHUNK + 1, 300, 1000])
def test_input_spline_is_make_interp_spline_bit_for_bit(rows):
    # tolerance 0: the chunked, factored fit is the same LAPACK arithmetic per right-hand
    # side as scipy's dgbsv, so the plant's controls (and every figure) cannot move
    rng = np.random.default_rng(rows)
    tau = np.union1d(np.linspace(0.0, 6.0, 601), rng.uniform(0.0, 6.0, 20))
    time = 0.15 * 7 + tau
    U = rng.normal(size=(rows, time.size))
    ref = make_interp_spline(time, U, k=3, axis=1)
    got = input_spline(time, U)
    assert np.array_equal(got.t, ref.t) and got.k == ref.k
    assert np.array_equal(got.c, ref.c)
    t = np.concatenate([time[:50], rng.uniform(time[0], time[0] + 0.15, 64)])
    assert np.array_equal(got(t), ref(t))


def test_input_spline_on_a_short_grid():
    time = np.array([0.0, 0.5, 1.0, 2.0, 3.0])
    U = np.arange(5.0 * 200).reshape(200, 5)
    assert np.array_equal(input_spline(time, U).c, make_interp_spline(time, U, k=3, axis=1).c)


def test_rows_fitted_apart_are_the_rows_fitted_together():
    # a block's rows fitted as its reply arrives, into its columns of one coefficient array
    # (BlockDriver), against the one fit of all rows: tolerance 0 (the same arithmetic)
    rng = np.random.default_rng(3)
    time = 0.45 + np.union1d(np.linspace(0.0, 6.0, 601), [5.85])
    U = rng.normal(size=(301, time.size))
    fit = CubicSplineFit(time)
    c = np.empty((time.size, 301))
    for a, b in ((150, 301), (0, 150)):  # in either order
        part = input_spline(time, U[a:b], fit, c[:, a:b])
        assert np.shares_memory(part.c, c)
    ref = make_interp_spline(time, U, k=3, axis=1)
    assert np.array_equal(c, ref.c)
