"""Tests of ntgpy.distributed: Algorithm 1 on the paper's oscillators (Section V, Fig. 3)."""

import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from ntgpy import solve
from ntgpy.distributed import AgentSpec, CoupledAgents, simulate_distributed
from ntgpy.models import walking_robot as wr
from ntgpy.models import walking_robot_ocp as wo

N_PAPER = 67  # our run: 67 updates of 0.15 s ≈ 10 s (the paper's text gives no length)


@pytest.fixture(scope="module")
def init():
    return wo.initial_solve()


@pytest.fixture(scope="module")
def paper_runs(init):
    dis = wo.run_distributed(n_updates=N_PAPER, initial=init, progress=False)
    cen = wo.run_centralized(n_updates=N_PAPER, progress=False)
    return dis, cen


def test_distributed_close_to_centralized(paper_runs):
    # Section V: "The centralized and distributed RHC responses are quite close"; the issue
    # quantifies it as 0.01 rad (measured 0.0048 rad, on θ2).
    dis, cen = paper_runs
    assert dis.n_fallbacks == 0
    np.testing.assert_allclose(dis.time, cen.time)
    assert np.max(np.abs(dis.states[0::2] - cen.states[0::2])) < 0.01
    assert dis.updates[0][0].solve_wall_s > 0
    assert len(dis.updates) == N_PAPER - 1 and all(len(u) == 3 for u in dis.updates)


def test_feasible_pair_of_theorem_1_checked(paper_runs):
    # Theorem 1: (ū_i, z̄_i) of eqs. (6)-(7) is feasible for Problem 1 at every update.
    dis, _ = paper_runs
    r_term = wo.paper_data().terminal_radius
    for up in dis.updates:
        for rec in up:
            # terminal set Ω_i(ε/2) on z̄_i(t_k + T): holds with a wide margin
            assert rec.feasible_terminal_norm <= r_term
            # |ū_i| <= 1 at the collocation timepts, to the solver's constraint tolerance
            assert rec.feasible_violation_timepts <= 1e-6
    # Between timepts ū_i (the previous prediction's remainder) exceeds |u| <= 1 slightly,
    # by as much as collocation lets the prediction overshoot between timepts (max |u^p|
    # between timepts is 1.0098 in Fig. 2): the guarantee holds at the timepts only. This
    # asserts the measured disagreement, so a change in either direction is noticed.
    assert 1e-3 < dis.max_feasible_violation < 0.02


def _single(i, coupling=0.0):
    # the same agent without its global index (it runs alone as agent 0)
    return dataclasses.replace(wo.agent_model(i, wr.PAPER, coupling), upstream=None)


class _Slice:
    """Agent i's part of a centralized prediction (the t_0 plan for a one-agent run)."""

    def __init__(self, pred, i):
        self.pred, self.i, self.t_start = pred, i, pred.t_start

    def states(self, t):
        return self.pred.states(t)[2 * self.i:2 * self.i + 2]

    def inputs(self, t):
        return self.pred.inputs(t)[self.i:self.i + 1]


def test_no_coupling_equals_independent_agents():
    from ntgpy.rhc import PredictedTrajectory

    kappa = 0.0
    agents = wo.coupled_agents(coupling=kappa)
    assert agents.upstream == ((0,), (1,), (2,))
    init = wo.initial_solve(coupling=kappa)
    z0 = wr.to_z(wr.PAPER.x0())
    both = simulate_distributed(agents, z0, init, delta=0.15, n_updates=5, progress=False)
    pred = PredictedTrajectory(init.problem, init.coefs, 0.0)
    for i in range(3):
        model = _single(i, kappa)
        one = CoupledAgents(agents=(AgentSpec(_single, (i, kappa)),),
                            plant=lambda t, z, u, m=model: m.dynamics(z, np.zeros(0), u),
                            upstream=((0,),))
        alone = simulate_distributed(one, z0[2 * i:2 * i + 2], _Slice(pred, i), delta=0.15,
                                     n_updates=5, progress=False)
        # Same solves on the same data; only the adaptive integrator's steps differ (it sees
        # 2 instead of 6 states), so agreement is to its tolerance (rtol 1e-8): 1e-6.
        np.testing.assert_allclose(alone.states, both.states[2 * i:2 * i + 2], atol=1e-6)
        costs_a = [u[0].cost for u in alone.updates]
        costs_b = [u[i].cost for u in both.updates]
        np.testing.assert_allclose(costs_a, costs_b, rtol=1e-5)


def _require_dask():
    if os.environ.get("CI"):
        import dask.distributed  # noqa: F401  (installed by `make test`; must not skip in CI)
    return pytest.importorskip("dask.distributed")


def test_executors_give_identical_trajectories(init):
    ref = wo.run_distributed(n_updates=4, initial=init, progress=False)
    with ProcessPoolExecutor(max_workers=2) as ex:
        pp = wo.run_distributed(n_updates=4, initial=init, executor=ex, progress=False)
    # The same arithmetic in another process: identical to rounding (1e-10, the bound).
    np.testing.assert_allclose(pp.states, ref.states, rtol=0, atol=1e-10)
    dd = _require_dask()
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None) as cluster, dd.Client(cluster) as client:
        dk = wo.run_distributed(n_updates=4, initial=init, executor=client.get_executor(),
                                progress=False)
    np.testing.assert_allclose(dk.states, ref.states, rtol=0, atol=1e-10)


def test_injected_agent_failure_applies_feasible_control(init):
    def flaky(prob, guess, agent, t, **kw):
        res = solve(prob, guess, **kw)
        if agent == 1 and abs(t - 0.3) < 1e-9:  # agent 2 of the paper, update k = 2
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    run = wo.run_distributed(n_updates=6, initial=init, solve_fn=flaky, progress=False)
    flags = [[r.fallback for r in up] for up in run.updates]
    assert flags[1] == [False, True, False]
    assert sum(map(sum, flags)) == 1
    assert np.all(np.isfinite(run.states))
    assert len(run.time) == len(wo.run_centralized(n_updates=6, progress=False).time)


def _no_upstream(i):
    return dataclasses.replace(wo.agent_model(i), upstream=None)


def test_bad_input(init):
    agents = wo.coupled_agents()
    z0 = wr.to_z(wr.PAPER.x0())
    with pytest.raises(ValueError, match="unknown agent 5"):
        CoupledAgents(agents=agents.agents, plant=agents.plant, upstream=((0,), (0, 1, 5), (2,)))
    with pytest.raises(ValueError, match="must contain agent 1"):
        CoupledAgents(agents=agents.agents, plant=agents.plant, upstream=((0,), (0,), (2,)))
    # agent 1 reads agents 0 and 2, but this graph says it reads nobody
    bad = CoupledAgents(agents=tuple(AgentSpec(_no_upstream, (i,)) for i in range(3)),
                        plant=agents.plant, upstream=((0,), (1,), (2,)))
    with pytest.raises(ValueError, match="graph"):
        simulate_distributed(bad, z0, init, delta=0.15, n_updates=2)
    with pytest.raises(ValueError, match=r"z0 must have shape \(6,\)"):
        simulate_distributed(agents, z0[:5], init, delta=0.15, n_updates=2)
    with pytest.raises(ValueError, match="a must be"):
        simulate_distributed(agents, z0, init, delta=0.15, n_updates=2, a=-0.1)
    with pytest.raises(ValueError, match="b must be"):
        simulate_distributed(agents, z0, init, delta=0.15, n_updates=2, b=-1.0)
    with pytest.raises(ValueError, match="delta"):
        simulate_distributed(agents, z0, init, delta=0.0, n_updates=2)
    with pytest.raises(TypeError, match="initial"):
        simulate_distributed(agents, z0, "init", delta=0.15, n_updates=2)


def test_dual_mode_switches_to_terminal_controllers(init):
    # Algorithm 1, step 1(a): once ‖z‖_P <= ε, every agent applies u_i = −K_i z_i for good.
    run = wo.run_distributed(n_updates=50, initial=init, dual_mode=True, progress=False)
    assert run.dual_mode_time is not None
    d = wo.paper_data()
    after = run.time >= run.dual_mode_time
    K = d.K
    u_lin = np.stack([-(K[i] @ run.states[2 * i:2 * i + 2, after]) for i in range(3)])
    np.testing.assert_allclose(run.inputs[:, after], u_lin, atol=1e-12)
    # the switch happened at the first update inside Ω_ε
    k = int(np.argmin(np.abs(run.update_times - run.dual_mode_time)))
    z = run.states[:, np.searchsorted(run.time, run.update_times[k])]
    P = np.zeros((6, 6))
    for i in range(3):
        P[2 * i:2 * i + 2, 2 * i:2 * i + 2] = d.P[i]
    assert np.sqrt(z @ P @ z) <= 0.2 + 1e-9
