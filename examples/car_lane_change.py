"""A kinematic car changes lane under centralized receding horizon control.

Shows :class:`ntgpy.rhc.CentralizedRHC` on a system with two flat outputs and no terminal
controller: the car (states x, y, θ; inputs speed v and steering δ; wheelbase L) has the flat
outputs (x, y), so θ = atan2(ẏ, ẋ), v = √(ẋ² + ẏ²) and tan δ = L (ẋÿ − ẏẍ) / v³. The first
solve starts from ``initial_guess``, straight motion at the nominal speed (an all-zero guess
would mean v = 0, where the flat map is singular); later solves are warm-started from the
previous prediction, continued at its final rate. Collocation enforces |δ| ≤ 0.1 rad at
the timepts; the closed loop reports each input's largest value and bound violation *between*
them (``max_abs_input``, ``max_input_violation``).
"""

import numpy as np
import sympy

from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem
from ntgpy.closed_loop import run
from ntgpy.rhc import CentralizedRHC

L, V0, LANE = 2.5, 10.0, 3.5                    # wheelbase (m), nominal speed (m/s), lane (m)
LB, UB = np.array([5.0, -0.1]), np.array([15.0, 0.1])   # bounds of (v, δ)
T, PERIOD = 3.0, 0.5                             # horizon and update period (s)


def car_states(y, p):
    return [y[0][0], y[1][0], sympy.atan2(y[1][1], y[0][1])]


def car_inputs(y, p):
    (_, xd, xdd), (_, yd, ydd) = y
    v = sympy.sqrt(xd**2 + yd**2)
    return [v, sympy.atan(L * (xd * ydd - yd * xdd) / v**3)]


def plant(t, s, u):
    return [u[0] * np.cos(s[2]), u[0] * np.sin(s[2]), u[0] / L * np.tan(u[1])]


def straight_ahead(tau):
    return np.vstack([V0 * tau, np.zeros_like(tau)])


car = FlatSystem(states=car_states, inputs=car_inputs, nderivs=2, noutputs=2)
problem = OptimalControlProblem(
    car, BSplineBasis.uniform(0.0, T, 6, degree=5, smoothness=2), np.linspace(0.0, T, 31),
    integral_cost=lambda x, u, p: (x[1] - LANE)**2 + x[2]**2 + (u[0] - V0)**2 + 10 * u[1]**2,
    initial=[Constraint.equality(lambda x, u, p: x, np.zeros(3), name="x0")],
    trajectory=[Constraint(lambda x, u, p: u, LB, UB, name="u")])
controller = CentralizedRHC(problem, PERIOD, initial_guess=straight_ahead,
                            input_bounds=(LB, UB))
result = run(controller, plant, np.zeros(3), n_updates=12)

at_timepts = max((np.abs(plan.inputs(plan.t_start + problem.timepts)[1]).max()
                  for plan in result.plans if plan is not None), default=np.nan)
print(f"fallbacks: {result.n_fallbacks} of {len(result.updates)} updates")
print(f"final y = {result.states[1, -1]:.3f} m, theta = {result.states[2, -1]:.4f} rad")
print(f"max |delta| at the collocation timepts of every plan: {at_timepts:.6f} rad")
for name, m, viol in zip(("v", "delta"), result.max_abs_input, result.max_input_violation):
    print(f"{name}: max |u| on the closed loop's 0.01 s grid {m:.4f}, "
          f"beyond its bound by {viol:.1e}")
