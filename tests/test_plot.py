"""ntgpy.plot on small real results: the artists drawn are the data (Agg backend)."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem, solve  # noqa: E402
from ntgpy import plot as nplot  # noqa: E402
from ntgpy.closed_loop import run  # noqa: E402
from ntgpy.distributed import DistributedOptions, assumed_trajectory  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.rhc import CentralizedRHC, RHCOptions  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _di_problem():
    """Double integrator to rest with |u| <= 1, x1 >= -0.8 and a nonlinear path constraint
    (not a range constraint: it must not be drawn as a bound)."""
    di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    return OptimalControlProblem(
        di, BSplineBasis.uniform(0, 2, 4, 5, 2), np.linspace(0, 2, 41),
        integral_cost=lambda x, u, p: x[0]**2 + x[1]**2 + 0.1 * u[0]**2,
        initial=[Constraint.equality(lambda x, u, p: x, [1, 0], name="x0")],
        trajectory=[Constraint(lambda x, u, p: u, -1, 1, name="u"),
                    Constraint(lambda x, u, p: [x[0] * x[1], x[1]], [-5, -0.8], [5, np.inf],
                               name="path")])


PROBLEM = _di_problem()
X0 = np.array([1.0, 0.0])


def _by_gid(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


@pytest.fixture(scope="module")
def solution():
    res = solve(PROBLEM)
    assert res.success, res.message
    return res


def test_range_bounds_finds_only_single_variable_rows():
    xb, ub = nplot.range_bounds(PROBLEM)
    assert set(xb) == {1} and set(ub) == {0}      # x0*x1 is not a range constraint
    np.testing.assert_array_equal(xb[1][0], -0.8)
    assert np.all(np.isinf(xb[1][1]))
    np.testing.assert_array_equal(ub[0][0], -1.0)
    np.testing.assert_array_equal(ub[0][1], 1.0)


def test_plot_solution_draws_states_inputs_bounds_and_timepts(solution):
    fig, axd = nplot.plot_solution(solution)
    assert set(axd) == {"states", "inputs"} and fig is axd["states"].figure
    sx, su = axd["states"], axd["inputs"]
    assert len(_by_gid(sx, "state")) == 2 and len(_by_gid(su, "input")) == 1
    # the timepts marked on every curve, at the solution's values there
    marks = _by_gid(sx, "timepts")
    assert len(marks) == 2
    np.testing.assert_allclose(marks[1].get_xdata(), PROBLEM.timepts)
    np.testing.assert_allclose(marks[1].get_ydata(), solution.states[1], atol=1e-12)
    np.testing.assert_allclose(_by_gid(su, "timepts")[0].get_ydata(), solution.inputs[0],
                               atol=1e-12)
    # bounds: x1 >= -0.8 (one line), -1 <= u <= 1 (two lines); none for x0
    (xb,) = _by_gid(sx, "bound")
    np.testing.assert_array_equal(xb.get_ydata(), [-0.8, -0.8])
    assert sorted(ln.get_ydata()[0] for ln in _by_gid(su, "bound")) == [-1.0, 1.0]
    # the input bound is active at the start: the curve touches it
    assert np.min(solution.inputs[0]) == pytest.approx(-1.0, abs=1e-6)


def test_plot_solution_of_a_trajectory_has_no_timepts_without_its_problem(solution):
    tr = solution.trajectory()
    _, axd = nplot.plot_solution(tr, states=[0], state_labels=["pos"], n_points=50)
    (line,) = _by_gid(axd["states"], "state")
    assert line.get_label() == "pos" and len(line.get_xdata()) == 50
    assert not _by_gid(axd["states"], "timepts") and not _by_gid(axd["inputs"], "bound")
    _, axd = nplot.plot_solution(tr, PROBLEM)
    assert len(_by_gid(axd["states"], "timepts")) == 2


def _flaky(at):
    calls = []

    def solver(prob, guess, **kw):
        calls.append(1)
        res = solve(prob, guess, **kw)
        if len(calls) == at + 1:
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    return solver


@pytest.fixture(scope="module")
def centralized_run():
    ctrl = CentralizedRHC(PROBLEM, 0.2, options=RHCOptions(solver=_flaky(2)),
                          input_bounds=(-1, 1))
    res = run(ctrl, lambda t, x, u: np.array([x[1], u[0]]), X0, n_updates=6)
    assert [u.fallback for u in res.updates] == [False, False, True, False, False, False]
    return res


def test_plot_closed_loop_marks_the_fallback_and_draws_the_updates(centralized_run):
    res = centralized_run
    fig, axd = nplot.plot_closed_loop(res, predictions=True)
    assert set(axd) == {"states", "inputs", "solve time", "iterations"}
    (u,) = _by_gid(axd["inputs"], "input")
    np.testing.assert_array_equal(u.get_ydata(), res.inputs[0])
    assert len(_by_gid(axd["inputs"], "bound")) == 2
    # predictions: every update's plan (update 2 re-applies update 1's), per drawn row
    assert len(_by_gid(axd["states"], "prediction")) == 2 * 6
    assert len(_by_gid(axd["inputs"], "prediction")) == 6
    # the fallback: a vertical line at t_2 on the trajectories, a marker at its solve time
    t2 = res.updates[2].t
    for key in ("states", "inputs"):
        (fb,) = _by_gid(axd[key], "fallback")
        assert fb.get_xdata()[0] == t2
    (mark,) = _by_gid(axd["solve time"], "fallback")
    assert mark.get_label() == "fallback: solver status"
    np.testing.assert_allclose(mark.get_ydata(), [1e3 * res.updates[2].solve_wall_s])
    (st,) = _by_gid(axd["solve time"], "solve time")
    np.testing.assert_allclose(st.get_ydata(), [1e3 * u.solve_wall_s for u in res.updates])
    (it,) = _by_gid(axd["iterations"], "iterations")
    np.testing.assert_array_equal(it.get_ydata(), [u.iterations for u in res.updates])
    assert _by_gid(axd["iterations"], "fallback")


def test_plot_closed_loop_without_fallback_marks_none(centralized_run):
    clean = dataclasses.replace(centralized_run, updates=tuple(
        dataclasses.replace(u, fallback=False, fallback_reason=None)
        for u in centralized_run.updates))
    _, axd = nplot.plot_closed_loop(clean, updates=True)
    assert not any(_by_gid(ax, "fallback") for ax in axd.values())
    assert not _by_gid(axd["states"], "prediction")      # predictions are off by default


def test_plot_closed_loop_into_given_axes_with_a_state_map(centralized_run):
    fig, (a, b) = plt.subplots(1, 2)
    f, axd = nplot.plot_closed_loop(centralized_run, axes={"states": a},
                                    state_map=lambda z: 2 * z[:1], line_kw={"ls": "--"})
    assert f is fig and set(axd) == {"states"} and not b.get_lines()
    (line,) = _by_gid(a, "state")
    assert line.get_linestyle() == "--"
    np.testing.assert_array_equal(line.get_ydata(), 2 * centralized_run.states[0])


@pytest.fixture(scope="module")
def distributed_run():
    """4 updates of Algorithm 1 on the paper's chain; agent 1's solve at update 2 fails."""
    calls = []

    def solver(prob, guess, **kw):
        calls.append(1)
        res = solve(prob, guess, **kw)
        if len(calls) == 3 * 1 + 2:        # update 2 (update 0 is the initial plan), agent 1
            return dataclasses.replace(res, success=False, status=-99, message="injected")
        return res

    ctrl = cr.distributed_rhc(initial=cr.initial_solve(),
                              options=DistributedOptions(solver=solver))
    rec = nplot.PlanRecorder(ctrl)
    res = run(rec, oc.plant_z(oc.PAPER_CHAIN), oc.PAPER_CHAIN.z0(), n_updates=4)
    assert [a.fallback for a in res.updates[2].agents] == [False, True, False]
    return res, rec


def test_plot_updates_per_agent_with_the_fallback(distributed_run):
    res, _ = distributed_run
    _, axd = nplot.plot_updates(res, clock="cpu")
    lines = _by_gid(axd["solve time"], "solve time")
    assert [ln.get_label() for ln in lines] == ["agent 0", "agent 1", "agent 2"]
    solved = [u for u in res.updates if u.kind == "solve"]      # not the initial plan
    np.testing.assert_allclose(lines[1].get_xdata(), [u.t for u in solved])
    np.testing.assert_allclose(lines[1].get_ydata(), [1e3 * u.agents[1].solve_cpu_s
                                                      for u in solved])
    (mark,) = _by_gid(axd["solve time"], "fallback")
    assert mark.get_xdata()[0] == res.updates[2].t
    assert mark.get_label() == "fallback: solver status"


def test_plot_closed_loop_of_a_distributed_run_with_recorded_plans(distributed_run):
    res, rec = distributed_run
    _, axd = nplot.plot_closed_loop(res, predictions=2, plans=rec.history, updates=False)
    assert set(axd) == {"states", "inputs"}
    assert len(_by_gid(axd["states"], "state")) == 6
    # every 2nd update's plans (updates 0 and 2), all agents' states stacked
    pred = _by_gid(axd["states"], "prediction")
    assert len(pred) == 2 * 6
    t2 = res.updates[2].t
    tw = pred[6].get_xdata()
    assert tw[0] == t2
    np.testing.assert_allclose(pred[6 + 2].get_ydata(), rec.history[2][1].states(tw)[0],
                               atol=1e-12)
    (fb,) = _by_gid(axd["inputs"], "fallback")       # agent 1 at update 2
    assert fb.get_xdata()[0] == t2


def test_plan_recorder_keeps_every_agents_plan(distributed_run):
    res, rec = distributed_run
    assert len(rec.history) == len(res.updates) == 4
    assert all(len(p) == 3 for p in rec.history)
    assert rec.history[2][1] is not rec.history[1][1]        # the feasible pair ū, z̄
    assert rec.period == rec.controller.period


def test_plot_assumed_draws_eq_4_against_prediction_and_closed_loop(distributed_run):
    res, rec = distributed_run
    coupled = rec.coupled
    _, axd = nplot.plot_assumed(res, coupled, 2, rec.history, updates=[1, 3], n_points=31)
    assert set(axd) == {"state 0", "state 1", "gap"}
    o = coupled.state_offsets[2]
    (actual,) = _by_gid(axd["state 1"], "actual")
    np.testing.assert_array_equal(actual.get_ydata(), res.states[o + 1])
    assumed = _by_gid(axd["state 0"], "assumed")
    predicted = _by_gid(axd["state 0"], "predicted")
    assert len(assumed) == len(predicted) == 2
    # the assumed line of update 3 is eq. (4) from the plan of update 2
    t3 = res.updates[3].t
    zhat = assumed_trajectory(rec.history[2][2], coupled.agents[2].terminal.A_d, t3)
    tw = assumed[1].get_xdata()
    assert tw[0] == t3
    np.testing.assert_allclose(assumed[1].get_ydata(), zhat.states(tw)[0], atol=1e-12)
    np.testing.assert_allclose(predicted[1].get_ydata(), rec.history[3][2].states(tw)[0],
                               atol=1e-12)
    gaps = _by_gid(axd["gap"], "gap")
    assert len(gaps) == 2 and all(len(g.get_xdata()) == 3 for g in gaps)
    assert np.all(np.asarray(gaps[0].get_ydata()) >= 0)


def test_bad_input(centralized_run, distributed_run):
    res, rec = distributed_run
    with pytest.raises(ValueError, match="PlanRecorder"):
        nplot.plot_closed_loop(res, predictions=True)
    with pytest.raises(ValueError, match="clock"):
        nplot.plot_updates(res, clock="gpu")
    with pytest.raises(ValueError, match="unknown panel"):
        nplot.plot_closed_loop(res, axes={"state": plt.figure().add_subplot()})
    with pytest.raises(ValueError, match="agent must be"):
        nplot.plot_assumed(res, rec.coupled, 3, rec.history)
    with pytest.raises(ValueError, match=r"updates must be indices in \[1, 4\)"):
        nplot.plot_assumed(res, rec.coupled, 0, rec.history, updates=[0])
    with pytest.raises(ValueError, match="states must be indices"):
        nplot.plot_closed_loop(centralized_run, states=[2])
    with pytest.raises(ValueError, match="one label per drawn row"):
        nplot.plot_closed_loop(centralized_run, input_labels=["a", "b"])
    with pytest.raises(TypeError, match="SolveResult or a Trajectory"):
        nplot.plot_solution(centralized_run)
    with pytest.raises(TypeError, match="controller with plans"):
        nplot.PlanRecorder(object())


def test_matplotlib_is_optional(monkeypatch):
    # importing ntgpy.plot does not import matplotlib; drawing without it names the extra
    out = subprocess.run([sys.executable, "-c", "import sys, ntgpy.plot; "
                          "print('matplotlib' in sys.modules)"], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install ntgpy\[plot\]"):
        nplot.plot_updates([])
