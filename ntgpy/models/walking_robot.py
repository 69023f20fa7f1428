r"""The three coupled Van der Pol oscillators of Section V (walking robot).

Equations of motion (units (rad/s)^2), ``kappa = coupling`` (1 in the paper):

.. math::

    \ddot\theta_1 &= 0.1 (1 - 5.25 \theta_1^2) \dot\theta_1 - \theta_1 + u_1 \\
    \ddot\theta_2 &= 0.01 (1 - p_2 (\theta_2 - \theta_{2e})^2) \dot\theta_2
        - 4 (\theta_2 - \theta_{2e}) + \kappa 0.057 \theta_1 \dot\theta_1
        + \kappa 0.1 (\dot\theta_2 - \dot\theta_3) + u_2 \\
    \ddot\theta_3 &= 0.01 (1 - p_3 (\theta_3 - \theta_{3e})^2) \dot\theta_3
        - 4 (\theta_3 - \theta_{3e}) + \kappa 0.057 \theta_1 \dot\theta_1
        + \kappa 0.1 (\dot\theta_3 - \dot\theta_2) + u_3

The term κ 0.1 (θ̇_2 − θ̇_3) contains the knee's own velocity, so κ also scales each knee's own
damping (the coefficient of θ̇_i at the equilibrium, 0.01 + 0.1 κ; positive, so it feeds
energy in). ``cross_coupling_only=True`` in :func:`drift` (off by default) scales
only the cross terms (−0.1 θ̇_3 in θ2's equation, −0.1 θ̇_2 in θ3's, and 0.057 θ_1 θ̇_1): the
knee's own +0.1 θ̇_i keeps its κ = 1 value.

Conventions
-----------
* Full state, agent-major: ``x = (theta1, dtheta1, theta2, dtheta2, theta3,
  dtheta3)``; error state ``z_i = (theta_i - theta_ie, dtheta_i)`` with
  ``theta_1e = 0`` (:func:`to_z`, :func:`from_z`).
* Agents are numbered **0-based** in code (agent ``i`` of the paper is
  index ``i - 1``).
* :func:`drift` uses plain arithmetic only, so the same function serves
  floats, numpy arrays (vectorised) and sympy symbols (flat-system
  constructors, :func:`coupling_graph`, :func:`linearization`).

Examples
--------
>>> from ntgpy.models import walking_robot as wr
>>> [round(f, 6) for f in wr.drift((0.1, 0.0, 0.5), (0.0, 0.2, 0.0))]
[-0.1, -1.511562, 0.216]
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import sympy as sp

from ntgpy import theory

__all__ = [
    "GaitParameters",
    "STANCE",
    "SWING",
    "N_AGENTS",
    "gait_parameters",
    "drift",
    "rhs",
    "equilibrium",
    "to_z",
    "from_z",
    "CouplingGraph",
    "coupling_graph_from_expressions",
    "coupling_graph",
    "Linearization",
    "linearization",
    "jacobian",
    "PaperSetup",
    "PAPER",
    "paper_spec",
    "paper_design",
    "closed_loop_vector_field",
    "harmonic_balance",
    "OpenLoopResponse",
    "simulate_open_loop",
]

N_AGENTS = 3
"""Number of oscillators (agents)."""


@dataclass(frozen=True)
class GaitParameters:
    """Control parameters ``(theta2e, theta3e, p2, p3)`` of Section V.

    Examples
    --------
    >>> GaitParameters(-0.227, 0.559, 6070.0, 192.0).p2
    6070.0
    """

    theta2e: float
    theta3e: float
    p2: float
    p3: float

    def __post_init__(self):
        for name in ("theta2e", "theta3e", "p2", "p3"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(
                    f"{name} must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("p2", "p3"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"{name} must be >= 0 (Van der Pol damping), got "
                    f"{getattr(self, name)!r}")


STANCE = GaitParameters(-0.227, 0.559, 6070.0, 192.0)
"""Parameters on ``t mod 2 pi in [0, pi)``; the ones used for control."""

SWING = GaitParameters(-0.559, 0.226, 226.0, 5240.0)
"""Parameters on ``t mod 2 pi in [pi, 2 pi)``."""


def _params(params):
    if not isinstance(params, GaitParameters):
        raise TypeError(
            f"params must be a GaitParameters, got {type(params).__name__}")
    return params


def check_coupling(coupling):
    """κ as a float (or a SymPy expression), else a clear error."""
    if isinstance(coupling, sp.Basic):
        return coupling
    if isinstance(coupling, bool) or not isinstance(coupling, numbers.Real):
        raise TypeError(
            f"coupling must be a real number (or a sympy expression), got "
            f"{coupling!r}")
    if not math.isfinite(coupling):
        raise ValueError(f"coupling must be finite, got {coupling!r}")
    return float(coupling)


def _positive(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not (math.isfinite(value) and value > 0):
        raise ValueError(
            f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _count(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) \
            or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def gait_parameters(t):
    """Switching gait of Fig. 1: STANCE on ``t mod 2 pi in [0, pi)``, SWING otherwise.

    Examples
    --------
    >>> gait_parameters(1.0) is STANCE, gait_parameters(4.0) is SWING
    (True, True)
    """
    if isinstance(t, bool) or not isinstance(t, numbers.Real):
        raise TypeError(f"t must be a real scalar, got {t!r}")
    return STANCE if math.fmod(float(t), 2.0 * math.pi) % (2.0 * math.pi) \
        < math.pi else SWING


def _three(value, name):
    try:
        items = list(value)
    except TypeError as exc:
        raise TypeError(
            f"{name} must be a sequence of 3 entries (one per oscillator), "
            f"got {value!r}") from exc
    if len(items) != N_AGENTS:
        raise ValueError(
            f"{name} must have 3 entries (one per oscillator), got "
            f"{len(items)}")
    return items


def drift(theta, dtheta, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """Drifts ``f_i`` with ``theta_i'' = f_i(theta, dtheta) + u_i`` (Section V equations of motion).

    Plain arithmetic only: works on floats, numpy arrays (elementwise) and
    sympy symbols.

    Parameters
    ----------
    theta, dtheta : sequence of 3
        Angles and angular velocities (each entry a float, array or sympy
        expression).
    params : GaitParameters, default STANCE
    coupling : float or sympy expression, default 1.0
        ``kappa``, scaling the ``0.1 (dtheta_2 - dtheta_3)`` velocity
        coupling and the ``0.057 theta_1 dtheta_1`` term (1 = paper). It also scales each
        knee's own damping: the knee's own coefficient is ``0.01 + 0.1 kappa``.
    cross_coupling_only : bool, default False
        Scale only the cross terms (``-0.1 dtheta_j`` of the other knee and ``0.057 theta_1
        dtheta_1``); the knee's own ``+0.1 dtheta_i`` stays at ``kappa = 1``'s value. Written
        as ``kappa 0.1 (dtheta_i - dtheta_j) + (1 - kappa) 0.1 dtheta_i``, so at
        ``kappa = 1`` it equals the default bit for bit. Needs ``kappa != 0`` (with 0 the
        cross terms, and the other knee, leave the equations).

    Returns
    -------
    list of 3
        ``[f_1, f_2, f_3]``.

    Examples
    --------
    >>> import sympy as sp
    >>> th, w = sp.symbols("theta1:4"), sp.symbols("dtheta1:4")
    >>> sorted(map(str, drift(th, w)[0].free_symbols))
    ['dtheta1', 'theta1']
    """
    p = _params(params)
    k = check_coupling(coupling)
    if not isinstance(cross_coupling_only, (bool, np.bool_)):
        raise TypeError(f"cross_coupling_only must be a bool, got {cross_coupling_only!r}")
    if cross_coupling_only and not isinstance(k, sp.Basic) and k == 0:
        raise ValueError("cross_coupling_only=True needs coupling != 0, got coupling=0")
    th1, th2, th3 = _three(theta, "theta")
    w1, w2, w3 = _three(dtheta, "dtheta")
    e2 = th2 - p.theta2e
    e3 = th3 - p.theta3e
    f1 = 0.1 * (1.0 - 5.25 * th1**2) * w1 - th1
    f2 = (0.01 * (1.0 - p.p2 * e2**2) * w2 - 4.0 * e2
          + k * 0.057 * th1 * w1 + k * 0.1 * (w2 - w3))
    f3 = (0.01 * (1.0 - p.p3 * e3**2) * w3 - 4.0 * e3
          + k * 0.057 * th1 * w1 + k * 0.1 * (w3 - w2))
    if cross_coupling_only:
        f2 = f2 + (1.0 - k) * 0.1 * w2
        f3 = f3 + (1.0 - k) * 0.1 * w3
    return [f1, f2, f3]


def _state(x, name="x"):
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[0] != 2 * N_AGENTS:
        raise ValueError(
            f"{name} must have 6 rows (theta1, dtheta1, theta2, dtheta2, "
            f"theta3, dtheta3), got shape {x.shape}")
    return x


def rhs(t, x, u=None, params=STANCE, coupling=1.0):
    """Full right-hand side ``dx/dt`` for ``scipy.integrate.solve_ivp`` (Section V).

    Parameters
    ----------
    t : float
    x : array_like, shape (6,) or (6, k)
        State ``(theta1, dtheta1, theta2, dtheta2, theta3, dtheta3)``
        (``k`` columns: solve_ivp's ``vectorized`` convention).
    u : array_like of shape (3,) or (3, k), callable ``u(t)``, or None
        Torques; None means zero (open loop).
    params : GaitParameters, default STANCE
    coupling : float, default 1.0

    Returns
    -------
    ndarray, same shape as ``x``

    Examples
    --------
    >>> rhs(0.0, equilibrium(STANCE)).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    x = _state(x)
    if u is None:
        u = np.zeros(N_AGENTS)
    elif callable(u):
        u = u(t)
    u = np.asarray(u, dtype=float)
    if u.shape[:1] != (N_AGENTS,):
        raise ValueError(
            f"u must have 3 entries (one torque per oscillator), got shape "
            f"{u.shape}")
    f = drift(x[0::2], x[1::2], params, coupling)
    acc = [f[i] + u[i] for i in range(N_AGENTS)]
    shape = np.broadcast_shapes(x.shape[1:], *(np.shape(a) for a in acc))
    out = np.empty((2 * N_AGENTS,) + shape)
    out[0::2] = x[1::2]
    for i in range(N_AGENTS):
        out[2 * i + 1] = acc[i]
    return out


def equilibrium(params=STANCE):
    """Unstable fixed point ``x_e`` with ``theta_e = (0, theta2e, theta3e)``, ``dtheta = 0``.

    Examples
    --------
    >>> equilibrium(STANCE).tolist()
    [0.0, 0.0, -0.227, 0.0, 0.559, 0.0]
    """
    p = _params(params)
    return np.array([0.0, 0.0, p.theta2e, 0.0, p.theta3e, 0.0])


def _along(vec, ndim, axis):
    shape = [1] * ndim
    shape[axis] = vec.size
    return vec.reshape(shape)


def to_z(x, params=STANCE, axis=0):
    """Error state ``z = x - x_e``, ``z_i = (theta_i - theta_ie, dtheta_i)`` (Section V).

    Parameters
    ----------
    x : array_like with 6 entries along ``axis``
    params : GaitParameters
    axis : int, default 0

    Examples
    --------
    >>> to_z(equilibrium(STANCE)).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[axis] != 2 * N_AGENTS:
        raise ValueError(
            f"x must have 6 entries along axis {axis}, got shape {x.shape}")
    return x - _along(equilibrium(params), x.ndim, axis)


def from_z(z, params=STANCE, axis=0):
    """Full state ``x = z + x_e`` (inverse of :func:`to_z`).

    Examples
    --------
    >>> from_z(np.zeros(6)).tolist()
    [0.0, 0.0, -0.227, 0.0, 0.559, 0.0]
    """
    z = np.asarray(z, dtype=float)
    if z.ndim == 0 or z.shape[axis] != 2 * N_AGENTS:
        raise ValueError(
            f"z must have 6 entries along axis {axis}, got shape {z.shape}")
    return z + _along(equilibrium(params), z.ndim, axis)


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
    p = _params(params)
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
    p = _params(params)
    x = _state(x)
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


def harmonic_balance(t, params=None):
    """Harmonic-balance approximation of the limit cycle (Section V).

    ``theta1c = (50 pi/180) cos t``,
    ``theta_ic = theta_ie + (3 pi/180 - theta_ie) cos 2t`` for i = 2, 3.

    Parameters
    ----------
    t : float or array_like
    params : GaitParameters, optional
        Fixed parameters; by default the switching gait
        :func:`gait_parameters` at each time (``theta_ic`` is continuous at
        the switches because ``cos 2t = 1`` there).

    Returns
    -------
    ndarray, shape (3,) + shape(t)

    Examples
    --------
    >>> harmonic_balance(0.0).round(4).tolist()
    [0.8727, 0.0524, 0.0524]
    """
    t = np.asarray(t, dtype=float)
    if params is None:
        stance = np.mod(t, 2.0 * np.pi) < np.pi
        e2 = np.where(stance, STANCE.theta2e, SWING.theta2e)
        e3 = np.where(stance, STANCE.theta3e, SWING.theta3e)
    else:
        p = _params(params)
        e2, e3 = p.theta2e, p.theta3e
    a = 3.0 * np.pi / 180.0
    return np.stack([50.0 * np.pi / 180.0 * np.cos(t) + 0.0 * t,
                     e2 + (a - e2) * np.cos(2.0 * t),
                     e3 + (a - e3) * np.cos(2.0 * t)])


@dataclass(frozen=True, eq=False)
class OpenLoopResponse:
    """Open-loop response (Fig. 1).

    Attributes
    ----------
    t : ndarray, shape (k,)
    x : ndarray, shape (6, k)
    t_extrema : ndarray
        Times of the extrema of ``theta1`` (``dtheta1 = 0``), including
        ``t = 0`` when ``dtheta1(0) = 0``.
    theta1_extrema : ndarray
        ``theta1`` at those times; ``|theta1_extrema|`` are the half-cycle
        amplitudes.

    ``t, x = response`` unpacks the grid and the states.
    """

    t: np.ndarray
    x: np.ndarray
    t_extrema: np.ndarray
    theta1_extrema: np.ndarray

    def __iter__(self):
        return iter((self.t, self.x))

    @property
    def theta(self):
        """Angles, shape (3, k)."""
        return self.x[0::2]

    def theta1_amplitude(self, window=2.0 * math.pi):
        """Largest ``|theta1|`` over ``[t_end - window, t_end]``.

        Uses the grid and the exact extrema (events) in the window.
        """
        window = _positive(window, "window")
        t0 = self.t[-1] - window
        grid = np.abs(self.x[0, self.t >= t0])
        ext = np.abs(self.theta1_extrema[self.t_extrema >= t0])
        return float(max(np.max(grid), np.max(ext, initial=0.0)))


def simulate_open_loop(theta0_deg=(40.0, 3.0, -3.0), t_final=30.0, *,
                       dtheta0=(0.0, 0.0, 0.0), n_points=None, coupling=1.0,
                       rtol=1e-10, atol=1e-12, method="DOP853"):
    """Open-loop (``u = 0``) response under the switching gait (Fig. 1).

    Integrated piecewise on each ``[k pi, (k+1) pi)`` with the parameters
    of that half period (exact across the switches).

    Parameters
    ----------
    theta0_deg : sequence of 3
        Initial angles in degrees.
    t_final : float
    dtheta0 : sequence of 3
        Initial velocities (rad/s).
    n_points : int, optional
        Output grid size; default one point per 0.01 s.
    coupling : float
    rtol, atol : float
    method : str
        ``solve_ivp`` method.

    Returns
    -------
    OpenLoopResponse

    Examples
    --------
    >>> t, x = simulate_open_loop(t_final=1.0, n_points=3)
    >>> x.shape, round(float(x[0, 0]), 4)
    ((6, 3), 0.6981)
    """
    t_final = _positive(t_final, "t_final")
    th0 = np.deg2rad(np.asarray(_three(theta0_deg, "theta0_deg"), dtype=float))
    w0 = np.asarray(_three(dtheta0, "dtheta0"), dtype=float)
    if n_points is None:
        n_points = int(round(t_final / 0.01)) + 1
    n_points = _count(n_points, "n_points")
    grid = np.linspace(0.0, t_final, n_points)
    x = np.empty((2 * N_AGENTS, n_points))
    state = np.empty(2 * N_AGENTS)
    state[0::2], state[1::2] = th0, w0

    def event(t, y, *args):
        return y[1]

    t_ext, th_ext = [], []
    if w0[0] == 0.0:
        t_ext.append(0.0)
        th_ext.append(th0[0])
    n_seg = int(math.ceil(t_final / math.pi - 1e-12))
    for k in range(n_seg):
        t0, t1 = k * math.pi, min((k + 1) * math.pi, t_final)
        params = STANCE if k % 2 == 0 else SWING
        last = k == n_seg - 1
        sel = (grid >= t0) & ((grid <= t1) if last else (grid < t1))
        t_eval = grid[sel]
        count = t_eval.size
        if count == 0 or t_eval[-1] != t1:
            t_eval = np.append(t_eval, t1)   # end of segment = next start
        sol = scipy.integrate.solve_ivp(
            rhs, (t0, t1), state, method=method, t_eval=t_eval,
            events=event, args=(None, params, coupling), rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: "
                               f"{sol.message}")
        x[:, sel] = sol.y[:, :count]
        for te, ye in zip(sol.t_events[0], sol.y_events[0]):
            if not t_ext or te - t_ext[-1] > 1e-6:
                t_ext.append(float(te))
                th_ext.append(float(ye[0]))
        state = sol.y[:, -1]
    for arr in (grid, x):
        arr.setflags(write=False)
    return OpenLoopResponse(grid, x, np.array(t_ext), np.array(th_ext))
