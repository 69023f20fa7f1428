"""Tests of the cold build's C generation (ntgpy.codegen.c, ntgpy.codegen.units): the direct
printer, identical routines compiled once, translation units compiled in parallel.

Tolerance of the printer test: 1e-14 relative, with inputs in [0.5, 2] (no cancellation): the
direct printer evaluates sums and products in the trees' own argument order where SymPy's
printer sorts them, and a rational coefficient as ``p*x/q``; each differs by a few ulp.
"""

import os
import shutil

import numpy as np
import pytest
import sympy

from ntgpy import codegen
from ntgpy.codegen import c as cgen
from ntgpy.codegen import cache, units
from ntgpy.codegen.numpy_gen import generate_numpy
from ntgpy.codegen.pointwise import grouped_routines

x, y = sympy.symbols("x y", real=True)
p = sympy.Symbol("p", real=True)

# Each node kind the direct printer handles, and two it hands to SymPy's (sign, 2**x).
EXPRS = [
    -x / (2 * y), x * y**-2, 1 / (x + y), sympy.Rational(-2, 3) * x * y / (x + 1),
    x**sympy.Rational(-3, 2) + x**sympy.Rational(5, 2), 1 / (x * y), sympy.Float(-0.1) * x,
    2**x, x**sympy.Rational(1, 3), sympy.exp(-x) * sympy.atan2(-y, x), 2**40 * x,
    sympy.Mul(-1, x + y, evaluate=False), sympy.sign(x - 1) * sympy.Abs(y - 1),
    sympy.sqrt(x) / sympy.sqrt(y), sympy.pi * sympy.log(x) + sympy.E, x - y * p,
    sympy.Add(x, sympy.Add(-y, 1, evaluate=False), evaluate=False), -x**3,
]


@pytest.fixture
def cache_root(tmp_path, monkeypatch):
    """A private cache; skips when no C compiler is found."""
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NTGPY_CODEGEN", raising=False)
    if not codegen.c_available():
        pytest.skip("no C compiler")
    return tmp_path / "cache" / "cgen"


def test_direct_printer_matches_numpy(cache_root):
    fc = cgen.generate_c({"out": EXPRS}, [x, y], [p], "printer")
    fn = generate_numpy({"out": EXPRS}, [x, y], [p], "printer")
    rng = np.random.default_rng(3)
    F, P = rng.uniform(0.5, 2.0, (2, 11)), rng.uniform(0.5, 2.0, (1, 11))
    np.testing.assert_allclose(fc(F, P, fc.new_buffer(11)), fn(F, P, fn.new_buffer(11)),
                               rtol=1e-14, atol=0)
    # sign and 2**x by SymPy's printer, in the renamed symbols; integers past int as doubles
    for text in ("(((v0 - 1) > 0) - ((v0 - 1) < 0))", "pow(2, v0)", "1099511627776.0*v0"):
        assert text in fc.__source__


def test_identical_maps_share_one_compiled_routine(cache_root):
    exprs = [sympy.atan2(y, x), sympy.sqrt(x**2 + y**2) * p]
    other = [x * y]
    r0, r1, r2 = grouped_routines([(exprs, [x, y], [p]), (other, [x, y], [p]),
                                   (list(exprs), [x, y], [p])], "c")
    source = open(r2.value.__library__[:-3] + ".c").read()
    assert "void ntgpy_m2_value(long T, const double *F, const double *P, double *out0) " \
           "{ ntgpy_m0_value(T, F, P, out0); }" in source
    rng = np.random.default_rng(4)
    F, P = rng.uniform(0.5, 2.0, (2, 7)), rng.uniform(0.5, 2.0, (1, 7))
    for r in ("value", "jacobian", "hessian"):
        f0, f2 = getattr(r0, r), getattr(r2, r)
        np.testing.assert_array_equal(f2(F, P, f2.new_buffer(7)), f0(F, P, f0.new_buffer(7)))
    np.testing.assert_array_equal(r1.value(F, P, r1.value.new_buffer(7)), [F[0] * F[1]])


def test_large_library_compiles_in_units_into_one_library(cache_root, monkeypatch):
    monkeypatch.setattr(cgen, "UNIT_BYTES", 100)
    monkeypatch.setattr(cgen, "parallel_jobs", lambda: 3)
    monkeypatch.setattr(units, "parallel_jobs", lambda: 2)   # three units, two at a time
    specs = [([sympy.sin(k * x) * y], [x, y], []) for k in range(1, 5)]
    maps = grouped_routines(specs, "c")
    source = open(maps[0].value.__library__[:-3] + ".c").read()
    assert source.count(units.UNIT_SEPARATOR) == 2            # three units, one per "core"
    assert len({m.value.__library__ for m in maps}) == 1       # linked into one library
    F = np.array([[0.3, 0.7], [2.0, 3.0]])
    for k, m in enumerate(maps, start=1):
        np.testing.assert_allclose(m.value(F, None, m.value.new_buffer(2)),
                                   [np.sin(k * F[0]) * F[1]], rtol=1e-15)
    assert not [f for f in os.listdir(cache_root) if ".tmp." in f]


def test_a_failing_unit_is_reported_and_leaves_no_temporary(cache_root):
    source = "int ntgpy_ok(void) { return 0; }" + units.UNIT_SEPARATOR + "this is not C;"
    with pytest.raises(codegen.CodegenError, match="rejected the generated source"):
        cache.compile_library(source, "bad")
    assert not [f for f in os.listdir(cache_root) if ".tmp." in f]


def test_large_sources_compile_at_og_with_the_pragma(cache_root, tmp_path, monkeypatch):
    """-Og and gcc's cheaper register allocation above QUICK_COMPILE_BYTES, -O1 below."""
    calls = tmp_path / "calls"
    cc = tmp_path / "cc"
    real = shutil.which(cache.compiler_command()[0])
    cc.write_text(f'#!/bin/sh\necho "$@" >> {calls}\nexec {real} "$@"\n')
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    small = grouped_routines([([x * y], [x, y], [])], "c")[0]
    assert "ira-algorithm" not in open(small.value.__library__[:-3] + ".c").read()
    assert all("-O1" in line.split() for line in calls.read_text().splitlines())
    calls.unlink()
    monkeypatch.setattr(cgen, "QUICK_COMPILE_BYTES", 100)
    monkeypatch.setattr(units, "QUICK_COMPILE_BYTES", 100)
    large = grouped_routines([([x * y + 1], [x, y], [])], "c")[0]
    assert "ira-algorithm=priority" in open(large.value.__library__[:-3] + ".c").read()
    assert all("-Og" in line.split() and "-O1" not in line.split()
               for line in calls.read_text().splitlines())
    np.testing.assert_array_equal(large.value(np.array([[2.0], [3.0]]), None,
                                              large.value.new_buffer(1)), [[7.0]])
