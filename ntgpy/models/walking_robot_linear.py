"""The walking robot's linear structure and the paper's example data (Section V).

The coupling graph (Section II: upstream N_i^u, downstream N_i^d, read off the ``free_symbols``
of :func:`ntgpy.models.walking_robot.drift`), the linearisation A_il = ∂f_i/∂z_l, B_i at the
fixed point, and the example of Section V (:class:`PaperSetup`: gains, weights, ε, q, r, T, δ,
θ(0)) as the specification of :mod:`ntgpy.theory` (:func:`paper_spec`, :func:`paper_design`),
with the nonlinear closed loop for Lemma 1 (:func:`closed_loop_vector_field`). Agents are
0-based.

Examples
--------
>>> from ntgpy.models import walking_robot_linear as wl
>>> wl.coupling_graph().upstream
((0,), (0, 1, 2), (0, 1, 2))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ntgpy import theory

from .walking_robot import (N_AGENTS, STANCE, GaitParameters, check_params, check_state, drift,
                            equilibrium, from_z, rhs)

__all__ = ["CouplingGraph", "coupling_graph_from_expressions", "coupling_graph",
           "Linearization", "linearization", "jacobian", "PaperSetup", "PAPER", "paper_spec",
           "paper_design", "closed_loop_vector_field"]


# --------------------------------------------------------------------------- #
# symbolic structure: coupling graph and linearisation
# --------------------------------------------------------------------------- #
def _symbols():
    theta = sp.symbols("theta1:4", real=True)
    dtheta = sp.symbols("dtheta1:4", real=True)
    u = sp.symbols("u1:4", real=True)
    return theta, dtheta, u


@dataclass(frozen=True)
class CouplingGraph:
    """Upstream and downstream neighbour sets (Section II), 0-based agents.

    Attributes
    ----------
    upstream : tuple of tuple of int
        ``upstream[i]`` = ``N_i^u``, the agents whose states appear in
        ``f_i`` (sorted).
    downstream : tuple of tuple of int
        ``downstream[j]`` = ``N_j^d = {i : j in N_i^u}``.
    """

    upstream: tuple
    downstream: tuple

    @property
    def edges(self):
        """``E = {(i, j) : j in N_i^u}`` (Section II), 0-based."""
        return tuple((i, j) for i, up in enumerate(self.upstream) for j in up)

    def one_based(self):
        """The same graph with the paper's 1-based agent numbers."""
        return CouplingGraph(
            tuple(tuple(j + 1 for j in s) for s in self.upstream),
            tuple(tuple(j + 1 for j in s) for s in self.downstream))


def coupling_graph_from_expressions(expressions, agent_symbols):
    """Graph of Section II read off ``free_symbols`` of each agent's dynamics.

    Parameters
    ----------
    expressions : sequence of sympy expressions (or sequences of them)
        ``expressions[i]`` = the right-hand side(s) of agent ``i``.
    agent_symbols : sequence of sequences of sympy symbols
        ``agent_symbols[j]`` = the state symbols of agent ``j``.

    Returns
    -------
    CouplingGraph
        0-based; ``j in N_i^u`` iff a symbol of agent ``j`` occurs in
        ``expressions[i]`` (after sympy's automatic simplification, so a
        term multiplied by an exact zero makes no edge).

    Examples
    --------
    >>> a, b = sp.symbols("a b")
    >>> coupling_graph_from_expressions([a, a + b], [[a], [b]]).upstream
    ((0,), (0, 1))
    """
    n_agents = len(agent_symbols)
    if len(expressions) != n_agents:
        raise ValueError(
            f"expressions must have one entry per agent ({n_agents}), got "
            f"{len(expressions)}")
    owner = {}
    for j, syms in enumerate(agent_symbols):
        for s in syms:
            owner[s] = j
    upstream = []
    for i, expr in enumerate(expressions):
        exprs = expr if isinstance(expr, (list, tuple)) else [expr]
        free = set().union(*(sp.sympify(e).free_symbols for e in exprs))
        upstream.append(tuple(sorted({owner[s] for s in free if s in owner})))
    downstream = tuple(tuple(i for i in range(n_agents) if j in upstream[i])
                       for j in range(n_agents))
    return CouplingGraph(tuple(upstream), downstream)


def coupling_graph(params=STANCE, coupling=1.0):
    """Upstream ``N_i^u`` and downstream ``N_i^d`` of the oscillators (Section II), 0-based.

    Derived from the ``free_symbols`` of :func:`drift` on sympy symbols:
    agent 0 reads only itself; agents 1 and 2 read 0, 1 and 2.  The edge
    0 -> {1, 2} comes only from the purely quadratic ``0.057 theta1
    dtheta1`` term, so it exists in the graph although the linearisation
    blocks ``A_21 = A_31 = 0``.

    Examples
    --------
    >>> g = coupling_graph()
    >>> g.upstream, g.downstream
    (((0,), (0, 1, 2), (0, 1, 2)), ((0, 1, 2), (1, 2), (1, 2)))
    >>> coupling_graph(coupling=0.0).upstream
    ((0,), (1,), (2,))
    """
    theta, dtheta, _ = _symbols()
    f = drift(theta, dtheta, params, coupling)
    exprs = [[dtheta[i], f[i]] for i in range(N_AGENTS)]
    return coupling_graph_from_expressions(
        exprs, [(theta[i], dtheta[i]) for i in range(N_AGENTS)])


@dataclass(frozen=True, eq=False)
class Linearization:
    """Linearisation at ``(z, u) = (0, 0)`` (Section II, ``A_il = df_i/dz_l``, ``B_i``).

    Attributes
    ----------
    A : ndarray, shape (6, 6)
        Agent-major ``df/dz``.
    B : ndarray, shape (6, 3)
        ``df/du`` (block diagonal, ``B_i = [0, 1]^T``).
    """

    A: np.ndarray
    B: np.ndarray

    def block(self, i, j):
        """``A_ij`` (0-based agents), shape (2, 2)."""
        return self.A[2 * i:2 * i + 2, 2 * j:2 * j + 2].copy()

    @property
    def B_blocks(self):
        """Stack of ``B_i``, shape (3, 2, 1)."""
        return np.array([self.B[2 * i:2 * i + 2, i:i + 1]
                         for i in range(N_AGENTS)])


def linearization(params=STANCE, coupling=1.0):
    """Analytic ``A = df/dz`` and ``B = df/du`` at the equilibrium (sympy jacobian).

    Expected (paper, kappa = 1): ``A11 = [[0,1],[-1,0.1]]``,
    ``A22 = A33 = [[0,1],[-4,0.11]]``, ``A23 = A32 = [[0,0],[0,-0.1]]``,
    ``A21 = A31 = 0``, ``B_i = [0, 1]^T``.

    Examples
    --------
    >>> lin = linearization()
    >>> lin.block(1, 1).tolist(), lin.block(1, 2).tolist()
    ([[0.0, 1.0], [-4.0, 0.11]], [[0.0, 0.0], [0.0, -0.1]])
    """
    p = check_params(params)
    theta, dtheta, u = _symbols()
    f = drift(theta, dtheta, p, coupling)
    rhs_sym = []
    x_sym = []
    for i in range(N_AGENTS):
        rhs_sym += [dtheta[i], f[i] + u[i]]
        x_sym += [theta[i], dtheta[i]]
    F = sp.Matrix(rhs_sym)
    xe = equilibrium(p)
    at = {s: float(v) for s, v in zip(x_sym, xe)}
    at.update({ui: 0.0 for ui in u})
    A = np.array(F.jacobian(x_sym).subs(at).evalf(), dtype=float)
    B = np.array(F.jacobian(u).subs(at).evalf(), dtype=float)
    A.setflags(write=False)
    B.setflags(write=False)
    return Linearization(A, B)


def jacobian(x, params=STANCE, coupling=1.0):
    """Jacobian ``d(dx/dt)/dx`` of the open-loop right-hand side at states ``x``.

    Evaluated from the sympy jacobian of :func:`drift` (lambdified).  Used
    to check how far the local Lipschitz constant of Assumption 5 grows away
    from the origin (NOTES.md erratum 4).

    Parameters
    ----------
    x : array_like, shape (6,) or (6, k)
    params : GaitParameters
    coupling : float

    Returns
    -------
    ndarray, shape (6, 6) or (6, 6, k)

    Examples
    --------
    >>> np.allclose(jacobian(equilibrium(STANCE)), linearization().A)
    True
    """
    p = check_params(params)
    x = check_state(x)
    theta, dtheta, _ = _symbols()
    f = drift(theta, dtheta, p, coupling)
    rhs_sym, x_sym = [], []
    for i in range(N_AGENTS):
        rhs_sym += [dtheta[i], f[i]]
        x_sym += [theta[i], dtheta[i]]
    J = sp.Matrix(rhs_sym).jacobian(x_sym)
    fn = sp.lambdify(x_sym, list(J), "numpy")
    entries = fn(*x)
    out = np.empty((36,) + x.shape[1:])
    for k, e in enumerate(entries):
        out[k] = e
    return out.reshape((6, 6) + x.shape[1:])


# --------------------------------------------------------------------------- #
# the paper's example
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class PaperSetup:
    """Data of the Section V experiment.

    Gains apply as ``u_i = -K_i z_i`` (NOTES.md erratum 1).

    Examples
    --------
    >>> PAPER.gains().shape, PAPER.q, PAPER.delta
    ((3, 1, 2), 90, 0.15)
    """

    K: tuple = ((3.6, 5.3), (2.0, 5.0), (2.0, 5.0))
    Q_diag: tuple = (30.0, 30.0)
    R: float = 0.1
    u_max: float = 1.0
    epsilon: float = 0.2
    q: int = 90
    r: int = 6
    T: float = 6.0
    delta: float = 0.15
    theta0_deg: tuple = (40.0, 3.0, -3.0)
    dtheta0: tuple = (0.0, 0.0, 0.0)
    params: GaitParameters = STANCE

    def gains(self):
        """``K_i`` stacked, shape (3, 1, 2)."""
        return np.array(self.K, dtype=float).reshape(N_AGENTS, 1, 2)

    def x0(self):
        """Initial full state (radians)."""
        th = np.deg2rad(np.asarray(self.theta0_deg, dtype=float))
        x = np.empty(2 * N_AGENTS)
        x[0::2], x[1::2] = th, np.asarray(self.dtheta0, dtype=float)
        return x


PAPER = PaperSetup()
"""The paper's Section V setup."""


def _setup(setup):
    if not isinstance(setup, PaperSetup):
        raise TypeError(
            f"setup must be a PaperSetup, got {type(setup).__name__}")
    return setup


def paper_spec(lyapunov="paper", feedback_sign=-1, coupling=1.0, setup=PAPER):
    """Theory spec (:class:`ntgpy.theory.CoupledLinearSpec`) of the Section V example.

    Examples
    --------
    >>> from ntgpy import theory
    >>> theory.lyapunov_matrices(paper_spec())[0].round(3)
    array([[33.302,  3.402],
           [ 3.402,  3.809]])
    """
    s = _setup(setup)
    lin = linearization(s.params, coupling)
    return theory.CoupledLinearSpec(
        A=lin.A, B=lin.B_blocks, K=s.gains(), Q=np.diag(s.Q_diag),
        R=[[s.R]], n_agents=N_AGENTS, feedback_sign=feedback_sign,
        lyapunov=lyapunov)


def paper_design(setup=PAPER):
    """Design parameters ``(q, r, T, delta, epsilon, u_max)`` of Section V.

    Examples
    --------
    >>> paper_design().T
    6.0
    """
    s = _setup(setup)
    return theory.DesignParameters(q=s.q, r=s.r, T=s.T, delta=s.delta,
                                   epsilon=s.epsilon, u_max=s.u_max)


def closed_loop_vector_field(setup=PAPER, coupling=1.0, feedback_sign=-1):
    """Nonlinear closed loop ``g(z) = f(z, s K z)`` in error coordinates, for Lemma 1.

    Returns a callable mapping points ``z`` of shape ``(npoints, 6)`` to
    ``dz/dt`` of the same shape (the convention of
    :func:`ntgpy.theory.lemma1_invariance`).

    Examples
    --------
    >>> g = closed_loop_vector_field()
    >>> g(np.zeros((2, 6))).shape
    (2, 6)
    """
    s = _setup(setup)
    if feedback_sign not in (-1, 1):
        raise ValueError(
            f"feedback_sign must be -1 or 1, got {feedback_sign!r}")
    K = s.gains()[:, 0, :]                      # (3, 2)
    params = s.params

    def g(z):
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[1] != 2 * N_AGENTS:
            raise ValueError(
                f"z must have shape (npoints, 6), got {z.shape}")
        zi = z.reshape(-1, N_AGENTS, 2)
        u = feedback_sign * np.einsum("ij,kij->ki", K, zi)   # (npoints, 3)
        x = from_z(z, params, axis=1)
        return rhs(0.0, x.T, u.T, params, coupling).T   # dz/dt = dx/dt

    return g
