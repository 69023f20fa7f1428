"""A python-control user's lane change, solved by ntgpy (needs ``pip install 'ntgpy[control]'``).

python-control's ``examples/kincar-flatsys.py`` with one change of import: ``fs`` is
:mod:`ntgpy.interop.control`, so the same calls (``point_to_point``, ``solve_flat_ocp``,
``BSplineFamily``, python-control's own ``quadratic_cost`` and ``input_range_constraint``)
on the same ``control.flatsys.FlatSystem`` are solved by IPOPT on ntgpy's exact sparse NLP.
ntgpy calls the numpy ``reverse`` map once on SymPy symbols (its ``np`` names rebound to
SymPy's functions and object arrays for that call) and differentiates the result exactly.

``cost_sum="control"`` sums the cost as python-control does (rectangles over the interior
timepts), so the optimum is python-control's; the default is the trapezoid rule.
"""

import numpy as np
import control.flatsys as control_fs
import control.optimal as opt

import ntgpy.interop.control as fs


def vehicle_flat_forward(x, u, params={}):
    """Flat flag (x, ẋ, ẍ), (y, ẏ, ÿ) of the rear axle from the state and input."""
    b = params.get("wheelbase", 3.0)
    thdot = (u[0] / b) * np.tan(u[1])
    return [np.array([x[0], u[0] * np.cos(x[2]), -u[0] * thdot * np.sin(x[2])]),
            np.array([x[1], u[0] * np.sin(x[2]), u[0] * thdot * np.cos(x[2])])]


def vehicle_flat_reverse(zflag, params={}):
    """State (x, y, θ) and input (v, δ) from the flat flag (python-control's code)."""
    b = params.get("wheelbase", 3.0)
    x = np.zeros(3)
    u = np.zeros(2)
    x[0] = zflag[0][0]
    x[1] = zflag[1][0]
    x[2] = np.arctan2(zflag[1][1], zflag[0][1])
    u[0] = zflag[0][1] * np.cos(x[2]) + zflag[1][1] * np.sin(x[2])
    thdot_v = zflag[1][2] * np.cos(x[2]) - zflag[0][2] * np.sin(x[2])
    u[1] = np.arctan2(thdot_v, u[0]**2 / b)
    return x, u


def vehicle_update(t, x, u, params):
    b = params.get("wheelbase", 3.0)
    return np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], (u[0] / b) * np.tan(u[1])])


vehicle_flat = control_fs.FlatSystem(
    vehicle_flat_forward, vehicle_flat_reverse, vehicle_update,
    inputs=("v", "delta"), outputs=("x", "y"), states=("x", "y", "theta"))

x0, u0 = [0.0, -2.0, 0.0], [10.0, 0.0]
xf, uf = [40.0, 2.0, 0.0], [10.0, 0.0]
Tf = 4
timepts = np.linspace(0, Tf, 10)
constraints = [opt.input_range_constraint(vehicle_flat, [8, -0.1], [12, 0.1])]

# Approach 3: point to point, lateral error + steering penalty, steering bound
traj_cost = opt.quadratic_cost(vehicle_flat, np.diag([0, 0.1, 0]), np.diag([0.1, 1]),
                               x0=xf, u0=uf)
traj3 = fs.point_to_point(vehicle_flat, timepts, x0, u0, xf, uf, cost=traj_cost,
                          constraints=constraints, basis=fs.BSplineFamily([0, Tf / 2, Tf], 6),
                          cost_sum="control")
xd, ud = traj3.eval(timepts)
print(f"point_to_point: success {traj3.success}, cost {traj3.cost:.8f}, "
      f"{traj3.result.iterations} iterations")
print(f"point_to_point: end state {np.round(xd[:, -1], 9).tolist()}, "
      f"max |delta| at the interior timepts {np.abs(ud[1, 1:-1]).max():.6f}")

# Approach 4: solve_flat_ocp, terminal cost; degree 4 for x, degree 6 for y
traj_cost = opt.quadratic_cost(vehicle_flat, None, np.diag([0.1, 10]), x0=xf, u0=uf)
terminal_cost = opt.quadratic_cost(vehicle_flat, 1e3 * np.eye(3), None, x0=xf)
initial_guess = np.array([x0[i] + (xf[i] - x0[i]) * timepts / Tf for i in (0, 1)])
traj4 = fs.solve_flat_ocp(vehicle_flat, timepts, x0, u0, cost=traj_cost,
                          constraints=constraints, terminal_cost=terminal_cost,
                          basis=fs.BSplineFamily([0, Tf / 2, Tf], [4, 6], vars=2),
                          initial_guess=initial_guess, cost_sum="control")
response = traj4.response(np.linspace(0, Tf, 101))     # a control.TimeResponseData
print(f"solve_flat_ocp: success {traj4.success}, cost {traj4.cost:.8f}, coefficients per "
      f"output {traj4.problem.basis.ncoefs}")
print(f"solve_flat_ocp: final y {response.states[1, -1]:.4f} m, "
      f"theta {response.states[2, -1]:.5f} rad")
