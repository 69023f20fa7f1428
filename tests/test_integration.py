"""Tests of ntgpy.integration (the guarded plant integration, eq. (5))."""

import numpy as np
import pytest

from ntgpy.integration import IntegratorOptions, integrate


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_finite_states_whose_sum_overflows_are_integrated():
    # the guard checks a sum first (numpy warns when it overflows): entries of ±1e308
    # overflow it, yet they are finite, so the integration goes on
    big = np.array([1e308, 1e308, -1e308])
    sol = integrate(lambda t, x, u: np.zeros(3), (0.0, 1.0), big, lambda t, x: None)
    np.testing.assert_array_equal(sol.y[:, -1], big)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_plant_values_stop_the_integration(bad):
    def plant(t, x, u):
        return np.array([1.0, bad if t > 0.3 else 0.0])

    with pytest.raises(RuntimeError, match="non-finite values at t="):
        integrate(plant, (0.0, 1.0), np.zeros(2), lambda t, x: None,
                  IntegratorOptions(method="RK45"))
