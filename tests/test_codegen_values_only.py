"""Tests of values-only builds (ntgpy.codegen.pointwise ``values_only``): a flat system's maps
built with a problem's maps compile their values alone; their derivatives are built on first
use and equal the complete map's.

Tolerance 0 throughout: a values-only map's values routine is generated from the same
expressions, common subexpressions and printer as the complete map's, and the fixed compiler
flags (``-ffp-contract=off``, no fast math) make the optimisation level (``-O1`` or ``-Og``,
which depends on the library's size) leave every result bit unchanged; the derivatives built on
first use *are* the complete map's routines.
"""

import logging
import pickle

import numpy as np
import pytest
import sympy

from ntgpy import codegen
from ntgpy.codegen import symbolic
from ntgpy.codegen.pointwise import grouped_routines
from ntgpy.flat import FlatSystem, PointwiseMap, pointwise_maps
from ntgpy.models import chain_systems
from ntgpy.models import oscillator_chain as oc

G = 9.81


def _pvtol(codegen):
    """A planar VTOL (flat outputs need the 4th derivative) reading one parameter."""
    def states(y, p):
        x, z = y
        theta = sympy.atan2(-x[2], z[2] + G)
        return [x[0], z[0], theta, x[1], z[1], sympy.diff(theta, x[2]) * x[3]
                + sympy.diff(theta, z[2]) * z[3]]

    def inputs(y, p):
        x, z = y
        return [sympy.sqrt(x[2]**2 + (z[2] + G)**2) * (1 + p[0]),
                (x[4] * (z[2] + G) - z[4] * x[2]) / (x[2]**2 + (z[2] + G)**2)]

    return FlatSystem(states=states, inputs=inputs, nderivs=4, noutputs=2, nparams=1,
                      codegen=codegen)


def _points(system, T=7, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.5, 2.0, (system.nflag, T)),
            rng.uniform(-0.5, 0.5, (system.nparams, T)))


@pytest.fixture(params=["c", "numpy"])
def backend(request, tmp_path, monkeypatch):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NTGPY_CODEGEN", raising=False)
    if request.param == "c" and not codegen.c_available():
        pytest.skip("no C compiler")
    return request.param


@pytest.fixture
def derivative_builds(monkeypatch):
    """The ``derivatives`` argument of each SymbolicMap built (one per map of a miss)."""
    seen = []
    init = symbolic.SymbolicMap.__init__

    def recording(self, exprs, variables, params=(), derivatives=True):
        seen.append(derivatives)
        init(self, exprs, variables, params, derivatives)

    monkeypatch.setattr(symbolic.SymbolicMap, "__init__", recording)
    return seen


def test_system_maps_with_a_problem_are_values_only_and_unchanged(backend, derivative_builds):
    s = _pvtol(backend)
    y = s.flag_variables
    cost = ([y[2]**2 + y[7]**2], y, s.param_symbols)      # a problem's map beside
    (cmap,) = pointwise_maps([cost], backend, systems=(s,))
    assert derivative_builds == [True, False]             # the system's map: no derivatives
    m = s.__dict__["_maps"]
    assert m.backend == backend and cmap.backend == backend
    F, P = _points(s)
    full = PointwiseMap(*s.maps_spec, codegen=backend)    # the complete map, its own entry
    assert not full.cached
    np.testing.assert_array_equal(s.states_from_flag(F, P), full.value(F, P)[:s.nstates])
    np.testing.assert_array_equal(s.inputs_from_flag(F, P), full.value(F, P)[s.nstates:])
    assert derivative_builds == [True, False, True]
    # asked for, the derivatives are built (the complete map's cache entry: a hit here)
    for attr in ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2", "linear",
                 "constant_jacobian", "reads_params"):
        np.testing.assert_array_equal(getattr(m, attr), getattr(full, attr))
    np.testing.assert_array_equal(m.jacobian(F, P), full.jacobian(F, P))
    np.testing.assert_array_equal(m.hessian(F, P), full.hessian(F, P))
    mb, fb = m.buffers(F.shape[1]), full.buffers(F.shape[1])
    np.testing.assert_array_equal(m.derivatives_routine(F, P, *mb[1:])[1],
                                  full.derivatives_routine(F, P, *fb[1:])[1])
    assert derivative_builds == [True, False, True]       # no symbolic work: a cache hit


def test_first_use_of_a_system_builds_values_only(backend, derivative_builds):
    s = _pvtol(backend)
    F, P = _points(s, seed=1)
    x = s.inputs_from_flag(F, P)
    assert derivative_builds == [False] and s.maps.backend == backend
    full = PointwiseMap(*s.maps_spec, codegen=backend)
    np.testing.assert_array_equal(x, full.value(F, P)[s.nstates:])
    np.testing.assert_array_equal(s.maps.jacobian(F, P), full.jacobian(F, P))


def test_values_only_map_pickles_and_its_derivatives_still_build(backend, derivative_builds):
    s = _pvtol(backend)
    F, P = _points(s, seed=2)
    value = s.maps.value(F, P)
    back = pickle.loads(pickle.dumps(s.maps))
    assert back.cached and derivative_builds == [False]   # rebuilt from the values-only entry
    np.testing.assert_array_equal(back.value(F, P), value)
    np.testing.assert_array_equal(back.hessian(F, P),
                                  PointwiseMap(*s.maps_spec, codegen=backend).hessian(F, P))


def test_values_only_and_complete_entries_are_distinct(backend):
    a, b = sympy.symbols("a b", real=True)
    spec = ([a * sympy.sin(b)], (a, b), ())
    (vals,) = grouped_routines([spec], backend, values_only=[0])
    (full,) = grouped_routines([spec], backend)
    assert vals.values_only and not vals.cached and not full.values_only and not full.cached
    assert grouped_routines([spec], backend, values_only=[0])[0].cached
    np.testing.assert_array_equal(vals.jac_fun, full.jac_fun)
    with pytest.raises(ValueError, match="values_only"):
        grouped_routines([spec], backend, values_only=[1])


def test_coupled_system_values_do_not_build_derivatives(backend, derivative_builds):
    """A coupled system's maps: the types' values alone until derivatives are asked for; the
    values are those of the same system written as one map (tolerance 1e-12 of the largest
    value: other common subexpressions, as in tests/test_stacked.py)."""
    setup = oc.ChainSetup(4)
    stacked = chain_systems.centralized_system(setup)
    F = np.random.default_rng(3).normal(size=(stacked.nflag, 5))
    v = stacked.maps.value(F)
    assert derivative_builds and not any(derivative_builds)
    mono = PointwiseMap(stacked.state_exprs + stacked.input_exprs, stacked.flag_variables,
                        codegen=backend)
    np.testing.assert_allclose(v, mono.value(F), rtol=0, atol=1e-12 * np.abs(v).max())
    nvalues = len(derivative_builds)
    assert stacked.maps.jacobian(F).shape == (stacked.maps.jac_fun.size, 5)
    assert derivative_builds[nvalues:] == [True] * (nvalues - 1)   # the types' maps, complete


def test_lazy_build_is_logged_at_debug(backend, caplog):
    s = _pvtol(backend)
    with caplog.at_level(logging.DEBUG, logger="ntgpy.codegen"):
        s.maps.value(*_points(s))
        assert not any("values-only" in r.message for r in caplog.records)
        s.maps.jac_fun  # noqa: B018
    assert any("derivatives of a values-only map" in r.message for r in caplog.records)


@pytest.mark.parametrize("expr", ["abs", "closed"])
def test_values_only_uses_the_complete_maps_engine(expr):
    """Abs of a real symbol: symengine leaves its derivative unevaluated, so the complete map
    is built by SymPy; the values-only build must be too (the same values code)."""
    a, b = sympy.symbols("a b", real=True)
    e = sympy.Abs(a) * b if expr == "abs" else sympy.atan2(b, a) * sympy.exp(a)
    full = symbolic.SymbolicMap([e], [a, b])
    vals = symbolic.SymbolicMap([e], [a, b], derivatives=False)
    assert vals.engine == full.engine == ("sympy" if expr == "abs" else symbolic.ENGINE)
    assert vals.jac == vals.hess == [] and full.jac
    assert vals.cse(vals.exprs) == full.cse(full.exprs)
