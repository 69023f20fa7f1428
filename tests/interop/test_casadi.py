"""Tests of ntgpy.interop.casadi: the exported CasADi NLP is the NLP ntgpy solves."""

import doctest
import os
import subprocess
import sys

import numpy as np
import pytest
import sympy

if os.environ.get("CI"):
    import casadi as ca  # installed by `make test` (extra 'dev'): must not skip in CI
else:
    ca = pytest.importorskip("casadi", reason="casadi is not installed (extras 'dev' or "
                                              "'bench': pip install 'ntgpy[bench]')")

import ntgpy  # noqa: E402
from ntgpy.interop import casadi as nc  # noqa: E402
from ntgpy.models import walking_robot as wr  # noqa: E402
from ntgpy.models import walking_robot_linear as wl  # noqa: E402
from ntgpy.distributed import CONSISTENCY, DEVIATION, local_problem  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402

from conftest import vdp_problem  # noqa: E402


def _paper_centralized():
    z0 = wr.to_z(wl.PAPER.x0(), wl.PAPER.params)
    return cr.centralized_problem(), None, {"x0": (z0, z0)}


def _paper_agent():
    problem = local_problem(cr.coupled_agents().agents[1])  # the middle oscillator: 2 neighbours
    P = 0.1 * np.random.default_rng(5).normal(size=(problem.system.nparams, problem.timepts.size))
    return problem, P, {DEVIATION: (-np.inf, 2.0), CONSISTENCY: (-np.inf, 3.0)}


def _small():
    problem = vdp_problem(nparams=1, ntimepts=11)
    return problem, (lambda t: np.cos(t)[None]), None


CASES = {"small (Van der Pol, every kind of term)": _small,
         "paper centralized (81 variables)": _paper_centralized,
         "paper agent 2 (27 variables, parameters)": _paper_agent}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    problem, params, bounds = CASES[request.param]()
    return problem, params, bounds, nc.export(problem, params, bounds)


def test_same_nlp_values_and_derivatives(case):
    # Same functions evaluated by two codes (ntgpy's generated C/numpy with sympy.cse, and
    # CasADi's SX virtual machine): equal to rounding, 1e-12 relative to the largest entry.
    problem, params, bounds, cnlp = case
    nlp = problem.nlp(params=params, bounds=bounds)
    lam = ca.SX.sym("lam", nlp.m)
    fun = ca.Function("d", [cnlp.x, cnlp.p, lam], [
        cnlp.f, cnlp.g, ca.gradient(cnlp.f, cnlp.x), ca.jacobian(cnlp.g, cnlp.x),
        ca.hessian(cnlp.f + ca.dot(lam, cnlp.g), cnlp.x)[0]])
    np.testing.assert_array_equal(cnlp.lbg, nlp.cl)
    np.testing.assert_array_equal(cnlp.ubg, nlp.cu)
    rng = np.random.default_rng(11)
    for _ in range(3):
        x = 0.3 * rng.normal(size=nlp.n)
        mult = rng.normal(size=nlp.m)
        f, g, grad, jac, hess = (np.asarray(ca.densify(v)) for v in fun(x, cnlp.p_value, mult))
        assert f.item() == pytest.approx(nlp.objective(x), rel=1e-12)
        for got, ref in ((g.ravel(), nlp.constraints(x)), (grad.ravel(), nlp.gradient(x)),
                         (jac, nlp.jacobian_sparse(x).toarray()),
                         (hess, nlp.hessian_sparse(x, mult, 1.0).toarray())):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_same_solution_and_iterations(case):
    # Both run IPOPT with the same options from the same start on the same NLP. The two
    # libraries' Ipopt builds and their derivative codes differ by rounding only, so the
    # iterates stay together: same iteration count, objectives to 1e-10 relative (bench/run.py
    # records ~1e-15), coefficients to 1e-6 (IPOPT's tol is 1e-8 on the scaled KKT error).
    problem, params, bounds, cnlp = case
    guess = problem.coefs_from_flat_outputs(problem.timepts, np.zeros(
        (problem.system.noutputs, problem.timepts.size)) + 0.05)
    ours = ntgpy.solve(problem, guess, params=params, bounds=bounds)
    solver = cnlp.nlpsol()
    sol = solver(**cnlp.arguments(guess))
    assert ours.success and solver.stats()["success"]
    assert solver.stats()["iter_count"] == ours.iterations
    assert float(sol["f"]) == pytest.approx(ours.cost, rel=1e-10)
    np.testing.assert_allclose(np.asarray(sol["x"]).ravel(), ours.coefs, atol=1e-6)


def test_mx_export_and_new_arguments(rng):
    problem, params, bounds = _paper_agent()
    sx = nc.export(problem, params, bounds)
    mx = nc.export(problem, params, bounds, symbolic="MX")
    x = 0.2 * rng.normal(size=problem.nvars)
    for a, b in zip(sx.function()(x, sx.p_value), mx.function()(x, mx.p_value)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=1e-14)
    # new parameters and bounds without a new export
    P2 = np.ones_like(params)
    args = sx.arguments(x, params=P2, bounds={"u": (-0.5, 0.5)})
    nlp2 = problem.nlp(params=P2, bounds={"u": (-0.5, 0.5)})
    np.testing.assert_array_equal(args["lbg"], nlp2.cl)
    f, g = sx.function()(x, args["p"])
    np.testing.assert_allclose(np.asarray(g).ravel(), nlp2.constraints(x), rtol=1e-12,
                               atol=1e-12)
    with pytest.raises(ValueError, match="x0 must have shape"):
        sx.arguments(np.zeros(3))
    with pytest.raises(ValueError, match="symbolic"):
        nc.export(problem, params, symbolic="numpy")
    with pytest.raises(TypeError, match="OptimalControlProblem"):
        nc.export("problem")


def test_sympy_translation(rng):
    a, b = sympy.symbols("a b", real=True)
    exprs = [sympy.sin(a) * sympy.cos(b) + sympy.exp(a / 3), sympy.atan2(a, b) + sympy.sqrt(b**2),
             sympy.Abs(a) ** sympy.Rational(3, 2) + 1 / b + a**-3, sympy.log(b**2) * sympy.tanh(a),
             sympy.Piecewise((a, a > b), (b**2, True)), sympy.Max(a, b, 0) - sympy.Min(a, 1),
             sympy.pi * a + sympy.Float("0.1") * b]
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fun = ca.Function("f", [x, y], [ca.vertcat(*[nc.sympy_to_casadi(e, {a: x, b: y})
                                               for e in exprs])])
    ref = sympy.lambdify((a, b), exprs, "numpy")
    for av, bv in rng.uniform(0.2, 2.0, (5, 2)) * [[1, -1]]:
        np.testing.assert_allclose(np.asarray(fun(av, bv)).ravel(), ref(av, bv), rtol=1e-14)
    with pytest.raises(TypeError, match="no CasADi translation for gamma"):
        nc.sympy_to_casadi(sympy.gamma(a), {a: x})
    with pytest.raises(TypeError, match="symbol b has no CasADi counterpart"):
        nc.sympy_to_casadi(a + b, {a: x})


def test_import_ntgpy_does_not_import_casadi():
    code = ("import sys, ntgpy, ntgpy.ocp, ntgpy.nlp, ntgpy.solvers, ntgpy.interop; "
            "assert 'casadi' not in sys.modules, 'casadi imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_docstring_examples():
    assert doctest.testmod(nc).failed == 0
