"""The stacked maps of a coupled system equal the monolithic symbolic ones (issue 13, item 3).

A :class:`CoupledFlatSystem` evaluates one generated map per agent type across the agents of
the type; the reference is the same system written as one :class:`FlatSystem` over the whole
flag (the way the chain's centralized problem was built before), differentiated and compiled
as a whole.

Tolerance: ``rtol = 1e-12`` (relative to each array's largest entry). Both sides evaluate the
same expressions, but through different generated code (common subexpressions of one agent
type against those of the whole system) and with the cost summed over agents, and repeated
Jacobian/Hessian entries summed, in another order: equal up to rounding, a few ulps of the
largest term (observed <= 1e-15). A structural error (a missed neighbour, a misplaced row, a
wrong index) is of the order of the entries themselves, 12 orders above the tolerance.
"""

import numpy as np
import pytest
import sympy

from ntgpy import BSplineBasis
import ntgpy.coupled as coupled_module
from ntgpy.coupled import CoupledFlatSystem
from ntgpy.flat import FlatSystem
from ntgpy.models import chain_rhc as cr
from ntgpy.models import chain_systems as cs
from ntgpy.models.chain_linear import chain_data
from ntgpy.models import oscillator_chain as oc
from ntgpy.ocp import Constraint, OptimalControlProblem

RTOL = 1e-12


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(np.max(np.abs(b), initial=0.0), 1.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=RTOL * scale)


def _dense(m, F, P):
    """Values, dense Jacobian (nfun, nvar, T) and symmetric Hessian (nfun, nvar, nvar, T)."""
    T, nv = F.shape[1], len(m.variables)
    J = np.zeros((m.nfun, nv, T))
    H = np.zeros((m.nfun, nv, nv, T))
    np.add.at(J, (m.jac_fun, m.jac_var), m.jacobian(F, P))
    h = m.hessian(F, P)
    np.add.at(H, (m.hess_fun, m.hess_var, m.hess_var2), h)
    off = m.hess_var != m.hess_var2
    np.add.at(H, (m.hess_fun[off], m.hess_var2[off], m.hess_var[off]), h[off])
    return m.value(F, P), J, H


def _monolithic_chain(s):
    """The chain's centralized system as one FlatSystem (ntgpy before the stacked maps)."""
    n = s.n_agents
    xe = oc.equilibrium(n, s.params)

    def inputs(y, p):
        f = oc.drift([y[i][0] for i in range(n)], [y[i][1] for i in range(n)], s.params,
                     s.coupling, s.cross_coupling_only)
        return [y[i][2] - f[i] for i in range(n)]

    return FlatSystem(
        states=lambda y, p: [y[i][0] - xe[2 * i] if d == 0 else y[i][1]
                             for i in range(n) for d in (0, 1)],
        inputs=inputs, nderivs=2, noutputs=n)


@pytest.mark.parametrize("n", [2, 3, 6])
def test_chain_maps_equal_the_monolithic_maps(n):
    # N = 6: knee 1 has a knee neighbour on one side only (2), knee 5 only on the other (4),
    # knees 2-4 on both; N = 2: a knee without knee neighbours.
    s = oc.ChainSetup(n)
    stacked, mono = cs.centralized_system(s), _monolithic_chain(s)
    assert stacked.flag_index == mono.flag_index
    rng = np.random.default_rng(n)
    F = rng.normal(size=(stacked.nflag, 7))
    for a, b in zip(_dense(stacked.maps, F, None), _dense(mono.maps, F, None)):
        _close(a, b)
    # the global expressions agree as well (exporters read them)
    for a, b in zip(stacked.state_exprs + stacked.input_exprs, mono.states + mono.inputs):
        assert sympy.simplify(a - b) == 0


def _masses(n, with_params=True):
    """A line of n masses with springs to their neighbours (the ends have one) and an
    external force per agent (a parameter): ÿ_i = u_i + Σ_j k (y_j − y_i) + c ẏ_i² + p_i."""
    def mass(nn):
        def inputs(y, p):
            f = 0.3 * y[0][1]**2 + sum(1.5 * (y[1 + m][0] - y[0][0]) * (1 + y[1 + m][1]**2)
                                       for m in range(nn))
            return [y[0][2] - f - (p[0] * sympy.sin(y[0][0]) if with_params else 0)]
        return FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=inputs,
                          nderivs=(2,) + (1,) * nn, nparams=int(with_params))

    types = [mass(1), mass(2), mass(1)]           # left end, interior, right end
    kinds = [0] + [1] * (n - 2) + [2]
    nbrs = [(1,)] + [(i - 1, i + 1) for i in range(1, n - 1)] + [(n - 2,)]
    pidx = [(i,) for i in range(n)] if with_params else None
    coupled = CoupledFlatSystem(types, kinds, nbrs, nparams=n if with_params else 0,
                                param_index=pidx)

    def inputs(y, p):
        out = []
        for i in range(n):
            f = 0.3 * y[i][1]**2 + sum(1.5 * (y[j][0] - y[i][0]) * (1 + y[j][1]**2)
                                       for j in nbrs[i])
            out.append(y[i][2] - f - (p[i] * sympy.sin(y[i][0]) if with_params else 0))
        return out

    mono = FlatSystem(states=lambda y, p: [e for i in range(n) for e in (y[i][0], y[i][1])],
                      inputs=inputs, nderivs=2, noutputs=n, nparams=n if with_params else 0)
    return coupled, mono


def test_masses_with_parameters_and_ends_equal_the_monolithic_maps():
    coupled, mono = _masses(5)
    rng = np.random.default_rng(1)
    F = rng.normal(size=(coupled.nflag, 9))
    P = rng.normal(size=(5, 9))
    for a, b in zip(_dense(coupled.maps, F, P), _dense(mono.maps, F, P)):
        _close(a, b)


def _problem(system, n, per_type):
    """A problem with a parameter-dependent cost summed over agents and per-agent rows."""
    basis = BSplineBasis.uniform(0.0, 2.0, 3, 4, 2)
    if per_type:
        cost = lambda x, u, p: (x[0] - p[0])**2 + 0.5 * u[0]**2 + x[0] * x[1]
        term = [lambda x, u, p, w=w: w * x[0]**2 + x[1]**2 for w in (1.0, 2.0, 3.0)]
        fin = Constraint([lambda x, u, p, w=w: [w * x[0] * x[1]] for w in (1.0, 2.0, 3.0)],
                         -1.0, 1.0, name="fin")
    else:
        w = [1.0] + [2.0] * (n - 2) + [3.0]
        cost = lambda x, u, p: sum((x[2 * i] - p[i])**2 + 0.5 * u[i]**2 + x[2 * i] * x[2 * i + 1]
                                   for i in range(n))
        term = lambda x, u, p: sum(w[i] * x[2 * i]**2 + x[2 * i + 1]**2 for i in range(n))
        fin = Constraint(lambda x, u, p: [w[i] * x[2 * i] * x[2 * i + 1] for i in range(n)],
                         -1.0, 1.0, name="fin")
    return OptimalControlProblem(
        system, basis, np.linspace(0.0, 2.0, 11), integral_cost=cost, terminal_cost=term,
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(2 * n), name="x0")],
        trajectory=[Constraint(lambda x, u, p: list(u), -2.0, 2.0, name="u")], final=[fin])


@pytest.fixture(params=["stacked", "monolithic"])
def location_maps(request, monkeypatch):
    """Both ways a problem on a coupled system builds its location maps
    (:func:`ntgpy.coupled.location_specs`), whatever N."""
    monkeypatch.setattr(coupled_module, "MONOLITHIC_MAX_AGENTS",
                        0 if request.param == "stacked" else 10**9)
    return request.param


@pytest.fixture
def stacked_maps(monkeypatch):
    monkeypatch.setattr(coupled_module, "MONOLITHIC_MAX_AGENTS", 0)


def test_coupled_problem_nlp_equals_the_monolithic_nlp(location_maps):
    n = 5
    coupled, mono = _masses(n)
    pc, pm = _problem(coupled, n, True), _problem(mono, n, False)
    assert pc.nvars == pm.nvars and pc.ncons == pm.ncons
    assert pc.constraint_names == pm.constraint_names
    for a, b in zip(pc.constraints, pm.constraints):
        assert (a.rows, a.functions, a.linear) == (b.rows, b.functions, b.linear)
    rng = np.random.default_rng(2)
    params = rng.normal(size=(n, pc.timepts.size))
    nc, nm = pc.nlp(params=params), pm.nlp(params=params)
    x = rng.normal(size=pc.nvars)
    lam = rng.normal(size=pc.ncons)
    _close(nc.objective(x), nm.objective(x))
    _close(nc.gradient(x), nm.gradient(x))
    _close(nc.constraints(x), nm.constraints(x))
    _close(nc.jacobian_sparse(x).toarray(), nm.jacobian_sparse(x).toarray())
    _close(nc.hessian_sparse(x, lam, 0.7).toarray(), nm.hessian_sparse(x, lam, 0.7).toarray())
    # the costs and constraints as written, in the global symbols, agree too
    for fc, fm in zip(pc.functions, pm.functions):
        assert (fc.cost is None) == (fm.cost is None)
        if fc.cost is not None:
            assert sympy.expand(fc.cost - fm.cost) == 0
        assert all(sympy.expand(a - b) == 0 for a, b in zip(fc.constraints, fm.constraints))


def test_chain_problem_equals_the_monolithic_problem(location_maps):
    s = oc.ChainSetup(5)
    pc = cr.centralized_problem(s)
    d = chain_data(s)
    mono = _monolithic_chain(s)

    def q2(z, M):  # z^T M z, as chain_rhc writes it
        return M[0, 0] * z[0]**2 + 2 * M[0, 1] * z[0] * z[1] + M[1, 1] * z[1]**2

    pm = OptimalControlProblem(
        mono, pc.basis, pc.timepts,
        integral_cost=lambda x, u, p: sum(q2(x[2 * i:2 * i + 2], d.Q) + d.R * u[i]**2
                                          for i in range(5)),
        terminal_cost=lambda x, u, p: sum(q2(x[2 * i:2 * i + 2], d.P[i]) for i in range(5)),
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(10), name="x0")],
        trajectory=[Constraint(lambda x, u, p: list(u), -1.0, 1.0, name="u")],
        final=[Constraint(lambda x, u, p: [q2(x[2 * i:2 * i + 2], d.P[i]) for i in range(5)],
                          -np.inf, d.terminal_radius**2, name="terminal")])
    rng = np.random.default_rng(3)
    x = 0.3 * rng.normal(size=pc.nvars)
    lam = rng.normal(size=pc.ncons)
    nc, nm = pc.nlp(), pm.nlp()
    _close(nc.objective(x), nm.objective(x))
    _close(nc.gradient(x), nm.gradient(x))
    _close(nc.constraints(x), nm.constraints(x))
    _close(nc.jacobian_sparse(x).toarray(), nm.jacobian_sparse(x).toarray())
    _close(nc.hessian_sparse(x, lam, 1.3).toarray(), nm.hessian_sparse(x, lam, 1.3).toarray())


def test_code_is_built_per_type_not_per_agent(stacked_maps):
    # odd N: five agent types (the hip; odd and even knees with two knee neighbours; the two
    # chain ends, a knee with one knee neighbour each), one map each whatever N is: N = 13
    # finds every map built by N = 9
    small = cr.centralized_problem(oc.ChainSetup(9))
    big = cr.centralized_problem(oc.ChainSetup(13))
    assert len(cs.centralized_types(oc.ChainSetup(13))[0]) == 5
    for b, b_small in zip(big.transcription.blocks, small.transcription.blocks):
        assert len(b.functions.groups) == len(b_small.functions.groups) == 5
        assert b.functions.cached


def test_coupled_system_bad_input():
    coupled, _ = _masses(3, with_params=False)
    t = coupled.types
    with pytest.raises(ValueError, match="neighbours\\[0\\] must be distinct"):
        CoupledFlatSystem(t, [0, 1, 2], [(0,), (0, 2), (1,)])
    with pytest.raises(ValueError, match="agent 1: its type 1 has 3 flat outputs"):
        CoupledFlatSystem(t, [0, 1, 2], [(1,), (0,), (1,)])
    with pytest.raises(TypeError, match="types must be"):
        CoupledFlatSystem([object()], [0], [()])
    with pytest.raises(TypeError, match="sequence of 3"):
        _problem_bad = OptimalControlProblem(  # noqa: F841
            coupled, BSplineBasis.uniform(0, 1, 2, 4, 2), np.linspace(0, 1, 5),
            integral_cost=[lambda x, u, p: u[0]**2])


def test_monolithic_keys_tell_the_types_expressions_apart():
    """The monolithic map's key (one canonical text of all types' expressions, with each
    type's lengths) is equal for equal problems and differs when a type's cost changes or
    when two types' costs are exchanged (the same expressions, other types)."""
    coupled, _ = _masses(5)

    def keys(weights):
        basis = BSplineBasis.uniform(0.0, 2.0, 3, 4, 2)
        p = OptimalControlProblem(
            coupled, basis, np.linspace(0.0, 2.0, 11),
            terminal_cost=[lambda x, u, p, w=w: w * x[0]**2 + x[1]**2 for w in weights],
            trajectory=[Constraint(lambda x, u, p: list(u), -2.0, 2.0, name="u")])
        return [b.functions.exprs.key for b in p.transcription.blocks]

    base = keys((1.0, 2.0, 3.0))
    assert all(k.startswith("monolithic:") for k in base)
    assert keys((1.0, 2.0, 3.0)) == base
    assert keys((1.0, 2.0, 3.5))[2] != base[2]
    assert keys((2.0, 1.0, 3.0))[2] != base[2]
    assert keys((1.0, 2.0, 3.5))[:2] == base[:2]
