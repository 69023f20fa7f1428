"""Tests of ntgpy.flat: flat systems and exact pointwise derivatives."""

import dataclasses
import pickle

import numpy as np
import pytest
import sympy

from ntgpy import FlatSystem, PointwiseMap
from ntgpy.flat import flag_symbols, parameter_symbols

from conftest import vdp_system


def _fd_jacobian(m, F, P, h=1e-6):
    """Central differences of m.value w.r.t. each flag row, pointwise: (nfun, nvar, T)."""
    out = np.zeros((m.nfun, F.shape[0], F.shape[1]))
    for v in range(F.shape[0]):
        e = np.zeros_like(F)
        e[v] = h
        out[:, v] = (m.value(F + e, P) - m.value(F - e, P)) / (2 * h)
    return out


def test_pointwise_derivatives_match_finite_differences(rng):
    a, b, c, p = sympy.symbols("a b c p")
    exprs = [a**2 * b + sympy.sin(c) * p, sympy.exp(a * b) / (2 + c**2), 3 * a - b, p**2 + 1.0]
    m = PointwiseMap(exprs, [a, b, c], [p])
    F = rng.normal(size=(3, 17))
    P = rng.normal(size=(1, 17))
    fd = _fd_jacobian(m, F, P)
    J = m.jacobian(F, P)
    dense = np.zeros_like(fd)
    dense[m.jac_fun, m.jac_var] = J
    # Central differences with h = 1e-6 on O(1) smooth functions: error ~ h² f''' + eps/h,
    # i.e. below 1e-8; 1e-7 leaves margin and would catch any wrong derivative.
    np.testing.assert_allclose(dense, fd, atol=1e-7)
    # Structure: exactly the derivatives that are not identically zero.
    assert set(zip(m.jac_fun.tolist(), m.jac_var.tolist())) == {
        (0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1)}
    # Second derivatives against differences of the exact first derivatives.
    H = m.hessian(F, P)
    for k, (f, v, w) in enumerate(zip(m.hess_fun, m.hess_var, m.hess_var2)):
        assert v >= w
        e = np.zeros_like(F)
        e[w] = 1e-6
        jk = np.flatnonzero((m.jac_fun == f) & (m.jac_var == v))[0]
        fd2 = (m.jacobian(F + e, P)[jk] - m.jacobian(F - e, P)[jk]) / 2e-6
        np.testing.assert_allclose(H[k], fd2, atol=1e-6)
    assert m.linear.tolist() == [False, False, True, True]


def test_flat_system_maps_and_pickling():
    sys = vdp_system()
    assert (sys.nstates, sys.ninputs, sys.noutputs, sys.nflag) == (2, 1, 1, 3)
    F = np.array([[0.5, -1.0], [2.0, 0.0], [1.0, 3.0]])
    u = sys.inputs_from_flag(F)
    th, dth, ddth = F
    np.testing.assert_allclose(u[0], ddth - (0.5 * (1 - th**2) * dth - th), rtol=1e-15)
    np.testing.assert_array_equal(sys.states_from_flag(F), F[:2])
    sys2 = pickle.loads(pickle.dumps(sys))
    np.testing.assert_array_equal(sys2.inputs_from_flag(F), u)


def test_flat_system_is_an_honest_frozen_dataclass():
    """Expressions instead of callables, dataclasses.replace, pickling of the result."""
    sys = vdp_system()
    assert isinstance(sys.states, tuple) and isinstance(sys.inputs, tuple)
    assert sys.maps.exprs == sys.states + sys.inputs
    with pytest.raises(dataclasses.FrozenInstanceError):
        sys.name = "other"
    # The same maps with two more parameters (as the distributed Problem 1 needs them).
    ext = dataclasses.replace(sys, nparams=sys.nparams + 2, name="vdp (extended)")
    assert (ext.nparams, ext.name, ext.param_names) == (2, "vdp (extended)", ("p[0]", "p[1]"))
    assert ext.states == sys.states and ext.inputs == sys.inputs
    assert ext.maps.params == parameter_symbols(2)
    F = np.array([[0.5, -1.0], [2.0, 0.0], [1.0, 3.0]])
    np.testing.assert_array_equal(ext.inputs_from_flag(F, np.zeros((2, 2))),
                                  sys.inputs_from_flag(F))
    # Expressions written directly in the system's symbols give the same system.
    (th, dth, ddth), = flag_symbols([2])
    direct = FlatSystem(states=[th, dth], inputs=[ddth - (0.5 * (1 - th**2) * dth - th)])
    assert direct.states == sys.states and direct.inputs == sys.inputs
    back = pickle.loads(pickle.dumps(ext))
    assert back.states == ext.states and back.nparams == 2 and back.maps.params == ext.maps.params
    np.testing.assert_array_equal(back.states_from_flag(F, np.zeros((2, 2))), F[:2])
    # A replaced field is validated again.
    with pytest.raises(ValueError, match="nparams"):
        dataclasses.replace(sys, nparams=-1)
    with pytest.raises(ValueError, match="neither flag"):
        dataclasses.replace(ext, nparams=0, inputs=[ddth + parameter_symbols(1)[0]])


def test_parameters_enter_at_evaluation():
    sys = vdp_system(nparams=1)
    F = np.array([[1.0], [0.0], [0.0]])
    np.testing.assert_allclose(sys.inputs_from_flag(F, [[0.0]]), [[1.0]])
    np.testing.assert_allclose(sys.inputs_from_flag(F, [[2.0]]), [[3.0]])


def test_bad_flat_systems():
    with pytest.raises(ValueError, match="neither flag"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [sympy.Symbol("q")])
    with pytest.raises(TypeError, match="states must be a callable"):
        FlatSystem(states=1, inputs=lambda y, p: [y[0][0]])
    with pytest.raises(TypeError, match="inputs must be a callable"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs="y0_0")
    with pytest.raises(ValueError, match="nderivs"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [y[0][0]], nderivs=-1)
    with pytest.raises(ValueError, match="noutputs"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [y[0][0]], nderivs=(1, 2),
                   noutputs=3)
    with pytest.raises(TypeError, match="nderivs"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [y[0][0]], nderivs=1.5)
    with pytest.raises(TypeError, match="inputs must return"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [object()])
    with pytest.raises(ValueError, match="nderivs"):
        # reading a derivative the flag does not have
        FlatSystem(states=lambda y, p: [y[0][3]], inputs=lambda y, p: [y[0][0]], nderivs=2)
    with pytest.raises(ValueError, match="nparams"):
        FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [p[0]], nderivs=2)


def test_bad_pointwise_inputs():
    a = sympy.Symbol("a")
    m = PointwiseMap([a**2], [a], [])
    with pytest.raises(ValueError, match="F must have shape"):
        m.value(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="P must have shape"):
        m.value(np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="unknown symbols"):
        PointwiseMap([a * sympy.Symbol("b")], [a], [])
