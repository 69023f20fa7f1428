"""Tests of the SQP back end (ntgpy.solvers.sqp): IPOPT is the reference."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ntgpy import BSplineBasis, Constraint, OptimalControlProblem, solve
from ntgpy.solvers import SQPOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from conftest import double_integrator  # noqa: E402


@pytest.fixture(scope="module")
def paper_instances():
    from paper_instances import capture  # the only call sites of the walking-robot model
    cen, agents = capture(n_centralized=3, n_distributed=2)
    return cen + agents


def test_paper_problems_match_ipopt(paper_instances):
    # Both converge to KKT tolerance 1e-8 on O(1..10) costs with the same active set:
    # the objectives agree far inside the 1e-6 relative target of issue 14 (measured <= 2e-8).
    kinds = {i.kind for i in paper_instances}
    assert kinds == {"centralized", "agent"}
    for inst in paper_instances:
        ref = inst.ipopt
        assert ref.success
        res = solve(inst.problem, inst.guess, solver="sqp", params=inst.params,
                    bounds=inst.bounds, multipliers=inst.multipliers)
        assert res.success and res.status == 0, res.message
        assert res.cost == pytest.approx(ref.cost, rel=1e-6)
        assert res.kkt.max() <= 1e-8
        assert res.iterations <= 10 and res.info["qp_solves"] >= res.iterations


def test_real_time_iteration_is_one_qp(paper_instances):
    inst = next(i for i in paper_instances if i.kind == "agent")
    rti = solve(inst.problem, inst.guess, solver="sqp", params=inst.params, bounds=inst.bounds,
                multipliers=inst.multipliers, options=SQPOptions(fixed_iterations=1),
                feasibility_tol=1e-4)
    assert rti.status == 1 and rti.iterations == 1 and rti.info["qp_solves"] == 1
    assert rti.success, rti.message
    # one Newton step from the shifted plan: close to, not at, the optimum (measured 1e-8)
    assert rti.cost == pytest.approx(inst.ipopt.cost, rel=1e-4)
    assert rti.kkt.stationarity > 1e-10


def _final_y(lb, ub, name):
    return Constraint(lambda x, u, p: [x[0]], lb, ub, name=name)


def reach(final, terminal_cost=None, initial_cost=None):
    return OptimalControlProblem(
        double_integrator(), BSplineBasis.uniform(0, 1, 4, 3, 2), np.linspace(0, 1, 41),
        integral_cost=lambda x, u, p: u[0]**2, quadrature="simpson",
        terminal_cost=terminal_cost, initial_cost=initial_cost,
        initial=[Constraint.equality(lambda x, u, p: x, [0, 0], name="x0")], final=final)


def test_infeasible_linearisation_uses_elastic_qp():
    # y(1)² >= 1 and y(1) <= 3 linearised at y(1) = 0.1 ask for d >= 4.95 and d <= 2.9: no
    # QP step exists, the NLP is feasible. min ∫u² with y(0) = ẏ(0) = 0, y(1) = 1 (ẏ(1) free)
    # is u = 3(1 − t), cost 3, exact on cubic splines with Simpson's rule: solver tolerance.
    ocp = reach([Constraint(lambda x, u, p: [x[0]**2], lb=1, name="far"),
                 _final_y(-np.inf, 3, "cap")])
    t = np.linspace(0, 1, 41)
    guess = ocp.coefs_from_flat_outputs(t, (0.1 * t**2)[None])
    res = solve(ocp, guess, solver="sqp")
    assert res.success, res.message
    assert res.info["elastic_qps"] >= 1
    assert res.cost == pytest.approx(3.0, abs=1e-8)
    ref = solve(ocp, guess)
    assert res.cost == pytest.approx(ref.cost, rel=1e-6)


def test_locally_infeasible_point_is_reported():
    # y(1)² >= 1 at y ≡ 0: the constraint's gradient vanishes, the elastic QP cannot move
    ocp = reach([Constraint(lambda x, u, p: [x[0]**2], lb=1, name="far")])
    res = solve(ocp, np.zeros(ocp.nvars), solver="sqp")
    assert not res.success and res.status == -2 and "infeasible" in res.message


def test_nonconvex_hessian_is_convexified():
    # ∫u² − 10 y(1)² with |y(1)| <= 1: the Hessian of the Lagrangian is indefinite even on the
    # null space of the initial conditions (y = s t² gives 4s² − 10s²), so eigenvalues are
    # modified. Optimum y(1) = ±1, cost 3 − 10 = −7 (solver tolerance).
    ocp = reach([_final_y(-1, 1, "box")], terminal_cost=lambda x, u, p: -10 * x[0]**2)
    t = np.linspace(0, 1, 41)
    guess = ocp.coefs_from_flat_outputs(t, (0.5 * t**2)[None])
    res = solve(ocp, guess, solver="sqp")
    assert res.success, res.message
    assert res.info["convexified_iterations"] >= 1
    assert res.info["min_hessian_eigenvalue"] < 0
    assert res.cost == pytest.approx(-7.0, abs=1e-7)
    assert res.trajectory().outputs([1.0])[0, 0] == pytest.approx(1.0, abs=1e-7)


def test_hessian_indefinite_off_the_equality_null_space_keeps_newton_steps():
    # −10 y(0)² is concave, but y(0) = 0 is fixed: the Hessian is positive definite on the
    # null space of the equality rows, so H + σ Y Yᵀ (Y the range of J_Eᵀ) factors and the QP
    # (hence the Newton step) is unchanged: the unconstrained-quadratic optimum (rest-to-rest,
    # 12) is reached in one step plus the confirming iterate.
    ocp = reach([Constraint.equality(lambda x, u, p: x, [1, 0], name="xf")],
                initial_cost=lambda x, u, p: -10 * x[0]**2)
    res = solve(ocp, solver="sqp")
    assert res.success, res.message
    assert res.info["range_shift"] > 0 and res.info["min_hessian_eigenvalue"] is None
    assert res.cost == pytest.approx(12.0, abs=1e-8)
    assert res.iterations <= 2


def test_sqp_options_validated():
    ocp = reach([_final_y(-1, 1, "box")])
    with pytest.raises(ValueError, match="unknown SQP option.*valid options"):
        solve(ocp, solver="sqp", options={"max_iter": 3})
    with pytest.raises(ValueError, match="fixed_iterations"):
        SQPOptions(fixed_iterations=0)
    with pytest.raises(ValueError, match="SQPOptions.tol"):
        SQPOptions(tol=float("nan"))
    with pytest.raises(TypeError, match="SQPOptions or a dict"):
        solve(ocp, solver="sqp", options=[1])
    far = reach([Constraint(lambda x, u, p: [x[0]**2], lb=1, name="far")])
    t = np.linspace(0, 1, 41)
    guess = far.coefs_from_flat_outputs(t, (0.1 * t**2)[None])
    res = solve(far, guess, solver="sqp", options={"max_iterations": 1})
    assert res.status == -1 and "maximum number of iterations" in res.message


def test_result_as_dict_is_json():
    ocp = reach([_final_y(-1, 1, "box")])
    d = json.loads(json.dumps(solve(ocp, solver="sqp").as_dict()))
    assert d["solver"] == "sqp" and len(d["coefs"]) == ocp.nvars
    assert set(d["kkt"]) == {"stationarity", "primal_feasibility", "complementarity"}


def rosenbrock_path():
    """Unconstrained ∫(1 − y)² + 100(ẏ − y²)² + 0.01u²: a curved valley far from the guess."""
    return OptimalControlProblem(
        double_integrator(), BSplineBasis.uniform(0, 1, 4, 3, 2), np.linspace(0, 1, 21),
        integral_cost=lambda x, u, p: (1 - x[0])**2 + 100 * (x[1] - x[0]**2)**2 + 0.01 * u[0]**2)


def test_line_search_backtracks_and_its_failure_is_reported():
    ocp = rosenbrock_path()
    guess = np.full(ocp.nvars, -1.2)
    res = solve(ocp, guess, solver="sqp")
    assert res.success and res.info["backtracks"] >= 1, res.message
    ref = solve(ocp, guess)
    assert res.cost == pytest.approx(ref.cost, rel=1e-8)  # both to KKT tolerance 1e-8
    # steps may not shrink below 0.9: the first rejected step ends the solve
    bad = solve(ocp, guess, solver="sqp",
                options={"min_step": 0.9, "second_order_correction": False})
    assert not bad.success and bad.status == -3 and "line search failure" in bad.message


def test_multipliers_seed_the_qp_active_set():
    # the first QP starts from the active set of the given multipliers (DAQP's dual_start)
    from conftest import vdp_problem
    ocp = vdp_problem(nparams=0)
    ref = solve(ocp, solver="sqp")
    guess = ref.coefs + 1e-3 * np.sin(np.arange(ocp.nvars))
    cold = solve(ocp, guess, solver="sqp")
    warm = solve(ocp, guess, solver="sqp", multipliers=ref.multipliers)
    assert cold.success and warm.success
    assert warm.info["qp_iterations"] < cold.info["qp_iterations"]  # measured 2 vs 10
    assert solve(ocp, ref.coefs, solver="sqp", multipliers=ref.multipliers).iterations == 0


def test_time_budget_status():
    ocp = rosenbrock_path()
    res = solve(ocp, np.full(ocp.nvars, -1.2), solver="sqp", time_budget=1e-6)
    assert res.status == -4 and not res.success
    assert res.message.startswith("time budget exceeded after") and "SQP" in res.message


def test_non_finite_evaluation_is_reported():
    import sympy
    ocp = reach([_final_y(-1, 1, "box")], terminal_cost=lambda x, u, p: sympy.sqrt(x[0]))
    t = np.linspace(0, 1, 41)
    res = solve(ocp, ocp.coefs_from_flat_outputs(t, (-0.5 * t**2)[None]), solver="sqp")
    assert res.status == -6 and not res.success and "non-finite" in res.message


def test_prepared_real_time_iteration_is_the_one_step_sqp(paper_instances):
    from ntgpy.solvers import RealTimeIteration
    for inst in (next(i for i in paper_instances if i.kind == k) for k in ("agent", "centralized")):
        x0 = inst.bounds["x0"][0]
        rti = RealTimeIteration(inst.problem, inst.guess, measured="x0", params=inst.params,
                                bounds=inst.bounds, multipliers=inst.multipliers,
                                feasibility_tol=1e-4)
        res = rti.feedback(x0)
        ref = solve(inst.problem, inst.guess, solver="sqp", params=inst.params,
                    bounds=inst.bounds, multipliers=inst.multipliers,
                    options=SQPOptions(fixed_iterations=1), feasibility_tol=1e-4)
        assert res.success and res.status == 1, res.message
        # the same QP, solved by DAQP from the same active set: equal to rounding (1e-9)
        np.testing.assert_allclose(res.coefs, ref.coefs, atol=1e-9)
        assert res.cost == pytest.approx(ref.cost, rel=1e-10)
        assert res.max_violation == pytest.approx(ref.max_violation, abs=1e-12)
        assert res.info["preparation_s"] > 0 and res.solve_wall_s == res.info["feedback_s"]
        # a second measurement reuses the prepared QP
        again = rti.feedback(np.asarray(x0) + 1e-3)
        assert again.status == 1 and not np.allclose(again.coefs, res.coefs)


def test_real_time_iteration_input_checked():
    from ntgpy.solvers import RealTimeIteration
    far = reach([Constraint(lambda x, u, p: [x[0]**2], lb=1, name="far")])
    with pytest.raises(ValueError, match="linear"):
        RealTimeIteration(far, np.zeros(far.nvars), measured="far")
    with pytest.raises(ValueError, match="measured must name"):
        RealTimeIteration(far, np.zeros(far.nvars), measured="x1")
    rti = RealTimeIteration(far, np.ones(far.nvars), measured="x0")
    with pytest.raises(ValueError, match="finite"):
        rti.feedback([np.nan, 0])


def test_screened_qp_is_the_qp_on_every_row():
    # DaqpQP.solve hands DAQP a subset of the rows and adds the violated ones (constraint
    # generation): the minimiser of a strictly convex QP is unique, so it must equal DAQP's
    # on every row; 1e-9: both stop at DAQP's primal tolerance 1e-10 on O(1) data
    import daqp
    from ntgpy.solvers.qp import DaqpQP
    rng = np.random.default_rng(3)
    n, m = 6, 60
    Q = rng.normal(size=(n, n))
    H = Q @ Q.T + n * np.eye(n)
    grad, J, g = 10 * rng.normal(size=n), rng.normal(size=(m, n)), np.zeros(m)
    cl, cu = -np.ones(m), np.ones(m)
    cl[:2] = cu[:2] = 0.3          # two equality rows
    cu[10:20] = np.inf             # one-sided rows
    qp = DaqpQP(cl, cu, 2000)
    d, lam, flag = qp.solve(H, grad, J, g, np.zeros(m))
    ref, _, ref_flag, info = daqp.solve(H, grad, J, cu - g, cl - g, qp.sense,
                                        primal_tol=1e-10, eps_prox=0.0)
    assert flag == ref_flag == 1
    assert np.count_nonzero(info["lam"]) > 2  # inequality rows active at the minimiser ...
    assert qp.daqp_calls > qp.solves == 1     # ... that the first screened QP left out
    np.testing.assert_allclose(d, ref, atol=1e-9)
    np.testing.assert_allclose(lam, info["lam"], atol=1e-9)
    # an infeasible QP is DAQP's own verdict on every row
    cl[5], cu[5] = 50.0, np.inf
    J[5] = 0.0
    qp = DaqpQP(cl, cu, 2000)
    assert qp.solve(H, grad, J, g, np.zeros(m))[2] == -1


def test_screened_qp_takes_the_warm_starts_neighbouring_rows():
    # a warm start shifted by one point (the receding horizon's) marks the row next to the
    # one active now: DaqpQP.solve hands DAQP the marked row's neighbours too, so one DAQP
    # call finds the minimiser (without them: a second call after row 2 is found violated)
    from ntgpy.solvers.qp import DaqpQP
    m = 10
    H, grad = np.eye(2), np.array([-2.0, 0.0])    # unconstrained minimiser d = (2, 0)
    J = np.zeros((m, 2))
    J[:, 0] = 1.0
    cl, cu = np.full(m, -5.0), np.full(m, 5.0)
    cu[2] = 1.0                                   # the row active at the minimiser
    dual = np.zeros(m)
    dual[3] = 0.5                                 # the warm start's row, one point later
    qp = DaqpQP(cl, cu, 2000)
    d, lam, flag = qp.solve(H, grad, J, np.zeros(m), dual)
    assert flag == 1 and qp.daqp_calls == 1
    np.testing.assert_allclose(d, [1.0, 0.0], atol=1e-12)   # exact data: rounding only
    assert np.flatnonzero(lam).tolist() == [2] and lam[2] == pytest.approx(1.0)


def test_dense_derivatives_are_the_sparse_ones(paper_instances):
    # NLP.jacobian_dense / hessian_dense place the sparse values (no arithmetic): exact
    inst = paper_instances[0]
    nlp = inst.problem.nlp(params=inst.params, bounds=inst.bounds)
    x, lam = inst.guess, inst.multipliers
    J = nlp.jacobian_dense(x)
    np.testing.assert_array_equal(J, nlp.jacobian_sparse(x).toarray())
    H = nlp.hessian_dense(x, lam, 1.0)
    np.testing.assert_array_equal(H, nlp.hessian_sparse(x, lam, 1.0).toarray())
    # filled in place at the structure's positions: a second point overwrites every value
    y = x + 1e-2
    assert nlp.jacobian_dense(y, J) is J
    np.testing.assert_array_equal(J, nlp.jacobian_sparse(y).toarray())
    np.testing.assert_array_equal(nlp.hessian_dense(y, lam, 0.5, H),
                                  nlp.hessian_sparse(y, lam, 0.5).toarray())
    with pytest.raises(ValueError, match="out must be a C-contiguous float array"):
        nlp.jacobian_dense(x, np.zeros((nlp.n, nlp.m)).T)
    # the constraint vector is computed once per point and read-only
    g = nlp.constraints(x)
    assert nlp.constraints(x.copy()) is g and not g.flags.writeable
    assert nlp.constraints(y) is not g and np.all(g == nlp.constraints(x))


def test_reported_values_are_those_of_the_returned_coefs(paper_instances, monkeypatch):
    # solve() takes the SQP back end's final objective and constraints only when they were
    # evaluated at the very array it returns (BackendOutput.values); otherwise it evaluates
    # the NLP at the returned coefs. Tolerance 0: the same compiled evaluation of the same x.
    import dataclasses

    import ntgpy.solvers as solvers
    from ntgpy.solvers.result import constraint_violation

    inst = next(i for i in paper_instances if i.kind == "agent")
    kw = dict(solver="sqp", params=inst.params, bounds=inst.bounds,
              multipliers=inst.multipliers)

    def at_coefs(res):
        nlp = inst.problem.nlp(params=inst.params, bounds=inst.bounds)
        return nlp.objective(res.coefs), constraint_violation(nlp.cl, nlp.cu,
                                                              nlp.constraints(res.coefs))

    ref = solve(inst.problem, inst.guess, **kw)
    assert ref.status == 0 and (ref.cost, ref.max_violation) == at_coefs(ref)
    # one step (status 1): x + d was never evaluated by the back end
    rti = solve(inst.problem, inst.guess, options=SQPOptions(fixed_iterations=1),
                feasibility_tol=1e-4, **kw)
    assert rti.status == 1 and rti.max_violation > 0
    assert (rti.cost, rti.max_violation) == at_coefs(rti)
    # a back end whose values belong to another point: not trusted
    real = solvers.solve_sqp

    def stale(nlp, x0, *args):
        out = real(nlp, x0, *args)
        y = out.x + 1e-2
        f, g = nlp.objective(y), np.array(nlp.constraints(y))
        return dataclasses.replace(out, values=(out.x.copy(), f, g))

    monkeypatch.setattr(solvers, "solve_sqp", stale)
    res = solve(inst.problem, inst.guess, **kw)
    assert np.array_equal(res.coefs, ref.coefs)
    assert (res.cost, res.max_violation) == (ref.cost, ref.max_violation) == at_coefs(res)
