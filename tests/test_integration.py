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


@pytest.mark.parametrize("case", range(12))
def test_rk23_is_scipys_bit_for_bit(case):
    # integrate() runs RK23 with t_eval through its own loop of scipy's statements: the same
    # numbers as solve_ivp (tolerance 0), with step rejections (a jump in the control), a
    # finite max_step, t_eval with and without the end point, loose and tight tolerances
    from scipy.integrate import solve_ivp
    from scipy.interpolate import make_interp_spline

    rng = np.random.default_rng(case)
    t0, T = rng.uniform(-1, 1), rng.uniform(0.05, 1.0)
    U = make_interp_spline(np.linspace(t0, t0 + T, 11), rng.normal(size=(2, 11)), k=3, axis=1)
    jump = t0 + rng.uniform(0.2, 0.8) * T

    def plant(t, x, u):
        return np.array([x[1], -4.0 * np.sin(x[0]) - 0.1 * x[1] + u[0], u[1] - x[2] ** 3])

    def control(t, x):
        return U(t) + (3.0 if case % 2 and t > jump else 0.0)

    opts = IntegratorOptions(rtol=10 ** rng.uniform(-10, -4), atol=10 ** rng.uniform(-12, -6),
                             max_step=np.inf if case % 3 else T / 7)
    t_eval = np.sort(rng.uniform(t0, t0 + T, 15))
    if case % 4:
        t_eval = np.append(t_eval, t0 + T)
    x0 = rng.normal(size=3)
    sol = integrate(plant, (t0, t0 + T), x0, control, opts, t_eval=t_eval)
    ref = solve_ivp(lambda t, x: plant(t, x, control(t, x)), (t0, t0 + T), x0, method="RK23",
                    rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step, t_eval=t_eval)
    assert sol.status == ref.status == 0 and sol.message == ref.message
    np.testing.assert_array_equal(sol.t, ref.t)
    np.testing.assert_array_equal(sol.y, ref.y)
    assert sol.nfev == ref.nfev
