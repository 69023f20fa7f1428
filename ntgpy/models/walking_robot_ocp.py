"""The walking robot's optimal control problems: centralized (81 variables) and per agent (27).

Section V of Dunbar (CDC 2006): each angle θ_i is a C² B-spline of degree 5 (order 6) on 8
equal intervals of the T = 6 s window (27 coefficients), collocated at 121 equally spaced
timepts; the inputs follow from the dynamics by flatness, u_i = θ̈_i − f_i(θ, θ̇); the cost of
agent i is J_i = ∫ ‖z_i‖²_{Q_i} + R_i u_i² dt + ‖z_i(t_k + T)‖²_{P_i}; constraints are
|u_i| ≤ 1, the initial state and the terminal set z_i(t_k + T) ∈ Ω_i(ε/2) (eq. (8)).

The flat systems are built from :func:`ntgpy.models.walking_robot.drift` (one function for
numbers, arrays and symbols), the matrices P_i from :mod:`ntgpy.theory`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ntgpy import theory
from ntgpy.bspline import BSplineBasis
from ntgpy.flat import FlatSystem
from ntgpy.ocp import Constraint, OptimalControlProblem

from . import walking_robot as wr

__all__ = ["Collocation", "PAPER_COLLOCATION", "centralized_system", "centralized_problem",
           "plant_z", "terminal_controller", "output_map", "PaperProblemData", "paper_data",
           "stage_costs", "run_centralized"]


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

    def basis(self):
        return BSplineBasis.uniform(0.0, self.T, self.nintervals, self.degree, self.smoothness)

    def timepts(self):
        return np.linspace(0.0, self.T, self.ntimepts)


PAPER_COLLOCATION = Collocation()


@dataclass(frozen=True, eq=False)
class PaperProblemData:
    """Numbers the problems need: gains, weights, P_i, the terminal radius (Section V)."""

    K: np.ndarray          # (3, 2), applied as u_i = −K_i z_i
    Q: np.ndarray          # (2, 2)
    R: float
    P: np.ndarray          # (3, 2, 2), paper's Lyapunov equation
    terminal_radius: float  # ε / (2 √N_a), eq. (8) with ε/2
    u_max: float
    epsilon: float


def paper_data(setup=wr.PAPER, coupling=1.0, lyapunov="paper"):
    """P_i, K_i, Q_i, R_i and Ω_i(ε/2)'s radius of the paper's example."""
    spec = wr.paper_spec(lyapunov=lyapunov, coupling=coupling, setup=setup)
    P = theory.lyapunov_matrices(spec)
    return PaperProblemData(
        K=setup.gains()[:, 0, :], Q=np.diag(setup.Q_diag), R=float(setup.R), P=P,
        terminal_radius=theory.terminal_radius(setup.epsilon, wr.N_AGENTS),
        u_max=float(setup.u_max), epsilon=float(setup.epsilon))


def _quad(z, M):
    """z^T M z for a 2-vector of expressions."""
    return M[0, 0] * z[0]**2 + 2 * M[0, 1] * z[0] * z[1] + M[1, 1] * z[1]**2


def centralized_system(params=wr.STANCE, coupling=1.0):
    """The three oscillators as one flat system: outputs θ_1..θ_3, states z, inputs u.

    States are z = (θ1 − θ1e, θ̇1, θ2 − θ2e, θ̇2, θ3 − θ3e, θ̇3) (agent-major) and inputs
    u_i = θ̈_i − f_i(θ, θ̇) (Section V, by flatness).
    """
    xe = wr.equilibrium(params)

    def states(y, p):
        return [y[i][0] - xe[2 * i] if d == 0 else y[i][1] for i in range(3) for d in (0, 1)]

    def inputs(y, p):
        f = wr.drift([y[i][0] for i in range(3)], [y[i][1] for i in range(3)], params, coupling)
        return [y[i][2] - f[i] for i in range(3)]

    return FlatSystem(states=states, inputs=inputs, nderivs=2, noutputs=3,
                      name="walking robot (centralized)",
                      state_names=("z1", "dtheta1", "z2", "dtheta2", "z3", "dtheta3"),
                      input_names=("u1", "u2", "u3"),
                      output_names=("theta1", "theta2", "theta3"))


def centralized_problem(setup=wr.PAPER, collocation=PAPER_COLLOCATION, coupling=1.0,
                        data=None):
    """The centralized problem of Section V: minimise J_1 + J_2 + J_3 over 81 coefficients.

    Constraints: initial state ``"x0"`` (bounds set per update), ``"u"``: |u_i| ≤ u_max at
    every timept, ``"terminal"``: ‖z_i(T)‖²_{P_i} ≤ (ε/(2√N_a))² for each i (Ω_i(ε/2)).
    """
    d = paper_data(setup, coupling) if data is None else data
    sys_ = centralized_system(setup.params, coupling)
    Q, R, P = d.Q, d.R, d.P
    r2 = d.terminal_radius**2

    def stage(x, u, p):
        return sum(_quad(x[2 * i:2 * i + 2], Q) + R * u[i]**2 for i in range(3))

    def terminal(x, u, p):
        return sum(_quad(x[2 * i:2 * i + 2], P[i]) for i in range(3))

    return OptimalControlProblem(
        sys_, collocation.basis(), collocation.timepts(),
        integral_cost=stage, terminal_cost=terminal,
        initial=[Constraint.equality(lambda x, u, p: list(x), np.zeros(6), name="x0")],
        trajectory=[Constraint(lambda x, u, p: list(u), -d.u_max, d.u_max, name="u")],
        final=[Constraint(lambda x, u, p: [_quad(x[2 * i:2 * i + 2], P[i]) for i in range(3)],
                          -np.inf, r2, name="terminal")])


class _PlantZ:
    """ż = f(z, u) in error coordinates (eq. (2)); picklable, lean on 1-D float input."""

    def __init__(self, params, coupling):
        self.params, self.coupling = params, coupling
        self.xe = wr.equilibrium(params)

    def __call__(self, t, z, u):
        z = np.asarray(z, dtype=float)
        if z.ndim != 1:
            return wr.rhs(t, z + self.xe.reshape((6,) + (1,) * (z.ndim - 1)), u, self.params,
                          self.coupling)
        x = z + self.xe
        f = wr.drift(x[0::2].tolist(), x[1::2].tolist(), self.params, self.coupling)
        u = np.asarray(u(t) if callable(u) else u, dtype=float)
        out = np.empty(6)
        out[0::2] = x[1::2]
        out[1::2] = np.asarray(f) + u
        return out


def plant_z(params=wr.STANCE, coupling=1.0):
    """True dynamics in error coordinates, ż = f(z, u) (eq. (2)), for the closed loop."""
    return _PlantZ(params, coupling)


def terminal_controller(K):
    """Decoupled terminal controllers u_i = −K_i z_i (Assumption 2, sign per NOTES.md)."""
    K = np.asarray(K, dtype=float)

    def kappa(z):
        z = np.asarray(z, dtype=float)
        return -np.einsum("ij,ij...->i...", K, z.reshape((3, 2) + z.shape[1:]))

    return kappa


def output_map(params=wr.STANCE):
    """Flat outputs θ_i from z (columns), for the warm start's tail."""
    xe = wr.equilibrium(params)

    def h(z):
        z = np.asarray(z, dtype=float)
        return z[0::2] + xe[0::2].reshape((3,) + (1,) * (z.ndim - 1))

    return h


def stage_costs(z, u, data=None):
    """Per-agent stage costs ‖z_i‖²_{Q_i} + R_i u_i², shape (3, N), from z (6, N), u (3, N)."""
    d = paper_data() if data is None else data
    z = np.asarray(z, dtype=float).reshape(3, 2, -1)
    u = np.asarray(u, dtype=float).reshape(3, -1)
    return np.einsum("ijn,jk,ikn->in", z, d.Q, z) + d.R * u**2


def run_centralized(setup=wr.PAPER, n_updates=67, collocation=PAPER_COLLOCATION, coupling=1.0,
                    problem=None, **kwargs):
    """Centralized RHC of Section V (Fig. 2): T = 6 s, δ = 0.15 s, from θ = (40, 3, −3)°.

    ``kwargs`` go to :func:`ntgpy.rhc.simulate_rhc` (solver, integrator, progress, ...).
    Returns the :class:`ntgpy.rhc.RHCResult` (states in z coordinates).
    """
    from ntgpy.rhc import simulate_rhc

    d = paper_data(setup, coupling)
    ocp = centralized_problem(setup, collocation, coupling, d) if problem is None else problem
    z0 = wr.to_z(setup.x0(), setup.params)
    kwargs.setdefault("terminal_controller", terminal_controller(d.K))
    kwargs.setdefault("output_map", output_map(setup.params))
    return simulate_rhc(ocp, plant_z(setup.params, coupling), z0, delta=setup.delta,
                        n_updates=n_updates, **kwargs)


# ---------------------------------------------------------------------------------------------
# distributed: one agent per oscillator (Problem 1, Algorithm 1)
# ---------------------------------------------------------------------------------------------
def agent_system(i, params=wr.STANCE, coupling=1.0):
    """Agent i's flat system: output θ_i, states z_i, input u_i = θ̈_i − f_i(θ, θ̇).

    The upstream neighbours' states (z_j for j ∈ N_i^u \\ {i}, 2 each, in graph order) are
    the system's parameters: in Problem 1 they are the assumed trajectories ẑ_{−i}, eq. (3).
    """
    graph = wr.coupling_graph(params, coupling)
    others = [j for j in graph.upstream[i] if j != i]
    xe = wr.equilibrium(params)

    def _angles(y, p):
        th = [0.0, 0.0, 0.0]
        w = [0.0, 0.0, 0.0]
        th[i], w[i] = y[0][0], y[0][1]
        for k, j in enumerate(others):
            th[j] = p[2 * k] + xe[2 * j]
            w[j] = p[2 * k + 1]
        return th, w

    def states(y, p):
        return [y[0][0] - xe[2 * i], y[0][1]]

    def inputs(y, p):
        th, w = _angles(y, p)
        return [y[0][2] - wr.drift(th, w, params, coupling)[i]]

    return FlatSystem(states=states, inputs=inputs, nderivs=2, nparams=2 * len(others),
                      name=f"walking robot agent {i + 1}",
                      state_names=(f"z{i + 1}", f"dtheta{i + 1}"), input_names=(f"u{i + 1}",),
                      output_names=(f"theta{i + 1}",))


class _AgentDynamics:
    """ż_i = f_i(z_i, z_{−i}, u_i) (eq. (1)) in numpy, picklable."""

    def __init__(self, i, others, params, coupling):
        self.i, self.others, self.params, self.coupling = i, tuple(others), params, coupling
        self.xe = wr.equilibrium(params)

    def __call__(self, z, zo, u):
        z = np.asarray(z, dtype=float)
        zo = np.asarray(zo, dtype=float)
        u = np.asarray(u, dtype=float)
        th, w = [0.0] * 3, [0.0] * 3
        th[self.i], w[self.i] = z[0] + self.xe[2 * self.i], z[1]
        for k, j in enumerate(self.others):
            th[j], w[j] = zo[2 * k] + self.xe[2 * j], zo[2 * k + 1]
        f = wr.drift(th, w, self.params, self.coupling)[self.i]
        out = np.empty((2,) + np.shape(z[0]))
        out[0] = z[1]
        out[1] = f + u[0]
        return out


class _AgentDynamicsSymbolic:
    """The same ż_i on SymPy symbols (for the compiled RK4 of eq. (6)), picklable."""

    def __init__(self, i, others, params, coupling):
        self.i, self.others, self.params, self.coupling = i, tuple(others), params, coupling

    def __call__(self, z, zo, u):
        xe = wr.equilibrium(self.params)
        th, w = [0.0] * 3, [0.0] * 3
        th[self.i], w[self.i] = z[0] + xe[2 * self.i], z[1]
        for k, j in enumerate(self.others):
            th[j], w[j] = zo[2 * k] + xe[2 * j], zo[2 * k + 1]
        return [z[1], wr.drift(th, w, self.params, self.coupling)[self.i] + u[0]]


class _OutputMap:
    def __init__(self, offset):
        self.offset = float(offset)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return (z[0] + self.offset)[None]


def agent_model(i, setup=wr.PAPER, coupling=1.0, collocation=PAPER_COLLOCATION,
                lyapunov="paper"):
    """:class:`ntgpy.distributed.AgentModel` of oscillator i (0-based) for Algorithm 1."""
    from ntgpy.distributed import AgentModel

    spec = wr.paper_spec(lyapunov=lyapunov, coupling=coupling, setup=setup)
    d = paper_data(setup, coupling, lyapunov)
    graph = wr.coupling_graph(setup.params, coupling)
    others = [j for j in graph.upstream[i] if j != i]
    A_d = np.asarray(spec.A_d)[2 * i:2 * i + 2, 2 * i:2 * i + 2]
    return AgentModel(
        system=agent_system(i, setup.params, coupling),
        dynamics=_AgentDynamics(i, others, setup.params, coupling),
        dynamics_symbolic=_AgentDynamicsSymbolic(i, others, setup.params, coupling),
        A_d=A_d, K=d.K[i:i + 1], P=d.P[i], Q=d.Q, R=np.array([[d.R]]), u_max=d.u_max,
        terminal_radius=d.terminal_radius,
        output_map=_OutputMap(wr.equilibrium(setup.params)[2 * i]),
        basis=collocation.basis(), timepts=collocation.timepts(), upstream=graph.upstream[i])


def coupled_agents(setup=wr.PAPER, coupling=1.0, collocation=PAPER_COLLOCATION):
    """The three oscillators as :class:`ntgpy.distributed.CoupledAgents`."""
    from ntgpy.distributed import AgentSpec, CoupledAgents

    graph = wr.coupling_graph(setup.params, coupling)
    return CoupledAgents(
        agents=tuple(AgentSpec(agent_model, (i, setup, coupling, collocation))
                     for i in range(3)),
        plant=plant_z(setup.params, coupling), upstream=graph.upstream)


def initial_solve(setup=wr.PAPER, coupling=1.0, collocation=PAPER_COLLOCATION, problem=None,
                  **solve_kw):
    """The centralized solve at t_0 that initialises Algorithm 1 (Assumption 4)."""
    from ntgpy.solvers import solve

    d = paper_data(setup, coupling)
    ocp = centralized_problem(setup, collocation, coupling, d) if problem is None else problem
    z0 = wr.to_z(setup.x0(), setup.params)
    res = solve(ocp, bounds={"x0": (z0, z0)}, **solve_kw)
    if not res.success:
        raise RuntimeError(f"the initial centralized solve (Assumption 4) failed: {res.message}")
    return res


def run_distributed(setup=wr.PAPER, n_updates=67, coupling=1.0, collocation=PAPER_COLLOCATION,
                    a=0.1, b=0.1, initial=None, **kwargs):
    """Distributed RHC of Section V (Fig. 3): Algorithm 1 with a = b = 0.1 as the paper ran.

    ``kwargs`` go to :func:`ntgpy.distributed.simulate_distributed` (executor, solver, ...).
    """
    from ntgpy.distributed import simulate_distributed

    init = initial_solve(setup, coupling, collocation) if initial is None else initial
    z0 = wr.to_z(setup.x0(), setup.params)
    if kwargs.get("dual_mode") and "P_full" not in kwargs:
        d = paper_data(setup, coupling)
        kwargs["P_full"] = theory.block_diag(list(d.P))
        kwargs.setdefault("epsilon", setup.epsilon)
    return simulate_distributed(coupled_agents(setup, coupling, collocation), z0, init,
                                delta=setup.delta, n_updates=n_updates, a=a, b=b, **kwargs)


def theory_constraint_constants(setup=wr.PAPER, scaled_delta=0.025, scaled_T=1.0):
    """The theory's a, b of constraints (9)-(10) in the paper's scaled time (δ = 0.025, T = 1),
    ≈ 1.3e−7 (Section V reports "~1e−7")."""
    return theory.constraint_constants(scaled_delta, setup.epsilon, scaled_T, setup.q,
                                       wr.N_AGENTS)


def overshoot(theta, theta_e, theta0=None):
    """Largest excursion of each angle past its fixed point, away from where it started (rad).

    ``theta`` (3, N); the direction is that of the initial offset θ_i(0) − θ_ie; 0 if the
    angle never crosses its fixed point.
    """
    theta = np.asarray(theta, dtype=float)
    e = theta - np.asarray(theta_e, dtype=float)[:, None]
    s = np.sign(e[:, 0] if theta0 is None else np.asarray(theta0) - theta_e)
    return np.maximum(0.0, np.max(-s[:, None] * e, axis=1))
