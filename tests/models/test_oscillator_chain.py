"""Tests of ntgpy.models.oscillator_chain (the paper's oscillators as a chain of N agents)."""

import numpy as np
import pytest
import sympy as sp

from ntgpy import theory
from ntgpy.models import oscillator_chain as oc
from ntgpy.models import chain_linear as cl
from ntgpy.models import walking_robot as wr
from ntgpy.models import walking_robot_linear as wl
from ntgpy.closed_loop import run
from ntgpy.distributed import CoupledAgents, local_problem
from ntgpy.models import chain_rhc as cr


def random_states(n, k, seed=0):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (2 * n, k))


# --------------------------------------------------------------------------- #
# N = 3 is exactly the paper's model
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("params, coupling", [(wr.STANCE, 1.0), (wr.SWING, 0.7),
                                              (wr.STANCE, 0.0)])
def test_n3_drift_and_rhs_equal_the_paper_model(params, coupling):
    x = random_states(3, 200)
    u = np.random.default_rng(1).uniform(-1, 1, (3, 200))
    f_chain = oc.drift(x[0::2], x[1::2], params, coupling)
    f_paper = wr.drift(x[0::2], x[1::2], params, coupling)
    for a, b in zip(f_chain, f_paper):
        # same operations in the same order: bitwise equal (tolerance 0)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(oc.rhs(0.0, x, u, params, coupling),
                                  wr.rhs(0.0, x, u, params, coupling))
    # the vectorised plant in error coordinates, column by column and at once
    setup = oc.ChainSetup(3, params=params, coupling=coupling)
    z = wr.to_z(x, params)
    np.testing.assert_array_equal(oc.plant_z(setup)(0.0, z, u), wr.rhs(0.0, x, u, params,
                                                                       coupling))
    np.testing.assert_array_equal(oc.plant_z(setup)(0.0, z[:, 7], u[:, 7]),
                                  wr.rhs(0.0, x[:, 7], u[:, 7], params, coupling))


def test_n3_drift_on_symbols_equals_the_paper():
    th, w = sp.symbols("a0:3"), sp.symbols("b0:3")
    for a, b in zip(oc.drift(th, w), wr.drift(th, w)):
        assert sp.expand(a - b) == 0


@pytest.mark.parametrize("coupling", [1.0, 0.3, 0.0])
def test_n3_graph_and_linearisation_equal_the_paper(coupling):
    assert oc.coupling_graph(3, wr.STANCE, coupling) == wl.coupling_graph(wr.STANCE, coupling)
    lin, ref = cl.linearization(3, wr.STANCE, coupling), wl.linearization(wr.STANCE, coupling)
    np.testing.assert_array_equal(lin.A, ref.A)
    np.testing.assert_array_equal(lin.B, ref.B)
    np.testing.assert_array_equal(lin.B_blocks, ref.B_blocks)


def test_n3_data_equal_the_paper():
    d, spec = cl.chain_data(oc.PAPER_CHAIN), wl.paper_spec()
    np.testing.assert_array_equal(d.K, wl.PAPER.gains()[:, 0, :])
    np.testing.assert_array_equal(d.Q, np.diag(wl.PAPER.Q_diag))
    assert d.R == wl.PAPER.R and d.u_max == wl.PAPER.u_max
    # P_i from a one-agent spec per type vs the paper's 3-agent spec: same Lyapunov solve
    np.testing.assert_allclose(d.P, theory.lyapunov_matrices(spec), rtol=1e-14, atol=0)
    assert d.terminal_radius == theory.terminal_radius(wl.PAPER.epsilon, 3)
    np.testing.assert_array_equal(oc.PAPER_CHAIN.x0(), wl.PAPER.x0())
    np.testing.assert_array_equal(oc.equilibrium(3), wr.equilibrium())


def test_n3_assumption_checks_reproduce_the_paper_numbers():
    c = cl.assumption_checks(oc.PAPER_CHAIN)
    a2 = theory.assumption2(*[getattr(wl.paper_spec(), k) for k in ("A", "B", "K")])
    assert c["assumption2"]["holds"]
    assert c["assumption2"]["max_real_eig_Ac"] == pytest.approx(a2.max_real_Ac, abs=1e-12)
    assert c["assumption2"]["Ac_lyapunov_bound"] < 0
    # NOTES.md: −14.93 with the paper's P (Q̂/2), −14.16 with Q/2
    assert c["assumption3"]["Qhat"]["max_eig"] == pytest.approx(-14.93, abs=5e-3)
    assert c["assumption3"]["Q"]["max_eig"] == pytest.approx(-14.16, abs=5e-3)
    assert c["terminal_radius"] == pytest.approx(0.05774, abs=1e-5)


def test_n3_centralized_problem_has_the_papers_size():
    ocp = cr.centralized_problem(oc.PAPER_CHAIN)
    assert ocp.nvars == 81 and ocp.timepts.size == 121
    assert ocp.constraint_names == ["x0", "u", "terminal"]


# --------------------------------------------------------------------------- #
# N = 6: graph, types, linearisation
# --------------------------------------------------------------------------- #
def test_graph_n6():
    g = oc.coupling_graph(6)
    assert g.upstream == ((0,), (0, 1, 2), (0, 1, 2, 3), (0, 2, 3, 4), (0, 3, 4, 5),
                          (0, 4, 5))
    assert g.downstream == ((0, 1, 2, 3, 4, 5), (1, 2), (1, 2, 3), (2, 3, 4), (3, 4, 5),
                            (4, 5))
    # κ = 0: no coupling at all
    assert oc.coupling_graph(6, coupling=0.0).upstream == tuple((i,) for i in range(6))
    kinds = [(t.kind, t.reads_hip, t.n_knee_neighbours) for t in oc.agent_types(oc.ChainSetup(6))]
    assert kinds == [("hip", False, 0), ("odd", True, 1), ("even", True, 2), ("odd", True, 2),
                     ("even", True, 2), ("odd", True, 1)]


def test_linearisation_n6_matches_sympy_jacobian_and_finite_differences():
    n = 6
    lin = cl.linearization(n)
    # direct SymPy Jacobian of the whole drift (independent of the per-type shortcut)
    th, w = sp.symbols(f"t0:{n}"), sp.symbols(f"w0:{n}")
    f = oc.drift(th, w)
    F = sp.Matrix([e for i in range(n) for e in (w[i], f[i])])
    X = [s for i in range(n) for s in (th[i], w[i])]
    xe = oc.equilibrium(n)
    J = np.array(F.jacobian(X).subs(dict(zip(X, xe))).evalf(), dtype=float)
    np.testing.assert_allclose(lin.A, J, rtol=0, atol=1e-13)
    # central differences of the numpy plant (h = 1e-6: error ~1e-10 for these quadratics)
    h = 1e-6
    Jfd = np.column_stack([(oc.rhs(0, xe + h * e) - oc.rhs(0, xe - h * e)) / (2 * h)
                           for e in np.eye(2 * n)])
    np.testing.assert_allclose(lin.A, Jfd, rtol=0, atol=1e-8)
    # the paper's blocks, and the middle knees' extra velocity coupling
    np.testing.assert_array_equal(lin.block(0, 0), [[0, 1], [-1, 0.1]])
    np.testing.assert_array_equal(lin.block(1, 1), [[0, 1], [-4, 0.11]])
    np.testing.assert_allclose(lin.block(3, 3), [[0, 1], [-4, 0.21]], rtol=1e-15)
    np.testing.assert_array_equal(lin.block(3, 2), [[0, 0], [0, -0.1]])
    np.testing.assert_array_equal(lin.block(3, 0), np.zeros((2, 2)))  # quadratic hip term
    np.testing.assert_array_equal(lin.B_blocks, np.tile([[0.0], [1.0]], (n, 1, 1)))


def test_per_type_P_equals_the_whole_chain_spec():
    s = oc.ChainSetup(6)
    P_full = theory.lyapunov_matrices(cl.chain_spec(s))
    np.testing.assert_allclose(cl.chain_data(s).P, P_full, rtol=1e-13, atol=0)
    c = cl.assumption_checks(s)
    assert c["assumption2"]["holds"] and c["assumption3"]["Qhat"]["holds"]
    assert c["assumption3"]["Q"]["holds"]
    assert sum(b["count"] for b in c["assumption2"]["blocks"]) == 6


def test_terminal_radius_shrinks_with_n():
    for n in (3, 10, 1000):
        assert cl.chain_data(oc.ChainSetup(n)).terminal_radius == pytest.approx(
            0.2 / (2 * np.sqrt(n)), rel=1e-15)


def test_agent_dynamics_match_the_plant_rows():
    n = 6
    s = oc.ChainSetup(n)
    ca = cr.coupled_agents(s)
    z = random_states(n, 5, seed=4)
    u = np.random.default_rng(5).uniform(-1, 1, (n, 5))
    full = oc.plant_z(s)(0.0, z, u)
    for i, a in enumerate(ca.agents):
        zo = np.vstack([z[2 * j:2 * j + 2] for j in ca.neighbours(i)]) if ca.neighbours(i) \
            else np.zeros((0, 5))
        # the agent's dynamics (SymPy expressions, evaluated in numpy) are the plant's rows
        np.testing.assert_allclose(a.dynamics_value(z[2 * i:2 * i + 2], zo, u[i:i + 1]),
                                   full[2 * i:2 * i + 2], rtol=1e-13, atol=1e-13)
    # and the plant built from the agents is the chain's plant
    np.testing.assert_allclose(CoupledAgents(ca.agents, ca.upstream).plant(0.0, z, u), full,
                               rtol=1e-13, atol=1e-13)


def test_identical_agents_share_one_agent_and_problem():
    s = oc.ChainSetup(40)
    ca = cr.coupled_agents(s)
    # hip, first knee (odd, 1 neighbour), middle odd, middle even, last knee 39 (odd, 1 nbr)
    assert len({id(a) for a in ca.agents}) == 4
    assert len({a.key for a in ca.agents}) == 4
    assert ca.agents[1] is ca.agents[39]
    assert ca.agents[3] is ca.agents[5] is ca.agents[37]
    assert local_problem(ca.agents[3]).nvars == 27


def test_bad_input():
    with pytest.raises(ValueError, match="n_agents must be an integer >= 2"):
        oc.ChainSetup(1)
    with pytest.raises(ValueError, match="coupling must be a finite real number"):
        oc.ChainSetup(3, coupling=float("nan"))
    with pytest.raises(TypeError, match="setup must be a ChainSetup"):
        cl.chain_data(wl.PAPER)
    with pytest.raises(ValueError, match="theta and dtheta must have the same length"):
        oc.drift([0.0], [0.0])
    with pytest.raises(ValueError, match="k must be a knee index"):
        oc.knee_parameters(0)


# --------------------------------------------------------------------------- #
# a short distributed run
# --------------------------------------------------------------------------- #
def test_distributed_run_n5_completes():
    s = oc.ChainSetup(5)
    ctrl = cr.distributed_rhc(s)          # no initial: the saturated terminal-law plan
    res = run(ctrl, oc.plant_z(s), s.z0(), n_updates=2)
    # the saturated terminal-law plan is admissible and (for N = 5) reaches Ω(ε/2)
    assert np.max(np.abs(ctrl.initial_plan.u)) <= s.u_max + 1e-12
    assert np.all(ctrl.initial_terminal_norms <= cl.chain_data(s).terminal_radius)
    assert res.states.shape[0] == 10 and np.all(np.isfinite(res.states))
    assert [u.kind for u in res.updates] == ["initial", "solve"]
    assert len(res.updates[1].agents) == 5 and res.n_fallbacks == 0
    # state at t = 0 is the chain's initial condition
    np.testing.assert_allclose(res.states[:, 0], s.z0(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("n, coupling, cross", [(2, 1.0, False), (3, 1.0, False),
                                                (5, 2.5, True), (8, 0.0, False),
                                                (9, 0.7, False), (60, 1.3, True)])
def test_plant_one_state_equals_the_vectorised_plant_bit_for_bit(n, coupling, cross):
    # solve_ivp asks for one state at a time: small chains evaluate it on Python floats
    # (ChainPlant._eval_column) with the vectorised plant's operations in its order, so the
    # numbers are identical (tolerance 0), with and without an input; n = 60 is vectorised
    s = oc.ChainSetup(n, coupling=coupling, cross_coupling_only=cross)
    plant = oc.plant_z(s)
    rng = np.random.default_rng(n)
    Z, U = 0.5 * rng.normal(size=(2 * n, 6)), rng.normal(size=(n, 6))
    batch, free = plant(0.0, Z, U), plant(0.0, Z)
    for k in range(Z.shape[1]):
        np.testing.assert_array_equal(plant(0.0, Z[:, k], U[:, k]), batch[:, k])
        np.testing.assert_array_equal(plant(0.0, Z[:, k]), free[:, k])
        np.testing.assert_array_equal(plant(0.0, list(Z[:, k]), lambda t: U[:, k]), batch[:, k])
