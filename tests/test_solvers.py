"""Tests of ntgpy.solvers: IPOPT, scipy and SQP back ends behind one solve()."""

import json

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from ntgpy import BSplineBasis, Constraint, OptimalControlProblem, solve

from conftest import double_integrator, vdp_problem

BACKENDS = [("ipopt", None, "exact"), ("scipy", "SLSQP", "exact"),
            ("scipy", "SLSQP", "finite-difference"), ("scipy", "trust-constr", "exact"),
            ("sqp", None, "exact")]


def rest_to_rest(umax=None, degree=3, quadrature="simpson", ntimepts=41):
    traj = [] if umax is None else [Constraint(lambda x, u, p: u, -umax, umax, name="u")]
    return OptimalControlProblem(
        double_integrator(), BSplineBasis.uniform(0, 1, 4, degree, 2),
        np.linspace(0, 1, ntimepts), integral_cost=lambda x, u, p: u[0]**2,
        quadrature=quadrature, trajectory=traj,
        initial=[Constraint.equality(lambda x, u, p: x, [0, 0], name="x0")],
        final=[Constraint.equality(lambda x, u, p: x, [1, 0], name="xf")])


@pytest.mark.parametrize("solver, method, derivatives", BACKENDS)
def test_rest_to_rest_analytic(solver, method, derivatives):
    # min ∫u² with y(0) = ẏ(0) = 0, y(1) = 1, ẏ(1) = 0 has u = 6 − 12t, cost 12. With cubic
    # splines (u piecewise linear) and Simpson's rule aligned with the breakpoints the
    # transcription is exact, so the only error is the solver's tolerance: 1e-6 in cost.
    res = solve(rest_to_rest(), solver=solver, method=method, derivatives=derivatives)
    assert res.success, res.message
    assert res.cost == pytest.approx(12.0, abs=1e-6)
    t = np.linspace(0, 1, 101)
    tr = res.trajectory()
    # inputs to 1e-4: the cost is flat (quadratic) near the optimum, so a 1e-6 cost tolerance
    # allows input errors of order sqrt(1e-6 / 12) ~ 3e-4 for the scipy methods
    np.testing.assert_allclose(tr.inputs(t)[0], 6 - 12 * t, atol=3e-4)
    assert res.iterations >= 1
    assert res.solve_wall_s > 0 and res.solve_cpu_s >= 0
    assert tr.states(t).shape == (2, 101) and tr.outputs(t).shape == (1, 101)


def test_rest_to_rest_with_trapezoid_converges_quadratically():
    # The paper's trapezoid rule biases the discrete optimum: the cost error falls as h².
    # Pre-asymptotic on coarse grids; between 161 and 321 timepts the ratio is within 15 % of
    # the asymptotic 4 (measured 3.86).
    errs = [solve(rest_to_rest(degree=5, quadrature="trapezoid", ntimepts=n)).cost - 12
            for n in (81, 161, 321)]
    assert errs[0] > errs[1] > errs[2] > 0
    assert errs[1] / errs[2] == pytest.approx(4.0, rel=0.15)


def _saturated_optimum(umax):
    """Analytic optimum with |u| <= umax: u = sat(k(1/2 − t)), y(1) = ∫(1 − s)u(s) ds = 1."""
    u = lambda s, k: np.clip(k * (0.5 - s), -umax, umax)
    k = brentq(lambda k: quad(lambda s: (1 - s) * u(s, k), 0, 1, points=[0.5])[0] - 1, 12, 1e3)
    return k, quad(lambda s: u(s, k)**2, 0, 1, limit=200)[0]


@pytest.mark.parametrize("solver, method", [("ipopt", None), ("scipy", "SLSQP"), ("sqp", None)])
def test_input_bound_active_on_part_of_horizon(solver, method):
    umax = 4.5
    k, cost = _saturated_optimum(umax)
    ocp = rest_to_rest(umax=umax, degree=5, ntimepts=81)
    res = solve(ocp, solver=solver, method=method)
    assert res.success, res.message
    u = res.inputs[0]
    t = ocp.timepts
    # Feasible at every timept (to IPOPT's constraint tolerance 1e-8, with margin), active
    # (within 1e-6) at timepts near both ends, and close to the bound over the span where the
    # exact optimum saturates (|k(1/2 − t)| >= umax + 1): a C² spline cannot stay exactly on
    # a constant bound, and leaves it a little early; 0.1 bounds that (measured 0.06).
    assert np.max(np.abs(u)) <= umax + 1e-6
    active = np.abs(np.abs(u) - umax) < 1e-6
    assert active[t < 0.2].sum() >= 2 and active[t > 0.8].sum() >= 2
    sat = np.abs(k * (0.5 - t)) >= umax + 1
    assert np.all(np.abs(u[sat]) > umax - 0.1)
    assert np.all(np.abs(u[np.abs(t - 0.5) < 0.1]) < umax - 1)
    # The exact optimum has kinks the C² quintic spline cannot follow: the discrete optimum
    # costs slightly more; 1 % covers it and is far below the unconstrained cost gap (12 vs
    # the saturated cost ~12.6).
    assert res.cost == pytest.approx(cost, rel=1e-2)
    assert cost > 12.3


def test_backends_agree_on_nonlinear_problem():
    ocp = vdp_problem(nparams=0)
    a = solve(ocp, solver="ipopt")
    b = solve(ocp, solver="scipy", method="SLSQP", initial_guess=a.coefs * 0.99)
    assert a.success and b.success
    # Both converge to tolerance 1e-8 (IPOPT) / 1e-10 (SLSQP ftol) on an O(1) cost.
    assert a.cost == pytest.approx(b.cost, rel=1e-6)


def test_sqp_matches_ipopt_on_nonlinear_problem():
    # both converge to KKT tolerance 1e-8 from the same point: 1e-8 relative in cost; the
    # KKT residuals of both are computed the same way at their returned points
    ocp = vdp_problem(nparams=0)
    a = solve(ocp, solver="ipopt")
    b = solve(ocp, solver="sqp", initial_guess=a.coefs * 0.99)
    assert b.success, b.message
    assert b.cost == pytest.approx(a.cost, rel=1e-8)
    assert b.kkt.max() <= 1e-8 and a.kkt.max() <= 1e-6
    warm = solve(ocp, solver="sqp", initial_guess=a.coefs, multipliers=a.multipliers)
    assert warm.success and warm.iterations <= 2


@pytest.mark.parametrize("solver, method, tol", [
    ("ipopt", None, 1e-8), ("sqp", None, 1e-8), ("scipy", "trust-constr", 1e-6),
    ("scipy", "SLSQP", 1e-4)])
def test_kkt_residuals_use_the_backends_multipliers(solver, method, tol):
    # Stationarity with the returned multipliers (in IPOPT's sign convention) is at the back
    # end's own tolerance: IPOPT/SQP 1e-8, trust-constr gtol 1e-8 (measured 2e-9), SLSQP
    # stops on ftol=1e-10 in the objective, hence ~sqrt in the gradient (measured 3e-6).
    res = solve(vdp_problem(nparams=0), solver=solver, method=method)
    assert res.success
    assert res.kkt.stationarity <= tol and res.kkt.primal_feasibility <= 1e-6


def test_result_fields():
    res = solve(rest_to_rest())
    assert res.states is res.states  # computed once
    assert not hasattr(res, "bound_multipliers")
    d = json.loads(json.dumps(res.as_dict()))
    assert d["cost"] == pytest.approx(res.cost) and len(d["states"]) == 2
    assert d["kkt"]["stationarity"] == res.kkt.stationarity


@pytest.mark.parametrize("solver, method", [("ipopt", None), ("scipy", "SLSQP"),
                                            ("scipy", "trust-constr"), ("sqp", None)])
def test_time_budget_stops_every_backend(solver, method):
    # a 1 µs budget stops any back end after its first check; the message says so
    res = solve(vdp_problem(nparams=0), solver=solver, method=method, time_budget=1e-6)
    assert not res.success
    assert res.message.startswith("time budget exceeded after"), res.message
    assert "Unknown status" not in res.message


def test_warm_start_reduces_iterations():
    ocp = vdp_problem(nparams=0)
    cold = solve(ocp)
    warm = solve(ocp, initial_guess=cold.coefs, multipliers=cold.multipliers)
    assert warm.success and warm.iterations < cold.iterations
    assert warm.cost == pytest.approx(cold.cost, rel=1e-8)


def test_ipopt_options_pass_through():
    res = solve(rest_to_rest(), options={"max_iter": 0})
    assert not res.success and res.status == -1  # maximum number of iterations exceeded


def test_bad_solver_input():
    ocp = rest_to_rest()
    with pytest.raises(ValueError, match="solver must be one of"):
        solve(ocp, solver="snopt")
    with pytest.raises(ValueError, match="method"):
        solve(ocp, solver="scipy", method="BFGS")
    with pytest.raises(ValueError, match="no method"):
        solve(ocp, solver="ipopt", method="SLSQP")
    with pytest.raises(ValueError, match="option 'not_an_option'"):
        solve(ocp, options={"not_an_option": 1})
    with pytest.raises(ValueError, match="initial_guess must have shape"):
        solve(ocp, initial_guess=np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        solve(ocp, initial_guess=np.full(ocp.nvars, np.nan))
    with pytest.raises(ValueError, match="derivatives"):
        solve(ocp, derivatives="symbolic")
    with pytest.raises(TypeError, match="OptimalControlProblem"):
        solve("ocp")
    with pytest.raises(ValueError, match="NaN"):
        solve(ocp, bounds={"x0": ([np.nan, 0], [0, 0])})
    with pytest.raises(ValueError, match="multipliers"):
        solve(ocp, multipliers=np.zeros(2))
    with pytest.raises(ValueError, match="no method"):
        solve(ocp, solver="sqp", method="SLSQP")
    for bad in (np.nan, -1.0, 0.0, np.inf, "1e-6"):
        with pytest.raises(ValueError, match="feasibility_tol"):
            solve(ocp, feasibility_tol=bad)
        with pytest.raises(ValueError, match="time_budget"):
            solve(ocp, time_budget=bad)
    with pytest.raises(ValueError, match=r"Unknown solver options: max_iterations.*valid "
                                         r"options: \[.*'maxiter'"):
        solve(ocp, solver="scipy", options={"max_iterations": 5})
    with pytest.raises(ValueError, match="valid options: .*'gtol'"):
        solve(ocp, solver="scipy", method="trust-constr", options={"max_iterations": 5})
