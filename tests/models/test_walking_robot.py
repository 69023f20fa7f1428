"""Tests of ntgpy.models.walking_robot (Section V oscillators)."""

import math

import numpy as np
import pytest
import scipy.integrate
import sympy as sp

from ntgpy import theory
from ntgpy.models import walking_robot as wr
from ntgpy.models import walking_robot_linear as wl


def random_states(k, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (6, k))


# --------------------------------------------------------------------------- #
# parameters and drift
# --------------------------------------------------------------------------- #
def test_gait_parameters_switch_every_pi():
    assert wr.STANCE == wr.GaitParameters(-0.227, 0.559, 6070, 192)
    assert wr.SWING == wr.GaitParameters(-0.559, 0.226, 226, 5240)
    for t, expected in ((0.0, wr.STANCE), (3.1, wr.STANCE), (3.2, wr.SWING),
                        (6.2, wr.SWING), (6.3, wr.STANCE), (-0.1, wr.SWING),
                        (100 * math.pi + 0.5, wr.STANCE)):
        assert wr.gait_parameters(t) is expected, t


def test_gait_parameters_bad_input():
    with pytest.raises(TypeError, match="theta2e must be a real number"):
        wr.GaitParameters("a", 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="p2 must be >= 0"):
        wr.GaitParameters(0.0, 0.0, -1.0, 1.0)
    with pytest.raises(TypeError, match="t must be a real scalar"):
        wr.gait_parameters(np.zeros(2))


def test_drift_float_numpy_sympy_agree():
    x = random_states(50)
    f_np = wr.drift(x[0::2], x[1::2], wr.SWING, 0.7)
    th, w = sp.symbols("a1:4"), sp.symbols("b1:4")
    f_sym = wr.drift(th, w, wr.SWING, 0.7)
    fn = sp.lambdify(th + w, f_sym, "numpy")
    f_lam = fn(*x[0::2], *x[1::2])
    for k in (0, 17, 49):
        f_float = wr.drift(list(x[0::2, k]), list(x[1::2, k]), wr.SWING, 0.7)
        for i in range(3):
            # same arithmetic in another evaluation order: 1e-12 relative
            assert f_float[i] == pytest.approx(f_np[i][k], rel=1e-12, abs=1e-12)
            assert f_lam[i][k] == pytest.approx(f_np[i][k], rel=1e-12,
                                                abs=1e-12)


def test_drift_matches_the_printed_equations():
    th = (0.3, -0.1, 0.4)
    w = (0.5, -0.2, 0.7)
    p = wr.STANCE
    e2, e3 = th[1] - p.theta2e, th[2] - p.theta3e
    expected = [
        0.1 * (1 - 5.25 * th[0] ** 2) * w[0] - th[0],
        0.01 * (1 - p.p2 * e2**2) * w[1] - 4 * e2 + 0.057 * th[0] * w[0]
        + 0.1 * (w[1] - w[2]),
        0.01 * (1 - p.p3 * e3**2) * w[2] - 4 * e3 + 0.057 * th[0] * w[0]
        + 0.1 * (w[2] - w[1]),
    ]
    assert wr.drift(th, w) == pytest.approx(expected, rel=1e-14)
    # coupling kappa = 0 removes the 0.057 and 0.1 terms
    f0 = wr.drift(th, w, coupling=0.0)
    assert f0[1] == pytest.approx(expected[1] - 0.057 * th[0] * w[0]
                                  - 0.1 * (w[1] - w[2]), rel=1e-14)


def test_drift_bad_input():
    with pytest.raises(ValueError, match="theta must have 3 entries"):
        wr.drift((0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(TypeError, match="params must be a GaitParameters"):
        wr.drift((0, 0, 0), (0, 0, 0), params=(1, 2, 3, 4))
    with pytest.raises(TypeError, match="coupling must be a real number"):
        wr.drift((0, 0, 0), (0, 0, 0), coupling="strong")


# --------------------------------------------------------------------------- #
# state helpers and rhs
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("params", [wr.STANCE, wr.SWING])
def test_equilibrium_is_fixed_point(params):
    xe = wr.equilibrium(params)
    assert xe.tolist() == [0.0, 0.0, params.theta2e, 0.0, params.theta3e, 0.0]
    assert np.all(wr.rhs(0.0, xe, np.zeros(3), params) == 0.0)


def test_to_z_from_z_roundtrip():
    x = random_states(4)
    z = wr.to_z(x, wr.SWING)
    np.testing.assert_array_equal(z[0::2][0], x[0])            # theta_1e = 0
    np.testing.assert_allclose(z[2], x[2] - wr.SWING.theta2e, rtol=0, atol=0)
    np.testing.assert_allclose(wr.from_z(z, wr.SWING), x, atol=1e-15)
    np.testing.assert_allclose(wr.to_z(x.T, wr.SWING, axis=1), z.T, atol=0)
    with pytest.raises(ValueError, match="6 entries"):
        wr.to_z(np.zeros(5))


def test_rhs_vectorised_and_controls():
    x = random_states(8)
    u = np.array([0.3, -0.2, 0.9])
    batch = wr.rhs(0.0, x, u)
    for k in range(8):
        np.testing.assert_allclose(wr.rhs(0.0, x[:, k], u), batch[:, k],
                                   rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(wr.rhs(1.0, x, lambda t: u * t), batch,
                               rtol=1e-15)
    d = wr.rhs(0.0, x, u) - wr.rhs(0.0, x)
    np.testing.assert_allclose(d[1::2], np.broadcast_to(u[:, None], (3, 8)),
                               atol=1e-14)
    np.testing.assert_array_equal(d[0::2], 0.0)
    with pytest.raises(ValueError, match="u must have 3 entries"):
        wr.rhs(0.0, x, np.zeros(2))
    with pytest.raises(ValueError, match="x must have 6 rows"):
        wr.rhs(0.0, np.zeros(4))


# --------------------------------------------------------------------------- #
# structure: graph and linearisation
# --------------------------------------------------------------------------- #
def test_coupling_graph_derived_from_symbols():
    g = wl.coupling_graph()
    assert g.upstream == ((0,), (0, 1, 2), (0, 1, 2))     # N_1 = {1}, N_2 = N_3 = {1,2,3}
    assert g.downstream == ((0, 1, 2), (1, 2), (1, 2))
    assert g.one_based().upstream == ((1,), (1, 2, 3), (1, 2, 3))
    assert (0, 1) not in g.edges and (1, 0) in g.edges
    # every agent reads itself (Section II self-loops)
    assert all(i in up for i, up in enumerate(g.upstream))


def test_quadratic_edge_has_zero_linear_block():
    # agent 1 -> 2, 3 exists only through 0.057 theta1 dtheta1: the graph has the
    # edge, the linearisation block is exactly zero
    lin = wl.linearization()
    assert 0 in wl.coupling_graph().upstream[1]
    np.testing.assert_array_equal(lin.block(1, 0), 0.0)
    np.testing.assert_array_equal(lin.block(2, 0), 0.0)


def test_coupling_graph_follows_kappa():
    assert wl.coupling_graph(coupling=0.0).upstream == ((0,), (1,), (2,))
    assert wl.coupling_graph(coupling=2.5).upstream == ((0,), (0, 1, 2),
                                                        (0, 1, 2))


def test_linearization_expected_blocks():
    lin = wl.linearization()
    # analytic values, exact up to float formatting of the coefficients
    np.testing.assert_allclose(lin.block(0, 0), [[0, 1], [-1, 0.1]], atol=1e-15)
    np.testing.assert_allclose(lin.block(1, 1), [[0, 1], [-4, 0.11]],
                               atol=1e-15)
    np.testing.assert_allclose(lin.block(2, 2), [[0, 1], [-4, 0.11]],
                               atol=1e-15)
    np.testing.assert_allclose(lin.block(1, 2), [[0, 0], [0, -0.1]], atol=1e-15)
    np.testing.assert_allclose(lin.block(2, 1), [[0, 0], [0, -0.1]], atol=1e-15)
    np.testing.assert_array_equal(lin.block(0, 1), 0.0)
    np.testing.assert_array_equal(lin.block(0, 2), 0.0)
    np.testing.assert_array_equal(lin.B_blocks, np.tile([[0.0], [1.0]],
                                                        (3, 1, 1)))
    lin_k = wl.linearization(coupling=0.5)
    np.testing.assert_allclose(lin_k.block(1, 1), [[0, 1], [-4, 0.06]],
                               atol=1e-15)


@pytest.mark.parametrize("params, coupling", [(wr.STANCE, 1.0),
                                              (wr.SWING, 1.0),
                                              (wr.STANCE, 3.0)])
def test_linearization_matches_finite_differences(params, coupling):
    lin = wl.linearization(params, coupling)
    xe = wr.equilibrium(params)
    h = 1e-6
    A_fd = np.empty((6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        A_fd[:, j] = (wr.rhs(0, xe + e, None, params, coupling)
                      - wr.rhs(0, xe - e, None, params, coupling)) / (2 * h)
    B_fd = np.empty((6, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        B_fd[:, j] = (wr.rhs(0, xe, e, params, coupling)
                      - wr.rhs(0, xe, -e, params, coupling)) / (2 * h)
    # central differences: truncation O(h^2 |f'''|) ~ 1e-12 * p2 (6070) and
    # rounding ~1e-16/h ~ 1e-10, so 1e-7 is a comfortable bound
    np.testing.assert_allclose(lin.A, A_fd, atol=1e-7)
    np.testing.assert_allclose(lin.B, B_fd, atol=1e-7)


def test_jacobian_matches_finite_differences_off_equilibrium():
    x = random_states(3, seed=4) * 0.3
    J = wl.jacobian(x, wr.SWING)
    h = 1e-6
    for k in range(3):
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            col = (wr.rhs(0, x[:, k] + e, None, wr.SWING)
                   - wr.rhs(0, x[:, k] - e, None, wr.SWING)) / (2 * h)
            # same bound as above, scaled by |f'''| ~ p3 = 5240
            np.testing.assert_allclose(J[:, j, k], col, atol=1e-6)


# --------------------------------------------------------------------------- #
# paper data
# --------------------------------------------------------------------------- #
def test_paper_setup_values():
    s = wl.PAPER
    np.testing.assert_array_equal(s.gains()[:, 0, :],
                                  [[3.6, 5.3], [2.0, 5.0], [2.0, 5.0]])
    assert (s.Q_diag, s.R, s.u_max, s.epsilon, s.q, s.r, s.T, s.delta) == \
        ((30.0, 30.0), 0.1, 1.0, 0.2, 90, 6, 6.0, 0.15)
    np.testing.assert_allclose(s.x0(), np.deg2rad([40, 0, 3, 0, -3, 0]))
    spec = wl.paper_spec()
    assert isinstance(spec, theory.CoupledLinearSpec)
    assert spec.feedback_sign == -1 and spec.n_agents == 3
    d = wl.paper_design()
    assert (d.q, d.r, d.T, d.delta, d.epsilon) == (90, 6, 6.0, 0.15, 0.2)
    with pytest.raises(ValueError, match="Hurwitz"):
        wl.paper_spec(feedback_sign=+1)          # the printed u = +Kz


def test_closed_loop_vector_field_matches_rhs():
    g = wl.closed_loop_vector_field()
    z = random_states(5, seed=2).T * 0.2
    K = wl.PAPER.gains()[:, 0, :]
    for k in range(5):
        u = -np.array([K[i] @ z[k, 2 * i:2 * i + 2] for i in range(3)])
        x = wr.from_z(z[k])
        np.testing.assert_allclose(g(z[k:k + 1])[0], wr.rhs(0.0, x, u),
                                   rtol=1e-14, atol=1e-14)
    # its linear part is A_c of the theory spec (finite differences, 1e-6)
    spec = wl.paper_spec()
    h = 1e-6
    E = np.eye(6) * h
    Ac_fd = ((g(E) - g(-E)) / (2 * h)).T
    np.testing.assert_allclose(Ac_fd, spec.A_c, atol=1e-6)


# --------------------------------------------------------------------------- #
# harmonic balance and Fig. 1 simulation
# --------------------------------------------------------------------------- #
def test_harmonic_balance():
    t = np.array([0.0, math.pi / 2, 1.5 * math.pi])
    hb = wr.harmonic_balance(t)
    a = 3 * math.pi / 180
    np.testing.assert_allclose(hb[0], 50 * math.pi / 180 * np.cos(t),
                               atol=1e-15)
    # t = pi/2: stance; cos 2t = -1
    assert hb[1, 1] == pytest.approx(2 * wr.STANCE.theta2e - a, abs=1e-15)
    # t = 3pi/2: swing
    assert hb[2, 2] == pytest.approx(2 * wr.SWING.theta3e - a, abs=1e-15)
    # continuous at the switches (cos 2t = 1 there): both sides equal 3 deg
    eps = 1e-9
    left = wr.harmonic_balance(math.pi - eps)
    right = wr.harmonic_balance(math.pi + eps)
    np.testing.assert_allclose(left[1:], right[1:], atol=1e-8)
    fixed = wr.harmonic_balance(t, wr.STANCE)
    assert fixed[1, 2] == pytest.approx(2 * wr.STANCE.theta2e - a, abs=1e-15)


@pytest.fixture(scope="module")
def fig1():
    return wr.simulate_open_loop((40.0, 3.0, -3.0), 30.0)


def test_open_loop_theta1_amplitude(fig1):
    peaks = np.abs(fig1.theta1_extrema)
    # the printed 0.70 means +-0.005
    assert peaks[0] == pytest.approx(0.70, abs=0.005)
    assert fig1.t_extrema[0] == 0.0
    # one extremum per half period of theta1 (period ~ 2 pi)
    assert len(peaks) == 10
    assert np.all(np.diff(peaks) > 0)                    # rising monotonically
    limit = 2 / math.sqrt(5.25)
    assert np.all(peaks < limit)
    assert fig1.theta1_amplitude() > 0.85
    # the published 0.87 is the limit, not yet reached at 30 s
    assert abs(fig1.theta1_amplitude() - 0.87) > 0.005


def test_open_loop_matches_independent_integration(fig1):
    # theta1 is a free Van der Pol oscillator (independent of the gait):
    # integrate it alone with another method; 1e-7 is 1000x the tolerances
    vdp = scipy.integrate.solve_ivp(
        lambda t, y: [y[1], 0.1 * (1 - 5.25 * y[0] ** 2) * y[1] - y[0]],
        (0, 30), [math.radians(40), 0.0], method="LSODA", t_eval=fig1.t,
        rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(fig1.x[0], vdp.y[0], atol=1e-7)
    # the switch: integrate [0, pi] STANCE then [pi, 2 pi] SWING by hand
    x = wl.PAPER.x0()
    for k, p in enumerate((wr.STANCE, wr.SWING)):
        x = scipy.integrate.solve_ivp(
            wr.rhs, (k * math.pi, (k + 1) * math.pi), x, method="LSODA",
            args=(None, p), rtol=1e-11, atol=1e-13).y[:, -1]
    k = int(np.argmin(np.abs(fig1.t - 2 * math.pi)))
    resp = wr.simulate_open_loop((40.0, 3.0, -3.0), 2 * math.pi, n_points=2)
    np.testing.assert_allclose(resp.x[:, -1], x, atol=1e-7)
    assert abs(fig1.t[k] - 2 * math.pi) < 0.01


def test_open_loop_attractor_follows_harmonic_balance(fig1):
    # NOTES erratum 6 says theta3 follows theta3^c "within 0.02 rad" and theta2
    # "only within ~0.12 rad".  Computed over the last 2 pi of the 30 s run:
    # max |theta3 - theta3^c| = 0.064 (0.028 only after 200 s; it converges
    # slowly), max |theta2 - theta2^c| = 0.116.  Asserted with ~20 % margin so a
    # change in either is caught.
    late = fig1.t >= 30 - 2 * math.pi
    hb = wr.harmonic_balance(fig1.t[late])
    err = np.abs(fig1.theta[:, late] - hb).max(axis=1)
    assert 0.05 < err[2] < 0.08
    assert 0.09 < err[1] < 0.14          # theta2 is visibly off the approximation


def test_simulate_open_loop_bad_input():
    with pytest.raises(ValueError, match="t_final"):
        wr.simulate_open_loop(t_final=-1.0)
    with pytest.raises(ValueError, match="theta0_deg must have 3 entries"):
        wr.simulate_open_loop((1.0, 2.0))
