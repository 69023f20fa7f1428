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
from ntgpy.models import walking_robot as wr

ROOT = pathlib.Path(__file__).resolve().parents[2]


def half_unit(printed):
    """Half a unit of the last printed digit of a number string: "0.025" -> 5e-4."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return 0.5 * 10.0 ** (-decimals)


def matches(computed, printed):
    return abs(computed - float(printed)) <= half_unit(printed) + 1e-12


@pytest.fixture(scope="module")
def spec():
    return wr.paper_spec("paper")


@pytest.fixture(scope="module")
def spec_t():
    return wr.paper_spec("transposed")


@pytest.fixture(scope="module")
def design():
    return wr.paper_design()


# --------------------------------------------------------------------------- #
# eigenvalues, P, Assumption 3
# --------------------------------------------------------------------------- #
def test_eigenvalues_of_the_linearisation():
    lin = wr.linearization()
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
    lin = wr.linearization()
    r = theory.assumption2(lin.A, lin.B_blocks, wr.PAPER.gains(), +1)
    assert not r.holds and r.max_real_Ac > 4.0        # 5.84: erratum 1


def test_lyapunov_matrices_as_in_notes(spec):
    # NOTES.md prints P to 3 decimals: +-5e-4
    P = theory.lyapunov_matrices(spec)
    np.testing.assert_allclose(P[0], [[33.302, 3.402], [3.402, 3.809]],
                               atol=5e-4)
    for i in (1, 2):
        np.testing.assert_allclose(P[i], [[34.435, 2.533], [2.533, 3.841]],
                                   atol=5e-4)


def test_assumption3_readings(spec, spec_t):
    # published "-11" (+-0.5): only the transposed Lyapunov equation with
    # Qhat/2 reproduces it; the paper's own P gives -14.93 (Qhat/2) / -14.16 (Q/2)
    assert matches(theory.assumption3(spec_t).max_eig, "-11")
    assert not matches(theory.assumption3(spec).max_eig, "-11")
    assert theory.assumption3(spec).max_eig == pytest.approx(-14.928, abs=5e-4)
    assert theory.assumption3(spec, "Q").max_eig == pytest.approx(-14.156,
                                                                  abs=5e-4)
    assert not matches(theory.assumption3(spec_t, "Q").max_eig, "-11")  # -10.13
    # "Assumption 3 is satisfied" holds in every reading
    for s in (spec, spec_t):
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
    g = wr.closed_loop_vector_field()
    r = theory.lemma1_invariance(spec, g, 0.2)
    assert r.holds and r.rate_holds and r.guaranteed_rate > 0
    assert r.remainder.value < r.remainder_bound
    # cross-check of the two supremum estimates: sampling never beats the
    # optimiser by more than its own noise
    assert r.remainder.optimised >= 0.95 * r.remainder.sampled


def test_lemma1_largest_invariant_eps(spec):
    g = wr.closed_loop_vector_field()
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
    ("lipschitz_alpha", "exact"), ("lipschitz_alpha", "not reproduced"),
    ("lipschitz_alpha", "not reproduced"),
    ("lipschitz_beta", "exact"), ("lipschitz_beta", "exact"),
    ("lipschitz_gamma", "exact"), ("lipschitz_gamma", "not reproduced"),
    ("beta", "exact"), ("beta", "not reproduced"),
    ("gamma", "exact"), ("gamma", "not reproduced"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("lambda_min", "consistent"), ("c", "consistent"),
    ("gamma_K", "consistent"), ("gamma_K", "consistent"),
    ("gamma_K", "consistent"),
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
    ("cond12_lhs", "not reproduced"),
    ("cond13", "consistent"), ("cond13", "consistent"),
    ("a", "exact"), ("b", "exact"),
    ("epsilon_max_u", "consistent"), ("epsilon_max_u", "consistent"),
    ("epsilon_max_u", "consistent"), ("epsilon_max_u", "consistent"),
    ("epsilon_invariant", "consistent"), ("epsilon_invariant", "consistent"),
    ("epsilon_invariant", "consistent"),
    ("epsilon_invariant", "not reproduced"),
    ("terminal_radius", "consistent"),
    ("ncoef_agent", "exact"), ("ncoef_central", "exact"),
    ("theta1_amplitude", "exact"), ("theta1_amplitude", "approximate"),
    ("theta1_amplitude", "exact"), ("theta1_amplitude", "exact"),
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


def test_write_outputs(rows, script, tmp_path):
    script.write(rows, tmp_path)
    data = json.loads((tmp_path / "conditions.json").read_text())
    assert data == json.loads(json.dumps(rows))
    md = (tmp_path / "conditions.md").read_text()
    assert md.count("\n| ") == len(rows) + 1           # header + one per row
