"""Tests of ntgpy.rhc.CentralizedRHC on the paper's centralized problem (Section V, Fig. 2)."""

import dataclasses

import numpy as np
import pytest

from ntgpy import solve
from ntgpy.closed_loop import RunOptions, run
from ntgpy.closed_loop import closed_loop_cost as run_cost
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc
from ntgpy.models import chain_linear as cl
from ntgpy.rhc import CentralizedRHC, RHCOptions
from ntgpy.trajectory import SplineTrajectory

N_TO_PI = 22  # 22 updates of 0.15 s cover [0, 3.3] ⊃ [0, π]


@pytest.fixture(scope="module")
def problem():
    return cr.centralized_problem()


@pytest.fixture(scope="module")
def paper_run(problem):
    return cr.run_centralized(n_updates=N_TO_PI, problem=problem)


def test_positions_reach_fixed_point_within_half_period(paper_run):
    # Section V: "positions are brought suitably close to their fixed point values within a
    # half-period of π seconds"; we quantify it as 0.05 rad (measured 0.034).
    k = np.searchsorted(paper_run.time, np.pi)
    assert np.max(np.abs(paper_run.states[0::2, k])) < 0.05
    assert paper_run.success and paper_run.n_fallbacks == 0


def test_terminal_constraint_met_at_every_update(paper_run, problem):
    d = cl.chain_data(oc.PAPER_CHAIN)
    for u in paper_run.updates:
        zT = SplineTrajectory(problem.system, problem.basis, u.coefs, u.t).states(u.t + 6.0)[:, 0]
        norms = [np.sqrt(zT[2 * i:2 * i + 2] @ d.P[i] @ zT[2 * i:2 * i + 2]) for i in range(3)]
        # Ω_i(ε/2): ‖z_i‖_P <= ε/(2√3) = 0.0577; IPOPT's constraint tolerance is 1e-8 on the
        # squared norm, i.e. ~1e-7 on the norm.
        assert max(norms) <= d.terminal_radius + 1e-6


def test_prediction_matches_simulation_with_exact_model(paper_run):
    # The plant is the model, so the predicted state at t_{k+1} equals the simulated one up to
    # the integrator's tolerance (rtol 1e-8, atol 1e-10 over 0.15 s): 1e-6.
    for prev, nxt in zip(paper_run.updates[:-1], paper_run.updates[1:]):
        np.testing.assert_allclose(prev.predicted_state_next, nxt.state, atol=1e-6)


def test_inputs_respect_bound_at_timepts_and_report_between_per_input(paper_run):
    # Collocation enforces |u| <= 1 at the 121 timepts only: the fine-grid maximum between
    # them is reported per input, and exceeds 1 slightly (measured 1.0098, 1.0000, 1.0083
    # over the whole run; 2 % is the runner's stated inter-sample tolerance).
    m = paper_run.max_abs_input
    assert m.shape == (3,) and np.all(m < 1.02) and np.max(m) > 1.0
    np.testing.assert_allclose(paper_run.max_input_violation, np.maximum(m - 1, 0))
    assert paper_run.time[1] - paper_run.time[0] <= 0.01 + 1e-12


def test_warm_start_needs_fewer_iterations(problem):
    warm = cr.run_centralized(n_updates=6, problem=problem)
    cold = cr.run_centralized(n_updates=6, problem=problem, options=RHCOptions(warm_start=False))
    it_w = sum(u.iterations for u in warm.updates[1:])
    it_c = sum(u.iterations for u in cold.updates[1:])
    assert it_w < it_c
    np.testing.assert_allclose(warm.states[:, -1], cold.states[:, -1], atol=1e-6)


def test_injected_solver_failure_falls_back_and_completes(problem):
    calls = []

    def flaky(prob, guess, **kw):
        calls.append(1)
        res = solve(prob, guess, **kw)
        if len(calls) == 4:  # update k = 3
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    out = cr.run_centralized(n_updates=8, problem=problem, options=RHCOptions(solver=flaky))
    assert len(out.updates) == 8
    assert [u.fallback for u in out.updates] == [False] * 3 + [True] + [False] * 4
    bad = out.updates[3]
    assert not bad.success and bad.status == -99 and bad.fallback_reason == "solver status"
    assert bad.coefs is None and bad.message == "injected"
    # the applied control at update 3 is the remainder of update 2's prediction
    assert out.plans[3] is out.plans[2]
    assert np.all(np.isfinite(out.states))


def test_time_budget_rejects_a_slow_solve(problem):
    out = cr.run_centralized(n_updates=3, problem=problem,
                             options=RHCOptions(time_budget=1e-6))
    assert all(u.fallback_reason == "time budget" for u in out.updates)
    assert all("time_budget" in u.message for u in out.updates)
    # no verified prediction at all: the saturated terminal controller, |u| <= 1
    assert np.max(np.abs(out.inputs)) <= 1.0 + 1e-12


def test_bad_input(problem):
    with pytest.raises(ValueError, match="period must satisfy"):
        CentralizedRHC(problem, 0.0)
    with pytest.raises(ValueError, match="period must satisfy"):
        CentralizedRHC(problem, 7.0)
    with pytest.raises(ValueError, match="unknown constraint"):
        CentralizedRHC(problem, 0.15, options=RHCOptions(initial_constraint="z0"))
    with pytest.raises(ValueError, match="solver must be"):
        RHCOptions(solver="fmincon")
    with pytest.raises(ValueError, match="time_budget"):
        RHCOptions(time_budget=-1)
    with pytest.raises(ValueError, match="time_budget"):
        RHCOptions(time_budget=float("nan"))
    with pytest.raises(ValueError, match="initial_guess"):
        CentralizedRHC(problem, 0.15, initial_guess=np.zeros(3))
    with pytest.raises(ValueError, match="input_bounds"):
        CentralizedRHC(problem, 0.15, input_bounds=(1, -1))
    ctrl = cr.centralized_rhc(problem=problem)
    plant, z0 = oc.plant_z(oc.PAPER_CHAIN), oc.PAPER_CHAIN.z0()
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        run(ctrl, plant, z0[:4], n_updates=1)
    with pytest.raises(ValueError, match="x0 must be finite"):
        run(ctrl, plant, np.full(6, np.nan), n_updates=1)
    with pytest.raises(ValueError, match="exactly one"):
        run(ctrl, plant, z0)
    with pytest.raises(ValueError, match="t0 must be a finite"):
        run(ctrl, plant, z0, t0=float("nan"), n_updates=1)
    with pytest.raises(ValueError, match="t0 must be a finite"):
        run(ctrl, plant, z0, t0=float("inf"), n_updates=1)
    with pytest.raises(ValueError, match="dt must be"):
        RunOptions(dt=0)


def test_input_bounds_default_to_the_problems_input_constraint(problem):
    lb, ub = CentralizedRHC(problem, 0.15).input_bounds
    np.testing.assert_array_equal(lb, -np.ones(3))
    np.testing.assert_array_equal(ub, np.ones(3))
    lb, ub = CentralizedRHC(problem, 0.15, input_bounds=(-2, 2)).input_bounds
    np.testing.assert_array_equal(ub, 2 * np.ones(3))


def test_sqp_and_real_time_iteration_reproduce_ipopt(problem):
    # Converged SQP reaches the same optima as IPOPT (both to KKT tolerance 1e-8), so the
    # closed loops agree to ~1e-8 rad (measured 1.4e-8 over 67 updates; 1e-6 here, 12 updates).
    # One real-time iteration per update (prepared before the measurement, one QP after it)
    # stays within 0.1 % of the converged closed-loop cost (measured 4e-7 relative).
    n = 12
    ref = cr.run_centralized(n_updates=n, problem=problem)
    sqp = cr.run_centralized(n_updates=n, problem=problem, options=RHCOptions(solver="sqp"))
    rti = cr.run_centralized(n_updates=n, problem=problem,
                             options=RHCOptions(solver="sqp", real_time_iteration=True))
    assert sqp.n_fallbacks == rti.n_fallbacks == 0
    assert np.max(np.abs(sqp.states - ref.states)) < 1e-6
    d = cl.chain_data(oc.PAPER_CHAIN)
    cost = lambda r: float(np.sum(run_cost(r.time, cr.stage_costs(r.states, r.inputs, d))))  # noqa: E731
    assert abs(cost(rti) / cost(ref) - 1) < 1e-3
    # after the first updates' transient (KKT residual of one step above the 1e-2 threshold:
    # those converge fully), every update is one prepared step (measured: 9 of the 12)
    steps = [u for u in rti.updates if u.preparation_s > 0]
    assert len(steps) >= 8 and all(u.iterations == 1 for u in steps)
    assert all(u.kkt_residual <= RHCOptions().rti_kkt_threshold for u in rti.updates)
    with pytest.raises(ValueError, match="real_time_iteration"):
        RHCOptions(real_time_iteration=True)


def test_per_output_spaces_in_receding_horizon():
    """CentralizedRHC on a BSplineProduct. Two copies of one space give the shared-space
    closed loop: the NLPs are the same and the warm start differs only in the order of the
    least-squares products (measured 9e-16; tolerance 1e-12 leaves room for BLAS rounding, far
    below the 1e-8 of IPOPT's tol that a different NLP would show). Different degrees per
    output run without fallbacks."""
    from ntgpy import BSplineBasis, BSplineProduct, Constraint, FlatSystem, OptimalControlProblem

    two = FlatSystem(noutputs=2, nderivs=2, inputs=lambda y, p: [y[0][2], y[1][2]],
                     states=lambda y, p: [y[0][0], y[0][1], y[1][0], y[1][1]])
    space = BSplineBasis.uniform(0, 2, 4, 5, 2)

    def controller(basis):
        ocp = OptimalControlProblem(
            two, basis, np.linspace(0, 2, 21),
            integral_cost=lambda x, u, p: sum(v**2 for v in x) + 0.1 * (u[0]**2 + u[1]**2),
            initial=[Constraint.equality(lambda x, u, p: x, np.zeros(4), name="x0")],
            trajectory=[Constraint(lambda x, u, p: u, -5, 5, name="u")])
        return CentralizedRHC(ocp, 0.5)

    def plant(t, x, u):
        return [x[1], u[0], x[3], u[1]]

    x0 = np.array([1.0, 0.0, -0.5, 0.0])
    shared = run(controller(space), plant, x0, n_updates=6)
    product = run(controller(BSplineProduct([space, space])), plant, x0, n_updates=6)
    assert shared.n_fallbacks == product.n_fallbacks == 0
    np.testing.assert_allclose(product.states, shared.states, rtol=0, atol=1e-12)
    mixed = run(controller(BSplineProduct([space, BSplineBasis.uniform(0, 2, 3, 4, 3)])),
                plant, x0, n_updates=6)
    assert mixed.n_fallbacks == 0
    assert np.abs(mixed.states[:, -1]).max() < np.abs(x0).max()
