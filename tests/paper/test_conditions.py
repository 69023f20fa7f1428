"""Published Section V numbers vs ntgpy, and the rows of paper/conditions.py.

Tolerances follow the printed precision: a published "-1.1" is matched when
|computed - (-1.1)| <= 0.05 (half a unit of the last printed digit).  Where
the paper and the computation disagree, the disagreement itself is asserted
(computed value outside that tolerance), so a silent change is caught.
"""

import importlib.util
import json
import math
import pathlib

import numpy as np
import pytest

from ntgpy import theory
from ntgpy.models import walking_robot_linear as wl

ROOT = pathlib.Path(__file__).resolve().parents[2]


def half_unit(printed):
    """Half a unit of the last printed digit of a number string: "0.025" -> 5e-4."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return 0.5 * 10.0 ** (-decimals)


def matches(computed, printed):
    return abs(computed - float(printed)) <= half_unit(printed) + 1e-12


@pytest.fixture(scope="module")
def spec():
    return wl.paper_spec("paper")


@pytest.fixture(scope="module")
def spec_t():
    return wl.paper_spec("transposed")


@pytest.fixture(scope="module")
def design():
    return wl.paper_design()


# --------------------------------------------------------------------------- #
# eigenvalues, P, Assumption 3
# --------------------------------------------------------------------------- #
def test_eigenvalues_of_the_linearisation():
    lin = wl.linearization()
    e11 = np.linalg.eigvals(lin.block(0, 0))
    assert all(matches(e.real, "0.05") and matches(abs(e.imag), "1")
               for e in e11)                                 # "0.05 +- j"
    for i in (1, 2):
        e = np.linalg.eigvals(lin.block(i, i))
        assert all(matches(v.real, "0.055") and matches(abs(v.imag), "2")
                   for v in e)                               # "0.055 +- 2j"


def test_eig_Ac_under_u_minus_Kz(spec):
    eig = np.linalg.eigvals(spec.A_c)
    real = sorted(e.real for e in eig if abs(e.imag) < 1e-12)
    cplx = [e for e in eig if e.imag > 1e-12]
    for c, p in zip(real, ["-4.1", "-3", "-2", "-1.1"]):
        assert matches(c, p), (c, p)
    assert len(cplx) == 1
    assert matches(cplx[0].real, "-2.4") and matches(cplx[0].imag, "0.5")


def test_eig_Ac_under_printed_u_plus_Kz_is_unstable():
    lin = wl.linearization()
    r = theory.assumption2(lin.A, lin.B_blocks, wl.PAPER.gains(), +1)
    assert not r.holds and r.max_real_Ac > 4.0        # 5.84: erratum 1


def test_assumption2_needs_A_c_stable_not_only_A_d():
    # with the coupling scaled by 30 each A_di stays Hurwitz but A_c does not
    # (largest real part of eig A_c measured +0.505, of the A_di -0.995): Assumption 2 fails
    # on A_c alone.  Margins of +-0.1 around the measured values
    lin = wl.linearization(coupling=30.0)
    r = theory.assumption2(lin.A, lin.B_blocks, wl.PAPER.gains(), -1)
    assert np.all(r.max_real_Ad < -0.1) and r.max_real_Ac > 0.1
    assert not r.holds


def test_lyapunov_matrices_as_in_notes(spec):
    # NOTES.md prints P to 3 decimals: +-5e-4
    P = theory.lyapunov_matrices(spec)
    np.testing.assert_allclose(P[0], [[33.302, 3.402], [3.402, 3.809]],
                               atol=5e-4)
    for i in (1, 2):
        np.testing.assert_allclose(P[i], [[34.435, 2.533], [2.533, 3.841]],
                                   atol=5e-4)


def test_assumption3_readings(spec, spec_t):
    # published "-11" (+-0.5): the transposed Lyapunov equation with W = Qhat
    # gives -10.905; the paper's own P gives -14.93 (W = Qhat) / -14.16 (W = Q)
    assert matches(theory.assumption3(spec_t).max_eig, "-11")
    assert not matches(theory.assumption3(spec).max_eig, "-11")
    assert theory.assumption3(spec).max_eig == pytest.approx(-14.928, abs=5e-4)
    assert theory.assumption3(spec, "Q").max_eig == pytest.approx(-14.156,
                                                                  abs=5e-4)
    assert not matches(theory.assumption3(spec_t, "Q").max_eig, "-11")  # -10.13
    # ... and -11.369 when A_o is multiplied by T = 6 (P unchanged): -11 does not
    # single out the transposed P.  Measured -11.36902; +-5e-4 is the 3-decimal print
    script = load_script("conditions")
    spec_6 = script._coupling_times(spec, 6.0)
    np.testing.assert_allclose(spec_6.A_o, 6.0 * spec.A_o, rtol=0, atol=1e-15)
    np.testing.assert_allclose(theory.lyapunov_matrices(spec_6),
                               theory.lyapunov_matrices(spec), rtol=1e-13)
    assert theory.assumption3(spec_6).max_eig == pytest.approx(-11.369, abs=5e-4)
    assert matches(theory.assumption3(spec_6).max_eig, "-11")
    # "Assumption 3 is satisfied" holds in every reading
    for s in (spec, spec_t, spec_6):
        for w in ("Qhat", "Q"):
            assert theory.assumption3(s, w).holds


# --------------------------------------------------------------------------- #
# Assumption 5 and the normalised constants
# --------------------------------------------------------------------------- #
def test_lipschitz_constants(spec):
    L = theory.lipschitz_constants(spec)
    assert matches(L.alpha_hat, "4") and matches(L.beta_hat, "0.1") \
        and matches(L.gamma_hat, "1")
    assert matches(L.beta, "0.025") and matches(L.gamma, "0.25")
    # the P-norm reading does not give 4 and 1
    LP = theory.lipschitz_constants(spec, "P")
    assert not matches(LP.alpha_hat, "4") and not matches(LP.gamma_hat, "1")
    assert (LP.alpha_hat, LP.beta_hat, LP.gamma_hat) == pytest.approx(
        (3.225, 0.1025, 1.960), abs=5e-4)


def test_transposed_P_is_not_a_lyapunov_function_for_A_d(spec, spec_t):
    # Section III: P A_d + A_d^T P = -Qhat.  The paper's P satisfies it (residual at
    # rounding level, measured ~1e-14; 1e-10 allows for the 2x2 solves); the
    # transposed P gives an indefinite matrix: agent 1's block has eigenvalues
    # -209.831 and +145.726, agents 2-3 -249.251 and +186.351 (+-5e-4, 3 decimals)
    script = load_script("conditions")
    eig_p, _ = script._lyapunov_decrease_eigs(spec)
    qhat = np.linalg.eigvalsh(theory.block_diag(theory.q_hat(spec)))
    np.testing.assert_allclose(eig_p, -qhat[::-1], atol=1e-10)
    eig_t, blocks = script._lyapunov_decrease_eigs(spec_t)
    np.testing.assert_allclose(blocks[0], [-209.831, 145.726], atol=5e-4)
    for i in (1, 2):
        np.testing.assert_allclose(blocks[i], [-249.251, 186.351], atol=5e-4)
    assert eig_t[-1] > 0 > eig_t[0]


def test_theorem1_constants_as_in_notes(spec):
    # NOTES.md: lambda = 0.88131, c = 0.08813 + 0.10252 (5 decimals: +-5e-6)
    assert theory.decay_rate(spec) == pytest.approx(0.88131, abs=5e-6)
    c = theory.constant_c(spec)
    assert c.decay_term == pytest.approx(0.08813, abs=5e-6)
    assert c.coupling_term == pytest.approx(0.10252, abs=5e-6)
    # gamma_K = gamma * 2.7235 (4 decimals): with the printed gamma = 1/4
    assert theory.gamma_k(spec, 0.25) == pytest.approx(0.25 * 2.7235,
                                                       abs=0.25 * 5e-5)


# --------------------------------------------------------------------------- #
# conditions (11)-(13), constants (9)-(10)
# --------------------------------------------------------------------------- #
def test_condition11_paper_reading(spec, design):
    r = theory.evaluate_conditions(spec, design, "paper")
    assert (r.T, r.delta) == pytest.approx((1.0, 0.025), abs=1e-15)
    assert matches(r.condition11.lower, "0.025")          # 0.025076
    # published upper bound "0.028": R = 0.02852 rounds to 0.029 and the largest
    # delta 0.02725 to 0.027 -- neither matches its printed precision
    assert r.condition11.upper_rhs == pytest.approx(0.028524, abs=5e-7)
    assert r.condition11.delta_max == pytest.approx(0.027248, abs=5e-7)
    assert not matches(r.condition11.upper_rhs, "0.028")
    assert not matches(r.condition11.delta_max, "0.028")
    assert r.condition11.feasible
    # erratum 5: the chosen delta = 0.025 is below the unrounded lower bound
    assert not r.condition11.lower_holds
    assert r.condition11.lower / 0.025 - 1 == pytest.approx(0.003, abs=5e-4)


def test_condition12_readings(spec, spec_t, design):
    printed = dict(beta=0.025, gamma=0.25)
    paper = theory.evaluate_conditions(spec, design, "paper", **printed)
    trans = theory.evaluate_conditions(spec_t, design, "paper", **printed)
    trans_computed = theory.evaluate_conditions(spec_t, design, "paper")
    # published 0.997: only the transposed P with the printed beta, gamma
    assert matches(trans.condition12.lhs, "0.997")           # 0.99689
    assert not matches(trans_computed.condition12.lhs, "0.997")   # 0.99648
    assert not matches(paper.condition12.lhs, "0.997")       # 0.99285
    assert paper.condition12.lhs == pytest.approx(0.99285, abs=5e-6)
    assert all(r.condition12.holds for r in (paper, trans, trans_computed))
    # the transposed P makes (11) infeasible: 0.0259 > 0.0206
    assert not trans.condition11.feasible


def test_condition12_in_the_P_norm_is_violated(spec, design):
    # Section V states the Lipschitz bound in the P-norm: beta_hat = 0.10252,
    # gamma_hat = 1.95989 there.  Normalised by the printed 4: (12) = 1.03463;
    # by the computed alpha_hat = 3.22498: 1.29381.  Both > 1 by far more than the
    # tolerance (+-5e-5, a tenth of the last digit quoted in the report)
    LP = theory.lipschitz_constants(spec, "P")
    by4 = theory.evaluate_conditions(spec, design, "paper", beta=LP.beta_hat / 4,
                                     gamma=LP.gamma_hat / 4)
    byP = theory.evaluate_conditions(spec, design, "paper", lipschitz_norm="P")
    assert by4.condition12.lhs == pytest.approx(1.03463, abs=5e-5)
    assert byP.condition12.lhs == pytest.approx(1.29381, abs=5e-5)
    assert not by4.condition12.holds and not byP.condition12.holds


def test_gamma_K_bound_gives_0997_with_the_paper_P(spec, design):
    # gamma ||K||_2 / sqrt(lambda_min(P)) with gamma = 0.25: 0.25 * 6.40703 /
    # sqrt(3.42162) = 0.86593 (measured; +-5e-5), an upper bound of gamma_K =
    # 0.68087; with it (12) = 0.99745, which prints as the published 0.997
    script = load_script("conditions")
    bound = script._gamma_k_bound(spec, 0.25)
    assert bound == pytest.approx(0.86593, abs=5e-5)
    assert bound >= theory.gamma_k(spec, 0.25)
    lhs = theory.condition12(0.025, bound, 1.0, 0.025, 6).lhs
    assert lhs == pytest.approx(0.99745, abs=5e-6)
    assert matches(lhs, "0.997")


def test_paper_problems_have_81_and_27_variables():
    # Section V: "81 variables" (centralized), "27 variables" per agent, built as
    # the paper's problems (order 6, C^2, 8 intervals on [0, 6], 121 timepts)
    from ntgpy.distributed import local_problem
    from ntgpy.models import chain_rhc as cr

    cen = cr.centralized_problem()
    assert cen.nvars == 81 and cen.timepts.size == 121
    agents = cr.coupled_agents().agents
    assert len(agents) == 3
    for agent in agents:
        prob = local_problem(agent)
        assert prob.nvars == 27 and prob.timepts.size == 121


def test_consistent_time_scaling_certifies_nothing(spec, design):
    r = theory.evaluate_conditions(spec, design, "consistent")
    assert r.T == pytest.approx(24.0, rel=1e-3)           # alpha_hat = 4.0016
    assert r.condition11.lower == pytest.approx(0.1003, abs=5e-5)
    assert r.condition11.delta_max == pytest.approx(0.0970, abs=5e-5)
    assert not r.condition11.feasible
    assert 5e11 < r.condition12.lhs < 7e11                 # "about 6e11"
    assert r.condition13.holds and not r.holds


def test_condition13_and_constants(spec, design):
    r = theory.evaluate_conditions(spec, design, "paper")
    assert r.condition13.holds
    assert r.condition13.q_bound == pytest.approx(78.0, abs=1e-9)
    # "~1e-7": order of magnitude
    assert round(math.log10(r.a)) == -7 and round(math.log10(r.b)) == -7
    assert r.a == pytest.approx(1.302e-7, abs=5e-11)
    assert r.b == pytest.approx(1.342e-7, abs=5e-11)
    assert theory.terminal_radius(0.2, 3) == pytest.approx(0.05774, abs=5e-6)


# --------------------------------------------------------------------------- #
# Lemma 1 at eps = 0.2
# --------------------------------------------------------------------------- #
def test_lemma1_input_eps_02(spec):
    r = theory.lemma1_input(spec, 0.2, 1.0)
    assert r.holds
    assert r.max_abs_u[0, 0] == pytest.approx(0.545, abs=5e-4)
    assert r.epsilon_max == pytest.approx(0.367, abs=5e-4)


def test_lemma1_invariance_eps_02(spec):
    g = wl.closed_loop_vector_field()
    r = theory.lemma1_invariance(spec, g, 0.2)
    assert r.holds and r.rate_holds and r.guaranteed_rate > 0
    assert r.remainder.value < r.remainder_bound
    # cross-check of the two supremum estimates: sampling never beats the
    # optimiser by more than its own noise
    assert r.remainder.optimised >= 0.95 * r.remainder.sampled


def test_lemma1_largest_invariant_eps(spec):
    g = wl.closed_loop_vector_field()
    eps = theory.largest_epsilon_invariant(spec, g, tol=1e-3)
    # NOTES.md: "holds up to eps ~ 0.30" (2 decimals: +-0.005)
    assert matches(eps, "0.30")


# --------------------------------------------------------------------------- #
# the script's rows
# --------------------------------------------------------------------------- #
def load_script(name):
    path = ROOT / "paper" / f"{name}.py"
    spec_ = importlib.util.spec_from_file_location(f"paper_{name}", path)
    module = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def script():
    return load_script("conditions")


@pytest.fixture(scope="module")
def rows(script):
    return script.build_rows()


# (id, status) of every row, in order: a change of any status is a change of
# what the reproduction claims and must be deliberate
EXPECTED = [
    ("eig_A11", "exact"), ("eig_A22", "exact"),
    ("eig_Ac", "exact"), ("eig_Ac", "not reproduced"),
    ("assumption3_max_eig", "not reproduced"),
    ("assumption3_max_eig", "not reproduced"),
    ("assumption3_max_eig", "exact"), ("assumption3_max_eig", "approximate"),
    ("assumption3_max_eig", "exact"), ("assumption3_max_eig", "approximate"),
    ("lyapunov_decrease", "consistent"), ("lyapunov_decrease", "not reproduced"),
    ("lipschitz_alpha", "not a bound"), ("lipschitz_alpha", "valid bound"),
    ("lipschitz_alpha", "not a bound"),
    ("lipschitz_beta", "valid bound"), ("lipschitz_beta", "not a bound"),
    ("lipschitz_gamma", "valid bound"), ("lipschitz_gamma", "not a bound"),
    ("beta", "valid bound"), ("beta", "not a bound"),
    ("gamma", "valid bound"), ("gamma", "not a bound"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("gamma_K", "consistent"), ("gamma_K", "consistent"),
    ("gamma_K", "consistent"), ("gamma_K", "consistent"),
    ("cond11_lower", "exact"), ("cond11_lower", "approximate"),
    ("cond11_lower", "not reproduced"), ("cond11_lower", "not reproduced"),
    ("cond11_upper", "approximate"), ("cond11_upper", "approximate"),
    ("cond11_upper", "consistent"),
    ("cond11_upper", "not reproduced"), ("cond11_upper", "not reproduced"),
    ("cond11_upper", "not reproduced"),
    ("cond11_upper", "not reproduced"), ("cond11_upper", "not reproduced"),
    ("cond11_upper", "not reproduced"),
    ("cond12_lhs", "approximate"), ("cond12_lhs", "approximate"),
    ("cond12_lhs", "approximate"), ("cond12_lhs", "exact"),
    ("cond12_lhs", "not reproduced"), ("cond12_lhs", "not reproduced"),
    ("cond12_lhs", "not reproduced"), ("cond12_lhs", "exact"),
    ("cond13", "consistent"), ("cond13", "consistent"),
    ("a", "exact"), ("b", "exact"),
    ("epsilon_max_u", "consistent"), ("epsilon_max_u", "consistent"),
    ("epsilon_max_u", "consistent"), ("epsilon_max_u", "consistent"),
    ("epsilon_invariant", "consistent"), ("epsilon_invariant", "consistent"),
    ("epsilon_invariant", "consistent"),
    ("epsilon_invariant", "not reproduced"),
    ("terminal_radius", "consistent"),
    ("ncoef_agent", "input"), ("ncoef_central", "input"),
    ("theta1_amplitude", "input"), ("theta1_amplitude", "approximate"),
    ("theta1_amplitude", "exact"), ("theta1_amplitude", "input"),
]


def test_rows_statuses(rows):
    assert [(r["id"], r["status"]) for r in rows] == EXPECTED


def test_rows_schema(rows, script):
    assert set(script.IDS) == {r["id"] for r in rows}
    for r in rows:
        assert set(r) == {"id", "quantity", "published", "computed", "reading",
                          "status"}
        assert r["status"] in script.STATUSES
    json.loads(json.dumps(rows))              # plain JSON numbers and lists


def test_status_rule(script):
    s = script.numeric_status
    assert s(-11.0, -10.905, 0) == "exact"
    assert s(-11.0, -10.13, 0) == "approximate"        # 8 % off
    assert s(-11.0, -14.93, 0) == "not reproduced"
    assert s(1e-7, 1.3e-7, "order") == "exact"
    assert s([[0.05, 1.0]], [[0.05, 0.9987]], (2, 0)) == "exact"
    # a published Lipschitz constant is a bound: 4 bounds 3.225, 0.1 does not
    # bound 0.10252 although it rounds to it
    b = script.bound_row
    assert b("lipschitz_alpha", "q", 4.0, 3.225, "r", 0)["status"] == "valid bound"
    assert b("lipschitz_beta", "q", 0.1, 0.1, "r", 1)["status"] == "valid bound"
    low = b("lipschitz_beta", "q", 0.1, 0.10252, "r", 1)
    assert low["status"] == "not a bound" and "exceeds it by 2.5 %" in low["reading"]
    # a restated input is "input" only when it rounds to the printed value
    assert script.input_row("ncoef_agent", "q", 27, 27, "r", 0)["status"] == "input"
    assert script.input_row("ncoef_agent", "q", 27, 28, "r", 0)["status"] == \
        "approximate"


def test_write_outputs(rows, script, tmp_path):
    script.write(rows, tmp_path)
    data = json.loads((tmp_path / "conditions.json").read_text())
    assert data == json.loads(json.dumps(rows))
    md = (tmp_path / "conditions.md").read_text()
    assert md.count("\n| ") == len(rows) + 2           # 2 headers + one per row
    inputs = md.split("## Restated inputs")[1].split("## How to read")[0]
    assert inputs.count("| input |") == sum(r["status"] == "input" for r in rows) == 4
    main = md.split("## Restated inputs")[0]
    assert "| input |" not in main
    # the notes quote the rows' numbers (generated, not typed in)
    notes = md.split("## What the readings show")[1]
    for id_, parts in (("assumption3_max_eig", ("multiplied by T", "W = Qhat")),
                       ("cond12_lhs", ("in place of gamma_K",)),
                       ("cond12_lhs", ("normalised by the printed alpha_hat = 4",)),
                       ("lipschitz_beta", ("P-norms",))):
        assert script._fmt(script.find(rows, id_, *parts)["computed"]) in notes
