"""The oscillator chain's linearisation, P_i and the assumptions (Section II, Assumptions 2-3).

A = ∂f/∂z and B at the equilibrium, derived once per agent type (:class:`AgentType`) from the
SymPy drift and placed by the graph, so they stay cheap for N = 1000; the specification of
:mod:`ntgpy.theory` (:func:`chain_spec`), P_i per type (:func:`type_lyapunov`), the per-agent
data of the problems (:func:`chain_data`) and Assumptions 2-3 (:func:`assumption_checks`).
N = 3 is the paper's example.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ntgpy import theory

from . import walking_robot as wr
from . import walking_robot_linear as wl
from .oscillator_chain import (STANCE, ChainSetup, agent_types, check_setup,
                               coupling_graph, hip_drift, knee_drift, knee_parameters)

__all__ = ["Linearization", "linearization", "gains", "chain_spec", "ChainData", "chain_data",
           "type_lyapunov", "assumption_checks"]


class Linearization(wl.Linearization):
    """A = ∂f/∂z (2N x 2N) and B = ∂f/∂u (2N x N) at (z, u) = (0, 0), agent-major
    (Section II); :class:`ntgpy.models.walking_robot_linear.Linearization` for N agents."""

    @property
    def B_blocks(self):
        """Stack of B_i, shape (N, 2, 1)."""
        n = self.B.shape[1]
        return np.array([self.B[2 * i:2 * i + 2, i:i + 1] for i in range(n)])


def _type_derivatives(atype, params, coupling, cross_only=False):
    """∂f_i/∂(own θ, own θ̇, hip θ, hip θ̇, knee-neighbour θ̇ ...) at the equilibrium."""
    f, (th, w), at = _type_drift(atype, params, coupling, cross_only)
    syms = {s.name: s for s in f.free_symbols} if isinstance(f, sp.Basic) else {}
    names = ["theta", "dtheta", "theta_hip", "dtheta_hip"] + [
        f"dtheta_nbr{m}" for m in range(atype.n_knee_neighbours)]
    out = []
    for nm in names:
        s = syms.get(nm)
        out.append(0.0 if s is None else float(sp.diff(f, s).subs(at)))
    return out


def linearization(n_agents, params=STANCE, coupling=1.0, graph=None,
                  cross_coupling_only=False):
    """Analytic A and B of the chain at its equilibrium (SymPy derivatives of the drift).

    Differentiated once per agent type (:class:`AgentType`) and placed by the graph, so this
    stays cheap for N = 1000. N = 3 gives the paper's blocks (A11 = [[0,1],[−1,0.1]],
    A22 = A33 = [[0,1],[−4,0.11]], A23 = A32 = [[0,0],[0,−0.1]], A21 = A31 = 0: the hip term
    0.057 θ1 θ̇1 is purely quadratic); a knee with two knee neighbours has
    A_kk = [[0,1],[−4,0.21]]. With ``cross_coupling_only`` (:class:`ChainSetup`) the knees'
    own damping entries stay at their κ = 1 values (0.11, 0.21) for every κ.

    Examples
    --------
    >>> np.array_equal(linearization(3).A, wl.linearization().A)
    True
    """
    setup = ChainSetup(n_agents, params=params, coupling=coupling,
                       cross_coupling_only=cross_coupling_only)
    g = coupling_graph(n_agents, params, coupling) if graph is None else graph
    types = agent_types(setup, g)
    cache = {}
    A = np.zeros((2 * n_agents, 2 * n_agents))
    for i, t in enumerate(types):
        if t not in cache:
            cache[t] = _type_derivatives(t, params, coupling, setup.cross_coupling_only)
        d = cache[t]
        r = 2 * i + 1
        A[2 * i, 2 * i + 1] = 1.0
        A[r, 2 * i], A[r, 2 * i + 1] = d[0], d[1]
        others = [j for j in g.upstream[i] if j != i]
        if t.reads_hip:
            A[r, 0], A[r, 1] = d[2], d[3]
            others = others[1:]
        for m, j in enumerate(others):
            A[r, 2 * j + 1] = d[4 + m]
    B = np.zeros((2 * n_agents, n_agents))
    B[1::2, :] = np.eye(n_agents)
    A.setflags(write=False)
    B.setflags(write=False)
    return Linearization(A, B)


def gains(setup):
    """K_i stacked, shape (N, 1, 2): K_hip for agent 0, K_knee for the knees (u = −Kz)."""
    s = check_setup(setup)
    K = np.tile(np.asarray(s.K_knee, dtype=float), (s.n_agents, 1))
    K[0] = s.K_hip
    return K.reshape(s.n_agents, 1, 2)


def chain_spec(setup, lyapunov="paper", graph=None):
    """:class:`ntgpy.theory.CoupledLinearSpec` of the whole chain (N agents)."""
    s = check_setup(setup)
    lin = linearization(s.n_agents, s.params, s.coupling, graph, s.cross_coupling_only)
    return theory.CoupledLinearSpec(A=lin.A, B=lin.B_blocks, K=gains(s), Q=np.diag(s.Q_diag),
                                    R=[[s.R]], n_agents=s.n_agents, lyapunov=lyapunov)


def _type_drift(atype, params, coupling, cross_only=False):
    """Symbolic drift of one agent type: (f, own (θ, θ̇), equilibrium substitution)."""
    th, w = sp.symbols("theta dtheta", real=True)
    if atype.kind == "hip":
        return hip_drift(th, w), (th, w), {th: 0.0, w: 0.0}
    te, p = knee_parameters(1 if atype.kind == "odd" else 2, params)
    th1, w1 = sp.symbols("theta_hip dtheta_hip", real=True)
    wn = sp.symbols(f"dtheta_nbr0:{atype.n_knee_neighbours}", real=True)
    f = knee_drift(th, w, te, p, th1 if atype.reads_hip else None, w1, list(wn),
                    wr.check_coupling(coupling), cross_only)
    at = {th: te, w: 0.0, th1: 0.0, w1: 0.0}
    at.update({s: 0.0 for s in wn})
    return f, (th, w), at


def _type_linear_block(atype, params, coupling, cross_only=False):
    """A_ii of one agent type (2x2): ∂(θ̇_i, f_i)/∂z_i at the equilibrium."""
    d = _type_derivatives(atype, params, coupling, cross_only)
    return np.array([[0.0, 1.0], [d[0], d[1]]])


@dataclass(frozen=True, eq=False)
class ChainData:
    """Per-agent numbers of the problems: K_i, Q, R, P_i and the radius of Ω_i(ε/2)."""

    K: np.ndarray          # (N, 2), applied as u_i = −K_i z_i
    Q: np.ndarray          # (2, 2)
    R: float
    P: np.ndarray          # (N, 2, 2), the paper's Lyapunov equation
    terminal_radius: float  # ε / (2 √N_a), eq. (8)
    u_max: float
    epsilon: float


def type_lyapunov(atype, setup, lyapunov="paper"):
    """P_i of one agent type from :func:`ntgpy.theory.lyapunov_matrices` (a 1-agent spec).

    P_i depends on A_di = A_ii − B_i K_i, Q_i, R_i only, so a one-agent spec with the agent's
    own block gives the same matrix as the whole chain's spec.
    """
    s = setup
    K = np.asarray(s.K_hip if atype.kind == "hip" else s.K_knee, dtype=float).reshape(1, 1, 2)
    A = _type_linear_block(atype, s.params, s.coupling, s.cross_coupling_only)
    spec = theory.CoupledLinearSpec(A=A, B=[[0.0], [1.0]], K=K, Q=np.diag(s.Q_diag), R=[[s.R]],
                                    n_agents=1, lyapunov=lyapunov)
    return theory.lyapunov_matrices(spec)[0], A


def chain_data(setup, lyapunov="paper"):
    """:class:`ChainData` of a chain (P_i computed once per agent type)."""
    s = check_setup(setup)
    types = agent_types(s)
    cache = {}
    P = np.empty((s.n_agents, 2, 2))
    for i, t in enumerate(types):
        if t not in cache:
            cache[t] = type_lyapunov(t, s, lyapunov)[0]
        P[i] = cache[t]
    return ChainData(K=gains(s)[:, 0, :], Q=np.diag(s.Q_diag), R=float(s.R), P=P,
                     terminal_radius=theory.terminal_radius(s.epsilon, s.n_agents),
                     u_max=float(s.u_max), epsilon=float(s.epsilon))


def assumption_checks(setup, lyapunov="paper", dense_eig_max_n=300):
    """Assumptions 2 and 3 for the chain (:func:`ntgpy.theory.check_assumptions`), as a dict.

    ``dense_eig_max_n``: largest N for which A_c's eigenvalues are computed densely; beyond,
    A_c's stability is certified by the Lyapunov bound only. Adds the terminal radius
    ε/(2√N_a), which shrinks with N.
    """
    s = check_setup(setup)
    out = theory.check_assumptions(chain_spec(s, lyapunov), dense_eig_max_n).as_dict()
    out["terminal_radius"] = theory.terminal_radius(s.epsilon, s.n_agents)
    return out
