"""The closed-loop runner under faults: nothing ends a run but the user, nothing hangs, nothing
unchecked is applied (centralized and distributed)."""

import dataclasses
import functools
import os
import signal
from concurrent.futures import Executor, ProcessPoolExecutor

import numpy as np
import pytest

from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem, solve
from ntgpy.closed_loop import (ControlSegment, IntegratorOptions, RunOptions, UpdateRecord,
                               integrate, run)
from ntgpy.distributed import DistributedOptions
from ntgpy.models import chain_rhc as cr
from ntgpy.rhc import CentralizedRHC, RHCOptions

U_MAX = 1.0
TOL = RunOptions().input_tolerance  # the runner's stated inter-sample tolerance (2 %)


def _di_problem():
    """Double integrator ÿ = u, |u| <= 1, to the origin over T = 2 s (fast to solve)."""
    di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    return OptimalControlProblem(
        di, BSplineBasis.uniform(0, 2, 4, 5, 2), np.linspace(0, 2, 81),
        integral_cost=lambda x, u, p: x[0]**2 + x[1]**2 + 0.1 * u[0]**2,
        initial=[Constraint.equality(lambda x, u, p: x, [0, 0], name="x0")],
        trajectory=[Constraint(lambda x, u, p: u, -U_MAX, U_MAX, name="u")])


PROBLEM = _di_problem()
X0 = np.array([1.0, 0.0])


def plant(t, x, u):
    return np.array([x[1], u[0]])


def _kappa(x):
    return np.array([-2.0 * x[0] - 3.0 * x[1]])   # unsaturated: |u| = 2 at x0


def _ctrl(solver, **kw):
    return CentralizedRHC(PROBLEM, 0.2, options=RHCOptions(solver=solver), input_bounds=(-1, 1),
                          terminal_controller=_kappa, **kw)


def _faulty(kind, at=2):
    calls = []

    def solver(prob, guess, **kw):
        calls.append(1)
        res = solve(prob, guess, **kw)
        if len(calls) != at + 1:
            return res
        if kind == "raise":
            raise RuntimeError("solver crashed")
        if kind == "nan":
            return dataclasses.replace(res, coefs=np.full_like(res.coefs, np.nan))
        if kind == "x5":
            return dataclasses.replace(res, coefs=5 * res.coefs)
        if kind == "sigint":
            signal.raise_signal(signal.SIGINT)
        return res

    return solver


def _within_bounds(res):
    return np.max(np.abs(res.inputs)) <= U_MAX * (1 + TOL) + 1e-12


@pytest.mark.parametrize("kind, reason", [("raise", "exception"), ("nan", "not finite"),
                                          ("x5", "bound violated")])
def test_centralized_fault_falls_back_and_completes(kind, reason):
    res = run(_ctrl(_faulty(kind)), plant, X0, n_updates=6)
    assert res.status == "completed" and len(res.updates) == 6
    bad = res.updates[2]
    assert bad.fallback and bad.fallback_reason == reason and not bad.success
    assert [u.fallback for u in res.updates].count(True) == 1
    if kind == "raise":
        assert "RuntimeError: solver crashed" in bad.error and "test_closed_loop.py" in bad.error
    assert res.plans[2] is res.plans[1]           # the last verified prediction's remainder
    assert _within_bounds(res) and np.all(np.isfinite(res.states))


def test_on_error_raise_keeps_the_strict_behaviour():
    with pytest.raises(RuntimeError, match="solver crashed"):
        run(_ctrl(_faulty("raise")), plant, X0, n_updates=4, options=RunOptions(on_error="raise"))


def test_ctrl_c_returns_the_finished_updates():
    # a process started in the background inherits SIGINT ignored (CI may be one): install
    # Python's own handler, which turns SIGINT into KeyboardInterrupt, for this test
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt) as info:
            run(_ctrl(_faulty("sigint", at=3)), plant, X0, n_updates=8)
    finally:
        signal.signal(signal.SIGINT, old)
    part = info.value.result
    assert part.status == "interrupted" and len(part.updates) == 3
    assert part.time[-1] == pytest.approx(0.6 - 0.01)


def test_no_prediction_no_terminal_controller_applies_admissible_input():
    def never(prob, guess, **kw):
        return dataclasses.replace(solve(prob, guess, **kw), success=False, message="no")

    ctrl = CentralizedRHC(PROBLEM, 0.2, options=RHCOptions(solver=never), input_bounds=(0.5, 1))
    res = run(ctrl, plant, X0, n_updates=2)
    assert np.all(res.inputs == 0.5)   # the admissible input nearest zero
    assert all(u.fallback_reason == "solver status" for u in res.updates)


def test_plant_returning_nan_stops_without_hanging():
    calls = []

    def bad_plant(t, x, u):
        calls.append(1)
        return plant(t, x, u) * (np.nan if t > 0.5 else 1.0)

    res = run(_ctrl("ipopt"), bad_plant, X0, n_updates=6)
    assert res.status == "plant failed" and "non-finite" in res.message
    assert len(res.updates) == 3 and len(calls) < 1000


def test_integration_step_cap_stops_a_stiff_plant():
    def stiff(t, x, u):
        return np.array([-1e9 * x[0], u[0]])

    with pytest.raises(RuntimeError, match="max_evaluations"):
        integrate(stiff, (0.0, 1.0), X0, lambda t, x: np.zeros(1),
                  IntegratorOptions(method="RK45", max_evaluations=500))


def test_check_rejects_a_segment_that_cannot_be_evaluated():
    with pytest.raises(ValueError, match="needs open_loop or feedback"):
        ControlSegment()
    with pytest.raises(ValueError, match="fallback_reason"):
        UpdateRecord(t=0.0, state=X0, success=False, fallback_reason="because")


# ---- distributed ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def init():
    return cr.initial_solve()


def _dead_worker_once(marker, prob, guess, **kw):
    """Kill the worker process the first time it is called anywhere (marker file)."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return solve(prob, guess, **kw)


def test_distributed_broken_process_pool_is_retried_and_completes(init, tmp_path):
    (tmp_path / "alive").touch()
    ref = cr.run_distributed(n_updates=3, initial=init, options=DistributedOptions(
        solver=functools.partial(_dead_worker_once, str(tmp_path / "alive"))))
    solver = functools.partial(_dead_worker_once, str(tmp_path / "died"))
    with ProcessPoolExecutor(max_workers=2) as ex:
        res = cr.run_distributed(n_updates=3, initial=init, executor=ex,
                                 options=DistributedOptions(solver=solver))
    assert res.status == "completed" and res.n_fallbacks == 0
    # the retried update ran in-process: the same arithmetic
    np.testing.assert_allclose(res.states, ref.states, atol=1e-10)


class _RaisingExecutor(Executor):
    def submit(self, fn, /, *args, **kwargs):
        raise RuntimeError("cluster unreachable")


def test_distributed_executor_that_raises_is_replaced(init):
    res = cr.run_distributed(n_updates=3, initial=init, executor=_RaisingExecutor())
    assert res.status == "completed" and res.n_fallbacks == 0


def test_distributed_agent_exception_applies_previous_plan(init):
    calls = []

    def crash(prob, guess, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("boom")
        return solve(prob, guess, **kw)

    res = cr.run_distributed(n_updates=4, initial=init, options=DistributedOptions(solver=crash))
    rec = res.updates[1].agents[1]
    assert rec.fallback_reason == "exception" and "boom" in rec.error
    assert res.n_fallbacks == 1 and _within_bounds(res)


def test_distributed_time_budget(init):
    res = cr.run_distributed(n_updates=3, initial=init,
                             options=DistributedOptions(time_budget=1e-6))
    recs = [r for u in res.updates if u.kind == "solve" for r in u.agents]
    assert recs and all(r.fallback_reason == "time budget" for r in recs)
    assert all("time_budget" in r.message for r in recs)
    assert _within_bounds(res)


class _SigintOnce:
    """ntgpy.solve that sends SIGINT at call ``at`` once (a marker file), picklable."""

    def __init__(self, marker, at):
        self.marker, self.at, self.calls = marker, at, 0

    def __call__(self, prob, guess, **kw):
        self.calls += 1
        if self.calls == self.at and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            signal.raise_signal(signal.SIGINT)
        return solve(prob, guess, **kw)


def test_checkpoint_and_resume_continue_the_run_exactly(tmp_path):
    from ntgpy.closed_loop import resume

    ref = run(_ctrl(_SigintOnce(str(tmp_path / "never"), at=10**9)), plant, X0, n_updates=8)
    ck = tmp_path / "run.ckpt"
    opts = RunOptions(checkpoint=str(ck))
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt) as info:
            run(_ctrl(_SigintOnce(str(tmp_path / "fired"), at=5)), plant, X0, n_updates=8,
                options=opts)
    finally:
        signal.signal(signal.SIGINT, old)
    assert len(info.value.result.updates) == 4 and ck.exists()
    res = resume(ck, plant)
    assert res.status == "completed" and len(res.updates) == 8
    # the same solves from the same (pickled) predictions: identical arithmetic
    np.testing.assert_array_equal(res.time, ref.time)
    np.testing.assert_allclose(res.states, ref.states, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="checkpoint"):
        resume(tmp_path / "missing", plant)
    with pytest.raises(TypeError, match="runs no executor"):
        resume(ck, plant, executor=ProcessPoolExecutor(1))


def test_distributed_checkpoint_and_resume(init, tmp_path):
    from ntgpy.closed_loop import resume

    solver = _SigintOnce(str(tmp_path / "never"), at=10**9)
    ref = cr.run_distributed(n_updates=5, initial=init, options=DistributedOptions(solver=solver))
    ck = tmp_path / "dist.ckpt"
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            cr.run_distributed(n_updates=5, initial=init,
                               options=DistributedOptions(
                                   solver=_SigintOnce(str(tmp_path / "fired"), at=7)),
                               run_options=RunOptions(checkpoint=str(ck)))
    finally:
        signal.signal(signal.SIGINT, old)
    res = resume(ck, cr.oc.plant_z(cr.oc.PAPER_CHAIN))
    assert res.status == "completed" and len(res.updates) == 5 and res.n_fallbacks == 0
    np.testing.assert_allclose(res.states, ref.states, rtol=0, atol=1e-12)
