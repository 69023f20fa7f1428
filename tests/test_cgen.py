"""Tests of the compiled C back end (ntgpy.codegen.c) against the numpy generator.

Tolerance: 1e-13 relative. Both back ends evaluate the same common-subexpression trees in the
same order; they differ only in libm against numpy's own transcendental functions and in
``x**n`` as multiplications against ``pow``, a few ulp per operation. Inputs are drawn away from
the poles and branch cuts of the functions tested, and sums of powers have terms of one sign, so
that no cancellation amplifies those ulp (with ``x**2*y - 7*y**3`` near a root the relative
difference reaches 1e-13, an absolute 2e-15).
"""

import concurrent.futures
import os
import pickle

import numpy as np
import pytest
import sympy

from ntgpy import codegen
from ntgpy.codegen import c as cgen
from ntgpy.codegen.numpy_gen import generate_numpy
from ntgpy.flat import PointwiseMap

RTOL = 1e-13

x, y, z = sympy.symbols("x y z", real=True)
p, q = sympy.symbols("p q", real=True)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A private cache directory; skips the module's C tests if no C compiler works here."""
    path = tmp_path_factory.mktemp("ntgpy-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NTGPY_CACHE_DIR", str(path))
        mp.delenv("NTGPY_CODEGEN", raising=False)
        try:
            cgen.generate_c({"out": [x + 1]}, [x], [], "probe")
        except codegen.CompilerUnavailable as exc:
            pytest.skip(f"no working C compiler: {exc}")
        yield path


def _inputs(nvar, npar, T, seed=0):
    rng = np.random.default_rng(seed)
    F = rng.uniform(0.5, 2.0, (nvar, T))   # positive: log, sqrt, fractional powers
    P = rng.uniform(-2.0, 2.0, (npar, T))
    return F, P


def _both(outputs, variables, params, name, T):
    outputs = {k: [sympy.sympify(e) for e in v] for k, v in outputs.items()}
    fc = cgen.generate_c(outputs, variables, params, name)
    fn = generate_numpy(outputs, variables, params, name)
    F, P = _inputs(len(variables), len(params), T)
    rc, rn = fc(F, P, *_as_tuple(fc.new_buffer(T))), fn(F, P, *_as_tuple(fn.new_buffer(T)))
    return fc, _as_tuple(rc), _as_tuple(rn)


def _as_tuple(r):
    return r if isinstance(r, tuple) else (r,)


CASES = {
    "polynomial": [x**2 * y + 3 * x * y * z + 7 * y**3 + 1, x * y * z, 2 * x + y - 5],
    "integer powers": [x**2, x**3, x**5, x**8, x**21, x**64, x**70, (x + y)**3, x**-1,
                       x**-2, y**-7, x**3 * y**-4],
    "fractional powers": [sympy.sqrt(x), x**sympy.Rational(-1, 2), x**sympy.Rational(3, 2),
                          x**sympy.Rational(-5, 2), x**sympy.Rational(1, 3),
                          x**sympy.Rational(2, 3), x**sympy.Float(0.7), x**y,
                          (x + y)**sympy.Rational(7, 2)],
    "functions": [sympy.sin(x), sympy.cos(y) * x, sympy.exp(x - y), sympy.log(x * y),
                  sympy.sqrt(x + y), sympy.Abs(x - y), sympy.tan(x / 3), sympy.atan2(x, y),
                  sympy.tanh(x), sympy.sin(x)**2 + sympy.cos(x)**2 * y, sympy.pi * x,
                  sympy.sqrt(2) * y, sympy.E * x],
    "van der pol": [z - (0.1 * (1 - 5.25 * x**2) * y - x),
                    0.01 * (1 - 6070 * (x + 0.227)**2) * y - 4 * (x + 0.227) + 0.057 * x * y],
}


@pytest.mark.parametrize("T", [1, 121])
@pytest.mark.parametrize("case", sorted(CASES))
def test_matches_numpy(cache_dir, case, T):
    _, rc, rn = _both({"out": CASES[case]}, [x, y, z], [], case.replace(" ", "_"), T)
    np.testing.assert_allclose(rc[0], rn[0], rtol=RTOL, atol=0)


@pytest.mark.parametrize("T", [1, 121])
def test_parameters_constants_several_and_empty_outputs(cache_dir, T):
    outputs = {"a": [x * p + q, sympy.Integer(3), sympy.sin(p) * y, sympy.Float(-0.5)],
               "b": [],
               "c": [x * p + q, sympy.Integer(0), p * q, x**2 * sympy.exp(q)]}
    fc, rc, rn = _both(outputs, [x, y], [p, q], "mixed", T)
    assert len(rc) == 3 and rc[1].shape == (0, T)
    for a, b in zip(rc, rn):
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=0)
    # Constant rows come from new_buffer and are never written by the routine.
    a, b, c = fc.new_buffer(T)
    np.testing.assert_array_equal(a[[1, 3]], [[3.0] * T, [-0.5] * T])
    np.testing.assert_array_equal(c[1], 0.0)
    a[[1, 3]] = 42.0
    c[1] = 42.0
    F, P = _inputs(2, 2, T)
    out = fc(F, P, a, b, c)
    assert out[0] is a and out[1] is b and out[2] is c
    np.testing.assert_array_equal(a[[1, 3]], 42.0)
    np.testing.assert_array_equal(c[1], 42.0)


def test_single_output_returns_array(cache_dir):
    fc = cgen.generate_c({"out": [x * y]}, [x, y], [], "single")
    F, P = _inputs(2, 0, 5)
    buf = fc.new_buffer(5)
    assert fc(F, P, buf) is buf
    np.testing.assert_array_equal(buf[0], F[0] * F[1])
    assert "ntgpy_single" in fc.__source__


def test_slow_path_converts_like_numpy(cache_dir):
    """Arguments the C entry rejects are converted (inputs) or written through (outputs)."""
    fc = cgen.generate_c({"out": [x * p, sympy.Integer(2), y**3]}, [x, y], [p], "slow")
    F, P = _inputs(2, 1, 9)
    ref = fc(F, P, fc.new_buffer(9)).copy()
    np.testing.assert_allclose(ref[[0, 2]], [F[0] * P[0], F[1]**3], rtol=RTOL)
    # Fortran order, strided, float32 and list inputs.
    np.testing.assert_array_equal(fc(np.asfortranarray(F), P.tolist(), fc.new_buffer(9)), ref)
    big = np.zeros((2, 18))
    big[:, ::2] = F
    np.testing.assert_array_equal(fc(big[:, ::2], P, fc.new_buffer(9)), ref)
    np.testing.assert_allclose(fc(F.astype(np.float32), P, fc.new_buffer(9)),
                               fc(F.astype(np.float32).astype(float), P, fc.new_buffer(9)))
    # A non-contiguous output view: written rows only, constant rows left alone.
    out = np.full((3, 18), 7.0)
    fc(F, P, out[:, ::2])
    np.testing.assert_array_equal(out[[0, 2], ::2], ref[[0, 2]])
    np.testing.assert_array_equal(out[1], 7.0)
    np.testing.assert_array_equal(out[:, 1::2], 7.0)
    with pytest.raises(ValueError, match="F must have shape"):
        fc(F[:1], P, fc.new_buffer(9))
    with pytest.raises(ValueError, match="P must have shape"):
        fc(F, P[:, :4], fc.new_buffer(9))
    with pytest.raises(ValueError, match="out must have shape"):
        fc(F, P, np.empty((2, 9)))


def test_cache_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    outputs = {"out": [x**2 * sympy.sin(y)]}
    try:
        f1 = cgen.generate_c(outputs, [x, y], [], "cached")
    except codegen.CompilerUnavailable as exc:
        pytest.skip(f"no working C compiler: {exc}")
    assert f1.__compiled__ and os.path.dirname(f1.__library__) == str(tmp_path / "cgen")
    mtime = os.stat(f1.__library__).st_mtime_ns
    f2 = cgen.generate_c(outputs, [x, y], [], "cached")
    assert not f2.__compiled__ and f2.__library__ == f1.__library__
    assert os.stat(f2.__library__).st_mtime_ns == mtime
    # Other flags are another library; no temporary files are left behind.
    monkeypatch.setenv("NTGPY_CFLAGS", "-O1")
    f3 = cgen.generate_c(outputs, [x, y], [], "cached")
    assert f3.__compiled__ and f3.__library__ != f1.__library__
    assert not [f for f in os.listdir(tmp_path / "cgen") if ".tmp." in f]


def test_concurrent_builds_of_one_source(tmp_path, monkeypatch, cache_dir):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    outputs = {"out": [sympy.exp(x) * y, x / y]}
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        fns = list(pool.map(lambda _: cgen.generate_c(outputs, [x, y], [], "race"), range(4)))
    F, P = _inputs(2, 0, 11)
    results = [f(F, P, f.new_buffer(11)) for f in fns]
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])
    assert len({f.__library__ for f in fns}) == 1
    assert not [f for f in os.listdir(tmp_path / "cgen") if ".tmp." in f]


def test_pointwise_map_c_pickles(cache_dir):
    exprs = [30 * (x**2 + y**2) + 0.1 * (z - 0.1 * (1 - 5.25 * x**2) * y + x)**2,
             z - (0.1 * (1 - 5.25 * x**2) * y - x) + p]
    mc = PointwiseMap(exprs, [x, y, z], [p], codegen="c")
    mn = PointwiseMap(exprs, [x, y, z], [p], codegen="numpy")
    assert hasattr(mc._derivs, "__library__") and not hasattr(mn._derivs, "__library__")
    m2 = pickle.loads(pickle.dumps(mc))
    assert m2.codegen == "c"
    for fn in (m2._value, m2._jac, m2._hess, m2._derivs):
        assert not fn.__compiled__          # rebuilt from the disk cache
    F, P = _inputs(3, 1, 121)
    for meth in ("value", "jacobian", "hessian"):
        np.testing.assert_allclose(getattr(m2, meth)(F, P), getattr(mn, meth)(F, P),
                                   rtol=RTOL, atol=0)
    jc, hc = m2._derivs(F, P, m2._jac.new_buffer(121), m2._hess.new_buffer(121))
    np.testing.assert_allclose(jc, mn.jacobian(F, P), rtol=RTOL, atol=0)
    np.testing.assert_allclose(hc, mn.hessian(F, P), rtol=RTOL, atol=0)


def test_codegen_environment(monkeypatch, cache_dir):
    monkeypatch.setenv("NTGPY_CODEGEN", "numpy")
    m = PointwiseMap([x * y], [x, y])
    assert m.codegen is None and m._value.__source__.startswith("def value(")
    np.testing.assert_array_equal(m.value(np.array([[2.0], [3.0]])), [[6.0]])
    monkeypatch.setenv("NTGPY_CODEGEN", "c")
    assert hasattr(pickle.loads(pickle.dumps(m))._value, "__library__")   # env read on rebuild
    assert hasattr(PointwiseMap([x * y], [x, y])._value, "__library__")
    assert not hasattr(PointwiseMap([x * y], [x, y], codegen="numpy")._value, "__library__")
    monkeypatch.setenv("NTGPY_CODEGEN", "fortran")
    with pytest.raises(ValueError, match="NTGPY_CODEGEN"):
        PointwiseMap([x * y], [x, y])
    with pytest.raises(ValueError, match="codegen"):
        PointwiseMap([x * y], [x, y], codegen="C++")


def test_numpy_path_without_cache_or_compiler(tmp_path, monkeypatch):
    """NTGPY_CODEGEN=numpy never touches a compiler; auto falls back to numpy without one."""
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("NTGPY_CODEGEN", "numpy")
    F = np.array([[1.0, 2.0], [3.0, 4.0]])
    m = PointwiseMap([x**2 * y], [x, y])
    np.testing.assert_array_equal(m.value(F), [[3.0, 16.0]])
    monkeypatch.setenv("NTGPY_CODEGEN", "auto")
    m = PointwiseMap([x**2 * y], [x, y])
    assert m._value.__source__.startswith("def value(")
    np.testing.assert_array_equal(m.jacobian(F), [[6.0, 16.0], [1.0, 4.0]])
    with pytest.raises(codegen.CompilerUnavailable):
        PointwiseMap([x**2 * y], [x, y], codegen="c")
    assert not codegen.c_available()


def test_broken_compiler_is_unavailable(tmp_path, monkeypatch, cache_dir):
    """A compiler that cannot build anything (here: a bad flag) raises CompilerUnavailable."""
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("NTGPY_CFLAGS", "-fno-such-flag-for-ntgpy")
    with pytest.raises(codegen.CompilerUnavailable, match="does not work"):
        cgen.generate_c({"out": [x * y]}, [x, y], [], "broken")
    m = PointwiseMap([x * y], [x, y], codegen="auto")
    assert m._value.__source__.startswith("def value(")


def test_unsupported_and_bad_input(cache_dir):
    with pytest.raises(codegen.UnsupportedExpression):
        cgen.generate_c({"out": [sympy.besselj(0, x)]}, [x], [], "bessel")
    with pytest.raises(ValueError, match="neither variables nor params"):
        cgen.generate_c({"out": [x * y]}, [x], [], "unknown")
    with pytest.raises(ValueError, match="identifiers"):
        cgen.generate_c({"F": [x]}, [x], [], "badname")


def test_math_macros_cover_printer():
    from sympy.printing.c import get_math_macros

    assert set(get_math_macros().values()) <= set(cgen.MATH_MACROS)
