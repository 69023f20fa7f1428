"""Algorithm 1 on the paper's oscillators (Section V, Fig. 3) and on executors."""

import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from ntgpy import solve
from ntgpy.closed_loop import run
from ntgpy.distributed import CoupledAgents, DistributedOptions, DistributedRHC
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc
from ntgpy.models import chain_linear as cl
from ntgpy.trajectory import SplineTrajectory

N_PAPER = 67  # 67 updates of 0.15 s: the length of our Fig. 2/3 runs (≈ 10 s)


@pytest.fixture(scope="module")
def init():
    return cr.initial_solve()


@pytest.fixture(scope="module")
def paper_runs(init):
    dis = cr.run_distributed(n_updates=N_PAPER, initial=init)
    cen = cr.run_centralized(n_updates=N_PAPER)
    return dis, cen


def _solved(res):
    return [u for u in res.updates if u.kind == "solve"]


def test_distributed_close_to_centralized(paper_runs):
    # Section V: "The centralized and distributed RHC responses are quite close"; we quantify
    # it as 0.01 rad (measured 0.0048 rad, on θ2).
    dis, cen = paper_runs
    assert dis.n_fallbacks == 0 and dis.status == "completed"
    np.testing.assert_allclose(dis.time, cen.time)
    assert np.max(np.abs(dis.states[0::2] - cen.states[0::2])) < 0.01
    assert dis.updates[0].kind == "initial"
    solved = _solved(dis)
    assert len(solved) == N_PAPER - 1 and all(len(u.agents) == 3 for u in solved)
    assert solved[0].agents[0].solve_wall_s > 0


def test_feasible_pair_of_theorem_1_checked(paper_runs):
    # Theorem 1: (ū_i, z̄_i) of eqs. (6)-(7) is feasible for Problem 1 at every update.
    dis, _ = paper_runs
    r_term = cl.chain_data(oc.PAPER_CHAIN).terminal_radius
    recs = [r for u in _solved(dis) for r in u.agents]
    for rec in recs:
        assert rec.feasible_terminal_norm <= r_term  # Ω_i(ε/2): a wide margin
        assert rec.feasible_violation_timepts <= 1e-6  # |ū_i| <= 1 at the timepts
    # Between timepts ū_i (the previous prediction's remainder) exceeds |u| <= 1 slightly,
    # by as much as collocation lets the prediction overshoot between timepts (measured
    # 0.009): the guarantee holds at the timepts only. Asserted, so a change is noticed.
    assert 1e-3 < max(r.feasible_violation for r in recs) < 0.02


class _Slice:
    """Agent i's part of a centralized prediction (the t_0 plan for a one-agent run)."""

    def __init__(self, pred, i):
        self.pred, self.i, self.t_start, self.t_end = pred, i, pred.t_start, pred.t_end

    def states(self, t):
        return self.pred.states(t)[2 * self.i:2 * self.i + 2]

    def inputs(self, t):
        return self.pred.inputs(t)[self.i:self.i + 1]


def test_no_coupling_equals_independent_agents():
    s = oc.ChainSetup(3, coupling=0.0)
    agents = cr.coupled_agents(s)
    assert agents.upstream == ((0,), (1,), (2,))
    init = cr.initial_solve(s)
    both = cr.run_distributed(s, n_updates=5, initial=init)
    pred = SplineTrajectory(init.problem.system, init.problem.basis, init.coefs)
    for i in range(3):
        one = CoupledAgents(agents=(agents.agents[i],), upstream=((0,),))  # plant from dynamics
        ctrl = DistributedRHC(one, 0.15, initial=_Slice(pred, i))
        alone = run(ctrl, one.plant, s.z0()[2 * i:2 * i + 2], n_updates=5)
        # Same solves on the same data; only the adaptive integrator's steps differ (it sees
        # 2 instead of 6 states), so agreement is to its tolerance (rtol 1e-8): 1e-6.
        np.testing.assert_allclose(alone.states, both.states[2 * i:2 * i + 2], atol=1e-6)
        costs_a = [u.agents[0].cost for u in _solved(alone)]
        costs_b = [u.agents[i].cost for u in _solved(both)]
        np.testing.assert_allclose(costs_a, costs_b, rtol=1e-5)


def _require_dask():
    if os.environ.get("CI"):
        import dask.distributed  # noqa: F401  (installed by `make test`; must not skip in CI)
    return pytest.importorskip("dask.distributed")


def test_executors_give_identical_trajectories(init):
    ref = cr.run_distributed(n_updates=4, initial=init)
    with ProcessPoolExecutor(max_workers=2) as ex:
        pp = cr.run_distributed(n_updates=4, initial=init, executor=ex)
    # The same arithmetic in another process: identical to rounding (1e-10).
    np.testing.assert_allclose(pp.states, ref.states, rtol=0, atol=1e-10)
    dd = _require_dask()
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None) as cluster, dd.Client(cluster) as client:
        dk = cr.run_distributed(n_updates=4, initial=init, executor=client.get_executor())
    np.testing.assert_allclose(dk.states, ref.states, rtol=0, atol=1e-10)


def test_injected_agent_failure_applies_feasible_control(init):
    calls = []

    def flaky(prob, guess, **kw):
        calls.append(1)
        res = solve(prob, guess, **kw)
        if len(calls) == 5:  # in-process order: update k = 2, agent 1 (the paper's agent 2)
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    res = cr.run_distributed(n_updates=6, initial=init, options=DistributedOptions(solver=flaky))
    flags = [[r.fallback for r in u.agents] for u in _solved(res)]
    assert flags[1] == [False, True, False] and sum(map(sum, flags)) == 1
    assert _solved(res)[1].agents[1].fallback_reason == "solver status"
    assert np.all(np.isfinite(res.states))
    assert np.max(np.abs(res.inputs)) <= 1.02  # the runner's inter-sample tolerance


def test_default_initial_plan_needs_no_centralized_solve():
    # no `initial`: the coupled plant under the saturated terminal laws (a = b = 0.1)
    res = cr.run_distributed(n_updates=4)
    assert res.updates[0].kind == "initial" and "saturated" in res.updates[0].message
    assert res.status == "completed" and np.all(np.isfinite(res.states))


def test_bad_input(init):
    agents = cr.coupled_agents()
    a = agents.agents
    with pytest.raises(ValueError, match="unknown agent 5"):
        CoupledAgents(agents=a, plant=agents.plant, upstream=((0,), (0, 1, 5), (2,)))
    with pytest.raises(ValueError, match="must contain agent 1"):
        CoupledAgents(agents=a, plant=agents.plant, upstream=((0,), (0,), (2,)))
    with pytest.raises(ValueError, match="reads nparams=4"):
        CoupledAgents(agents=a, plant=agents.plant, upstream=((0,), (1,), (2,)))
    with pytest.raises(TypeError, match="Agent"):
        CoupledAgents(agents=("a",), upstream=((0,),))
    # agent 0 (the hip) reads nobody in its model, but the true plant says it reads agent 1
    lying = CoupledAgents(agents=a, upstream=agents.upstream,
                          plant=lambda t, z, u: agents.plant(t, z, u) + np.r_[0, z[2], 0, 0, 0, 0])
    with pytest.raises(ValueError, match="graph"):
        run(DistributedRHC(lying, 0.15, initial=init), lying.plant, oc.PAPER_CHAIN.z0(),
            n_updates=2)
    ctrl = DistributedRHC(agents, 0.15, initial=init)
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        run(ctrl, agents.plant, oc.PAPER_CHAIN.z0()[:5], n_updates=2)
    with pytest.raises(ValueError, match="deviation_bound"):
        DistributedOptions(deviation_bound=-0.1)
    with pytest.raises(ValueError, match="consistency_bound"):
        DistributedOptions(consistency_bound=float("nan"))
    with pytest.raises(ValueError, match="time_budget"):
        DistributedOptions(time_budget=-1)
    with pytest.raises(ValueError, match="dual_mode_radius"):
        DistributedOptions(dual_mode=True)
    with pytest.raises(ValueError, match="period"):
        DistributedRHC(agents, 0.0)
    with pytest.raises(ValueError, match="period"):
        DistributedRHC(agents, 3.5)   # > T/2: eq. (7) needs the previous plan to cover δ
    with pytest.raises(TypeError, match="initial"):
        DistributedRHC(agents, 0.15, initial="init")
    with pytest.raises(TypeError, match="executor"):
        DistributedRHC(agents, 0.15, executor=[])


def test_dual_mode_switches_to_terminal_controllers(init):
    # Algorithm 1, step 1(a): once ‖z‖_P <= ε, every agent applies u_i = −K_i z_i for good.
    res = cr.run_distributed(n_updates=50, initial=init,
                             options=DistributedOptions(dual_mode=True, dual_mode_radius=0.2))
    kinds = [u.kind for u in res.updates]
    assert "dual mode" in kinds
    k = kinds.index("dual mode")
    assert all(x == "dual mode" for x in kinds[k:])
    t_dual = res.updates[k].t
    d = cl.chain_data(oc.PAPER_CHAIN)
    after = res.time >= t_dual
    u_lin = np.stack([-(d.K[i] @ res.states[2 * i:2 * i + 2, after]) for i in range(3)])
    np.testing.assert_allclose(res.inputs[:, after], u_lin, atol=1e-12)
    z = res.updates[k].state
    P = np.zeros((6, 6))
    for i in range(3):
        P[2 * i:2 * i + 2, 2 * i:2 * i + 2] = d.P[i]
    assert np.sqrt(z @ P @ z) <= 0.2 + 1e-9
    z_prev = res.updates[k - 1].state   # the switch happened at the first update inside Ω_ε
    assert np.sqrt(z_prev @ P @ z_prev) > 0.2


def test_sqp_agents_reproduce_ipopt(init):
    # Converged SQP, warm-started from each agent's previous multipliers, reaches IPOPT's
    # optima (KKT tolerance 1e-8): the closed loops agree to ~1e-8 rad (measured 1.9e-8 over
    # 67 updates); 1e-6 is the bound here.
    ref = cr.run_distributed(n_updates=8, initial=init)
    sqp = cr.run_distributed(n_updates=8, initial=init, options=DistributedOptions(solver="sqp"))
    assert sqp.n_fallbacks == 0
    assert np.max(np.abs(sqp.states - ref.states)) < 1e-6
