"""Failed and fallen-back solves are reported (issue 15 item 2): ``SolveWarning`` from
``solve``, one ``FallbackWarning`` per run with fallbacks, ``solver="auto"`` without cyipopt,
and the ``ntgpy.*`` loggers; ``warn=False`` switches the warnings off."""

import logging
import sys
import warnings

import numpy as np
import pytest

import ntgpy
from ntgpy import (BSplineBasis, Constraint, FallbackWarning, FlatSystem,
                   OptimalControlProblem, SolveWarning, solve)
from ntgpy import solvers as solvers_module
from ntgpy.closed_loop import RunOptions, run
from ntgpy.rhc import CentralizedRHC, RHCOptions


def _rest_to_rest():
    """Double integrator from rest at 0 to rest at 1 on [0, 1] (optimum u = 6 − 12t)."""
    di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    return OptimalControlProblem(
        di, BSplineBasis.uniform(0, 1, 4, 5, 2), np.linspace(0, 1, 41),
        integral_cost=lambda x, u, p: u[0]**2,
        initial=[Constraint.equality(lambda x, u, p: x, [0, 0], name="x0")],
        final=[Constraint.equality(lambda x, u, p: x, [1, 0])],
        trajectory=[Constraint(lambda x, u, p: u, -8, 8, name="u")])


OCP = _rest_to_rest()


def _failing(**kw):
    # IPOPT stopped after one iteration from zero coefficients: "Maximum_Iterations_Exceeded"
    return solve(OCP, solver="ipopt", options={"max_iter": 1}, **kw)


def test_failed_solve_warns_and_logs(caplog):
    with caplog.at_level(logging.INFO, logger="ntgpy.solve"):
        with pytest.warns(SolveWarning, match="unable to solve .*solver='ipopt'.*status -1"):
            res = _failing()
    assert not res.success
    assert any(r.name == "ntgpy.solve" and r.levelno == logging.INFO and "failed" in r.message
               for r in caplog.records)


def test_warn_false_silences_the_warning_but_not_the_log(caplog):
    with caplog.at_level(logging.INFO, logger="ntgpy.solve"), warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        res = _failing(warn=False)
    assert not res.success and "failed" in caplog.text


def test_successful_solve_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = solve(OCP, solver="ipopt")
    assert res.success


def test_infeasible_point_is_reported_as_such():
    # SQP converges, but a feasibility_tol below its own tolerance cannot be met
    with pytest.warns(SolveWarning, match="exceeds feasibility_tol"):
        res = solve(OCP, solver="sqp", feasibility_tol=1e-300)
    assert not res.success


def test_auto_without_cyipopt_falls_back_to_sqp(monkeypatch, caplog):
    ref = solve(OCP, solver="ipopt")
    monkeypatch.setattr(solvers_module, "ipopt_available", lambda: False)
    with caplog.at_level(logging.INFO, logger="ntgpy.fallback"):
        with pytest.warns(FallbackWarning, match="pip install cyipopt-wheels"):
            res = solve(OCP)
    assert res.solver == "sqp" and res.success
    # both converge to the discrete optimum to their tolerances (1e-8), far below its 1e-2
    # distance from the continuous optimum 12
    assert abs(res.cost - ref.cost) < 1e-8 * ref.cost
    assert "solver='sqp' instead" in caplog.text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert solve(OCP, warn=False).solver == "sqp"


def test_auto_without_cyipopt_refuses_ipopt_options(monkeypatch):
    monkeypatch.setattr(solvers_module, "ipopt_available", lambda: False)
    with pytest.raises(ImportError, match="IPOPT options.*pip install cyipopt-wheels"):
        solve(OCP, options={"max_iter": 5})


def test_auto_with_cyipopt_is_ipopt():
    assert solvers_module.ipopt_available()  # the test environment installs an IPOPT route
    assert solve(OCP).solver == "ipopt"


def test_ipopt_without_cyipopt_names_the_pip_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "cyipopt", None)  # `import cyipopt` raises ImportError
    with pytest.raises(ImportError, match=r"pip install cyipopt-wheels.*pip install cyipopt"):
        solve(OCP, solver="ipopt")


def _run(solver_options, **run_kw):
    ctrl = CentralizedRHC(OCP, 0.25, options=RHCOptions(solver="ipopt",
                                                         solver_options=solver_options),
                          input_bounds=(-8, 8))
    return run(ctrl, lambda t, x, u: np.array([x[1], u[0]]), np.zeros(2), n_updates=3,
               options=RunOptions(**run_kw))


def test_run_with_fallbacks_warns_once(caplog):
    with caplog.at_level(logging.INFO, logger="ntgpy.fallback"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = _run({"max_iter": 1})
    assert res.n_fallbacks == 3
    fallback = [w for w in caught if issubclass(w.category, FallbackWarning)]
    assert len(fallback) == 1 and "3 fallback(s) in 3 of 3 updates" in str(fallback[0].message)
    assert fallback[0].filename == __file__  # points at the caller of run()
    # the controller's solves do not warn on their own: the run reports them
    assert not [w for w in caught if issubclass(w.category, SolveWarning)]
    assert sum(r.name == "ntgpy.fallback" for r in caplog.records) == 3


def test_run_warn_false_and_clean_runs_are_silent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _run({"max_iter": 1}, warn=False).n_fallbacks == 3
        assert _run(None).n_fallbacks == 0


def test_run_options_warn_must_be_bool():
    with pytest.raises(TypeError, match="warn must be True or False, got 1"):
        RunOptions(warn=1)
    with pytest.raises(TypeError, match="warn must be True or False, got 'no'"):
        solve(OCP, warn="no")


def test_logger_hierarchy():
    # every logger of the package is a child of "ntgpy" (one switch for all of them)
    names = {"ntgpy.solve", "ntgpy.fallback", "ntgpy.build", "ntgpy.codegen",
             "ntgpy.closed_loop", "ntgpy.rhc"}
    assert names <= set(logging.root.manager.loggerDict)
    top = logging.getLogger("ntgpy")
    assert all(logging.getLogger(n).parent is top for n in names)
    assert ntgpy.SolveWarning is SolveWarning and issubclass(SolveWarning, UserWarning)


def test_controller_resolves_auto_once(monkeypatch):
    assert RHCOptions().solver == "auto"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert CentralizedRHC(OCP, 0.25).options.solver == "ipopt"
    monkeypatch.setattr(solvers_module, "ipopt_available", lambda: False)
    with pytest.warns(FallbackWarning, match="solver='sqp' instead") as rec:
        ctrl = CentralizedRHC(OCP, 0.25)
    assert ctrl.options.solver == "sqp" and rec[0].filename == __file__
