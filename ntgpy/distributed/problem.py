"""Problem 1 of Dunbar (CDC 2006): one agent's local optimal control problem.

Decision variables: the agent's own spline coefficients (27 in the paper). The flat system's
parameters are its upstream neighbours' assumed states ẑ_{−i} (eq. (3)), followed by its own
assumed state ẑ_i (for the consistency constraint). Constraints, by name (the bounds of the
first and the last two are set at every update):

``"x0"``
    z_i^p(t_k; t_k) = z_i(t_k), the initial condition.
``"u"``
    lb ≤ u_i ≤ ub at every timept (U of Assumption 1), when the agent has input bounds.
the agent's own constraints
    by their names;
``"deviation"``
    ‖z_i^p(t)‖²_{P_i} ≤ ‖z̄_i(t)‖²_{P_i} + a at every timept: constraint (9).
``"consistency"``
    ‖z_i^p(t) − ẑ_i(t)‖²_{P_i} ≤ ‖z̄_i(t) − ẑ_i(t)‖²_{P_i} + b at every timept: constraint (10).
``"terminal"``
    z_i^p(t_k + T) ∈ Ω_i, i.e. ‖z‖²_{P_i} ≤ r_i², eq. (8).

Cost: the agent's J_i = ∫ L dt + V (Section III; the paper's L = ‖z‖²_Q + ‖u‖²_R and
V = ‖z‖²_P).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..ocp import Constraint, OptimalControlProblem
from .agents import Agent, quadratic_form

__all__ = ["local_problem", "DEVIATION", "CONSISTENCY"]

#: Names of constraints (9) and (10) in the local problem.
DEVIATION, CONSISTENCY = "deviation", "consistency"


def local_problem(agent: Agent) -> OptimalControlProblem:
    """Problem 1 for one agent, as an :class:`~ntgpy.ocp.OptimalControlProblem` (module doc)."""
    if not isinstance(agent, Agent):
        raise TypeError(f"agent must be an Agent, got {type(agent).__name__}")
    s = agent.system
    n = agent.n
    # the same maps, with the agent's own assumed state as n more parameters
    ext = dataclasses.replace(s, nparams=s.nparams + n, name=f"{s.name} (Problem 1)")
    own = ext.param_symbols[s.nparams:]
    P = agent.terminal.P
    r2 = agent.terminal.radius ** 2
    L, V = agent.integral_cost_expr, agent.terminal_cost_expr
    lb, ub = agent.input_bounds
    traj = []
    if np.any(np.isfinite(lb)) or np.any(np.isfinite(ub)):
        traj.append(Constraint(lambda x, u, p: list(u), lb, ub, name="u"))
    sub = agent.substitute
    for name, exprs, clb, cub in agent.constraint_exprs:
        traj.append(Constraint(lambda x, u, p, e=exprs: [sub(v, x, u) for v in e], clb, cub,
                               name=name))
    traj += [
        Constraint(lambda x, u, p: [quadratic_form(x, P)], -np.inf, np.inf, name=DEVIATION),
        Constraint(lambda x, u, p: [quadratic_form([x[k] - own[k] for k in range(n)], P)],
                   -np.inf, np.inf, name=CONSISTENCY)]
    return OptimalControlProblem(
        ext, agent.basis, agent.timepts,
        integral_cost=None if L is None else (lambda x, u, p: sub(L, x, u)),
        terminal_cost=None if V is None else (lambda x, u, p: sub(V, x, u)),
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(n), name="x0")],
        trajectory=traj,
        final=[Constraint(lambda x, u, p: [quadratic_form(x, P)], -np.inf, r2,
                          name="terminal")])
