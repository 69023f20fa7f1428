"""Tests of ntgpy.rhc on the paper's centralized problem (Section V, Fig. 2)."""

import numpy as np
import pytest

from ntgpy import solve
from ntgpy.models import walking_robot as wr
from ntgpy.models import walking_robot_ocp as wo
from ntgpy.rhc import PredictedTrajectory, simulate_rhc

N_TO_PI = 22  # 22 updates of 0.15 s cover [0, 3.3] ⊃ [0, π]


@pytest.fixture(scope="module")
def problem():
    return wo.centralized_problem()


@pytest.fixture(scope="module")
def run(problem):
    return wo.run_centralized(n_updates=N_TO_PI, problem=problem, progress=False)


def test_positions_reach_fixed_point_within_half_period(run):
    # Section V: "positions are brought suitably close to their fixed point values within a
    # half-period of π seconds"; the issue quantifies it as 0.05 rad (measured 0.034).
    k = np.searchsorted(run.time, np.pi)
    assert np.max(np.abs(run.states[0::2, k])) < 0.05
    assert run.success and run.n_fallbacks == 0


def test_terminal_constraint_met_at_every_update(run, problem):
    d = wo.paper_data()
    for u in run.updates:
        zT = PredictedTrajectory(problem, u.coefs, u.t).states(u.t + 6.0)[:, 0]
        norms = [np.sqrt(zT[2 * i:2 * i + 2] @ d.P[i] @ zT[2 * i:2 * i + 2]) for i in range(3)]
        # Ω_i(ε/2): ‖z_i‖_P <= ε/(2√3) = 0.0577; IPOPT's constraint tolerance is 1e-8 on the
        # squared norm, i.e. ~1e-7 on the norm.
        assert max(norms) <= d.terminal_radius + 1e-6


def test_prediction_matches_simulation_with_exact_model(run):
    # The plant is the model, so the predicted state at t_{k+1} equals the simulated one up to
    # the integrator's tolerance (rtol 1e-8, atol 1e-10 over 0.15 s): 1e-6 is the bound.
    for prev, nxt in zip(run.updates[:-1], run.updates[1:]):
        np.testing.assert_allclose(prev.predicted_state_next, nxt.state, atol=1e-6)


def test_inputs_respect_bound_at_timepts_and_report_between(run):
    # Collocation enforces |u| <= 1 at the 121 timepts only: the fine-grid maximum between
    # them is reported, and may exceed 1 slightly (measured 1.0098), never by much.
    assert 1.0 <= run.max_abs_input_between_timepts < 1.05
    assert run.time[1] - run.time[0] <= 0.01 + 1e-12


def test_warm_start_needs_fewer_iterations(problem):
    warm = wo.run_centralized(n_updates=6, problem=problem, progress=False)
    cold = wo.run_centralized(n_updates=6, problem=problem, progress=False, warm_start=False)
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
            import dataclasses
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    out = wo.run_centralized(n_updates=8, problem=problem, progress=False, solver=flaky)
    assert len(out.updates) == 8
    flags = [u.fallback for u in out.updates]
    assert flags == [False, False, False, True, False, False, False, False]
    bad = out.updates[3]
    assert not bad.success and bad.status == -99 and np.all(np.isnan(bad.coefs))
    # the applied control at update 3 is the remainder of update 2's prediction
    assert out.predictions[3] is out.predictions[2]
    assert np.all(np.isfinite(out.states))


def test_bad_input(problem):
    plant = wo.plant_z()
    z0 = wr.to_z(wr.PAPER.x0())
    with pytest.raises(ValueError, match="delta must be positive"):
        simulate_rhc(problem, plant, z0, delta=0.0, n_updates=1)
    with pytest.raises(ValueError, match="exceeds the horizon"):
        simulate_rhc(problem, plant, z0, delta=7.0, n_updates=1)
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        simulate_rhc(problem, plant, z0[:4], delta=0.15, n_updates=1)
    with pytest.raises(ValueError, match="finite"):
        simulate_rhc(problem, plant, np.full(6, np.nan), delta=0.15, n_updates=1)
    with pytest.raises(ValueError, match="exactly one"):
        simulate_rhc(problem, plant, z0, delta=0.15)
    with pytest.raises(ValueError, match="unknown constraint"):
        simulate_rhc(problem, plant, z0, delta=0.15, n_updates=1, initial_constraint="z0")
