"""Section V theory checks: published numbers vs ntgpy, one row per reading.

Writes ``figures/conditions.json`` (a list of rows ``{"id", "quantity",
"published", "computed", "reading", "status"}``) and
``figures/conditions.md``, and prints the table.  All numbers come from
:mod:`ntgpy.theory` and :mod:`ntgpy.models.walking_robot`; this script only
arranges them.

Status rules
------------
``exact``
    every computed number rounds to the published one at its printed
    precision (``-1.1`` means one decimal; ``"~1e-7"`` means the order of
    magnitude);
``approximate``
    not exact, but every number within 10 % of the published one;
``not reproduced``
    otherwise, or a qualitative claim the computation contradicts;
``consistent``
    no published number (derived quantity), or a qualitative claim
    (e.g. "satisfied") that the computation confirms;
``valid bound`` / ``not a bound``
    a published Lipschitz constant (Assumption 5) is a bound, not a value to
    match: ``valid bound`` when it is >= the computed constant of that
    reading, ``not a bound`` otherwise (even if it rounds to it);
``input``
    the row restates one of the paper's inputs (an initial condition, a
    printed formula, a size we chose to match) and rounds to it: listed for
    completeness, not counted as a reproduction.

A condition-(12) row whose left-hand side exceeds 1 is ``not reproduced``
whatever its closeness to 0.997: the paper says the inequality holds.

Apart from ``theory`` calls, this script forms three small products of their
outputs (each labelled where it is used): the bound
``gamma ||K||_2 / sqrt(lambda_min(P))`` of ``gamma_K``, the matrix
``P A_d + A_d^T P`` and the linearisation with its coupling blocks times T.

Run ``python paper/conditions.py``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ntgpy import theory  # noqa: E402
from ntgpy.models import walking_robot as wr  # noqa: E402
from ntgpy.models import walking_robot_linear as wl  # noqa: E402

FIGURES = ROOT / "figures"
APPROX_REL = 0.10
STATUSES = ("exact", "approximate", "not reproduced", "consistent", "valid bound",
            "not a bound", "input")
IDS = ("eig_A11", "eig_A22", "eig_Ac", "assumption3_max_eig", "lipschitz_alpha",
       "lipschitz_beta", "lipschitz_gamma", "beta", "gamma", "lambda_min", "c",
       "gamma_K", "lyapunov_decrease", "cond11_lower", "cond11_upper", "cond12_lhs", "cond13", "a",
       "b", "epsilon_max_u", "epsilon_invariant", "terminal_radius",
       "ncoef_agent", "ncoef_central", "theta1_amplitude")


# --------------------------------------------------------------------------- #
# status of a row (presentation only)
# --------------------------------------------------------------------------- #
def _eig_list(values):
    """Eigenvalues as JSON: reals as numbers, complex as [re, im]."""
    values = np.asarray(values, dtype=complex)
    out = []
    for v in values[np.lexsort((-values.imag, -values.real))]:
        out.append(float(v.real) if abs(v.imag) < 1e-12
                   else [float(v.real), float(v.imag)])
    return out


def _as_complex(v):
    return complex(v[0], v[1]) if isinstance(v, list) else complex(v, 0.0)


def _match(published, computed):
    """Reorder ``computed`` to pair each published entry with its nearest one."""
    left = list(computed)
    out = []
    for p in published:
        k = min(range(len(left)),
                key=lambda j: abs(_as_complex(left[j]) - _as_complex(p)))
        out.append(left.pop(k))
    return out


def _rounds_to(c, p, d):
    return abs(round(c, d) - p) < 1e-9


def numeric_status(published, computed, decimals):
    """``exact``/``approximate``/``not reproduced`` for numbers (or lists of them).

    ``decimals`` is the printed number of decimals of each published entry
    (an int, or a pair for a complex entry ``[re, im]``), or ``"order"`` for
    an order-of-magnitude value such as ``~1e-7``.
    """
    pubs = published if isinstance(published, list) else [published]
    comps = computed if isinstance(computed, list) else [computed]
    decs = decimals if isinstance(decimals, list) else [decimals] * len(pubs)
    if len(comps) != len(pubs):
        return "not reproduced"
    if len(pubs) > 1:
        comps = _match(pubs, comps)
    exact, close = True, True
    for p, c, d in zip(pubs, comps, decs):
        pc, cc = _as_complex(p), _as_complex(c)
        if d == "order":
            exact &= cc.real > 0 and round(math.log10(cc.real)) == \
                round(math.log10(pc.real))
        else:
            dre, dim = d if isinstance(d, tuple) else (d, d)
            exact &= _rounds_to(cc.real, pc.real, dre) and \
                _rounds_to(cc.imag, pc.imag, dim)
        close &= abs(cc - pc) <= APPROX_REL * abs(pc)
    return "exact" if exact else "approximate" if close else "not reproduced"


def row(id_, quantity, published, computed, reading, status):
    assert id_ in IDS and status in STATUSES, (id_, status)
    return {"id": id_, "quantity": quantity, "published": published,
            "computed": computed, "reading": reading, "status": status}


def num_row(id_, quantity, published, computed, reading, decimals):
    return row(id_, quantity, published, computed, reading,
               numeric_status(published, computed, decimals))


def claim_row(id_, quantity, published, computed, reading, confirmed):
    return row(id_, quantity, published, computed, reading,
               "consistent" if confirmed else "not reproduced")


def derived_row(id_, quantity, computed, reading):
    return row(id_, quantity, None, computed, reading, "consistent")


def bound_row(id_, quantity, published, computed, reading, decimals):
    """A published Lipschitz constant: ``valid bound`` iff ``published >= computed``."""
    valid = published >= computed * (1.0 - 1e-12)
    if not valid and numeric_status(published, computed, decimals) == "exact":
        reading += (f" (rounds to the printed {_fmt(published)} but exceeds it by "
                    f"{100.0 * (computed / published - 1.0):.2g} %)")
    return row(id_, quantity, published, computed, reading,
               "valid bound" if valid else "not a bound")


def input_row(id_, quantity, published, computed, reading, decimals):
    """A restated input: ``input`` when it rounds to the published number."""
    status = numeric_status(published, computed, decimals)
    return row(id_, quantity, published, computed, reading,
               "input" if status == "exact" else status)


def cond12_row(quantity, result, reading):
    """(12): the published 0.997 "so the inequality is satisfied"; a violation is not it."""
    lhs = result.condition12.lhs
    if not result.condition12.holds:
        return row("cond12_lhs", quantity, 0.997, lhs, reading + " (violated: > 1)",
                   "not reproduced")
    return num_row("cond12_lhs", quantity, 0.997, lhs, reading, 3)


def _coupling_times(spec, factor):
    """``spec`` with its off-diagonal blocks (hence A_o; P is unchanged) times ``factor``."""
    mask = theory.block_diag(np.ones((spec.n_agents, spec.n, spec.n))).astype(bool)
    A = np.asarray(spec.A)
    return dataclasses.replace(spec, A=np.where(mask, A, factor * A))


def _gamma_k_bound(spec, gamma):
    """``gamma ||K||_2 / sqrt(lambda_min(P))``, an upper bound of gamma_K (Theorem 1)."""
    P = theory.block_diag(theory.lyapunov_matrices(spec))
    return float(gamma * np.linalg.norm(spec.K_full, 2)
                 / math.sqrt(np.linalg.eigvalsh(P)[0]))


def _lyapunov_decrease_eigs(spec):
    """Eigenvalues of ``P A_d + A_d^T P`` and of its diagonal blocks (Section III: -Qhat)."""
    P = theory.block_diag(theory.lyapunov_matrices(spec))
    M = P @ spec.A_d + spec.A_d.T @ P
    blocks = theory.split_blocks(M, spec.n_agents)
    return np.linalg.eigvalsh(M), [np.linalg.eigvalsh(blocks[i, i])
                                   for i in range(spec.n_agents)]


def _ncoef_per_agent():
    from ntgpy.bspline import BSplineBasis

    return int(BSplineBasis(np.linspace(0.0, 6.0, 9), 5, 2).ncoef)


def _limit_cycle_jacobian_norm(resp):
    """max ||df/dx||_2 over t in [30, 60] s of a 60 s open-loop run (erratum 4)."""
    late = resp.t >= 30.0
    stance = np.array([wr.gait_parameters(t) is wr.STANCE for t in resp.t])
    best = 0.0
    for params, sel in ((wr.STANCE, late & stance), (wr.SWING, late & ~stance)):
        J = np.moveaxis(wl.jacobian(resp.x[:, sel], params), -1, 0)
        best = max(best, float(np.max(np.linalg.norm(J, 2, axis=(1, 2)))))
    return best


# --------------------------------------------------------------------------- #
# the rows
# --------------------------------------------------------------------------- #
def build_rows():
    """All rows of the conditions table (list of dicts)."""
    setup = wl.PAPER
    design = wl.paper_design(setup)
    lin = wl.linearization(setup.params)
    K = setup.gains()
    spec = wl.paper_spec("paper")
    spec_t = wl.paper_spec("transposed")
    P_READ, T_READ = "paper Lyapunov eq. P A_d + A_d^T P = -Qhat", \
        "transposed Lyapunov eq. A_d P + P A_d^T = -Qhat"
    PS, CS = "paper time scaling (T -> 1, delta -> delta/T; P, Qhat, K, A_o " \
        "unscaled)", "consistent time scaling sigma = alpha_hat t"
    rows = []

    # --- eigenvalues (Section V, Assumption 2) --------------------------------
    rows.append(num_row(
        "eig_A11", "eigenvalues of A11", [[0.05, 1.0], [0.05, -1.0]],
        _eig_list(np.linalg.eigvals(lin.block(0, 0))),
        "sympy linearisation at the equilibrium (STANCE)", (2, 0)))
    e22 = np.linalg.eigvals(lin.block(1, 1))
    e33 = np.linalg.eigvals(lin.block(2, 2))
    assert np.allclose(np.sort_complex(e22), np.sort_complex(e33))
    rows.append(num_row(
        "eig_A22", "eigenvalues of A22 (= A33)", [[0.055, 2.0], [0.055, -2.0]],
        _eig_list(e22), "sympy linearisation at the equilibrium (STANCE)",
        (3, 0)))
    pub_ac = [-1.1, -4.1, -3.0, [-2.4, 0.5], [-2.4, -0.5], -2.0]
    dec_ac = [1, 1, 0, (1, 1), (1, 1), 0]
    for sign, reading in ((-1, "u = -Kz (sign erratum corrected)"),
                          (+1, "u = +Kz as printed (erratum 1: unstable)")):
        a2 = theory.assumption2(lin.A, lin.B_blocks, K, sign)
        rows.append(num_row("eig_Ac", "eigenvalues of A_c", pub_ac,
                            _eig_list(a2.eig_Ac), reading, dec_ac))

    # --- Assumption 3 ------------------------------------------------------------
    a3_weights = (("Qhat", "W = Qhat (Assumption 3 as stated: P A_o + A_o^T P <= "
                           "Qhat/2)"),
                  ("Q", "W = Q (Section V prints P A_o + A_o^T P - Q/2)"))
    spec_6 = _coupling_times(spec, setup.T)
    for s, rd in ((spec, P_READ), (spec_t, T_READ),
                  (spec_6, f"{P_READ}; A_o multiplied by T = {setup.T:g} (the coupling "
                           "of the time-scaled dynamics T F, P and Qhat unscaled)")):
        for weight, wtxt in a3_weights:
            rows.append(num_row(
                "assumption3_max_eig", "lambda_max(P A_o + A_o^T P - W/2)",
                -11.0, theory.assumption3(s, weight).max_eig,
                f"{rd}; {wtxt}", 0))
    for s, rd in ((spec, P_READ), (spec_t, T_READ)):
        eigs, blocks = _lyapunov_decrease_eigs(s)
        per_agent = "; ".join(f"agent {i + 1}: {e[0]:.4g}, {e[-1]:.4g}"
                              for i, e in enumerate(blocks))
        rows.append(claim_row(
            "lyapunov_decrease", "eigenvalues of P A_d + A_d^T P (Section III: "
            "= -Qhat, negative definite, so z^T P z is a Lyapunov function for A_d)",
            "-Qhat < 0", eigs.tolist(),
            f"{rd} (per agent block, smallest and largest: {per_agent})",
            bool(eigs[-1] < 0)))

    # --- Assumption 5 ------------------------------------------------------------
    resp60 = wr.simulate_open_loop(setup.theta0_deg, 60.0, n_points=6001)
    lip = theory.lipschitz_constants(spec, "euclidean")
    lipP = theory.lipschitz_constants(spec, "P")
    E, PN = "Euclidean norms of the linear part: ||blkdiag(A_ii)||_2, " \
        "||A_o||_2, ||B||_2", "induced P-norms of the linear part (paper P; " \
        "the norm in which Section V states the bound)"
    for id_, attr, pub, dec in (("lipschitz_alpha", "alpha_hat", 4.0, 0),
                                ("lipschitz_beta", "beta_hat", 0.1, 1),
                                ("lipschitz_gamma", "gamma_hat", 1.0, 0)):
        for L, rd in ((lip, E), (lipP, PN)):
            rows.append(bound_row(id_, f"Assumption 5 {attr}", pub,
                                  getattr(L, attr), rd, dec))
        if id_ == "lipschitz_alpha":
            rows.append(bound_row(
                id_, "Assumption 5 alpha_hat", pub,
                _limit_cycle_jacobian_norm(resp60),
                "max ||df/dx||_2 along the Fig. 1 limit cycle, t in [30, 60] "
                "s, switching gait (erratum 4)", dec))
    for id_, attr, pub, dec in (("beta", "beta", 0.025, 3),
                                ("gamma", "gamma", 0.25, 2)):
        rows.append(bound_row(id_, f"normalised {attr} = {attr}_hat/alpha_hat",
                              pub, getattr(lip, attr), E + " (any time scaling)",
                              dec))
        rows.append(bound_row(id_, f"normalised {attr} = {attr}_hat/alpha_hat",
                              pub, getattr(lipP, attr), PN, dec))

    # --- Theorem 1/2 constants and conditions --------------------------------------
    pub_bg = dict(beta=0.1 / 4.0, gamma=1.0 / 4.0)
    ev = {
        ("paper", "paper"): theory.evaluate_conditions(spec, design, "paper"),
        ("transposed", "paper"): theory.evaluate_conditions(spec_t, design,
                                                            "paper"),
        ("paper", "consistent"): theory.evaluate_conditions(spec, design,
                                                            "consistent"),
        ("paper", "paper", "printed"): theory.evaluate_conditions(
            spec, design, "paper", **pub_bg),
        ("transposed", "paper", "printed"): theory.evaluate_conditions(
            spec_t, design, "paper", **pub_bg),
        ("paper", "paper", "P"): theory.evaluate_conditions(
            spec, design, "paper", lipschitz_norm="P"),
        ("paper", "paper", "P4"): theory.evaluate_conditions(
            spec, design, "paper", beta=lipP.beta_hat / 4.0,
            gamma=lipP.gamma_hat / 4.0),
    }
    readings = {("paper", "paper"): f"{P_READ}; {PS}",
                ("transposed", "paper"): f"{T_READ}; {PS}",
                ("paper", "consistent"): f"{P_READ}; {CS}",
                ("paper", "paper", "printed"):
                    f"{P_READ}; {PS}; printed beta = 0.025, gamma = 0.25",
                ("transposed", "paper", "printed"):
                    f"{T_READ}; {PS}; printed beta = 0.025, gamma = 0.25",
                ("paper", "paper", "P"):
                    f"{P_READ}; {PS}; P-norm constants (the norm Section V states): "
                    f"beta = {lipP.beta_hat:.4g}/{lipP.alpha_hat:.4g}, gamma = "
                    f"{lipP.gamma_hat:.4g}/{lipP.alpha_hat:.4g}",
                ("paper", "paper", "P4"):
                    f"{P_READ}; {PS}; P-norm constants normalised by the printed "
                    f"alpha_hat = 4: beta = {lipP.beta_hat:.4g}/4, gamma = "
                    f"{lipP.gamma_hat:.4g}/4"}
    main3 = (("paper", "paper"), ("transposed", "paper"),
             ("paper", "consistent"))
    for key in main3:
        r = ev[key]
        rows.append(derived_row(
            "lambda_min", "lambda = min_i lambda_min(P_i^-1/2 Qhat_i P_i^-1/2)",
            r.decay_rate, readings[key]))
        rows.append(derived_row(
            "c", "c = 1/(10 lambda_max(Qhat^-1/2 P Qhat^-1/2)) + "
            "lambda_max^1/2(P^-1/2 A_o^T P A_o P^-1/2)", r.c.value,
            readings[key] + f" (terms {r.c.decay_term:.5f} + "
            f"{r.c.coupling_term:.5f})"))
    for key in (("paper", "paper"), ("paper", "paper", "printed"),
                ("transposed", "paper")):
        rows.append(derived_row(
            "gamma_K", "gamma_K = gamma lambda_max^1/2(P^-1/2 K^T K P^-1/2)",
            ev[key].gamma_k, readings[key]))
    gk_bound = _gamma_k_bound(spec, pub_bg["gamma"])
    gk_bound_reading = (f"{P_READ}; printed gamma = 0.25; the cruder bound "
                        "gamma ||K||_2 / sqrt(lambda_min(P)) >= gamma_K")
    rows.append(derived_row(
        "gamma_K", "gamma ||K||_2 / sqrt(lambda_min(P)) (an upper bound of gamma_K)",
        gk_bound, gk_bound_reading))

    for key in main3:
        r = ev[key]
        rows.append(num_row("cond11_lower", "(11) lower bound "
                            "ln[(q+1)^2/q^2]/lambda", 0.025,
                            r.condition11.lower, readings[key], 3))
    r = ev[("paper", "paper")]
    rows.append(claim_row(
        "cond11_lower", "(11) lower bound holds for the chosen delta = 0.025 "
        "(computed: [delta, lower bound])", "satisfied",
        [r.delta, r.condition11.lower], readings[("paper", "paper")] +
        " (erratum 5: delta is 0.3 % below the bound)",
        r.condition11.lower_holds))
    for key in main3:
        r = ev[key]
        rows.append(num_row("cond11_upper", "(11) upper bound "
                            "R = (r/(r+1))/(c (q+1) sqrt(N_a))", 0.028,
                            r.condition11.upper_rhs, readings[key], 3))
        rows.append(num_row("cond11_upper", "(11) largest delta with "
                            "delta exp(delta (1+gamma_K)) <= R", 0.028,
                            r.condition11.delta_max, readings[key], 3))
        rows.append(claim_row(
            "cond11_upper", "(11) feasible: lower bound <= largest delta "
            "(computed: [lower bound, largest delta])", "satisfied",
            [r.condition11.lower, r.condition11.delta_max], readings[key],
            r.condition11.feasible))
    q12 = "(12) beta 2T(r+1) exp[T + delta(1+beta+gamma_K)]"
    for key in (("paper", "paper"), ("paper", "paper", "printed"),
                ("transposed", "paper"), ("transposed", "paper", "printed"),
                ("paper", "consistent"), ("paper", "paper", "P4"),
                ("paper", "paper", "P")):
        r = ev[key]
        rows.append(cond12_row(
            q12, r, readings[key] + f" (T = {r.T:.4g}, delta = {r.delta:.4g})"))
    r = ev[("paper", "paper", "printed")]
    rows.append(cond12_row(
        q12, dataclasses.replace(r, condition12=theory.condition12(
            r.beta, gk_bound, r.T, r.delta, design.r)),
        f"{gk_bound_reading} = {gk_bound:.4g} in place of gamma_K; printed beta "
        f"= 0.025; {PS} (T = {r.T:.4g}, delta = {r.delta:.4g})"))
    for key in (("paper", "paper"), ("paper", "consistent")):
        c13 = ev[key].condition13
        rows.append(claim_row(
            "cond13", "(13) T >= 8 delta and q+1 >= 2(T-delta)/delta "
            "(computed: [T, 8 delta, q+1, 2(T-delta)/delta])", "satisfied",
            [c13.T, c13.eight_delta, c13.q_plus_1, c13.q_bound],
            readings[key], c13.holds))
    r = ev[("paper", "paper")]
    rows.append(num_row("a", "a = [delta eps/(8 T sqrt(N_a))]^2 in (9)", 1e-7,
                        r.a, f"theoretical value, {PS}, eps = 0.2", "order"))
    rows.append(num_row("b", "b = [eps/(2 (q+1) N_a)]^2 in (10)", 1e-7, r.b,
                        "theoretical value, q = 90, eps = 0.2", "order"))

    # --- Lemma 1 -------------------------------------------------------------------
    eps = setup.epsilon
    for s, rd in ((spec, P_READ), (spec_t, T_READ)):
        li = theory.lemma1_input(s, eps, setup.u_max)
        rows.append(claim_row(
            "epsilon_max_u", "max over Omega_eps of |K_i z_i| at eps = 0.2, "
            "per agent (must be <= u_max = 1)", "satisfied (eps = 0.2)",
            li.max_abs_u[:, 0].tolist(), rd, li.holds))
        rows.append(claim_row(
            "epsilon_max_u", "largest eps with K z in U on Omega_eps "
            "(closed form)", "satisfied (eps = 0.2)", li.epsilon_max, rd,
            li.epsilon_max >= eps))
    g = wl.closed_loop_vector_field(setup)
    inv = theory.lemma1_invariance(spec, g, eps)
    rows.append(claim_row(
        "epsilon_invariant", "remainder test at eps = 0.2 (computed: "
        "[sup ||f(z,-Kz) - A_c z||_P/||z||_P, lambda/10])",
        "satisfied (eps = 0.2)", [inv.remainder.value, inv.remainder_bound],
        P_READ, inv.holds))
    e_rem = theory.largest_epsilon_invariant(spec, g, "remainder", tol=1e-3)
    rows.append(claim_row(
        "epsilon_invariant", "largest eps with sup ||f(z,-Kz) - A_c z||_P/"
        "||z||_P <= lambda/10 (then d/dt ||z||_P^2 <= -0.3 z^T Qhat z)",
        "satisfied (eps = 0.2)", e_rem, P_READ, e_rem >= eps))
    e_rate = theory.largest_epsilon_invariant(spec, g, "rate", decay=0.3,
                                            tol=1e-3)
    rows.append(claim_row(
        "epsilon_invariant", "largest eps with d/dt ||z||_P^2 <= -0.3 z^T Qhat "
        "z on Omega_eps (direct test)", "satisfied (eps = 0.2)", e_rate,
        P_READ, e_rate >= eps))
    g_t = theory.largest_epsilon_invariant(spec_t, g, "remainder", tol=1e-3)
    rows.append(claim_row(
        "epsilon_invariant", "largest eps with sup ||f(z,-Kz) - A_c z||_P/"
        "||z||_P <= lambda/10", "satisfied (eps = 0.2)", g_t, T_READ,
        g_t >= eps))
    rows.append(derived_row(
        "terminal_radius", "radius eps/(2 sqrt(N_a)) of Omega_i(eps/2), eq. (8)",
        theory.terminal_radius(eps, wr.N_AGENTS), "eps = 0.2, N_a = 3"))

    # --- NLP size ------------------------------------------------------------------
    n_agent = _ncoef_per_agent()
    rows.append(input_row("ncoef_agent", "B-spline coefficients per agent", 27,
                          n_agent, "order 6 (degree 5), C^2, 8 equal intervals "
                          "on [0, 6]: the paper does not give the number of "
                          "intervals; 8 is chosen so that the count is 27", 0))
    rows.append(input_row("ncoef_central", "centralized NLP variables", 81,
                          wr.N_AGENTS * n_agent, "3 agents x ncoef_agent", 0))

    # --- Fig. 1 amplitude ----------------------------------------------------------
    resp = wr.simulate_open_loop(setup.theta0_deg, 30.0)
    rows.append(input_row("theta1_amplitude", "theta1 amplitude at t = 0 (rad)",
                          0.70, float(abs(resp.theta[0, 0])),
                          "the initial condition theta1(0) = 40 deg in rad", 2))
    rows.append(num_row("theta1_amplitude", "max |theta1| over the last 2 pi "
                        "of the 30 s Fig. 1 run (rad)", 0.87,
                        resp.theta1_amplitude(2.0 * math.pi),
                        "Fig. 1 simulation, t in [30 - 2 pi, 30] s", 2))
    rows.append(num_row("theta1_amplitude", "max |theta1| over the last 2 pi "
                        "of a 60 s run (rad)", 0.87,
                        resp60.theta1_amplitude(2.0 * math.pi),
                        "longer open-loop simulation (towards the limit "
                        "cycle)", 2))
    rows.append(input_row("theta1_amplitude", "amplitude of theta1^c (rad)",
                          0.87, float(wr.harmonic_balance(0.0)[0]),
                          "the printed harmonic balance amplitude 50 pi/180 in rad", 2))
    return rows


def _fmt(v):
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, float):
        return f"{v:.5g}"
    if isinstance(v, list):
        return "[" + ", ".join(
            (f"{x[0]:.4g}{x[1]:+.4g}j" if isinstance(x, list) else _fmt(x))
            for x in v) + "]"
    return str(v)


def find(rows, id_, *reading_parts, quantity=None):
    """The one row with ``id_`` whose reading contains every part (else ValueError)."""
    sel = [r for r in rows if r["id"] == id_
           and all(part in r["reading"] for part in reading_parts)
           and (quantity is None or quantity in r["quantity"])]
    if len(sel) != 1:
        raise ValueError(f"{len(sel)} rows match {id_!r} {reading_parts!r} {quantity!r}")
    return sel[0]


def notes_md(rows):
    """The notes under the table; every number in them is read from ``rows``."""
    def v(id_, *parts, quantity=None, k=None):
        c = find(rows, id_, *parts, quantity=quantity)["computed"]
        return _fmt(c if k is None else c[k])

    A3 = "assumption3_max_eig"
    QS = "W = Qhat"
    return f"""
## How to read this table

Status: **exact** = rounds to the published value at its printed precision;
**approximate** = within 10 %; **not reproduced** = neither, or a claim the
computation contradicts; **consistent** = no published number (derived), or
a qualitative claim the computation confirms; **valid bound** / **not a
bound** = a published Lipschitz constant that is / is not >= the computed
one (a bound is not a value to match); **input** = a restatement of one of
the paper's inputs, listed separately and not counted as a reproduction.
Several rows share an id, one per reading.

## What the readings show

1. *Sign erratum.* The printed gains stabilise only as u = -Kz; with u = +Kz
   A_c is unstable (eig_Ac rows).
2. *Lyapunov equation.* The paper's equation P A_d + A_d^T P = -Qhat
   reproduces (11) (lower bound {v("cond11_lower", "paper Lyapunov", "paper time",
   quantity="ln[")}) but gives Assumption 3's number as
   {v(A3, "paper Lyapunov", "Qhat; " + QS)} (not -11) and (12) as
   {v("cond12_lhs", "paper Lyapunov", "printed beta = 0.025, gamma = 0.25")} (not 0.997).
   The transposed equation gives {v(A3, "transposed", QS)} and
   {v("cond12_lhs", "transposed", "printed beta")} (with the printed beta,
   gamma) but makes (11) infeasible, and with it z^T P z is not a Lyapunov
   function for A_d: P A_d + A_d^T P has eigenvalues up to
   {_fmt(max(find(rows, "lyapunov_decrease", "transposed")["computed"]))}.
   Neither published number singles out the transposed P: the paper's P
   gives {v(A3, "multiplied by T", QS)} for Assumption 3 when A_o is
   multiplied by T = 6, and (12) =
   {v("cond12_lhs", "in place of gamma_K")} with the cruder bound
   gamma ||K|| / sqrt(lambda_min(P)) = {v("gamma_K", "cruder bound")} in place of
   gamma_K.  No single reading reproduces all published numbers.
3. *The norm of Assumption 5.* Section V states the Lipschitz bound in the
   P-norm.  There alpha_hat = 4 bounds {v("lipschitz_alpha", "P-norms")}, but
   beta_hat = 0.1 is below {v("lipschitz_beta", "P-norms")} and gamma_hat = 1
   below {v("lipschitz_gamma", "P-norms")}; with the P-norm constants (12) is
   {v("cond12_lhs", "normalised by the printed alpha_hat = 4")} (normalised by 4) or
   {v("cond12_lhs", "P-norm constants (the norm")} (normalised by
   {v("lipschitz_alpha", "P-norms")}): violated.  The printed 4, 0.1, 1 match
   the Euclidean norms of the linear part instead ({v("lipschitz_alpha", "Euclidean")},
   {v("lipschitz_beta", "Euclidean")}, {v("lipschitz_gamma", "Euclidean")}; 4 is
   marginally below the first).
4. *Time scaling.* The published values need T -> 1 with beta, gamma
   normalised while P, Qhat, K, A_o stay in seconds.  A single consistent
   change of time sigma = alpha_hat t gives (11) infeasible and (12) =
   {v("cond12_lhs", "consistent time scaling")}: read strictly, the theory does
   not certify T = 6 s, delta = 0.15 s.
5. *alpha_hat = 4* holds near the origin only
   ({v("lipschitz_alpha", "limit cycle")} along the limit cycle).
6. The chosen delta = 0.025 is below the unrounded lower bound
   {v("cond11_lower", "paper Lyapunov", "paper time", quantity="ln[")}.
7. The paper's runs used a = b = 0.1 in (9)-(10); the paper says the
   theoretical values (~1e-7, listed here) are small enough "to cause
   feasibility problems".
8. Lemma 1: the remainder test ||f(z,-Kz) - A_c z||_P <= (lambda/10)||z||_P
   implies, with Assumption 3, d/dt ||z||_P^2 <= -(3/10) z^T Qhat z on
   Omega_eps (positive invariance and attraction); it holds up to the
   epsilon listed, so eps = 0.2 passes.  The direct test of the same decay
   rate passes to a much larger eps.
"""


def _md_table(rows):
    lines = ["| id | quantity | reading | published | computed | status |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        cells = [r["id"], r["quantity"], r["reading"], _fmt(r["published"]),
                 _fmt(r["computed"]), r["status"]]
        lines.append("| " + " | ".join(
            c.replace("|", "\\|").replace("\n", " ") for c in cells) + " |")
    return lines


def write(rows, directory=FIGURES):
    """Write ``conditions.json`` and ``conditions.md`` into ``directory``."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "conditions.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# Section V theory checks (generated by paper/conditions.py)", ""]
    lines += _md_table([r for r in rows if r["status"] != "input"])
    lines += ["", "## Restated inputs (not counted as reproductions)", ""]
    lines += _md_table([r for r in rows if r["status"] == "input"])
    (directory / "conditions.md").write_text("\n".join(lines) + "\n" + notes_md(rows))


def main():
    rows = build_rows()
    write(rows)
    width = max(len(r["id"]) for r in rows)
    for r in rows:
        print(f"{r['id']:<{width}}  {r['status']:<15} published="
              f"{_fmt(r['published']):<22} computed={_fmt(r['computed']):<40} "
              f"[{r['reading']}]")
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    print(counts)


if __name__ == "__main__":
    main()
