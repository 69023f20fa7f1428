"""Bad input across the public API: a clear error at the call that received it.

Every row: the call, the exception type, and a pattern the message must contain (the
argument's name, and what was expected). Issue 12 asked for at least 60.
"""

import math

import numpy as np
import pytest
from concurrent.futures import ProcessPoolExecutor

import ntgpy
from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem
from ntgpy.closed_loop import ControlSegment, IntegratorOptions, RunOptions, run
from ntgpy.distributed import (Agent, CoupledAgents, DistributedOptions, DistributedRHC,
                               TerminalSet, terminal_set_from_linearization)
from ntgpy.rhc import CentralizedRHC, RHCOptions
from ntgpy.trajectory import SampledTrajectory, SplineTrajectory

DI = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
BASIS = BSplineBasis.uniform(0, 1, 2, 5, 2)
TP = np.linspace(0, 1, 11)
OCP = OptimalControlProblem(DI, BASIS, TP, integral_cost=lambda x, u, p: u[0]**2,
                            initial=[Constraint.equality(lambda x, u, p: x, [0, 0], name="x0")],
                            trajectory=[Constraint(lambda x, u, p: u, -1, 1, name="u")])
TS = terminal_set_from_linearization([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[1]], 0.1)


def _agent(**kw):
    args = dict(system=DI, dynamics=lambda z, zo, u: [z[1], u[0]], terminal=TS, basis=BASIS,
                timepts=TP)
    args.update(kw)
    return Agent(**args)


def _ctrl():
    return CentralizedRHC(OCP, 0.2)


def _plant(t, x, u):
    return np.array([x[1], u[0]])


CASES = [
    # bspline
    ("degree negative", lambda: BSplineBasis.uniform(0, 1, 2, -1, 0), ValueError, "degree"),
    ("smoothness >= degree", lambda: BSplineBasis.uniform(0, 1, 2, 3, 3), ValueError, "smoothness"),
    ("nintervals 0", lambda: BSplineBasis.uniform(0, 1, 0, 3, 2), ValueError, "nintervals"),
    ("breakpoints decreasing", lambda: BSplineBasis([1, 0.5, 0], 3, 2), ValueError, "breakpoints"),
    ("degree float", lambda: BSplineBasis.uniform(0, 1, 2, 2.5, 1), (TypeError, ValueError),
     "degree"),
    ("fit too few points", lambda: BASIS.fit([0, 0.5, 1], [0, 1, 2]), ValueError,
     "fit needs"),
    ("collocation outside", lambda: BASIS.collocation([2.0]), ValueError, "timepts"),
    # flat systems
    ("math.sin in a map", lambda: FlatSystem(states=lambda y, p: [math.sin(y[0][0]), y[0][1]],
                                             inputs=lambda y, p: [y[0][2]]),
     TypeError, "sympy.sin"),
    ("np.exp in a map", lambda: FlatSystem(states=lambda y, p: [np.exp(y[0][0]), y[0][1]],
                                           inputs=lambda y, p: [y[0][2]]),
     TypeError, "written with SymPy"),
    ("branch in a map", lambda: FlatSystem(
        states=lambda y, p: [y[0][0] if y[0][0] > 0 else 0, y[0][1]],
        inputs=lambda y, p: [y[0][2]]), TypeError, "Piecewise"),
    ("map past nderivs", lambda: FlatSystem(states=lambda y, p: [y[0][3]],
                                            inputs=lambda y, p: [y[0][2]]), ValueError,
     "nderivs"),
    ("map reads unknown symbol", lambda: FlatSystem(
        states=lambda y, p: [y[0][0] + __import__("sympy").Symbol("q")],
        inputs=lambda y, p: [y[0][2]]), ValueError, "q"),
    ("nderivs negative", lambda: FlatSystem(states=lambda y, p: [y[0][0]],
                                            inputs=lambda y, p: [y[0][0]], nderivs=-1),
     ValueError, "nderivs"),
    ("nparams negative", lambda: FlatSystem(states=lambda y, p: [y[0][0]],
                                            inputs=lambda y, p: [y[0][0]], nparams=-1),
     ValueError, "nparams"),
    ("states not callable", lambda: FlatSystem(states=3, inputs=lambda y, p: [y[0][0]]),
     TypeError, "states"),
    ("map returns a string", lambda: FlatSystem(states=lambda y, p: ["x?"],
                                                inputs=lambda y, p: [y[0][0]]),
     (TypeError, ValueError), "states"),
    # optimal control problems
    ("system not FlatSystem", lambda: OptimalControlProblem("sys", BASIS, TP), TypeError,
     "system must be a FlatSystem"),
    ("basis not BSplineBasis", lambda: OptimalControlProblem(DI, "b", TP), TypeError,
     "basis must be a BSplineBasis"),
    ("timepts unsorted", lambda: OptimalControlProblem(DI, BASIS, [0, 0.6, 0.5, 1]),
     ValueError, r"strictly increasing, got \[0"),
    ("timepts outside", lambda: OptimalControlProblem(DI, BASIS, [0, 2]), ValueError,
     "basis interval"),
    ("timepts one point", lambda: OptimalControlProblem(DI, BASIS, [0.5]), ValueError,
     "at least 2"),
    ("degree below nderivs", lambda: OptimalControlProblem(
        DI, BSplineBasis.uniform(0, 1, 2, 1, 0), TP), ValueError, "degree"),
    ("cost returns two", lambda: OptimalControlProblem(
        DI, BASIS, TP, integral_cost=lambda x, u, p: [u[0], u[0]]), ValueError, "one expression"),
    ("cost with math.cos", lambda: OptimalControlProblem(
        DI, BASIS, TP, integral_cost=lambda x, u, p: math.cos(u[0])), TypeError, "SymPy"),
    ("constraint not Constraint", lambda: OptimalControlProblem(DI, BASIS, TP, initial=[3]),
     TypeError, "Constraint"),
    ("duplicate constraint names", lambda: OptimalControlProblem(
        DI, BASIS, TP, trajectory=[Constraint(lambda x, u, p: u, name="a"),
                                   Constraint(lambda x, u, p: u, name="a")]), ValueError,
     "duplicate"),
    ("lb > ub", lambda: OptimalControlProblem(
        DI, BASIS, TP, trajectory=[Constraint(lambda x, u, p: u, 1, -1)]), ValueError, "lb > ub"),
    ("NaN bound", lambda: OptimalControlProblem(
        DI, BASIS, TP, trajectory=[Constraint(lambda x, u, p: u, np.nan, 1)]), ValueError, "NaN"),
    ("bounds wrong shape", lambda: OptimalControlProblem(
        DI, BASIS, TP, trajectory=[Constraint(lambda x, u, p: u, np.zeros(3), 1)]), ValueError,
     "broadcast"),
    ("unknown bounds name", lambda: OCP.nlp(bounds={"x1": (0, 0)}), ValueError, "x1"),
    ("params for a system without", lambda: OCP.nlp(params=np.zeros((1, 11))), ValueError,
     "nparams=0"),
    ("coefs wrong shape", lambda: OCP.flag(np.zeros(3), TP), ValueError, "coefs"),
    # solve
    ("unknown solver", lambda: ntgpy.solve(OCP, solver="fmincon"), ValueError, "solver"),
    ("guess wrong shape", lambda: ntgpy.solve(OCP, np.zeros(3)), ValueError, "initial_guess"),
    ("guess NaN", lambda: ntgpy.solve(OCP, np.full(OCP.nvars, np.nan)), ValueError,
     "initial_guess"),
    ("scipy unknown method", lambda: ntgpy.solve(OCP, solver="scipy", method="BFGS"),
     ValueError, "method"),
    ("IPOPT unknown option", lambda: ntgpy.solve(OCP, options={"no_such_option": 1}),
     ValueError, "no_such_option"),
    ("derivatives unknown", lambda: ntgpy.solve(OCP, solver="scipy", derivatives="auto"),
     ValueError, "derivatives"),
    # trajectories
    ("SplineTrajectory coefs", lambda: SplineTrajectory(DI, BASIS, np.zeros(2)), ValueError,
     "coefs"),
    ("SplineTrajectory params", lambda: SplineTrajectory(DI, BASIS, np.zeros(BASIS.ncoef),
                                                         params=3), TypeError, "params"),
    ("SampledTrajectory tau", lambda: SampledTrajectory(0, [0, 0], np.zeros((1, 2))),
     ValueError, "tau"),
    ("SampledTrajectory x", lambda: SampledTrajectory(0, [0, 1], np.zeros((1, 3))),
     ValueError, "x must have shape"),
    # runner and centralized controller
    ("RunOptions dt 0", lambda: RunOptions(dt=0), ValueError, "dt"),
    ("RunOptions dt NaN", lambda: RunOptions(dt=float("nan")), ValueError, "dt"),
    ("RunOptions on_error", lambda: RunOptions(on_error="ignore"), ValueError, "on_error"),
    ("RunOptions tolerance", lambda: RunOptions(input_tolerance=-1), ValueError,
     "input_tolerance"),
    ("RunOptions integrator", lambda: RunOptions(integrator="RK23"), TypeError, "integrator"),
    ("IntegratorOptions method", lambda: IntegratorOptions(method="Euler"), ValueError,
     "method"),
    ("IntegratorOptions rtol", lambda: IntegratorOptions(rtol=0), ValueError, "rtol"),
    ("IntegratorOptions cap", lambda: IntegratorOptions(max_evaluations=1), ValueError,
     "max_evaluations"),
    ("ControlSegment empty", lambda: ControlSegment(), ValueError, "open_loop or feedback"),
    ("run t0 NaN", lambda: run(_ctrl(), _plant, [0, 0], t0=float("nan"), n_updates=1),
     ValueError, "t0"),
    ("run t0 inf", lambda: run(_ctrl(), _plant, [0, 0], t0=float("inf"), n_updates=1),
     ValueError, "t0"),
    ("run n_updates 0", lambda: run(_ctrl(), _plant, [0, 0], n_updates=0), ValueError,
     "n_updates"),
    ("run n_updates float", lambda: run(_ctrl(), _plant, [0, 0], n_updates=2.5), ValueError,
     "n_updates"),
    ("run t_final before t0", lambda: run(_ctrl(), _plant, [0, 0], t_final=-1), ValueError,
     "t_final"),
    ("run both horizons", lambda: run(_ctrl(), _plant, [0, 0], n_updates=1, t_final=1),
     ValueError, "exactly one"),
    ("run x0 shape", lambda: run(_ctrl(), _plant, [0, 0, 0], n_updates=1), ValueError, "x0"),
    ("run plant not callable", lambda: run(_ctrl(), 3, [0, 0], n_updates=1), TypeError,
     "plant"),
    ("run not a controller", lambda: run(object(), _plant, [0, 0], n_updates=1), TypeError,
     "Controller"),
    ("run options dict", lambda: run(_ctrl(), _plant, [0, 0], n_updates=1, options={}),
     TypeError, "RunOptions"),
    ("RHCOptions solver", lambda: RHCOptions(solver="nope"), ValueError, "solver"),
    ("RHCOptions solver_options", lambda: RHCOptions(solver_options=[1]), TypeError,
     "solver_options"),
    ("RHCOptions budget -1", lambda: RHCOptions(time_budget=-1), ValueError, "time_budget"),
    ("CentralizedRHC period", lambda: CentralizedRHC(OCP, -0.1), ValueError, "period"),
    ("CentralizedRHC period > T", lambda: CentralizedRHC(OCP, 2.0), ValueError, "period"),
    ("CentralizedRHC period str", lambda: CentralizedRHC(OCP, "fast"), TypeError, "period"),
    ("CentralizedRHC problem", lambda: CentralizedRHC("ocp", 0.1), TypeError, "problem"),
    ("CentralizedRHC constraint", lambda: CentralizedRHC(
        OCP, 0.1, options=RHCOptions(initial_constraint="z0")), ValueError, "z0"),
    ("CentralizedRHC hold without map", lambda: CentralizedRHC(OCP, 0.1, initial_guess="hold"),
     ValueError, "output_map"),
    ("CentralizedRHC guess callable shape", lambda: CentralizedRHC(
        OCP, 0.1, initial_guess=lambda tau: np.zeros((3, tau.size))), ValueError,
     "initial_guess"),
    ("CentralizedRHC model", lambda: CentralizedRHC(OCP, 0.1, model=3), TypeError, "model"),
    # distributed
    ("TerminalSet P not SPD", lambda: TerminalSet(K=[[1, 1]], P=[[1, 0], [0, -1]], radius=0.1,
                                                  A_d=np.eye(2)), ValueError, "P"),
    ("TerminalSet radius 0", lambda: TerminalSet(K=[[1, 1]], P=np.eye(2), radius=0,
                                                 A_d=np.eye(2)), ValueError, "radius"),
    ("TerminalSet K shape", lambda: TerminalSet(K=[[1, 1, 1]], P=np.eye(2), radius=0.1,
                                                A_d=np.eye(2)), ValueError, "K"),
    ("LQR not stabilising", lambda: terminal_set_from_linearization(
        np.eye(2), [[0], [1]], np.eye(2), [[1]], 0.1, K=[[0, 0]]), ValueError, "Hurwitz"),
    ("Agent system", lambda: _agent(system="sys"), TypeError, "system"),
    ("Agent terminal", lambda: _agent(terminal="T"), TypeError, "terminal"),
    ("Agent dynamics count", lambda: _agent(dynamics=lambda z, zo, u: [z[1]]), ValueError,
     "dynamics"),
    ("Agent dynamics math", lambda: _agent(dynamics=lambda z, zo, u: [z[1], math.sin(u[0])]),
     TypeError, "SymPy"),
    ("Agent timepts", lambda: _agent(timepts=[0, 0.5]), ValueError, "timepts"),
    ("Agent input_bounds", lambda: _agent(input_bounds=(1, -1)), ValueError, "input_bounds"),
    ("Agent constraint unnamed", lambda: _agent(constraints=[Constraint(lambda x, u, p: x)]),
     ValueError, "names"),
    ("CoupledAgents agents", lambda: CoupledAgents(agents=(), upstream=()), TypeError,
     "agents"),
    ("CoupledAgents upstream self", lambda: CoupledAgents(agents=(_agent(),), upstream=((),)),
     ValueError, "itself"),
    ("CoupledAgents unknown agent", lambda: CoupledAgents(agents=(_agent(),),
                                                          upstream=((0, 3),)),
     ValueError, "unknown agent"),
    ("CoupledAgents count", lambda: CoupledAgents(agents=(_agent(),), upstream=((0,), (0,))),
     ValueError, "one entry per agent"),
    ("DistributedOptions a", lambda: DistributedOptions(deviation_bound=-1), ValueError,
     "deviation_bound"),
    ("DistributedOptions b inf", lambda: DistributedOptions(consistency_bound=math.inf),
     ValueError, "consistency_bound"),
    ("DistributedOptions budget NaN", lambda: DistributedOptions(time_budget=float("nan")),
     ValueError, "time_budget"),
    ("DistributedOptions dual", lambda: DistributedOptions(dual_mode=True), ValueError,
     "dual_mode_radius"),
    ("DistributedOptions step", lambda: DistributedOptions(sample_step=0), ValueError,
     "sample_step"),
    ("DistributedRHC coupled", lambda: DistributedRHC("agents", 0.1), TypeError, "coupled"),
    ("DistributedRHC executor list", lambda: DistributedRHC(
        CoupledAgents(agents=(_agent(),), upstream=((0,),)), 0.1, executor=[]), TypeError,
     "executor"),
    ("DistributedRHC lambda output_map on a pool", lambda: DistributedRHC(
        CoupledAgents(agents=(_agent(output_map=lambda z: z[:1]),), upstream=((0,),)), 0.1,
        executor=ProcessPoolExecutor(1)), TypeError, "pickled"),
]


def test_at_least_60_cases():
    assert len(CASES) >= 60


@pytest.mark.parametrize("label, call, exc, pattern", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_a_clear_error(label, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()
