"""ntgpy.theory.design: the search for a design (q, r) satisfying conditions (11)-(13).

Hand case (T = 1, delta = 0.1, gamma_K = 0, N_a = 1, lambda = 2, beta = 0.05):
    (13): T >= 8 delta = 0.8 and q + 1 >= 2 (1 - 0.1)/0.1 = 18, so q >= 17;
    (11) lower: 2 ln(1 + 1/q)/2 <= 0.1 <=> q >= 1/(e^0.1 - 1) = 9.51, so q >= 10;
    hence q = 17, and (11) upper at q = 17: 0.1 e^0.1 = 0.11052 <= (r/(r+1))/(18 c);
    (12): 0.05 * 2 (r+1) e^(1 + 0.1 * 1.05) = 0.1 (r+1) 3.0193 <= 1 <=> r <= 2.
    c = 0.3:  r = 1 gives 0.0926 (fails), r = 2 gives 0.1235 (holds) -> (17, 2);
    c = 0.25: r = 1 gives 0.1111 (holds) -> (17, 1);
    c = 0.35: r = 2 gives 0.1058 (fails), r = 3 violates (12) -> None.
"""

import itertools
import json
import pathlib

import pytest

from ntgpy import theory

ROOT = pathlib.Path(__file__).resolve().parents[1]
HAND = dict(decay_rate=2.0, gamma_k=0.0, beta=0.05, T=1.0, delta=0.1, n_agents=1)


@pytest.mark.parametrize("c, expected", [(0.25, (17, 1)), (0.3, (17, 2)), (0.35, None)])
def test_search_by_hand(c, expected):
    assert theory.find_certifying_q_r(c=c, **HAND) == expected


def test_search_by_hand_limits():
    # q_max below the q = 17 that (13) needs: nothing; r_max = 1 with c = 0.3: nothing
    assert theory.find_certifying_q_r(c=0.3, **HAND, q_max=16) is None
    assert theory.find_certifying_q_r(c=0.3, **HAND, r_max=1) is None
    # T < 8 delta: (13) fails for every q
    assert theory.find_certifying_q_r(c=0.25, **{**HAND, "delta": 0.13}) is None
    # a small lambda moves q to the lower side of (11): 2 ln(1 + 1/q)/0.5 <= 0.1, q >= 39.5
    assert theory.find_certifying_q_r(c=0.06, **{**HAND, "decay_rate": 0.5}) == (40, 1)


def _holds(k, T, delta, n_agents, q, r):
    lam, c, gk, beta = k
    return (theory.condition11(lam, c, gk, q, r, delta, n_agents).holds
            and theory.condition12(beta, gk, T, delta, r).holds
            and theory.condition13(T, delta, q).holds)


CASES = [((lam, c, gk, beta), T, delta, n)
         for lam, c, gk, beta, (T, delta), n in itertools.product(
             (0.5, 2.0, 8.0), (0.02, 0.1, 0.4), (0.0, 1.0), (0.002, 0.02),
             ((1.0, 0.1), (1.0, 0.025), (3.0, 0.2)), (1, 3))]


@pytest.mark.parametrize("k, T, delta, n_agents", CASES)
def test_search_is_the_smallest_design_by_brute_force(k, T, delta, n_agents):
    # the smallest r with any q <= 200, then the smallest q, by trying all (q, r)
    found = theory.find_certifying_q_r(*k, T, delta, n_agents, q_max=200, r_max=12)
    brute = next(((q, r) for r in range(1, 13) for q in range(1, 201)
                  if _holds(k, T, delta, n_agents, q, r)), None)
    assert found == brute


def test_condition13_bound_at_a_rounded_integer():
    # 2 (T - delta)/delta with delta = 1/214 is 426 up to rounding: the search uses (13)
    # itself, so the q it returns satisfies (13) and q - 1 does not
    delta = 1.0 / 214
    k = (18.821005268921283, 0.07982300869253857, 0.19601402850350022, 0.02821690499102386)
    q, r = theory.find_certifying_q_r(*k, 1.0, delta, 9)
    assert theory.condition13(1.0, delta, q).holds
    assert not theory.condition13(1.0, delta, q - 1).holds
    assert _holds(k, 1.0, delta, 9, q, r)


def test_find_certifying_design_by_hand():
    # see the docstring of find_certifying_design: lambda = 0.5, q >= 39.5 from (11)
    spec = theory.CoupledLinearSpec(A=[[-0.05, 0.001], [0.001, -0.05]], B=[[1.0]],
                                    K=[[0.2]], Q=[[1.0]], R=1.0, n_agents=2)
    d = theory.DesignParameters(q=1, r=1, T=2.0, delta=0.2, epsilon=0.1, u_max=2.0)
    found = theory.find_certifying_design(spec, d)
    assert (found.q, found.r) == (40, 1)
    assert (found.T, found.delta, found.epsilon, found.u_max) == (2.0, 0.2, 0.1, 2.0)
    assert theory.evaluate_conditions(spec, found).holds
    assert not theory.evaluate_conditions(spec, theory.DesignParameters(
        q=39, r=1, T=2.0, delta=0.2, epsilon=0.1)).holds
    # the consistent time scaling (sigma = alpha_hat t, alpha_hat = 0.05) shrinks delta to
    # 0.01 and lambda to 10: a different design, still certified in that reading
    cons = theory.find_certifying_design(spec, d, "consistent")
    assert theory.evaluate_conditions(spec, cons, "consistent").holds


def test_committed_coupling_study_designs_are_reproduced():
    # figures/coupling_study.json records, per (kappa, delta), the constants of Theorem 1 in
    # the paper's time scaling (T = 1) and the design the search found; exact equality
    data = json.loads((ROOT / "figures" / "coupling_study.json").read_text())
    checked = 0
    for p in data["points"]:
        c = p["theory"]["conditions_paper_design"]
        if c is None:
            continue
        found = theory.find_certifying_q_r(c["decay_rate"], c["c"], c["gamma_K"], c["beta"],
                                           1.0, c["delta_scaled"], 3, 10**6, 50)
        rec = p["theory"]["certifying_design"]
        assert found == (None if rec is None else (rec["q"], rec["r"])), (p["kappa"], p["delta"])
        checked += 1
    assert checked == 25          # 30 grid points, 5 with A_d not Hurwitz (no constants)


@pytest.mark.parametrize("kw, exc, match", [
    (dict(delta=1.5), ValueError, "delta must satisfy"),
    (dict(decay_rate=0.0), ValueError, "decay_rate"),
    (dict(gamma_k=-1.0), ValueError, "gamma_k"),
    (dict(n_agents=0), ValueError, "n_agents"),
    (dict(q_max=2.5), TypeError, "q_max"),
])
def test_search_rejects_bad_input(kw, exc, match):
    with pytest.raises(exc, match=match):
        theory.find_certifying_q_r(**{**HAND, "c": 0.3, **kw})


def test_find_certifying_design_rejects_bad_input():
    with pytest.raises(TypeError, match="spec must be a CoupledLinearSpec"):
        theory.find_certifying_design("spec", None)
