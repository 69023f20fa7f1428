"""Receding horizon control of the oscillator chain; N = 3 is Section V of Dunbar (CDC 2006).

Each angle θ_i is a C² B-spline of degree 5 (order 6) on 8 equal intervals of the T = 6 s
window (27 coefficients), collocated at 121 equally spaced timepts (:class:`Collocation`);
the inputs follow by flatness, u_i = θ̈_i − f_i(θ, θ̇); agent i's cost is
J_i = ∫ ‖z_i‖²_{Q_i} + R_i u_i² dt + ‖z_i(t_k + T)‖²_{P_i}; the constraints are |u_i| ≤ 1, the
initial state and the terminal set z_i(t_k + T) ∈ Ω_i(ε/2) (eq. (8)).

* centralized (Fig. 2): :func:`centralized_problem` (27 N variables, 81 for the paper),
  :func:`centralized_rhc`, :func:`run_centralized`;
* distributed (Fig. 3, Algorithm 1): :func:`agent` (one :class:`ntgpy.distributed.Agent` per
  agent *type*, shared by all agents of the type), :func:`coupled_agents`,
  :func:`distributed_rhc`, :func:`run_distributed`; :func:`initial_solve` is Assumption 4's
  centralized solve at t_0.

The model itself (dynamics, graph, linearisation, P_i) is :mod:`ntgpy.models.oscillator_chain`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sympy import Float

from ntgpy import theory
from ntgpy.bspline import BSplineBasis
from ntgpy.closed_loop import RunOptions, run
from ntgpy.distributed import (Agent, CoupledAgents, DistributedOptions, DistributedRHC,
                               TerminalSet, quadratic_form)
from ntgpy.ocp import Constraint, OptimalControlProblem
from ntgpy.rhc import CentralizedRHC, RHCOptions
from ntgpy.solvers import solve

from . import oscillator_chain as oc

from . import chain_systems as cs
from .chain_maps import quadratic_cost2, quadratic_form2

from . import chain_linear as cl
from . import walking_robot as wr
from . import walking_robot_linear as wl

__all__ = ["Collocation", "PAPER_COLLOCATION", "centralized_problem", "centralized_rhc",
           "run_centralized", "initial_solve", "agent", "coupled_agents", "distributed_rhc",
           "run_distributed", "theory_constraint_constants", "stage_costs", "overshoot",
           "input_bounds"]


@dataclass(frozen=True)
class Collocation:
    """Spline space and collocation grid of one window (Section V).

    Attributes
    ----------
    T : float
        Horizon (s).
    nintervals, degree, smoothness : int
        8 intervals, degree 5 (NTG order 6), C² (NTG mult 3): 27 coefficients per angle.
    ntimepts : int
        121 collocation timepts over the window (NTG's "breakpoints").
    """

    T: float = 6.0
    nintervals: int = 8
    degree: int = 5
    smoothness: int = 2
    ntimepts: int = 121

    def basis(self) -> BSplineBasis:
        return BSplineBasis.uniform(0.0, self.T, self.nintervals, self.degree, self.smoothness)

    def timepts(self) -> np.ndarray:
        return np.linspace(0.0, self.T, self.ntimepts)


PAPER_COLLOCATION = Collocation()


def _form(M):
    """``(M_00, 2 M_01, M_11)`` of a symmetric 2×2 ``M`` as SymPy Floats, for :func:`_quad2`.

    Made once per problem: SymPy asks each new Float for its assumptions (``is_zero``, ~60 µs
    the first time), and the agent types share these; the same values as ``M``'s entries
    (Float of a double is exact), so the same expressions as the entries themselves give.
    """
    M = np.asarray(M)
    m = M[0, 0], 2 * M[0, 1], M[1, 1]
    return tuple(Float(float(v)) for v in m) if M.dtype == float else m


def _quad2(z, m):
    """z^T M z for a 2-vector of expressions (the centralized problem's form), ``m`` the
    :func:`_form` of M: ``m0 z0² + m1 z0 z1 + m2 z1²``, assembled in one pass
    (:func:`ntgpy.models.chain_maps.quadratic_form2`, the same expression)."""
    return quadratic_form2(z, m)


def input_bounds(setup):
    """|u_i| ≤ u_max for all agents, as ``(lb, ub)``."""
    n = setup.n_agents
    return np.full(n, -setup.u_max), np.full(n, setup.u_max)


# ---------------------------------------------------------------------------------------------
# centralized
# ---------------------------------------------------------------------------------------------
def centralized_problem(setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION, data=None):
    """Minimise Σ_i J_i over the 27 N coefficients (Section V's centralized problem).

    On :func:`ntgpy.models.chain_systems.centralized_system` (a
    :class:`ntgpy.coupled.CoupledFlatSystem`): J_i is written once per agent type, its code
    generated once per type and evaluated across the agents of the type.

    Constraints: ``"x0"`` (initial state, bounds set per update), ``"u"`` (|u_i| ≤ u_max at
    every timept) and ``"terminal"`` (‖z_i(T)‖²_{P_i} ≤ (ε/(2√N_a))², Ω_i(ε/2), eq. (8)). With
    N = 3 this is the paper's 81-variable problem.
    """
    s = oc.check_setup(setup)
    d = cl.chain_data(s) if data is None else data
    n = s.n_agents
    sys_ = cs.centralized_system(s)
    # SymPy numbers once for all agent types (_form)
    Q, R = _form(d.Q), (Float(d.R) if isinstance(d.R, float) else d.R)
    r2 = d.terminal_radius**2
    P = []   # P_i of each agent type
    for k, m in enumerate(sys_.members):
        if not all(np.array_equal(d.P[i], d.P[m[0]]) for i in m):
            raise ValueError(f"data.P must be equal for the agents of one type, differs among "
                             f"agents {m.tolist()}")
        P.append(_form(d.P[m[0]]))

    def stage(x, u, p):   # J_i's integrand, _quad2(x, Q) + R u²; the cost: the sum over agents
        return quadratic_cost2(x, Q, R, u[0])

    terminal = [lambda x, u, p, Pk=Pk: _quad2(x, Pk) for Pk in P]
    return OptimalControlProblem(
        sys_, collocation.basis(), collocation.timepts(),
        integral_cost=stage, terminal_cost=terminal,
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(2 * n), name="x0")],
        trajectory=[Constraint(lambda x, u, p: list(u), -d.u_max, d.u_max, name="u")],
        final=[Constraint([lambda x, u, p, Pk=Pk: [_quad2(x, Pk)] for Pk in P],
                          -np.inf, r2, name="terminal")])


def centralized_rhc(setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION, problem=None,
                    options=RHCOptions()) -> CentralizedRHC:
    """The centralized controller of Section V (Fig. 2 for N = 3): δ = 0.15 s."""
    s = oc.check_setup(setup)
    ocp = centralized_problem(s, collocation) if problem is None else problem
    return CentralizedRHC(ocp, s.delta, options=options,
                          terminal_controller=cs.terminal_controller(s), model=oc.plant_z(s),
                          output_map=cs.output_map(s), input_bounds=input_bounds(s))


def run_centralized(setup=oc.PAPER_CHAIN, n_updates=67, collocation=PAPER_COLLOCATION,
                    problem=None, options=RHCOptions(), run_options=RunOptions()):
    """Centralized RHC from θ = (40, 3, −3)° (Fig. 2 for N = 3); a ``ClosedLoopResult``."""
    s = oc.check_setup(setup)
    ctrl = centralized_rhc(s, collocation, problem, options)
    return run(ctrl, oc.plant_z(s), s.z0(), n_updates=n_updates, options=run_options)


def initial_solve(setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION, problem=None,
                  **solve_kw):
    """The centralized solve at t_0 that initialises Algorithm 1 (Assumption 4)."""
    s = oc.check_setup(setup)
    ocp = centralized_problem(s, collocation) if problem is None else problem
    z0 = s.z0()
    res = solve(ocp, bounds={"x0": (z0, z0)}, **solve_kw)
    if not res.success:
        raise RuntimeError(f"the initial centralized solve (Assumption 4) failed for "
                           f"N={s.n_agents}: {res.message}")
    return res


def stage_costs(z, u, data):
    """Per-agent stage costs ‖z_i‖²_{Q_i} + R_i u_i², shape (N, T), from z (2N, T), u (N, T)."""
    z = np.asarray(z, dtype=float)
    z = z.reshape(-1, 2, z.shape[-1])
    u = np.asarray(u, dtype=float).reshape(z.shape[0], -1)
    return np.einsum("ijn,jk,ikn->in", z, data.Q, z) + data.R * u**2


# ---------------------------------------------------------------------------------------------
# distributed: one agent per oscillator, one Agent (and Problem 1) per agent type
# ---------------------------------------------------------------------------------------------
class _OutputMap:
    """θ_i = z_i[0] + θ_ie on columns (the agent's flat output from its state); picklable."""

    def __init__(self, offset):
        self.offset = float(offset)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return (z[0] + self.offset)[None]


def agent(atype, setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION,
          lyapunov="paper") -> Agent:
    """The :class:`ntgpy.distributed.Agent` of one agent type (no global index, shareable).

    Cost J_i = ∫ ‖z_i‖²_Q + R u_i² dt + ‖z_i(T)‖²_{P_i}; |u_i| ≤ u_max; terminal law
    u_i = −K_i z_i with P_i from :func:`ntgpy.theory.lyapunov_matrices` and the chain's
    terminal radius ε/(2√N_a) (eq. (8)); A_di = A_ii − B_i K_i.
    """
    s = oc.check_setup(setup)
    P, A_ii = cl.type_lyapunov(atype, s, lyapunov)
    K = np.asarray(s.K_hip if atype.kind == "hip" else s.K_knee, dtype=float).reshape(1, 2)
    A_d = theory.closed_loop_matrices(A_ii, [[[0.0], [1.0]]], K.reshape(1, 1, 2))[0]
    Q, R = np.diag(s.Q_diag), np.array([[s.R]])
    return Agent(
        system=cs.agent_system(atype, s.params, s.coupling, s.cross_coupling_only),
        dynamics=cs.AgentDynamics(atype, s.params, s.coupling, s.cross_coupling_only),
        terminal=TerminalSet(K=K, P=P, radius=theory.terminal_radius(s.epsilon, s.n_agents),
                             A_d=A_d),
        basis=collocation.basis(), timepts=collocation.timepts(),
        integral_cost=lambda x, u, p: quadratic_form(x, Q) + quadratic_form(u, R),
        terminal_cost=lambda x, u, p: quadratic_form(x, P),
        input_bounds=(-s.u_max, s.u_max), output_map=_OutputMap(cs.type_offset(atype, s)),
        name=f"chain {atype.kind} (hip={int(atype.reads_hip)}, nbrs={atype.n_knee_neighbours})")


def coupled_agents(setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION,
                   lyapunov="paper") -> CoupledAgents:
    """The chain as :class:`ntgpy.distributed.CoupledAgents`, with the chain's own plant;
    agents of one type are one :class:`Agent` object (one built Problem 1)."""
    s = oc.check_setup(setup)
    g = oc.coupling_graph(s.n_agents, s.params, s.coupling)
    by_type = {}
    agents = []
    for t in oc.agent_types(s, g):
        if t not in by_type:
            by_type[t] = agent(t, s, collocation, lyapunov)
        agents.append(by_type[t])
    return CoupledAgents(agents=tuple(agents), upstream=g.upstream, plant=oc.plant_z(s))


def distributed_rhc(setup=oc.PAPER_CHAIN, collocation=PAPER_COLLOCATION,
                    options=DistributedOptions(), initial=None, executor=None,
                    lyapunov="paper") -> DistributedRHC:
    """Algorithm 1 on the chain (δ = 0.15 s; a = b = 0.1 by default, as the paper ran).

    ``initial``: the t_0 plan (a centralized :class:`ntgpy.SolveResult`, e.g.
    :func:`initial_solve`, or any trajectory); default: the coupled plant under the saturated
    terminal laws (:func:`ntgpy.distributed.saturated_terminal_plan`).
    """
    s = oc.check_setup(setup)
    return DistributedRHC(coupled_agents(s, collocation, lyapunov), s.delta, options=options,
                          initial=initial, executor=executor)


def run_distributed(setup=oc.PAPER_CHAIN, n_updates=67, collocation=PAPER_COLLOCATION,
                    options=DistributedOptions(), initial=None, executor=None,
                    run_options=RunOptions()):
    """Distributed RHC (Fig. 3 for N = 3 with ``initial=initial_solve()``)."""
    s = oc.check_setup(setup)
    ctrl = distributed_rhc(s, collocation, options, initial, executor)
    return run(ctrl, oc.plant_z(s), s.z0(), n_updates=n_updates, options=run_options)


def theory_constraint_constants(setup=wl.PAPER, scaled_delta=0.025, scaled_T=1.0):
    """The theory's a, b of constraints (9)-(10) in the paper's scaled time (δ = 0.025, T = 1),
    ≈ 1.3e−7 (Section V reports "~1e−7")."""
    return theory.constraint_constants(scaled_delta, setup.epsilon, scaled_T, setup.q,
                                       wr.N_AGENTS)


def overshoot(theta, theta_e, theta0=None):
    """Largest excursion of each angle past its fixed point, away from where it started (rad).

    ``theta`` (N, T); the direction is that of the initial offset θ_i(0) − θ_ie; 0 if the
    angle never crosses its fixed point.
    """
    theta = np.asarray(theta, dtype=float)
    e = theta - np.asarray(theta_e, dtype=float)[:, None]
    s = np.sign(e[:, 0] if theta0 is None else np.asarray(theta0) - theta_e)
    return np.maximum(0.0, np.max(-s[:, None] * e, axis=1))
