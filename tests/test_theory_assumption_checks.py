"""ntgpy.theory.check_assumptions (Assumptions 2 and 3 per distinct agent block) by hand.

Three scalar agents, u_i = -k_i z_i, agent 0 uncoupled, agents 1 and 2 identical and
coupled symmetrically:

    A = [[1, 0, 0], [0, 0, 0.2], [0, 0.2, 0]],  B_i = 1,  k = (3, 1, 1),  Q = (1, 3, 3),  R = 1
    A_d = diag(1 - 3, -1, -1) = diag(-2, -1, -1);  Qhat = (10, 4, 4);
    p = Qhat/(2|A_di|) = (2.5, 2, 2)
    A_c = diag(-2) (+) [[-1, 0.2], [0.2, -1]]: eigenvalues -2, -0.8, -1.2, so max Re = -0.8
    P^-1/2 (P A_c + A_c^T P) P^-1/2 = diag(-4) (+) [[-2, 0.4], [0.4, -2]] (agents 1, 2 share
        p = 2): largest eigenvalue -1.6, bound -0.8 (equal to max Re: P^1/2 A_c P^-1/2 is
        symmetric here)
    Assumption 3, W = Qhat: diag(-5) (+) [[-2, 0.8], [0.8, -2]], max -1.2
                  W = Q:    diag(-0.5) (+) [[-1.5, 0.8], [0.8, -1.5]], max -0.5
"""

import json

import numpy as np
import pytest

from ntgpy import theory

TIGHT = 1e-12   # closed forms on 3x3 data; eigen/Lyapunov rounding is ~1e-15


def three_agents(A=((1.0, 0.0, 0.0), (0.0, 0.0, 0.2), (0.0, 0.2, 0.0))):
    return theory.CoupledLinearSpec(A=A, B=[[1.0]], K=[[[3.0]], [[1.0]], [[1.0]]],
                                    Q=[[[1.0]], [[3.0]], [[3.0]]], R=1.0, n_agents=3)


def test_check_assumptions_by_hand():
    c = theory.check_assumptions(three_agents())
    assert c.n_agents == 3 and c.lyapunov == "paper"
    assert [b.agents for b in c.blocks] == [(0,), (1, 2)]
    b0, b1 = c.blocks
    assert b0.A_ii.tolist() == [[1.0]] and b1.A_ii.tolist() == [[0.0]]
    assert b0.A_di.tolist() == [[-2.0]] and b1.A_di.tolist() == [[-1.0]]
    assert b0.eig_Ad.tolist() == [-2.0] and b1.max_real_eig_Ad == -1.0
    assert b0.P[0, 0] == pytest.approx(2.5, abs=TIGHT)
    assert b1.P[0, 0] == pytest.approx(2.0, abs=TIGHT)
    assert c.max_real_eig_Ad == -1.0
    assert c.max_real_eig_Ac == pytest.approx(-0.8, abs=TIGHT)
    assert c.Ac_lyapunov_bound == pytest.approx(-0.8, abs=TIGHT)
    assert c.assumption2_holds is True
    assert c.assumption3_max_eig["Qhat"] == pytest.approx(-1.2, abs=TIGHT)
    assert c.assumption3_max_eig["Q"] == pytest.approx(-0.5, abs=TIGHT)
    assert c.assumption3_holds


def test_lyapunov_bound_alone_beyond_the_dense_limit():
    c = theory.check_assumptions(three_agents(), dense_eig_max_agents=2)
    assert c.max_real_eig_Ac is None
    assert c.Ac_lyapunov_bound == pytest.approx(-0.8, abs=TIGHT)
    assert c.assumption2_holds is True


def two_agents(a12, a21):
    # A_ii = 0, k = 1, Q = R = 1: A_di = -1, Qhat = 2, p = 1, A_c = [[-1, a12], [a21, -1]]
    return theory.CoupledLinearSpec(A=[[0.0, a12], [a21, 0.0]], B=[[1.0]], K=[[1.0]],
                                    Q=[[1.0]], R=1.0, n_agents=2)


def test_bound_undecided_and_dense_verdicts():
    # one-way coupling 10: A_c Hurwitz (eigenvalues -1, -1) but the symmetric part
    # [[-1, 5], [5, -1]] has eigenvalue 4, so the bound cannot decide
    spec = two_agents(10.0, 0.0)
    dense = theory.check_assumptions(spec)
    assert dense.max_real_eig_Ac == pytest.approx(-1.0, abs=1e-7)   # defective: ~sqrt(eps)
    assert dense.Ac_lyapunov_bound == pytest.approx(4.0, abs=TIGHT)
    assert dense.assumption2_holds is True
    assert theory.check_assumptions(spec, dense_eig_max_agents=1).assumption2_holds is None
    # symmetric coupling 10: eigenvalues -1 +- 10, A_c unstable; bound = 9 exactly
    unstable = theory.check_assumptions(two_agents(10.0, 10.0))
    assert unstable.max_real_eig_Ac == pytest.approx(9.0, abs=TIGHT)
    assert unstable.Ac_lyapunov_bound == pytest.approx(9.0, abs=TIGHT)
    assert unstable.assumption2_holds is False
    assert not unstable.assumption3_holds   # P A_o + A_o^T P - Qhat/2 = [[-1, 20], [20, -1]]
    assert unstable.assumption3_max_eig["Qhat"] == pytest.approx(19.0, abs=TIGHT)


def test_agrees_with_the_dense_functions_on_random_data():
    rng = np.random.default_rng(3)
    n_agents, n = 5, 2
    # double integrators, A_di close to [[0, 1], [-2, -3]] (eigenvalues -1, -2)
    A = 0.1 * rng.standard_normal((n_agents * n, n_agents * n)) \
        + np.kron(np.eye(n_agents), [[0.0, 1.0], [0.0, 0.0]])
    spec = theory.CoupledLinearSpec(A=A, B=[[0.0], [1.0]], K=[[2.0, 3.0]],
                                    Q=np.diag([1.0, 2.0]), R=0.5, n_agents=n_agents)
    c = theory.check_assumptions(spec)
    a2 = theory.assumption2(spec.A, spec.B, spec.K)
    assert c.max_real_eig_Ac == a2.max_real_Ac
    assert c.max_real_eig_Ad == a2.max_real_Ad.max()
    assert c.Ac_lyapunov_bound >= c.max_real_eig_Ac
    assert c.Ac_lyapunov_bound == -0.5 * theory.closed_loop_decay_rate(spec)
    for w in ("Qhat", "Q"):
        assert c.assumption3_max_eig[w] == theory.assumption3(spec, w).max_eig
    assert len(c.blocks) == n_agents                       # random A_ii all differ
    P = theory.lyapunov_matrices(spec)
    for b in c.blocks:
        np.testing.assert_array_equal(b.P, P[b.agents[0]])


def test_as_dict_is_json():
    d = theory.check_assumptions(three_agents()).as_dict()
    back = json.loads(json.dumps(d))
    assert back["assumption2"]["blocks"][1]["count"] == 2
    assert back["assumption2"]["blocks"][0]["eig_Ad"] == [[-2.0, 0.0]]
    assert back["assumption3"]["Q"]["holds"] is True


def test_rejects_bad_input():
    with pytest.raises(TypeError, match="spec must be a CoupledLinearSpec"):
        theory.check_assumptions(np.eye(2))
    with pytest.raises(ValueError, match="dense_eig_max_agents"):
        theory.check_assumptions(three_agents(), dense_eig_max_agents=0)
