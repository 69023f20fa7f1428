"""Three carts coupled by springs, in distributed receding horizon control on a process pool.

Shows :mod:`ntgpy.distributed` on a user's own problem, with no model module and no
centralized solve. Cart i (mass M, damping C) is tied by springs K to its neighbours (the
walls beyond the end carts): q̈_i = (K (q_{i−1} + q_{i+1} − 2 q_i) − C q̇_i + u_i) / M, so each
cart's dynamics read its neighbours' positions. The flat output is q_i, the input follows as
u_i = M q̈_i + C q̇_i − K (q_{i−1} + q_{i+1} − 2 q_i). Each agent has its own quadratic cost, a
bound |u_i| ≤ 2 and an LQR terminal law with its ellipsoid (``terminal_set_from_linearization``);
the first plan is the default (the coupled plant under the saturated terminal laws). The
agents' updates run on a ``ProcessPoolExecutor``, so everything an Agent holds must pickle.
"""

from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ntgpy import BSplineBasis, FlatSystem
from ntgpy.closed_loop import closed_loop_cost, run
from ntgpy.distributed import (Agent, CoupledAgents, DistributedRHC, quadratic_form,
                               terminal_set_from_linearization)

M, C, K, T, PERIOD = 1.0, 0.2, 1.0, 2.0, 0.2
Q, R = np.diag([1.0, 0.1]), np.array([[0.1]])
UPSTREAM = ((0, 1), (0, 1, 2), (1, 2))          # each cart reads its neighbours' positions


def position(z):                                 # flat output from the state (must pickle)
    return np.atleast_2d(z[0])


def springs(t, z, u):                            # the true plant, all carts together
    q = np.concatenate([[0.0], z[0::2], [0.0]])
    return np.ravel(np.column_stack([z[1::2], (K * (q[:-2] + q[2:] - 2 * q[1:-1])
                                               - C * z[1::2] + u) / M]))


def cart(n_neighbours):
    system = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]],
                        inputs=lambda y, p: [M * y[0][2] + C * y[0][1]
                                             - K * (sum(p[0::2]) - 2 * y[0][0])],
                        nderivs=2, nparams=2 * n_neighbours)
    ts = terminal_set_from_linearization([[0, 1], [-2 * K / M, -C / M]], [[0], [1 / M]], Q, R,
                                         radius=0.05)
    return Agent(system=system, terminal=ts, basis=BSplineBasis.uniform(0, T, 4, 5, 2),
                 dynamics=lambda z, zo, u: [z[1], (K * (sum(zo[0::2]) - 2 * z[0])
                                                   - C * z[1] + u[0]) / M],
                 timepts=np.linspace(0, T, 41), input_bounds=(-2.0, 2.0), output_map=position,
                 integral_cost=lambda x, u, p: quadratic_form(x, Q) + quadratic_form(u, R),
                 terminal_cost=lambda x, u, p: quadratic_form(x, ts.P))


if __name__ == "__main__":
    end, middle = cart(1), cart(2)
    coupled = CoupledAgents(agents=(end, middle, end), upstream=UPSTREAM, plant=springs)
    z0 = np.array([1.0, 0.0, -0.5, 0.0, 0.8, 0.0])
    with ProcessPoolExecutor(max_workers=2) as pool:
        result = run(DistributedRHC(coupled, PERIOD, executor=pool), springs, z0, n_updates=25)
    z, u = result.states, result.inputs
    stage = [quadratic_form(z[2 * i:2 * i + 2], Q) + R[0, 0] * u[i]**2 for i in range(3)]
    print(f"fallbacks: {result.n_fallbacks}")
    print(f"final state norm: {np.linalg.norm(z[:, -1]):.2e}")
    print(f"closed-loop cost: {closed_loop_cost(result.time, stage).sum():.4f}")
