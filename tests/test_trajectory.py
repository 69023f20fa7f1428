"""The one trajectory type: protocol, spline-backed and sample-backed implementations."""

import numpy as np
import pytest

from ntgpy import BSplineBasis, FlatSystem
from ntgpy.trajectory import SampledTrajectory, SplineTrajectory, Trajectory

from conftest import vdp_system


def _cubic():
    di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    basis = BSplineBasis.uniform(0, 2, 1, 3, 2)
    c = basis.fit(np.linspace(0, 2, 9), (np.linspace(0, 2, 9) ** 3)[:, None]).ravel()
    return SplineTrajectory(di, basis, c, t_start=5.0)


def test_spline_trajectory_is_exact_through_the_flat_maps():
    tr = _cubic()            # y = τ³ on [0, 2], shifted to global [5, 7]
    t = np.array([5.0, 5.5, 6.0, 7.0])
    tau = t - 5.0
    np.testing.assert_allclose(tr.states(t), [tau**3, 3 * tau**2], atol=1e-12)
    np.testing.assert_allclose(tr.inputs(t), [6 * tau], atol=1e-11)
    np.testing.assert_allclose(tr.outputs(t, deriv=1), [3 * tau**2], atol=1e-12)
    assert (tr.t_start, tr.t_end) == (5.0, 7.0) and isinstance(tr, Trajectory)
    # outside the window: clipped
    np.testing.assert_allclose(tr.states([4.0, 9.0]), tr.states([5.0, 7.0]))


def test_spline_trajectory_with_parameters_and_sampling():
    vdp = vdp_system(nparams=1)
    basis = BSplineBasis.uniform(0, 1, 2, 5, 2)
    c = np.linspace(0.1, 1.0, basis.ncoef)
    tr = SplineTrajectory(vdp, basis, c, t_start=1.0, params=lambda tau: np.cos(tau)[None])
    tau = np.linspace(0, 1, 11)
    s = tr.sample(tau)
    np.testing.assert_allclose(s.x, tr.states(1.0 + tau), atol=1e-13)
    np.testing.assert_allclose(s.u, tr.inputs(1.0 + tau), atol=1e-13)
    no_params = SplineTrajectory(vdp, basis, c)
    no_params.outputs([0.5])                           # outputs need no parameters ...
    with pytest.raises(ValueError, match="no params"):
        no_params.inputs([0.5])                        # ... the maps do
    bad = SplineTrajectory(vdp, basis, c, params=lambda tau: np.zeros((2, tau.size)))
    with pytest.raises(ValueError, match="params"):
        bad.states([0.5])


def test_sampled_trajectory_hermite_is_fourth_order():
    # states with their derivatives: cubic Hermite, error O(h^4)
    errs = []
    for n in (11, 21, 41):
        tau = np.linspace(0, 1, n)
        tr = SampledTrajectory(2.0, tau, np.sin(3 * tau)[None], (3 * np.cos(3 * tau))[None],
                               np.cos(tau)[None])
        t = 2.0 + np.linspace(0, 1, 997)
        errs.append(np.max(np.abs(tr.states(t)[0] - np.sin(3 * (t - 2.0)))))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 3.7)            # 4 in theory; measured 3.96-3.99
    assert tr.inputs(2.5).shape == (1, 1) and isinstance(tr, Trajectory)


def test_bad_input():
    tau = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="tau must be an increasing"):
        SampledTrajectory(0.0, tau[::-1], np.zeros((1, 5)))
    with pytest.raises(ValueError, match="x must have shape"):
        SampledTrajectory(0.0, tau, np.zeros((1, 4)))
    with pytest.raises(ValueError, match="xdot must have shape"):
        SampledTrajectory(0.0, tau, np.zeros((1, 5)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="carries no inputs"):
        SampledTrajectory(0.0, tau, np.zeros((1, 5))).inputs(0.5)
    tr = _cubic()
    with pytest.raises(ValueError, match="coefs must have shape"):
        SplineTrajectory(tr.system, tr.basis, np.zeros(3))
    with pytest.raises(ValueError, match="coefs must be finite"):
        SplineTrajectory(tr.system, tr.basis, np.full(4, np.nan))
    with pytest.raises(TypeError, match="system must be a FlatSystem"):
        SplineTrajectory("sys", tr.basis, np.zeros(4))


def test_cubic_hermite_is_scipys_cubic_hermite_spline_bit_for_bit():
    # the same coefficients by the same operations: identical values and derivatives
    # (tolerance 0), inside, at the samples and extrapolated
    from scipy.interpolate import CubicHermiteSpline

    from ntgpy.trajectory import cubic_hermite

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.01, 0.2, 40))
    x, xd = rng.normal(size=(3, 40)), rng.normal(size=(3, 40))
    ours, ref = cubic_hermite(t, x, xd), CubicHermiteSpline(t, x, xd, axis=1)
    q = np.concatenate([t, 0.5 * (t[1:] + t[:-1]), [t[0] - 0.1, t[-1] + 0.3]])
    for nu in (0, 1, 2, 3):
        np.testing.assert_array_equal(ours(q, nu), ref(q, nu))
    assert ours(q).shape == (3, q.size)


def test_spline_trajectory_per_output_spaces():
    """A BSplineProduct trajectory (degree 5 and 3) equals each output's own spline evaluation
    exactly (tolerance 0: the same de Boor evaluation on the same coefficients)."""
    from ntgpy.bspline import BSplineProduct, uniform_breakpoints

    fs = FlatSystem(noutputs=2, nderivs=[1, 2], states=lambda y, p: [y[0][0], y[1][0]],
                    inputs=lambda y, p: [y[0][1] + y[1][2]])
    prod = BSplineProduct.from_values(uniform_breakpoints(0, 2, 4), [5, 3], [2, 1])
    c = np.random.default_rng(0).normal(size=prod.ncoef)
    tr = SplineTrajectory(fs, prod, c, t_start=1.0)
    t = np.linspace(1, 3, 7)
    y = [prod[j].evaluate(c[prod.coef_slices[j]], t - 1) for j in range(2)]
    np.testing.assert_array_equal(tr.states(t), np.vstack(y))
    u = (prod[0].evaluate(c[prod.coef_slices[0]], t - 1, 1)
         + prod[1].evaluate(c[prod.coef_slices[1]], t - 1, 2))
    np.testing.assert_allclose(tr.inputs(t)[0], u, rtol=0, atol=1e-14)  # one addition
    with pytest.raises(ValueError, match="coefs must have shape"):
        SplineTrajectory(fs, prod, c[:-1])


def test_cubic_spline_fit_is_make_interp_spline():
    """CubicSplineFit equals scipy's make_interp_spline(time, Y, k=3, axis=1) exactly
    (tolerance 0: the same banded system, dgbsv = dgbtrf + dgbtrs), on exchange-like grids
    shifted in global time, and reused for several Y; bad grids are a ValueError."""
    from scipy.interpolate import make_interp_spline

    from ntgpy.trajectory import CubicSplineFit

    rng = np.random.default_rng(1)
    for t0, n in ((0.0, 8), (0.15, 601), (9.45, 301)):
        time = t0 + np.round(np.linspace(0, 6, n), 12)
        fit = CubicSplineFit(time)
        tq = np.linspace(time[0], time[-1], 3 * n)
        for k in (1, 3):
            Y = rng.normal(size=(k, n))
            ref, got = make_interp_spline(time, Y, k=3, axis=1), fit(Y)
            np.testing.assert_array_equal(got.t, ref.t)
            np.testing.assert_array_equal(got.c, ref.c)
            np.testing.assert_array_equal(got(tq), ref(tq))
    with pytest.raises(ValueError, match="time must be an increasing"):
        CubicSplineFit([0.0, 1.0, 1.0, 2.0, 3.0])
