"""Tests of ntgpy.theory on hand-checkable linear data and on generic properties.

The two-agent scalar system used throughout (n = m = 1, u_i = -k_i z_i):

    A = [[a1, a12], [a21, a2]] = [[1, 0.5], [0, 0]],  B_i = 1,
    k = (3, 1),  Q = (1, 3),  R = (1, 1).

By hand:
    A_d1 = 1 - 3 = -2,  A_d2 = 0 - 1 = -1              (Hurwitz)
    Qhat_i = q_i + k_i^2 r_i = (1 + 9, 3 + 1) = (10, 4)
    scalar Lyapunov 2 p_i A_di = -Qhat_i:  p = (10/4, 4/2) = (2.5, 2)
        (both readings coincide for scalars)
    A_o = [[0, 0.5], [0, 0]],  A_c = [[-2, 0.5], [0, -1]]
    Assumption 3: P A_o + A_o^T P - Qhat/2 = [[-5, 1.25], [1.25, -2]]
        eigenvalues (-7 +- sqrt(49 - 4 * 8.4375)) / 2, max = (-7 + sqrt(15.25))/2
    with Q/2 instead: [[-0.5, 1.25], [1.25, -1.5]], max = (-2 + sqrt(1 + 6.25))/2
    Lipschitz (Euclidean): alpha = ||diag(1, 0)|| = 1, beta = ||A_o|| = 0.5,
        gamma = ||I|| = 1;  beta/alpha = 0.5, gamma/alpha = 1
    Lipschitz (P-norm): alpha = 1 (diagonal commutes with P),
        beta = 0.5 sqrt(p1/p2) = 0.5 sqrt(1.25), gamma = sqrt(max p) = sqrt(2.5)
    lambda = min(Qhat_i / p_i) = min(4, 2) = 2
    c = lambda/10 + sqrt(lambda_max(P^-1/2 A_o^T P A_o P^-1/2))
      = 0.2 + sqrt(0.25 * 2.5 / 2) = 0.2 + 0.5 sqrt(1.25)
    gamma_K (gamma = 1) = max_i |k_i| / sqrt(p_i) = max(3/sqrt 2.5, 1/sqrt 2)
    mu_c = lambda_min(P^-1/2 (-(P A_c + A_c^T P)) P^-1/2)
         = lambda_min([[4, -1.25/sqrt 5], [-1.25/sqrt 5, 2]]) = 3 - sqrt(1 + 0.3125)
    Lemma 1 (input): max |k_i z_i| on ||z||_P <= eps is eps k_i/sqrt(p_i), so
        eps_max = u_max sqrt(2.5)/3
    Lemma 1 (invariance) with remainder phi(z) = (z1^2, 0):
        ||phi||_P / ||z||_P = sqrt(2.5) z1^2 / ||z||_P, maximal at z2 = 0,
        z1 = eps/sqrt(2.5): rho(eps) = eps/sqrt(2.5);
        rho <= lambda/10 = 0.2  <=>  eps <= 0.2 sqrt(2.5)
"""

import math

import numpy as np
import pytest
import scipy.linalg

from ntgpy import theory

# Closed forms are evaluated in double precision; 1e-12 covers the rounding
# of eigen/Lyapunov solvers on 2x2 data.
TIGHT = 1e-12


def two_agents(**overrides):
    data = dict(A=[[1.0, 0.5], [0.0, 0.0]], B=[[[1.0]], [[1.0]]],
                K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=[[1.0]],
                n_agents=2)
    data.update(overrides)
    return theory.CoupledLinearSpec(**data)


def remainder_field(spec):
    """g(z) = A_c z + (z1^2, 0)."""
    A_c = spec.A_c
    return lambda z: z @ A_c.T + np.column_stack([z[:, 0] ** 2,
                                                  np.zeros(len(z))])


# --------------------------------------------------------------------------- #
# the hand computation
# --------------------------------------------------------------------------- #
def test_closed_loop_matrices_by_hand():
    spec = two_agents()
    np.testing.assert_allclose(spec.A_d, [[-2.0, 0.0], [0.0, -1.0]], atol=0)
    np.testing.assert_allclose(spec.A_o, [[0.0, 0.5], [0.0, 0.0]], atol=0)
    np.testing.assert_allclose(spec.A_c, [[-2.0, 0.5], [0.0, -1.0]], atol=0)
    # the printed sign convention u = +Kz: A_d = diag(1 + 3, 0 + 1)
    Ad, _, _ = theory.closed_loop_matrices(spec.A, spec.B, spec.K, +1)
    np.testing.assert_allclose(Ad, [[4.0, 0.0], [0.0, 1.0]], atol=0)
    a2 = theory.assumption2(spec.A, spec.B, spec.K, +1)
    assert not a2.holds and a2.max_real_Ac == pytest.approx(4.0, abs=TIGHT)


def test_assumption2_by_hand():
    r = theory.assumption2(two_agents().A, two_agents().B, two_agents().K)
    assert r.holds
    np.testing.assert_allclose(r.eig_Ad.real, [[-2.0], [-1.0]], atol=TIGHT)
    np.testing.assert_allclose(np.sort(r.eig_Ac.real), [-2.0, -1.0],
                               atol=TIGHT)


@pytest.mark.parametrize("lyapunov", ["paper", "transposed"])
def test_lyapunov_and_qhat_by_hand(lyapunov):
    spec = two_agents(lyapunov=lyapunov)
    np.testing.assert_allclose(theory.q_hat(spec)[:, 0, 0], [10.0, 4.0],
                               atol=TIGHT)
    np.testing.assert_allclose(theory.lyapunov_matrices(spec)[:, 0, 0],
                               [2.5, 2.0], atol=TIGHT)


def test_assumption3_by_hand():
    spec = two_agents()
    r = theory.assumption3(spec)
    assert r.holds
    assert r.max_eig == pytest.approx((-7 + math.sqrt(15.25)) / 2, abs=TIGHT)
    np.testing.assert_allclose(r.matrix, [[-5.0, 1.25], [1.25, -2.0]],
                               atol=TIGHT)
    rq = theory.assumption3(spec, weight="Q")
    assert rq.max_eig == pytest.approx((-2 + math.sqrt(7.25)) / 2, abs=TIGHT)


def test_lipschitz_by_hand():
    spec = two_agents()
    L = theory.lipschitz_constants(spec)
    assert (L.alpha_hat, L.beta_hat, L.gamma_hat) == pytest.approx(
        (1.0, 0.5, 1.0), abs=TIGHT)
    assert (L.beta, L.gamma) == pytest.approx((0.5, 1.0), abs=TIGHT)
    LP = theory.lipschitz_constants(spec, "P")
    assert (LP.alpha_hat, LP.beta_hat, LP.gamma_hat) == pytest.approx(
        (1.0, 0.5 * math.sqrt(1.25), math.sqrt(2.5)), abs=TIGHT)


def test_decay_rate_c_gamma_k_by_hand():
    spec = two_agents()
    assert theory.decay_rate(spec) == pytest.approx(2.0, abs=TIGHT)
    c = theory.constant_c(spec)
    assert c.decay_term == pytest.approx(0.2, abs=TIGHT)
    assert c.coupling_term == pytest.approx(0.5 * math.sqrt(1.25), abs=TIGHT)
    assert c.value == pytest.approx(0.2 + 0.5 * math.sqrt(1.25), abs=TIGHT)
    assert theory.gamma_k(spec, 1.0) == pytest.approx(3 / math.sqrt(2.5),
                                                      abs=TIGHT)
    assert theory.gamma_k(spec, 0.5) == pytest.approx(1.5 / math.sqrt(2.5),
                                                      abs=TIGHT)


def test_conditions_by_hand():
    lam, c, gk = 2.0, 0.2 + 0.5 * math.sqrt(1.25), 3 / math.sqrt(2.5)
    r = theory.condition11(lam, c, gk, q=1, r=1, delta=0.1, n_agents=2)
    assert r.lower == pytest.approx(math.log(4.0) / 2.0, abs=TIGHT)
    R = 0.5 / (c * 2 * math.sqrt(2))
    assert r.upper_rhs == pytest.approx(R, abs=TIGHT)
    assert r.upper_lhs == pytest.approx(0.1 * math.exp(0.1 * (1 + gk)),
                                        abs=TIGHT)
    # largest delta solves delta exp(delta (1 + gamma_K)) = R exactly
    d = r.delta_max
    assert d * math.exp(d * (1 + gk)) == pytest.approx(R, rel=1e-12)
    assert r.upper_holds and not r.lower_holds and not r.feasible
    c12 = theory.condition12(0.5, gk, T=1.0, delta=0.1, r=1)
    assert c12.lhs == pytest.approx(0.5 * 2 * 2 * math.exp(1 + 0.1 * (1.5 + gk)),
                                    rel=1e-14)
    c13 = theory.condition13(T=1.0, delta=0.1, q=18)
    assert c13.holds and c13.q_bound == pytest.approx(18.0, abs=TIGHT)
    assert not theory.condition13(T=1.0, delta=0.2, q=18).holds   # 1 < 1.6
    a, b = theory.constraint_constants(0.1, 0.4, 2.0, 3, 4)
    assert a == pytest.approx((0.1 * 0.4 / (8 * 2.0 * 2.0)) ** 2, rel=1e-14)
    assert b == pytest.approx((0.4 / (2 * 4 * 4)) ** 2, rel=1e-14)
    assert theory.terminal_radius(0.4, 4) == pytest.approx(0.1, abs=TIGHT)


def test_evaluate_conditions_readings_by_hand():
    spec = two_agents()
    design = theory.DesignParameters(q=1, r=1, T=2.0, delta=0.5, epsilon=0.1)
    paper = theory.evaluate_conditions(spec, design, "paper")
    assert (paper.T, paper.delta) == (1.0, 0.25)
    assert paper.decay_rate == pytest.approx(2.0, abs=TIGHT)
    assert paper.beta == pytest.approx(0.5, abs=TIGHT)
    # consistent: sigma = alpha_hat t with alpha_hat = 1 -> nothing changes
    cons = theory.evaluate_conditions(spec, design, "consistent")
    assert (cons.T, cons.delta) == pytest.approx((2.0, 0.5), abs=TIGHT)
    assert cons.decay_rate == pytest.approx(2.0, abs=TIGHT)
    # an override of beta, gamma is used as given
    over = theory.evaluate_conditions(spec, design, "paper", beta=0.1,
                                      gamma=0.2)
    assert over.beta == 0.1 and over.gamma_k == pytest.approx(
        0.2 * 3 / math.sqrt(2.5), abs=TIGHT)


def test_time_scaling_homogeneity():
    spec = two_agents(A=[[4.0, 2.0], [0.0, 0.0]], B=[[[4.0]], [[4.0]]],
                      K=[[[3.0]], [[1.0]]])
    f = theory.lipschitz_constants(spec).alpha_hat
    assert f == pytest.approx(4.0, abs=TIGHT)
    scaled = theory.time_scaled(spec, f)
    np.testing.assert_allclose(theory.lyapunov_matrices(scaled),
                               theory.lyapunov_matrices(spec), rtol=1e-12)
    assert theory.decay_rate(scaled) == pytest.approx(
        theory.decay_rate(spec) / f, rel=1e-12)
    assert theory.constant_c(scaled).value == pytest.approx(
        theory.constant_c(spec).value / f, rel=1e-12)
    Ls, L = theory.lipschitz_constants(scaled), theory.lipschitz_constants(spec)
    assert Ls.alpha_hat == pytest.approx(1.0, abs=TIGHT)
    assert (Ls.beta, Ls.gamma) == pytest.approx((L.beta, L.gamma), rel=1e-12)


# --------------------------------------------------------------------------- #
# Lemma 1
# --------------------------------------------------------------------------- #
def test_lemma1_input_by_hand():
    spec = two_agents()
    np.testing.assert_allclose(theory.input_bound(spec, 1.0)[:, 0],
                               [3 / math.sqrt(2.5), 1 / math.sqrt(2)],
                               atol=TIGHT)
    assert theory.largest_epsilon_input(spec, 2.0) == pytest.approx(
        2 * math.sqrt(2.5) / 3, abs=TIGHT)
    eps_max = math.sqrt(2.5) / 3
    assert theory.lemma1_input(spec, 0.999 * eps_max).holds
    assert not theory.lemma1_input(spec, 1.001 * eps_max).holds


def test_lemma1_input_matches_sampling():
    # the closed form is the max of |K_i z_i| on the boundary of Omega_eps
    spec = two_agents()
    P = scipy.linalg.block_diag(*theory.lyapunov_matrices(spec))
    rng = np.random.default_rng(1)
    w = rng.standard_normal((20000, 2))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    z = 0.3 * w @ np.linalg.inv(np.linalg.cholesky(P))
    u = np.abs(z * np.array([3.0, 1.0]))
    bound = theory.input_bound(spec, 0.3)[:, 0]
    assert np.all(u.max(axis=0) <= bound * (1 + 1e-12))
    # sampling 20000 boundary points of a 2-D ellipse gets within 1e-4
    np.testing.assert_allclose(u.max(axis=0), bound, rtol=1e-4)


def test_lemma1_invariance_by_hand():
    spec = two_agents()
    g = remainder_field(spec)
    # rho(eps) = eps / sqrt(2.5); the optimiser attains it to 1e-8
    for eps in (0.1, 0.5):
        est = theory.remainder_ratio(spec, g, eps)
        assert est.value == pytest.approx(eps / math.sqrt(2.5), rel=1e-8)
        assert est.sampled <= est.value + 1e-15
    res = theory.lemma1_invariance(spec, g, 0.3)
    assert res.holds and res.remainder_bound == pytest.approx(0.2, abs=TIGHT)
    assert res.mu_c == pytest.approx(3 - math.sqrt(1.3125), abs=1e-12)
    assert res.guaranteed_rate > 0 and res.rate_holds
    assert not theory.lemma1_invariance(spec, g, 0.33).holds
    # bisection tolerance 1e-6 on eps
    eps_rem = theory.largest_epsilon_invariant(spec, g, tol=1e-6)
    assert eps_rem == pytest.approx(0.2 * math.sqrt(2.5), abs=2e-6)
    # the remainder test implies the direct test with decay 1/2 - 2/10
    eps_rate = theory.largest_epsilon_invariant(spec, g, "rate", decay=0.3,
                                                tol=1e-4)
    assert eps_rate >= eps_rem


def test_lyapunov_rate_linear_is_mu_c():
    spec = two_agents()
    est = theory.lyapunov_rate(spec, lambda z: z @ spec.A_c.T, 1.0, decay=0.0)
    assert est.value == pytest.approx(-(3 - math.sqrt(1.3125)), abs=1e-8)


def test_closed_loop_shape_checked():
    spec = two_agents()
    with pytest.raises(ValueError, match="closed_loop"):
        theory.remainder_ratio(spec, lambda z: z[:, :1], 0.1)
    with pytest.raises(TypeError, match="closed_loop"):
        theory.remainder_ratio(spec, "not callable", 0.1)


# --------------------------------------------------------------------------- #
# generic properties
# --------------------------------------------------------------------------- #
def random_spec(seed, lyapunov="paper", n_agents=3, n=2):
    rng = np.random.default_rng(seed)
    A = 0.3 * rng.standard_normal((n_agents * n, n_agents * n))
    B = rng.standard_normal((n_agents, n, 1))
    # Ackermann's formula places the poles of A_ii - B_i K_i at -(1+i), -(2+i):
    # K_i = [0 1] C_i^{-1} phi(A_ii), C_i = [B_i, A_ii B_i]
    K = np.empty((n_agents, 1, n))
    for i in range(n_agents):
        Aii = A[i * n:(i + 1) * n, i * n:(i + 1) * n]
        ctrb = np.hstack([B[i], Aii @ B[i]])
        c = np.poly([-1.0 - i, -2.0 - i])
        phi = c[0] * Aii @ Aii + c[1] * Aii + c[2] * np.eye(n)
        K[i] = np.array([[0.0, 1.0]]) @ np.linalg.solve(ctrb, phi)
    M = rng.standard_normal((n_agents, n, n))
    Q = M @ np.swapaxes(M, 1, 2) + np.eye(n)
    return theory.CoupledLinearSpec(A=A, B=B, K=K, Q=Q, R=[[0.5]],
                                    n_agents=n_agents, lyapunov=lyapunov)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("lyapunov", ["paper", "transposed"])
def test_lyapunov_residual_and_identities(seed, lyapunov):
    spec = random_spec(seed, lyapunov)
    P, Qh = theory.lyapunov_matrices(spec), theory.q_hat(spec)
    blocks = theory.split_blocks(spec.A_d, spec.n_agents)
    for i in range(spec.n_agents):
        Ad = blocks[i, i]
        res = P[i] @ Ad + Ad.T @ P[i] if lyapunov == "paper" \
            else Ad @ P[i] + P[i] @ Ad.T
        # residual relative to |Qhat|: solver accuracy ~1e-12
        np.testing.assert_allclose(res, -Qh[i], atol=1e-9 * np.abs(Qh[i]).max())
        assert np.all(np.linalg.eigvalsh(P[i]) > 0)
    # the first term of c is lambda/10 (identity used by NOTES.md)
    assert theory.constant_c(spec).decay_term == pytest.approx(
        theory.decay_rate(spec) / 10, rel=1e-9)


# --------------------------------------------------------------------------- #
# bad input
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("override, exc, match", [
    (dict(A=np.zeros((2, 3))), ValueError, "A must be a square"),
    (dict(A=np.zeros((3, 3))), ValueError, "not divisible by n_agents"),
    (dict(B=np.ones((2, 2, 1))), ValueError, "B must have shape"),
    (dict(K=np.ones((3, 1, 1))), ValueError, "K must have shape"),
    (dict(Q=[[[1.0, 0.0]], [[1.0, 0.0]]]), ValueError, "Q must have shape"),
    (dict(Q=[[[1.0]], [[-1.0]]]), ValueError, r"Q\[1\] must be positive"),
    (dict(R=[[0.0]]), ValueError, r"R\[0\] must be positive definite"),
    (dict(K=[[[0.5]], [[1.0]]]), ValueError, r"A_d\[0\].*Hurwitz"),
    (dict(feedback_sign=1), ValueError, "Hurwitz"),
    (dict(feedback_sign=0), ValueError, "feedback_sign"),
    (dict(lyapunov="other"), ValueError, "lyapunov"),
    (dict(A="abc"), TypeError, "A must be a real numeric array"),
    (dict(A=[[np.nan, 0.0], [0.0, 0.0]]), ValueError, "A must be finite"),
    (dict(n_agents=2.0), TypeError, "n_agents must be a positive integer"),
    (dict(n_agents=0), ValueError, "n_agents"),
])
def test_spec_rejects_bad_input(override, exc, match):
    with pytest.raises(exc, match=match):
        two_agents(**override)


def test_spec_rejects_non_symmetric_q():
    with pytest.raises(ValueError, match=r"Q\[0\] must be symmetric"):
        theory.CoupledLinearSpec(A=np.zeros((2, 2)), B=[[0.0], [1.0]],
                                 K=[[1.0, 2.0]], Q=[[1.0, 0.5], [0.0, 1.0]],
                                 R=1.0, n_agents=1)


def test_spec_rejects_indefinite_q_2x2():
    with pytest.raises(ValueError, match="positive definite"):
        theory.CoupledLinearSpec(A=np.zeros((2, 2)), B=[[0.0], [1.0]],
                                 K=[[1.0, 2.0]], Q=[[1.0, 2.0], [2.0, 1.0]],
                                 R=1.0, n_agents=1)


@pytest.mark.parametrize("override, exc, match", [
    (dict(q=0), ValueError, "q must be a positive integer"),
    (dict(q=2.5), TypeError, "q must be a positive integer"),
    (dict(q=True), TypeError, "q must be a positive integer"),
    (dict(r=-1), ValueError, "r must be a positive integer"),
    (dict(r="6"), TypeError, "r must be a positive integer"),
    (dict(delta=7.0), ValueError, "delta must satisfy"),
    (dict(delta=0.0), ValueError, "delta must be a positive"),
    (dict(T=-1.0), ValueError, "T must be a positive"),
    (dict(epsilon=0.0), ValueError, "epsilon"),
])
def test_design_rejects_bad_input(override, exc, match):
    data = dict(q=90, r=6, T=6.0, delta=0.15, epsilon=0.2)
    data.update(override)
    with pytest.raises(exc, match=match):
        theory.DesignParameters(**data)


def test_functions_reject_bad_input():
    with pytest.raises(ValueError, match="delta must satisfy"):
        theory.condition13(T=1.0, delta=2.0, q=1)
    with pytest.raises(ValueError, match="delta must satisfy"):
        theory.condition12(0.1, 0.5, T=1.0, delta=2.0, r=1)
    with pytest.raises(TypeError, match="q must be a positive integer"):
        theory.condition11(1.0, 1.0, 0.5, q=1.5, r=1, delta=0.1, n_agents=2)
    with pytest.raises(ValueError, match="weight"):
        theory.assumption3(two_agents(), weight="R")
    with pytest.raises(ValueError, match="norm"):
        theory.lipschitz_constants(two_agents(), norm="inf")
    with pytest.raises(ValueError, match="time_scaling"):
        theory.evaluate_conditions(
            two_agents(), theory.DesignParameters(1, 1, 1.0, 0.1, 0.1), "none")
    with pytest.raises(TypeError, match="spec must be a CoupledLinearSpec"):
        theory.decay_rate("spec")
    with pytest.raises(ValueError, match="B must be a stack"):
        theory.closed_loop_matrices(np.eye(2), np.ones((2, 1)), [[1.0]])
    with pytest.raises(ValueError, match="A must have shape"):
        theory.closed_loop_matrices(np.eye(3), np.ones((2, 1, 1)), [[1.0]])


def test_spec_arrays_are_read_only():
    spec = two_agents()
    with pytest.raises(ValueError):
        spec.A[0, 0] = 5.0
