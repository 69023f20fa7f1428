"""The chain's one-pass SymPy inputs (ntgpy.models.chain_maps) equal the operator forms exactly.

Tolerance 0: the same trees with the same Float bits (``canonical_key`` writes each Float's
binary value), so the compiled maps' cache keys, their C and every number computed from
them are unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy

from ntgpy.codegen.pointwise import canonical_key
from ntgpy.flat import flag_symbols, parameter_symbols
from ntgpy.models import chain_systems as cs
from ntgpy.models import oscillator_chain as oc
from ntgpy.models.chain_maps import hip_input, knee_input, quadratic_cost2, quadratic_form2
from ntgpy.models.walking_robot import STANCE, GaitParameters

OTHER_GAIT = GaitParameters(theta2e=0.3141, theta3e=-1.25, p2=77.7, p3=0.0031)


def _same(a, b):
    """Equal trees and Float bits (and the printed form, for the message)."""
    assert sympy.srepr(a) == sympy.srepr(b)
    assert canonical_key([a], (), ()) == canonical_key([b], (), ())


def _reference_inputs(atype, params, coupling, cross_only, flag, pr, centralized):
    """``acc - hip_drift / knee_drift`` with operators (chain_systems' maps before)."""
    th, w, acc = flag[0]
    if atype.kind == "hip":
        return [acc - oc.hip_drift(th, w)]
    te, p = oc.knee_parameters(1 if atype.kind == "odd" else 2, params)
    if centralized:
        off = 2 if atype.reads_hip else 1
        th1, w1 = (flag[1][0], flag[1][1]) if atype.reads_hip else (None, None)
        wn = [flag[off + m][1] for m in range(atype.n_knee_neighbours)]
    else:
        off = 2 if atype.reads_hip else 0
        th1, w1 = (pr[0], pr[1]) if atype.reads_hip else (None, None)
        wn = [pr[off + 2 * m + 1] for m in range(atype.n_knee_neighbours)]
    return [acc - oc.knee_drift(th, w, te, p, th1, w1, wn, coupling, cross_only)]


@pytest.mark.parametrize("params", [STANCE, OTHER_GAIT])
@pytest.mark.parametrize("coupling, cross_only", [(1.0, False), (1.0, True), (0.37, False),
                                                  (0.37, True), (-2.9, True), (1e-3, False)])
def test_type_systems_equal_the_operator_forms(params, coupling, cross_only):
    """Every agent type of chains N = 2..6: centralized and agent systems' inputs."""
    setup = oc.ChainSetup(6, params=params, coupling=coupling, cross_coupling_only=cross_only)
    seen = set()
    for n in range(2, 7):
        for t in oc.agent_types(setup.with_n(n)):
            if t in seen:
                continue
            seen.add(t)
            for centralized in (True, False):
                build = cs.coupled_type_system if centralized else cs.agent_system
                s = build(t, params, coupling, cross_only)
                ref = _reference_inputs(t, params, coupling, cross_only, s.flag,
                                        s.param_symbols, centralized)
                _same(s.inputs[0], ref[0])
    assert {t.kind for t in seen} == {"hip", "odd", "even"}
    assert {t.n_knee_neighbours for t in seen} == {0, 1, 2}


def test_knee_input_cases_and_fallbacks():
    """Without the hip, several neighbours, and the operator form's cases: symbolic or
    integer parameters, zero ones, arguments that are not symbols."""
    y = flag_symbols((2, 1, 1, 1))
    (th, w, acc), (th1, w1), (_, w2), (_, w3) = y
    kappa = sympy.Symbol("kappa", real=True)
    cases = [(-0.227, 6070.0, None, None, [w2, w3], 1.0, True),
             (0.559, 192.0, th1, w1, [w2, w3], 0.5, True),
             (0.559, 192.0, th1, w1, [], 0.5, False),
             (0.559, 192.0, th1, w1, [w2], kappa, False),     # symbolic κ
             (0.559, 192, th1, w1, [w2], 1.0, False),          # integer p
             (0.0, 192.0, th1, w1, [w2], 1.0, False),          # θ_e = 0
             (0.559, 0.0, th1, w1, [w2], 1.0, True),           # p = 0
             (0.559, -100.0, th1, w1, [w2], 1.0, False),       # a coefficient 0.01 p = 1
             (0.559, 192.0, th1, w1, [w2], 10.0, False),       # κ 0.1 = 1
             (0.559, 192.0, None, None, [w2, w3], 5.0, False),  # own velocity: 2 κ 0.1 = 1
             (0.559, 192.0, th1, w1, [w2, w3], 0.5, True)]     # own velocity combined
    for te, p, a, b, wn, k, cross in cases:
        ref = acc - oc.knee_drift(th, w, te, p, a, b, wn, k, cross)
        _same(knee_input(acc, th, w, te, p, a, b, wn, k, cross), ref)
    e = th + 2 * w1   # not a symbol: the operator form
    _same(knee_input(acc, e, w, 0.559, 192.0, th1, w1, [w2], 1.0),
          acc - oc.knee_drift(e, w, 0.559, 192.0, th1, w1, [w2], 1.0))
    _same(hip_input(acc, e, w), acc - oc.hip_drift(e, w))
    p0 = parameter_symbols(1)[0]
    _same(hip_input(acc, th, p0), acc - oc.hip_drift(th, p0))


def test_paper_centralized_problem_keeps_its_cache_key():
    """The paper's centralized maps are the operator forms' (the cached C is reused)."""
    s = cs.centralized_system(oc.PAPER_CHAIN)
    for t in s.types:
        ref = _reference_inputs(oc.agent_types(oc.PAPER_CHAIN)[
            [i for i, k in enumerate(s.agent_types) if s.types[k] is t][0]], STANCE, 1.0,
            False, t.flag, t.param_symbols, True)
        assert canonical_key(t.maps_spec[0], t.flag_variables, t.param_symbols) == \
            canonical_key(list(t.states) + ref, t.flag_variables, t.param_symbols)


def test_centralized_costs_equal_the_operator_forms():
    """The centralized problem's costs and terminal constraint (SymPy Floats made once,
    chain_rhc) give the maps of the operator forms on numpy entries: equal keys of each
    location's monolithic map (its agents' canonical expressions)."""
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models.chain_linear import chain_data
    from ntgpy.ocp import Constraint, OptimalControlProblem

    setup = oc.ChainSetup(4)
    problem = cr.centralized_problem(setup)
    d = chain_data(setup)
    sys_ = problem.system
    P = [np.asarray(d.P[m[0]]) for m in sys_.members]

    def quad(z, M):
        return M[0, 0] * z[0]**2 + 2 * M[0, 1] * z[0] * z[1] + M[1, 1] * z[1]**2

    col = cr.PAPER_COLLOCATION
    ref = OptimalControlProblem(
        sys_, col.basis(), col.timepts(),
        integral_cost=lambda x, u, p: quad(x, d.Q) + d.R * u[0]**2,
        terminal_cost=[lambda x, u, p, Pk=Pk: quad(x, Pk) for Pk in P],
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(8), name="x0")],
        trajectory=[Constraint(lambda x, u, p: list(u), -d.u_max, d.u_max, name="u")],
        final=[Constraint([lambda x, u, p, Pk=Pk: [quad(x, Pk)] for Pk in P], -np.inf,
                          d.terminal_radius**2, name="terminal")])
    keys = [[b.functions.exprs.key for b in q.transcription.blocks] for q in (problem, ref)]
    assert keys[0] == keys[1]


def _quad_reference(z, m):
    return m[0] * z[0]**2 + m[1] * z[0] * z[1] + m[2] * z[1]**2


@pytest.mark.parametrize("params", [STANCE, OTHER_GAIT])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_quadratic_forms_equal_the_operator_forms(params, n):
    """quadratic_form2 / quadratic_cost2 on every centralized agent type's states and input,
    with the chain's Q, R and P_i (as chain_rhc makes them) and a full and a diagonal form:
    the same trees and Float bits as the operators (tolerance 0, module doc)."""
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models.chain_linear import chain_data

    setup = oc.ChainSetup(n, params=params)
    d, s = chain_data(setup), cs.centralized_system(setup)
    Q, R = cr._form(d.Q), sympy.Float(d.R)
    assert float(Q[1]) == 0.0   # the diagonal Q: SymPy drops its 0.0 z0 z1, so must we
    for k, t in enumerate(s.types):
        x, u = t.state_exprs, t.input_exprs[0]
        for m in (Q, cr._form(d.P[s.members[k][0]]), cr._form(np.array([[2.5, -1.25],
                                                                          [-1.25, 7.0]]))):
            _same(quadratic_form2(x, m), _quad_reference(x, m))
            _same(quadratic_cost2(x, m, R, u), _quad_reference(x, m) + R * u**2)


def test_quadratic_form_fallbacks():
    """Outside the cases assembled directly, the operator form (equal by construction)."""
    th, w, a = sympy.symbols("y0_0 y0_1 y0_2", real=True)
    F = sympy.Float
    m = (F(3.5), F(-0.75), F(2.0))
    u = a - w * th
    for z, mm in [((th, w), (3.5, -0.75, 2.0)),              # numbers, not Floats
                  ((2 * th, w), m),                          # z0 a product
                  ((th + w, w), m),                          # z0 = θ + a symbol
                  ((th, th), m),                             # z1 = z0
                  ((th + F(0.5), th), m),                    # z1 the symbol of z0
                  ((th, w + F(1.0)), m),                     # z1 not a symbol
                  ((th, w), (F(0.0), F(1.0), F(2.0))),       # a zero square coefficient
                  ((th + F(1e-300), w), (F(1.0), F(1e-300), F(2.0)))]:   # m1 c underflows
        _same(quadratic_form2(z, mm), _quad_reference(z, mm))
        _same(quadratic_cost2(z, mm, F(0.1), u), _quad_reference(z, mm) + F(0.1) * u**2)
    for r, uu in [(0.1, u), (F(0.1), a * w), (F(0.1), th), (F(0.0), u)]:   # r, u outside
        _same(quadratic_cost2((th, w), m, r, uu), _quad_reference((th, w), m) + r * uu**2)
    _same(quadratic_cost2((th + F(0.5), w), m, F(0.1), th + F(0.5)),   # u = z0: combined
          _quad_reference((th + F(0.5), w), m) + F(0.1) * (th + F(0.5))**2)


def test_assembled_sum_declines_what_sympy_rewrites():
    """None (the caller evaluates) for a zero or unit combined coefficient, a zero number, a
    missing factor or a monomial written with and without a coefficient; else the evaluated
    sum (tolerance 0)."""
    from ntgpy.models.chain_maps import assembled_sum

    x, y = sympy.symbols("x y", real=True)
    for number, terms in [(None, [(0.5, (x,)), (-0.5, (x,))]),     # combined to 0
                          (None, [(0.5, (x,)), (0.5, (x,))]),      # combined to 1
                          (None, [(1.0, (x,))]), (None, [(-1.0, (x,))]),
                          (0.0, [(2.0, (x,))]), (None, [(2.0, (None,))]),
                          (None, [(None, (x,)), (2.0, (x,))])]:
        assert assembled_sum(number, terms) is None
    F = sympy.Float
    _same(assembled_sum(1.5, [(0.25, (x,)), (None, (y,)), (0.5, (x,)), (-3.0, (x, y))]),
          F(1.5) + F(0.25) * x + y + F(0.5) * x + F(-3.0) * x * y)
    _same(assembled_sum(None, [(sympy.S.NegativeOne, (y, x + F(2.0)))]), -(y * (x + F(2.0))))


def test_quadratic_forms_with_unit_float_coefficients():
    """Float ±1.0 coefficients (and m1 c = ±1.0) stay Floats in SymPy's products, as here."""
    F = sympy.Float
    th, w, a = sympy.symbols("y0_0 y0_1 y0_2", real=True)
    u = a - w * th
    for z in [(th, w), (th + F(0.5), w), (th + F(-1.0), w)]:
        for m in [(F(1.0), F(-1.0), F(1.0)), (F(-1.0), F(1.0), F(2.0)), (F(2.0), F(0.5), F(3.0))]:
            _same(quadratic_form2(z, m), _quad_reference(z, m))
            for r in (F(1.0), F(-1.0), F(0.5)):
                _same(quadratic_cost2(z, m, r, u), _quad_reference(z, m) + r * u**2)


def test_without_sympys_direct_constructors_the_operator_forms_are_used(monkeypatch):
    """A SymPy without ``_args_sortkey`` / ``_from_args`` (chain_maps' import guard): every
    builder takes the operator form, so the paper's centralized maps keep their keys."""
    import ntgpy.models.chain_maps as cm

    s = cs.centralized_system(oc.PAPER_CHAIN)
    direct = [canonical_key(t.maps_spec[0], t.flag_variables, t.param_symbols) for t in s.types]
    monkeypatch.setattr(cm, "_DIRECT", False)
    th, w, acc = sympy.symbols("y0_0 y0_1 y0_2", real=True)
    assert cm.assembled_sum(0.5, [(2.0, (th,))]) is None
    z, m = (th, w), (sympy.Float(34.4), sympy.Float(5.07), sympy.Float(3.84))
    _same(quadratic_form2(z, m), _quad_reference(z, m))
    s = cs.centralized_system(oc.PAPER_CHAIN)
    assert [canonical_key(t.maps_spec[0], t.flag_variables, t.param_symbols)
            for t in s.types] == direct
