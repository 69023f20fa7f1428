"""Shared fixtures: small flat systems used across the test modules."""

import numpy as np
import pytest

from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem

MU = 0.5


def vdp_system(nparams=0):
    """Van der Pol oscillator θ̈ = μ(1 − θ²)θ̇ − θ + u, θ the flat output (u = θ̈ − f).

    With ``nparams=1`` the input also reads an external trajectory p0 (as the distributed
    problem reads neighbours' assumed trajectories): u = θ̈ − f + p0 θ.
    """
    def inputs(y, p):
        th, dth, ddth = y[0]
        u = ddth - (MU * (1 - th**2) * dth - th)
        return [u + p[0] * th] if nparams else [u]

    return FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=inputs, nderivs=2,
                      nparams=nparams, name="vdp")


def double_integrator():
    return FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]],
                      name="double integrator")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def vdp_problem(nparams=1, ntimepts=31):
    """A nonlinear problem exercising every kind of term: integral, terminal and initial
    costs, equality and two-sided trajectory constraints, a nonlinear final constraint and a
    parameter."""
    return OptimalControlProblem(
        vdp_system(nparams), BSplineBasis.uniform(0, 6, 8, 5, 2), np.linspace(0, 6, ntimepts),
        integral_cost=lambda x, u, p: 3 * x[0]**2 + x[1]**2 + 0.1 * u[0]**2 + x[0]**2 * u[0],
        terminal_cost=lambda x, u, p: x[0]**4 + x[1]**2,
        initial_cost=lambda x, u, p: x[0] * x[1],
        initial=[Constraint.equality(lambda x, u, p: x, [1, 0], name="x0")],
        trajectory=[Constraint(lambda x, u, p: [u[0], x[0] * x[1]], -1, 1, name="path")],
        final=[Constraint(lambda x, u, p: [x[0]**2 + x[1]**2 * x[0]], ub=0.1, name="xf")])
