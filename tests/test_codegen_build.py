"""Tests of the cached build of pointwise maps (ntgpy.codegen.pointwise, ntgpy.codegen.symbolic).

A cache hit must do no symbolic work, in the same and in a new process; the symengine path
must give the same structure and the same derivatives as SymPy's.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import sympy

from ntgpy.codegen import symbolic
from ntgpy.codegen.pointwise import pointwise_routines
from ntgpy.flat import PointwiseMap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
a, b, c, d = sympy.symbols("a b c d", real=True)
p = sympy.Symbol("p", real=True)

# Maps of the kinds the build benchmark uses: atan2 and sqrt (a kinematic car), nested
# atan/atan2 (a car with trailer), a ratio of polynomials, a parameter.
MAPS = [
    sympy.atan2(b, a),
    sympy.sqrt(a**2 + b**2),
    sympy.atan(3.0 * (a * d - b * c) / (a**2 + b**2)**sympy.Rational(3, 2)),
    sympy.atan2(b, a) + sympy.atan(5.0 * (a * d - b * c) / (a**2 + b**2)**1.5),
    sympy.sin(a) * sympy.exp(c * p) / (2 + d**2),
    3 * a - b + p,
]


def _run(code, env):
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, env=env, cwd=ROOT, check=False, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("codegen", ["c", "numpy"])
def test_cache_hit_in_a_new_process_does_no_symbolic_work(tmp_path, codegen):
    """Second process: sympy.diff, sympy.cse and the symengine path are made to raise."""
    env = dict(os.environ, NTGPY_CACHE_DIR=str(tmp_path), PYTHONPATH=ROOT,
               NTGPY_CODEGEN=codegen)
    build = """
        import json, os, numpy as np, sympy
        if os.environ.get("FORBID"):
            import ntgpy.codegen.pointwise as pw
            def forbidden(*a, **k):
                raise AssertionError("symbolic work on a cache hit")
            sympy.diff = sympy.cse = sympy.Expr.diff = forbidden
            pw.derivatives = pw.common_subexpressions = forbidden
        from ntgpy import FlatSystem
        from ntgpy.codegen import c_available
        if os.environ["NTGPY_CODEGEN"] == "c" and not c_available():
            print(json.dumps({"skip": True}))
            raise SystemExit
        s = FlatSystem(states=lambda y, q: [y[0][0], y[0][1]],
                       inputs=lambda y, q: [y[0][2] - 0.5 * (1 - y[0][0]**2) * y[0][1]
                                            + sympy.atan2(y[0][1], 1 + y[0][0]**2) * q[0]],
                       nderivs=2, nparams=1)
        F = np.array([[0.3, -1.2], [0.7, 0.1], [1.5, -0.4]]); P = np.array([[0.2, 0.9]])
        m = s.maps
        print(json.dumps({"cached": bool(m.cached), "backend": s.backend,
                          "value": m.value(F, P).tolist(), "jac": m.jacobian(F, P).tolist(),
                          "hess": m.hessian(F, P).tolist(), "jac_fun": m.jac_fun.tolist(),
                          "hess_var": m.hess_var.tolist()}))
    """
    first = _run(build, env)
    if first.get("skip"):
        pytest.skip("no C compiler")
    second = _run(build, dict(env, FORBID="1"))
    assert not first["cached"] and second["cached"]
    assert first["backend"] == second["backend"] == codegen
    for k in ("value", "jac", "hess", "jac_fun", "hess_var"):
        assert second[k] == first[k]   # the same routines: bitwise equal


def test_key_is_exact_in_numbers(tmp_path, monkeypatch):
    """Expressions differing in the last bit of a float are different entries."""
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    m1 = PointwiseMap([0.1 * a**2], [a], codegen="numpy")
    m2 = PointwiseMap([float(np.nextafter(0.1, 1.0)) * a**2], [a], codegen="numpy")
    m3 = PointwiseMap([0.1 * a**2], [a], codegen="numpy")
    assert not m1.cached and not m2.cached and m3.cached
    F = np.array([[1.0]])
    assert m1.value(F)[0, 0] == m3.value(F)[0, 0] == 0.1
    assert m2.value(F)[0, 0] == np.nextafter(0.1, 1.0)


@pytest.mark.skipif(symbolic.ENGINE != "symengine", reason="symengine not installed")
def test_symengine_derivatives_equal_sympys():
    """Same structure; the same derivatives, checked exactly (simplify of the difference) on
    the smaller maps and at random points on all (1e-12 relative: two algebraically equal
    forms of one derivative evaluated in floating point, a few ulp times the growth of
    the nested quotients)."""
    variables, syms = [a, b, c, d], [a, b, c, d, p]
    jac_se, hess_se, engine = symbolic.derivatives(MAPS, variables, syms)
    assert engine == "symengine"
    jac_sp, hess_sp = symbolic.sympy_derivatives(MAPS, variables)
    assert [j[:2] for j in jac_se] == [j[:2] for j in jac_sp]
    assert [h[:3] for h in hess_se] == [h[:3] for h in hess_sp]
    for (f, _, e1), (_, _, e2) in zip(jac_se, jac_sp):
        if f in (0, 1, 4, 5):
            assert sympy.simplify(e1 - e2) == 0
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.5, 2.0, (20, 5))
    for e1, e2 in zip([j[2] for j in jac_se] + [h[3] for h in hess_se],
                      [j[2] for j in jac_sp] + [h[3] for h in hess_sp]):
        f1, f2 = sympy.lambdify(syms, e1, "numpy"), sympy.lambdify(syms, e2, "numpy")
        v1 = np.broadcast_to(f1(*pts.T), 20)
        v2 = np.broadcast_to(f2(*pts.T), 20)
        np.testing.assert_allclose(v1, v2, rtol=1e-12, atol=1e-14)


def test_unevaluated_derivative_falls_back_to_sympy():
    """Abs of a real symbol: SymPy knows d|a|/da = sign(a) from the assumption."""
    jac, _, engine = symbolic.derivatives([sympy.Abs(a) * b], [a, b])
    assert engine == "sympy"
    assert jac[0][2] == b * sympy.sign(a)


def test_common_subexpressions_rebuild_the_expressions():
    exprs = [sympy.sin(a * b) + (a * b)**2, sympy.cos(a * b) * p]
    reps, reduced = symbolic.common_subexpressions(exprs, [a, b, p])
    assert all(str(s).startswith("c") for s, _ in reps)
    full = list(reduced)
    for s, e in reversed(reps):
        full = [r.xreplace({s: e}) for r in full]
    for r, e in zip(full, exprs):
        assert sympy.simplify(r - e) == 0


def test_routines_agree_across_back_ends(tmp_path, monkeypatch):
    """The C and numpy routines of the same map evaluate the same trees (1e-13 relative: libm
    against numpy's transcendental functions and x**n as multiplications, a few ulp)."""
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    rn = pointwise_routines(MAPS, [a, b, c, d], [p], codegen="numpy")
    try:
        rc = pointwise_routines(MAPS, [a, b, c, d], [p], codegen="c")
    except Exception as exc:  # noqa: BLE001 -- only CompilerUnavailable is expected
        pytest.skip(f"no C back end: {exc}")
    assert (rc.backend, rn.backend) == ("c", "numpy")
    rng = np.random.default_rng(0)
    F, P = rng.uniform(0.5, 2.0, (4, 13)), rng.uniform(0.5, 2.0, (1, 13))
    for r in ("value", "jacobian", "hessian"):
        fc, fn = getattr(rc, r), getattr(rn, r)
        np.testing.assert_allclose(fc(F, P, fc.new_buffer(13)), fn(F, P, fn.new_buffer(13)),
                                   rtol=1e-13, atol=1e-15)
    for k in ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2", "linear",
              "constant_jacobian", "reads_params"):
        np.testing.assert_array_equal(getattr(rc, k), getattr(rn, k))
