"""Agents batched in blocks on long-lived workers (ntgpy.distributed.engine): same results as
the per-agent executors, and failures of a block (it raises, its worker dies, it is late) or of
one agent's solve fall back per agent without ending the run."""

import os
import signal
import sys
import time

import numpy as np
import pytest

from ntgpy import solve
from ntgpy.closed_loop import run
from ntgpy.distributed import (DaskBlocks, DistributedOptions, LocalBlocks, contiguous_blocks)
from ntgpy.distributed.worker_memory import (block_worker_config, quiet_cluster_config,
                                             worker_malloc_settings)
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc

SQP = DistributedOptions(solver="sqp")
CHAIN5 = oc.ChainSetup(5)  # hip and four knees: two blocks of (0, 1, 2) and (3, 4)


def _solved(res):
    return [u for u in res.updates if u.kind == "solve"]


@pytest.fixture(scope="module")
def client():
    if os.environ.get("CI"):
        import dask.distributed  # noqa: F401  (installed by `make test`; must not skip in CI)
    dd = pytest.importorskip("dask.distributed")
    import cloudpickle
    # the workers unpickle this module's solver callables by value (they cannot import tests/)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    import dask
    with dask.config.set({**block_worker_config(), **quiet_cluster_config()}), \
            dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                            dashboard_address=None) as cluster, dd.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def reference():
    return cr.run_distributed(CHAIN5, n_updates=4, options=SQP)


def test_contiguous_blocks():
    assert contiguous_blocks(5, 2) == ((0, 1, 2), (3, 4))
    assert contiguous_blocks(2, 3) == ((0,), (1,))
    with pytest.raises(ValueError, match="n_blocks"):
        contiguous_blocks(5, 0)
    with pytest.raises(ValueError, match="n_blocks"):
        LocalBlocks(0)


def test_block_worker_config():
    cfg = block_worker_config({"MALLOC_TRIM_THRESHOLD_": 65536, "OMP_NUM_THREADS": 1})
    env = cfg["distributed.nanny.pre-spawn-environ"]
    assert env == {"MALLOC_TRIM_THRESHOLD_": 65536, "OMP_NUM_THREADS": 1,
                   "MALLOC_MMAP_THRESHOLD_": str(32 * 2 ** 20)}  # Dask's own entries kept
    with pytest.raises(TypeError, match="config must be a mapping"):
        block_worker_config(3)


def test_quiet_cluster_config():
    dask = pytest.importorskip("dask")

    cfg = quiet_cluster_config()
    with dask.config.set(cfg):
        assert dask.config.get("distributed.worker.profile.enabled") is False
        assert dask.config.get("distributed.scheduler.work-stealing") is False
    cfg["distributed.admin.tick.interval"] = "x"  # a copy: the module's settings stay
    assert quiet_cluster_config()["distributed.admin.tick.interval"] == "1s"


def test_block_workers_start_with_the_mmap_threshold(client):
    # the fixture's workers are spawned under block_worker_config(): glibc's variables are set
    # in each worker process (what DaskBlocks.open checks, warning when they are not)
    settings = worker_malloc_settings(client)
    assert len(settings) == 2
    for s in settings.values():
        assert s["MALLOC_MMAP_THRESHOLD_"] == str(32 * 2 ** 20) and not s["slow"]


def test_engines_give_identical_results(reference, client):
    # The blocks run agent_step on the same data as the per-agent executors (assumed
    # trajectories computed by the same function from the same plans, the same warm-start
    # multipliers): the same arithmetic, so the results are bit-identical (tolerance 0).
    assert reference.n_fallbacks == 0
    local = cr.run_distributed(CHAIN5, n_updates=4, options=SQP, executor=LocalBlocks(2))
    dask = cr.run_distributed(CHAIN5, n_updates=4, options=SQP, executor=DaskBlocks(client))
    for res in (local, dask):
        assert res.n_fallbacks == 0
        np.testing.assert_array_equal(res.states, reference.states)
        np.testing.assert_array_equal(res.inputs, reference.inputs)
        assert [r.cost for u in _solved(res) for r in u.agents] == \
            [r.cost for u in _solved(reference) for r in u.agents]


def test_replies_through_shared_memory_are_the_same(reference, client):
    # the blocks write their replies' arrays into /dev/shm and the driver reads them back (one
    # copy each way): the same numbers as replies carried by Dask (tolerance 0); the files go
    # at close
    runs = {}
    for shared in (True, False):
        eng = DaskBlocks(client, shared_replies=shared)
        runs[shared] = cr.run_distributed(CHAIN5, n_updates=4, options=SQP, executor=eng)
        assert eng.shared == [shared] * 2 and len(eng.paths) == 2
        paths = list(eng.paths)
        assert all(os.path.exists(p) for p in paths) if shared else paths == [None, None]
        eng.close()
        assert not any(p and os.path.exists(p) for p in paths)
    for res in runs.values():
        assert res.n_fallbacks == 0
        np.testing.assert_array_equal(res.states, reference.states)
        np.testing.assert_array_equal(res.inputs, reference.inputs)
    # the plans' coefficients travel stacked in the file: the same arrays, and None for a
    # feasible pair, as in-process
    plans = {}
    for name, eng in (("local", LocalBlocks(2)), ("shared", DaskBlocks(client))):
        ctrl = cr.distributed_rhc(CHAIN5, options=SQP, executor=eng)
        run(ctrl, oc.plant_z(CHAIN5), CHAIN5.z0(), n_updates=3)
        plans[name] = ctrl.plans
        eng.close()
    assert all(p.coefs is not None for p in plans["local"])
    for a, b in zip(plans["local"], plans["shared"]):
        np.testing.assert_array_equal(a.coefs, b.coefs)
        np.testing.assert_array_equal(a.x, b.x)
    with pytest.raises(TypeError, match="shared_replies"):
        DaskBlocks(client, shared_replies=1)


def test_direct_calls_are_the_same_as_actor_calls(reference, client):
    # workers sharing /dev/shm are reached over a Unix socket (ntgpy.distributed.block_channel)
    # instead of actor calls: the same requests and replies, so the same numbers (tolerance
    # 0); the sockets and their directory go at close
    for direct in (True, False):
        eng = DaskBlocks(client, direct_calls=direct)
        res = cr.run_distributed(CHAIN5, n_updates=4, options=SQP, executor=eng)
        assert eng.direct == [direct] * 2 and eng.shared == [True] * 2
        folder = list(eng._folder)
        assert len(folder) == int(direct)
        eng.close()
        assert eng.direct == [] and not any(os.path.exists(f) for f in folder)
        assert res.n_fallbacks == 0
        np.testing.assert_array_equal(res.states, reference.states)
        np.testing.assert_array_equal(res.inputs, reference.inputs)
    # over the socket each block fits its rows of the control segment after replying (while
    # the driver reads the reply): the driver's spline is the same as when it fits them itself
    spl = {}
    for direct in (True, False):
        eng = DaskBlocks(client, direct_calls=direct)
        calls = []
        fitted = eng._fitted
        eng._fitted = lambda *a: calls.append(a[0]) or fitted(*a)
        ctrl = cr.distributed_rhc(CHAIN5, options=SQP, executor=eng)
        run(ctrl, oc.plant_z(CHAIN5), CHAIN5.z0(), n_updates=3)
        assert sorted(calls) == ([0, 0, 1, 1] if direct else [])  # two solved updates
        spl[direct] = ctrl._driver.segment_spline
        eng.close()
    np.testing.assert_array_equal(spl[True][0], spl[False][0])
    np.testing.assert_array_equal(spl[True][1].c, spl[False][1].c)
    np.testing.assert_array_equal(spl[True][1].t, spl[False][1].t)
    with pytest.raises(TypeError, match="direct_calls"):
        DaskBlocks(client, direct_calls=1)


class _HipRaises:
    """``ntgpy.solve`` except for the hip agent (its Problem 1 reads no neighbour), which raises."""

    def __call__(self, prob, guess, **kw):
        if prob.system.nparams == 2:  # the hip: only its own assumed state as parameters
            raise FloatingPointError("injected failure of the hip's solve")
        return solve(prob, guess, **kw)


def test_agent_whose_solve_raises_applies_feasible_pair(reference, client):
    # Theorem 1: the agent applies its feasible pair (ū_i, z̄_i); the others solve. Per-agent
    # executor and blocks agree bit for bit (same arithmetic); on Dask the feasible pair's
    # missing coefficients (None) travel beside the others' in the reply's file
    opt = DistributedOptions(solver=_HipRaises())
    per_agent = cr.run_distributed(CHAIN5, n_updates=3, options=opt)
    blocks = cr.run_distributed(CHAIN5, n_updates=3, options=opt, executor=LocalBlocks(2))
    on_dask = cr.run_distributed(CHAIN5, n_updates=3, options=opt, executor=DaskBlocks(client))
    np.testing.assert_array_equal(on_dask.states, per_agent.states)
    for res in (per_agent, blocks, on_dask):
        assert res.status == "completed"
        for u in _solved(res):
            assert u.agents[0].fallback and u.agents[0].fallback_reason == "exception"
            assert "injected" in u.agents[0].error
            assert not any(r.fallback for r in u.agents[1:])
    np.testing.assert_array_equal(blocks.states, per_agent.states)


class _FlakyBlocks(LocalBlocks):
    """Block 1's call raises at the second update (as a worker whose step raised)."""

    calls = 0

    def step(self, requests, timeout=None):
        self.calls += 1
        out = super().step(requests, timeout)
        if self.calls == 2:
            out[1] = RuntimeError("injected: the block's worker raised")
        return out


def test_block_that_raises_falls_back_per_agent(reference):
    res = cr.run_distributed(CHAIN5, n_updates=4, options=SQP, executor=_FlakyBlocks(2))
    assert res.status == "completed" and np.all(np.isfinite(res.states))
    flags = [[r.fallback for r in u.agents] for u in _solved(res)]
    assert flags == [[False] * 5, [False, False, False, True, True], [False] * 5]
    bad = _solved(res)[1].agents[3]
    assert bad.fallback_reason == "exception" and "injected" in bad.message
    # before the failure: the reference's solves exactly
    assert [r.cost for r in _solved(res)[0].agents] == \
        [r.cost for r in _solved(reference)[0].agents]


def test_killed_worker_falls_back_and_block_is_rebuilt(client):
    opt = SQP
    ctrl = cr.distributed_rhc(CHAIN5, options=opt, executor=DaskBlocks(client))
    pids = client.run(os.getpid)
    plant = oc.plant_z(CHAIN5)

    class KillOnce:
        """The plant, which SIGKILLs block 1's worker before the third update."""

        done = False

        def __call__(self, t, z, u):
            if not self.done and t >= 0.3:
                self.done = True
                os.kill(pids[ctrl.engine.workers[1]], signal.SIGKILL)
                time.sleep(0.2)
            return plant(t, z, u)

    res = run(ctrl, KillOnce(), CHAIN5.z0(), n_updates=6)
    assert res.status == "completed" and np.all(np.isfinite(res.states))
    solved = _solved(res)
    lost = [u for u in solved if any(r.fallback for r in u.agents)]
    assert len(lost) == 1  # one update falls back, for block 1's agents only
    assert [r.fallback for r in lost[0].agents] == [False, False, False, True, True]
    assert lost[0].agents[4].fallback_reason == "exception"
    assert not any(r.fallback for r in solved[-1].agents)  # rebuilt on a live worker
    client.wait_for_workers(2, timeout=30)  # the nanny restarts the killed worker


class _SlowOnce:
    """``ntgpy.solve`` (SQP); the first solve on any worker (not the driver) sleeps 3.5 s.

    "First" is decided by creating the flag file exclusively (``O_EXCL``): the blocks start
    their steps at the same moment, and a check-then-create let both workers sleep (all five
    agents late)."""

    def __init__(self, flag):
        self.flag, self.driver = flag, os.getpid()

    def __call__(self, prob, guess, **kw):
        if os.getpid() != self.driver:
            try:
                os.close(os.open(self.flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                pass
            else:
                time.sleep(3.5)
        return solve(prob, guess, solver="sqp", **kw)


def test_late_block_falls_back_then_resumes(client, tmp_path):
    # One block sleeps (_SlowOnce): the sleep alone (3.5 s) misses the deadline (3 s); the
    # other block's first step has 3 s, and the late block's next step, behind the end of its
    # sleep, has 2.5 s.
    opt = DistributedOptions(solver=_SlowOnce(str(tmp_path / "slept")), update_timeout=3.0)
    client.wait_for_workers(2, timeout=30)  # a worker killed before is back
    res = cr.run_distributed(CHAIN5, n_updates=4, options=opt, executor=DaskBlocks(client))
    assert res.status == "completed" and np.all(np.isfinite(res.states))
    solved = _solved(res)
    # the first solved update: one block is late, its agents keep their previous plans ...
    late = [r for r in solved[0].agents if r.fallback]
    assert late and {r.fallback_reason for r in late} == {"time budget"}
    assert len(late) < 5
    # ... and the block, no longer held up, drops its late plans and goes on
    assert not any(r.fallback for u in solved[1:] for r in u.agents)


def test_real_time_iteration_agents():
    # One SQP step per agent and update (fixed_iterations=1), accepted on its KKT residual
    # (DistributedOptions.rti_kkt_threshold): no fallback on the paper's run, and the closed
    # loop stays near the converged one (measured 1.3e-5 rad over 20 updates; 1e-4 here, 8
    # updates); the blocks give the per-agent executor's result bit for bit.
    init = cr.initial_solve()
    rti = DistributedOptions(solver="sqp", solver_options={"fixed_iterations": 1})
    conv = cr.run_distributed(n_updates=8, initial=init, options=SQP)
    one = cr.run_distributed(n_updates=8, initial=init, options=rti)
    blocks = cr.run_distributed(n_updates=8, initial=init, options=rti, executor=LocalBlocks(2))
    assert one.n_fallbacks == 0 and conv.n_fallbacks == 0
    assert all(r.iterations == 1 for u in _solved(one) for r in u.agents)
    assert np.max(np.abs(one.states - conv.states)) < 1e-4
    np.testing.assert_array_equal(blocks.states, one.states)
    with pytest.raises(ValueError, match="rti_kkt_threshold"):
        DistributedOptions(rti_kkt_threshold=0.0)


class _CountingBlocks(LocalBlocks):
    """LocalBlocks that count their update calls (class-wide: the engine a resume is given)."""

    steps = 0

    def step(self, requests, timeout=None):
        type(self).steps += 1
        return super().step(requests, timeout)


def _sqp_without_multipliers(prob, guess, **kw):
    """``ntgpy.solve`` with SQP; as a callable solver it is given no previous multipliers."""
    return solve(prob, guess, solver="sqp", **kw)


def test_resumed_run_uses_the_engine_it_is_given(tmp_path):
    # A checkpoint drops the engine; resume(..., executor=engine) hands it back and the
    # controller opens its blocks from the checkpointed plans. The solver here takes no
    # multipliers (the blocks' are not checkpointed), so the resumed run repeats the
    # uninterrupted one's arithmetic: identical (tolerance 0).
    from ntgpy.closed_loop import RunOptions, resume

    opt = DistributedOptions(solver=_sqp_without_multipliers)
    plant = oc.plant_z(CHAIN5)
    ref = cr.run_distributed(CHAIN5, n_updates=5, executor=LocalBlocks(2), options=opt)
    ck = tmp_path / "run.ckpt"

    def interrupted(t, z, u):  # the plant, interrupted in the fourth update's period
        if 0.5 <= t:
            raise KeyboardInterrupt
        return plant(t, z, u)

    with pytest.raises(KeyboardInterrupt):
        run(cr.distributed_rhc(CHAIN5, options=opt, executor=LocalBlocks(2)), interrupted,
            CHAIN5.z0(), n_updates=5, options=RunOptions(checkpoint=str(ck)))
    _CountingBlocks.steps = 0
    res = resume(ck, plant, executor=_CountingBlocks(2))
    assert res.status == "completed" and len(res.updates) == 5 and res.n_fallbacks == 0
    # updates at t = 0 (the initial plan), 0.15, 0.3: checkpointed after their periods; the
    # plant stops within the period of t = 0.45; the given engine runs t = 0.45 and 0.6
    assert _CountingBlocks.steps == 2
    np.testing.assert_array_equal(res.states, ref.states)


class _HipStepRaisesOnce:
    """SQP; the hip's result at its second solve is not a SolveResult, so its step (not its
    solve) raises: the hip keeps its previous plan, whose start then differs from the
    others' at the next update (the block's and the in-process groups split by t_start)."""

    def __init__(self):
        self.hip_calls = 0

    def __call__(self, prob, guess, **kw):
        res = solve(prob, guess, solver="sqp", **kw)
        if prob.system.nparams == 2:
            self.hip_calls += 1
            if self.hip_calls == 2:
                return None
        return res


def test_agent_whose_step_raises_keeps_its_plan():
    # In-process (one group of all agents) and blocks agree bit for bit (same arithmetic),
    # through the update after the failure, whose previous plans start at two times.
    per_agent = cr.run_distributed(CHAIN5, n_updates=4,
                                   options=DistributedOptions(solver=_HipStepRaisesOnce()))
    blocks = cr.run_distributed(CHAIN5, n_updates=4, executor=LocalBlocks(2),
                                options=DistributedOptions(solver=_HipStepRaisesOnce()))
    for res in (per_agent, blocks):
        assert res.status == "completed"
        flags = [[r.fallback for r in u.agents] for u in _solved(res)]
        assert flags == [[False] * 5, [True, False, False, False, False], [False] * 5]
        bad = _solved(res)[1].agents[0]
        assert bad.fallback_reason == "exception" and "raised" in bad.message
    np.testing.assert_array_equal(blocks.states, per_agent.states)
    np.testing.assert_array_equal([r.cost for u in _solved(blocks) for r in u.agents],
                                  [r.cost for u in _solved(per_agent) for r in u.agents])
