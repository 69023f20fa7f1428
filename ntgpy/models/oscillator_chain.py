r"""A chain of N coupled walking-robot oscillators: Section V of Dunbar (CDC 2006), generalised.

Agent 0 is the hip oscillator (the paper's θ1 equation); agents 1..N−1 are knees that alternate
the two knee parameter sets of the STANCE gait: knee k odd uses (θ2e, p2) (the paper's θ2),
knee k even (θ3e, p3) (the paper's θ3). Every knee is driven by the hip through
κ·0.057 θ1 θ̇1 and coupled to its chain neighbours among the knees (k − 1 and k + 1 within
1..N−1) through κ·0.1 (θ̇_k − θ̇_j), κ the coupling factor of
:func:`ntgpy.models.walking_robot.drift`:

.. math::

    \ddot\theta_0 &= 0.1 (1 - 5.25 \theta_0^2) \dot\theta_0 - \theta_0 + u_0 \\
    \ddot\theta_k &= 0.01 (1 - p_k (\theta_k - \theta_{ke})^2) \dot\theta_k
        - 4 (\theta_k - \theta_{ke}) + \kappa 0.057 \theta_0 \dot\theta_0
        + \sum_{j \in \{k-1, k+1\} \cap [1, N-1]} \kappa 0.1 (\dot\theta_k - \dot\theta_j) + u_k

With N = 3 this is exactly the paper's model (same drift, linearisation and graph; tested
against :mod:`ntgpy.models.walking_robot`). The term κ 0.1 (θ̇_k − θ̇_j) contains the knee's
own velocity, so κ also scales each knee's own damping (the coefficient of θ̇_k at the
equilibrium, 0.01 + 0.1 κ with one knee neighbour; positive, so it feeds energy in).
``cross_coupling_only=True`` (off by default; :class:`ChainSetup`, :func:`drift`) scales only
the cross terms, −κ 0.1 θ̇_j and κ 0.057 θ_0 θ̇_0, and keeps the own +0.1 θ̇_k at its κ = 1
value: the knee term becomes κ 0.1 (θ̇_k − θ̇_j) + (1 − κ) 0.1 θ̇_k (written so, it is
bit-for-bit the default at κ = 1). States are z_i = (θ_i − θ_ie, θ̇_i), agent-major;
terminal gains K_hip = [3.6, 5.3], K_knee = [2.0, 5.0] applied as u_i = −K_i z_i (NOTES.md,
erratum 1); P_i from :func:`ntgpy.theory.lyapunov_matrices`; the terminal set of Problem 1 is
Ω_i(ε/2) with radius ε/(2√N_a), ε = 0.2 (eq. (8)), which **shrinks with N** (0.0577 for
N = 3, 0.0032 for N = 1000): every agent's terminal constraint tightens as the chain grows.

Agents of the same *type* (parameter set, whether they read the hip, number of knee
neighbours) have the same flat system, dynamics, P_i and Problem 1, so
:func:`ntgpy.models.chain_rhc.coupled_agents` gives them one :class:`ntgpy.distributed.Agent`
object and a worker builds one Problem 1 per type (at most five, whatever N is). A knee's velocity
coupling is symmetric in its neighbours, so a knee with neighbours (k − 1, k + 1) and one with
only k + 1 or only k − 1 differ only in the number of neighbours.

Functions that evaluate the dynamics take plain arithmetic (floats, numpy arrays, SymPy
symbols) like :func:`ntgpy.models.walking_robot.drift`; :func:`rhs` is the vectorised numpy
plant for large N (same operations in the same order, so identical numbers).

The linearisation, P_i and the assumptions are :mod:`ntgpy.models.chain_linear`; the flat
systems, terminal laws and agent dynamics :mod:`ntgpy.models.chain_systems`; the problems and
controllers (Figs. 2-3 for N = 3) :mod:`ntgpy.models.chain_rhc`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import sympy as sp


from . import walking_robot as wr

from .walking_robot import STANCE, GaitParameters
from . import walking_robot_linear as wl
from .chain_plant import ChainPlant
from .walking_robot_linear import CouplingGraph

__all__ = ["ChainSetup", "PAPER_CHAIN", "AgentType", "knee_parameters", "drift", "rhs",
           "equilibrium", "to_z", "from_z", "coupling_graph", "agent_types", "check_setup",
           "plant_z", "hip_drift", "knee_drift", "check_coupling_mode"]


# ---------------------------------------------------------------------------------------------
# set-up
# ---------------------------------------------------------------------------------------------
def check_coupling_mode(cross_coupling_only, coupling):
    """``cross_coupling_only`` must be a bool, and κ ≠ 0 with it (ValueError/TypeError)."""
    if not isinstance(cross_coupling_only, (bool, np.bool_)):
        raise TypeError(f"cross_coupling_only must be a bool, got {cross_coupling_only!r}")
    if cross_coupling_only and not isinstance(coupling, sp.Basic) and coupling == 0:
        raise ValueError("cross_coupling_only=True needs coupling != 0 (with coupling = 0 the "
                         "knee neighbours leave the graph and their own-damping terms with "
                         "them), got coupling=0")
    return bool(cross_coupling_only)


@dataclass(frozen=True)
class ChainSetup:
    """Data of an N-oscillator chain experiment (the paper's values by default).

    Frozen and hashable, so equal set-ups give equal agents (one built Problem 1 per agent
    type, :func:`ntgpy.models.chain_rhc.coupled_agents`).

    Attributes
    ----------
    n_agents : int
        N ≥ 2 (the hip and N − 1 knees); 3 is the paper.
    K_hip, K_knee : tuple
        Terminal gains, u_i = −K_i z_i (Assumption 2).
    Q_diag, R : weights of J_i (Section V: diag(30, 30), 0.1).
    u_max, epsilon, delta : |u_i| ≤ 1, ε = 0.2, δ = 0.15 s (the horizon T = 6 s, the spline
        space and the timepts are the :class:`~ntgpy.models.chain_rhc.Collocation`).
    theta0_hip_deg : float
        Initial hip angle (40°).
    theta0_knee_deg : (float, float)
        Initial angle of odd and even knees (3°, −3°, the paper's θ2(0), θ3(0)).
    params : GaitParameters
        STANCE (the parameters used for control in Section V).
    coupling : float
        κ, scaling the hip drive and the knee velocity coupling (1 = paper); it also scales
        each knee's own damping 0.1 θ̇_k (the knee's own damping is 0.01 + 0.1 κ per knee
        neighbour).
    cross_coupling_only : bool
        False (default, the paper's form): κ scales the whole 0.1 (θ̇_k − θ̇_j). True: κ scales
        only the cross terms (−0.1 θ̇_j and 0.057 θ_0 θ̇_0); the knee's own +0.1 θ̇_k keeps
        its κ = 1 value (needs κ ≠ 0: with κ = 0 the knee neighbours leave the graph).

    Examples
    --------
    >>> ChainSetup(5).x0().round(4).tolist()[:6]
    [0.6981, 0.0, 0.0524, 0.0, -0.0524, 0.0]
    """

    # the defaults are Section V's data (walking_robot_linear.PAPER): N = 3 is the paper
    n_agents: int = 3
    K_hip: tuple = wl.PAPER.K[0]
    K_knee: tuple = wl.PAPER.K[1]
    Q_diag: tuple = wl.PAPER.Q_diag
    R: float = wl.PAPER.R
    u_max: float = wl.PAPER.u_max
    epsilon: float = wl.PAPER.epsilon
    delta: float = wl.PAPER.delta
    theta0_hip_deg: float = wl.PAPER.theta0_deg[0]
    theta0_knee_deg: tuple = wl.PAPER.theta0_deg[1:]
    params: GaitParameters = wl.PAPER.params
    coupling: float = 1.0
    cross_coupling_only: bool = False

    def __post_init__(self):
        n = self.n_agents
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 2:
            raise ValueError(f"n_agents must be an integer >= 2 (a hip and at least one knee), "
                             f"got {n!r}")
        object.__setattr__(self, "n_agents", int(n))
        if not isinstance(self.params, GaitParameters):
            raise TypeError(f"params must be a GaitParameters, got {type(self.params).__name__}")
        c = self.coupling
        if isinstance(c, bool) or not isinstance(c, numbers.Real) or not math.isfinite(c):
            raise ValueError(f"coupling must be a finite real number, got {c!r}")
        for name in ("K_hip", "K_knee", "Q_diag", "theta0_knee_deg"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2:
                raise ValueError(f"{name} must have 2 entries, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("R", "u_max", "epsilon", "delta"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "coupling", float(c))
        object.__setattr__(self, "theta0_hip_deg", float(self.theta0_hip_deg))
        object.__setattr__(self, "cross_coupling_only",
                           check_coupling_mode(self.cross_coupling_only, self.coupling))

    def x0(self):
        """Initial full state x = (θ_0, θ̇_0, θ_1, θ̇_1, ...) in radians, zero velocities."""
        th = np.empty(self.n_agents)
        th[0] = self.theta0_hip_deg
        k = np.arange(1, self.n_agents)
        th[1:] = np.where(k % 2 == 1, self.theta0_knee_deg[0], self.theta0_knee_deg[1])
        x = np.zeros(2 * self.n_agents)
        x[0::2] = np.deg2rad(th)
        return x

    def z0(self):
        """Initial error state z = x − x_e."""
        return to_z(self.x0(), self.params)

    def with_n(self, n_agents):
        """The same set-up with another N."""
        from dataclasses import replace

        return replace(self, n_agents=n_agents)


PAPER_CHAIN = ChainSetup()
"""N = 3: the paper's Section V set-up (equal to
:data:`ntgpy.models.walking_robot_linear.PAPER`)."""


def check_setup(setup):
    """``setup`` if it is a :class:`ChainSetup`, else a ``TypeError``."""
    if not isinstance(setup, ChainSetup):
        raise TypeError(f"setup must be a ChainSetup, got {type(setup).__name__}")
    return setup


def knee_parameters(k, params=STANCE):
    """(θ_ke, p_k) of knee k ≥ 1: (θ2e, p2) for odd k, (θ3e, p3) for even k (Section V).

    Examples
    --------
    >>> knee_parameters(1), knee_parameters(2)
    ((-0.227, 6070.0), (0.559, 192.0))
    """
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1:
        raise ValueError(f"k must be a knee index >= 1, got {k!r}")
    return (params.theta2e, params.p2) if k % 2 == 1 else (params.theta3e, params.p3)


# ---------------------------------------------------------------------------------------------
# dynamics (plain arithmetic: floats, arrays, SymPy)
# ---------------------------------------------------------------------------------------------
def hip_drift(th, w):
    """Hip oscillator, θ1's equation of Section V."""
    return 0.1 * (1.0 - 5.25 * th**2) * w - th


def knee_drift(th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only=False):
    """Knee drift, θ2/θ3's equation of Section V with the chain's neighbours.

    Same operations in the same order as :func:`ntgpy.models.walking_robot.drift`, so a knee
    with one neighbour reproduces the paper's numbers exactly. ``th1, w1`` is the hip (None if
    the knee does not read it), ``w_nbrs`` the knee neighbours' velocities. ``cross_only``:
    per neighbour, (1 − κ) 0.1 θ̇_k restores the knee's own damping to its κ = 1 value (so
    only −κ 0.1 θ̇_j and κ 0.057 θ_0 θ̇_0 scale with κ); at κ = 1 the added term is an exact 0.
    """
    e = th - theta_e
    f = 0.01 * (1.0 - p * e**2) * w - 4.0 * e
    if th1 is not None:
        f = f + k * 0.057 * th1 * w1
    for wj in w_nbrs:
        f = f + k * 0.1 * (w - wj)
        if cross_only:
            f = f + (1.0 - k) * 0.1 * w
    return f


def _knee_neighbours(k, n):
    return tuple(j for j in (k - 1, k + 1) if 1 <= j <= n - 1)


def drift(theta, dtheta, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """Drifts f_i with θ̈_i = f_i(θ, θ̇) + u_i of the N-chain (module docstring).

    Parameters
    ----------
    theta, dtheta : sequence of N ≥ 2 entries (floats, arrays or SymPy expressions)
    params : GaitParameters
    coupling : float or SymPy expression
        κ (1 = paper). With N = 3 the result equals
        :func:`ntgpy.models.walking_robot.drift`.
    cross_coupling_only : bool
        Scale only the cross terms by κ; the knee's own 0.1 θ̇_k stays at κ = 1's value
        (:class:`ChainSetup`).

    Returns
    -------
    list of N

    Examples
    --------
    >>> [round(f, 6) for f in drift((0.1, 0.0, 0.5), (0.0, 0.2, 0.0))]
    [-0.1, -1.511562, 0.216]
    >>> [round(f, 6) for f in drift((0.1, 0.0, 0.5), (0.0, 0.2, 0.0), coupling=3.0,
    ...                             cross_coupling_only=True)]
    [-0.1, -1.511562, 0.176]
    """
    if not isinstance(params, GaitParameters):
        raise TypeError(f"params must be a GaitParameters, got {type(params).__name__}")
    theta, dtheta = list(theta), list(dtheta)
    n = len(theta)
    if n < 2 or len(dtheta) != n:
        raise ValueError(f"theta and dtheta must have the same length N >= 2, got {len(theta)} "
                         f"and {len(dtheta)}")
    k = wr.check_coupling(coupling)
    cross_only = check_coupling_mode(cross_coupling_only, k)
    # κ = 0 (a number): no coupling terms at all, so the graph has no edges
    coupled = True if isinstance(k, sp.Basic) else k != 0
    out = [hip_drift(theta[0], dtheta[0])]
    for i in range(1, n):
        te, p = knee_parameters(i, params)
        nb = _knee_neighbours(i, n) if coupled else ()
        out.append(knee_drift(theta[i], dtheta[i], te, p, theta[0] if coupled else None,
                               dtheta[0], [dtheta[j] for j in nb], k, cross_only))
    return out


def equilibrium(n_agents, params=STANCE):
    """Fixed point x_e: θ_0e = 0, θ_ke of each knee, zero velocities.

    Examples
    --------
    >>> equilibrium(3).tolist() == wr.equilibrium().tolist()
    True
    """
    xe = np.zeros(2 * n_agents)
    for k in range(1, n_agents):
        xe[2 * k] = knee_parameters(k, params)[0]
    return xe


def to_z(x, params=STANCE):
    """Error state z = x − x_e (rows agent-major; N from the length)."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[0] % 2:
        raise ValueError(f"x must have 2N rows, got shape {x.shape}")
    xe = equilibrium(x.shape[0] // 2, params)
    return x - xe.reshape((-1,) + (1,) * (x.ndim - 1))


def from_z(z, params=STANCE):
    """Full state x = z + x_e."""
    z = np.asarray(z, dtype=float)
    if z.ndim == 0 or z.shape[0] % 2:
        raise ValueError(f"z must have 2N rows, got shape {z.shape}")
    xe = equilibrium(z.shape[0] // 2, params)
    return z + xe.reshape((-1,) + (1,) * (z.ndim - 1))


def rhs(t, x, u=None, params=STANCE, coupling=1.0):
    """Full right-hand side dx/dt of the chain (N from x), for ``solve_ivp``.

    Examples
    --------
    >>> rhs(0.0, equilibrium(5)).tolist() == [0.0] * 10
    True
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0] // 2
    return ChainPlant(n, params, coupling, np.zeros(2 * n))(t, x, u)


def plant_z(setup):
    """True dynamics in error coordinates, ż = f(z, u) (eq. (2)), vectorised, picklable."""
    s = check_setup(setup)
    return ChainPlant(s.n_agents, s.params, s.coupling, equilibrium(s.n_agents, s.params),
                      s.cross_coupling_only)


# ---------------------------------------------------------------------------------------------
# structure: graph, agent types, linearisation
# ---------------------------------------------------------------------------------------------
def _symbols(n):
    th = sp.symbols(f"theta0:{n}", real=True)
    w = sp.symbols(f"dtheta0:{n}", real=True)
    return th, w


def coupling_graph(n_agents, params=STANCE, coupling=1.0):
    """N_i^u and N_i^d of the chain (Section II), read off the ``free_symbols`` of :func:`drift`.

    Examples
    --------
    >>> coupling_graph(3).upstream == wl.coupling_graph().upstream
    True
    >>> coupling_graph(5).upstream
    ((0,), (0, 1, 2), (0, 1, 2, 3), (0, 2, 3, 4), (0, 3, 4))
    """
    th, w = _symbols(n_agents)
    with sp.evaluate(False):  # unevaluated: 10x faster to build, same free symbols
        f = drift(th, w, params, coupling)
    ups = []
    owner = {s: j for j in range(n_agents) for s in (th[j], w[j])}
    for i in range(n_agents):
        free = set(sp.sympify(f[i]).free_symbols) | {w[i]}
        ups.append(tuple(sorted({owner[s] for s in free if s in owner})))
    down = [[] for _ in range(n_agents)]
    for i, up in enumerate(ups):
        for j in up:
            down[j].append(i)
    return CouplingGraph(tuple(ups), tuple(tuple(d) for d in down))


@dataclass(frozen=True)
class AgentType:
    """What makes two agents identical: their Problem 1 depends on nothing else.

    Attributes
    ----------
    kind : {"hip", "odd", "even"}
        Hip, or knee with (θ2e, p2) (odd index) or (θ3e, p3) (even index).
    reads_hip : bool
        Whether the knee's drift reads the hip (κ ≠ 0).
    n_knee_neighbours : int
        Number of knee neighbours whose velocities it reads (0, 1 or 2).
    """

    kind: str
    reads_hip: bool = False
    n_knee_neighbours: int = 0

    @property
    def n_others(self):
        """Upstream neighbours other than the agent itself."""
        return int(self.reads_hip) + self.n_knee_neighbours


def agent_types(setup, graph=None):
    """The :class:`AgentType` of every agent, from the symbolic graph (or the given one).

    Examples
    --------
    >>> [t.kind + str(t.n_others) for t in agent_types(ChainSetup(5))]
    ['hip0', 'odd2', 'even3', 'odd3', 'even2']
    """
    s = check_setup(setup)
    g = coupling_graph(s.n_agents, s.params, s.coupling) if graph is None else graph
    out = []
    for i, up in enumerate(g.upstream):
        if i == 0:
            if up != (0,):
                raise AssertionError(f"the hip must read only itself, graph says {up}")
            out.append(AgentType("hip"))
            continue
        others = [j for j in up if j != i]
        out.append(AgentType("odd" if i % 2 else "even", 0 in others,
                             sum(1 for j in others if j != 0)))
    return out
