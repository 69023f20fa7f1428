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
:func:`coupled_agents` gives them the same :class:`ntgpy.distributed.AgentSpec` arguments and
a worker builds one Problem 1 per type (at most five, whatever N is). A knee's velocity
coupling is symmetric in its neighbours, so a knee with neighbours (k − 1, k + 1) and one with
only k + 1 or only k − 1 differ only in the number of neighbours.

Functions that evaluate the dynamics take plain arithmetic (floats, numpy arrays, SymPy
symbols) like :func:`ntgpy.models.walking_robot.drift`; :func:`rhs` is the vectorised numpy
plant for large N (same operations in the same order, so identical numbers).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ntgpy import theory
from ntgpy.flat import FlatSystem

from . import walking_robot as wr
from .walking_robot import STANCE, CouplingGraph, GaitParameters

__all__ = ["ChainSetup", "PAPER_CHAIN", "AgentType", "knee_parameters", "drift", "rhs",
           "equilibrium", "to_z", "from_z", "coupling_graph", "agent_types", "Linearization",
           "linearization", "gains", "chain_spec", "ChainData", "chain_data", "check_setup",
           "assumption_checks", "centralized_system", "plant_z", "terminal_controller",
           "output_map", "agent_system", "AgentDynamics", "type_lyapunov", "type_offset"]


# ---------------------------------------------------------------------------------------------
# set-up
# ---------------------------------------------------------------------------------------------
def _check_mode(cross_coupling_only, coupling):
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

    Frozen and hashable: it is part of the agents' :class:`ntgpy.distributed.AgentSpec`
    arguments, so equal set-ups share cached Problem 1 instances.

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

    n_agents: int = 3
    K_hip: tuple = (3.6, 5.3)
    K_knee: tuple = (2.0, 5.0)
    Q_diag: tuple = (30.0, 30.0)
    R: float = 0.1
    u_max: float = 1.0
    epsilon: float = 0.2
    delta: float = 0.15
    theta0_hip_deg: float = 40.0
    theta0_knee_deg: tuple = (3.0, -3.0)
    params: GaitParameters = STANCE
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
                           _check_mode(self.cross_coupling_only, self.coupling))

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
"""N = 3: the paper's Section V set-up (equal to :data:`ntgpy.models.walking_robot.PAPER`)."""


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
def _hip_drift(th, w):
    """Hip oscillator, θ1's equation of Section V."""
    return 0.1 * (1.0 - 5.25 * th**2) * w - th


def _knee_drift(th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only=False):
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
    cross_only = _check_mode(cross_coupling_only, k)
    # κ = 0 (a number): no coupling terms at all, so the graph has no edges
    coupled = True if isinstance(k, sp.Basic) else k != 0
    out = [_hip_drift(theta[0], dtheta[0])]
    for i in range(1, n):
        te, p = knee_parameters(i, params)
        nb = _knee_neighbours(i, n) if coupled else ()
        out.append(_knee_drift(theta[i], dtheta[i], te, p, theta[0] if coupled else None,
                               dtheta[0], [dtheta[j] for j in nb], k, cross_only))
    return out


class _ChainArrays:
    """Per-knee constants for the vectorised drift (built once per N)."""

    def __init__(self, n, params, coupling, cross_only=False):
        kk = np.arange(1, n)
        odd = kk % 2 == 1
        self.n = n
        self.theta_e = np.where(odd, params.theta2e, params.theta3e)
        self.p = np.where(odd, params.p2, params.p3)
        self.has_lo = kk - 1 >= 1
        self.has_hi = kk + 1 <= n - 1
        self.k = float(coupling)
        self.cross_only = _check_mode(cross_only, self.k)


def _drift_array(th, w, ca):
    """Vectorised :func:`drift` on arrays (N, ...) (identical arithmetic per element)."""
    f = np.empty_like(th)
    f[0] = _hip_drift(th[0], w[0])
    thk, wk = th[1:], w[1:]
    te = ca.theta_e.reshape((-1,) + (1,) * (th.ndim - 1))
    p = ca.p.reshape(te.shape)
    e = thk - te
    fk = 0.01 * (1.0 - p * e**2) * wk - 4.0 * e
    if ca.k != 0:
        k = ca.k
        fk = fk + k * 0.057 * th[0] * w[0]
        zero = np.zeros_like(wk[:1])
        lo = np.concatenate([zero, k * 0.1 * (wk[1:] - wk[:-1])])   # knee j with j − 1
        hi = np.concatenate([k * 0.1 * (wk[:-1] - wk[1:]), zero])   # knee j with j + 1
        m_lo = ca.has_lo.reshape(te.shape)
        m_hi = ca.has_hi.reshape(te.shape)
        own = (1.0 - k) * 0.1 * wk if ca.cross_only else None   # _knee_drift's cross_only
        fk = np.where(m_lo, fk + lo, fk)
        if own is not None:
            fk = np.where(m_lo, fk + own, fk)
        fk = np.where(m_hi, fk + hi, fk)
        if own is not None:
            fk = np.where(m_hi, fk + own, fk)
    f[1:] = fk
    return f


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


class _Plant:
    """ẋ = (θ̇, f(θ, θ̇) + u), vectorised over the N agents (and columns); picklable."""

    def __init__(self, n, params, coupling, error_coords, cross_only=False):
        self.n, self.params, self.coupling = n, params, float(coupling)
        self.ca = _ChainArrays(n, params, coupling, cross_only)
        self.xe = equilibrium(n, params) if error_coords else np.zeros(2 * n)

    def __call__(self, t, x, u=None):
        if callable(u):
            u = u(t)
        x = np.asarray(x, dtype=float)
        if x.shape[0] != 2 * self.n:
            raise ValueError(f"x must have {2 * self.n} rows, got shape {x.shape}")
        return self._eval(x, u)

    def _eval(self, x, u):
        xe = self.xe.reshape((-1,) + (1,) * (x.ndim - 1))
        xx = x + xe
        f = _drift_array(xx[0::2], xx[1::2], self.ca)
        out = np.empty(np.broadcast_shapes(x.shape, (2 * self.n,) + np.shape(f)[1:]))
        out[0::2] = x[1::2]
        if u is None:
            out[1::2] = f
        else:
            out[1::2] = f + np.asarray(u, dtype=float).reshape(f.shape[:1] + np.shape(u)[1:])
        return out


def rhs(t, x, u=None, params=STANCE, coupling=1.0):
    """Full right-hand side dx/dt of the chain (N from x), for ``solve_ivp``.

    Examples
    --------
    >>> rhs(0.0, equilibrium(5)).tolist() == [0.0] * 10
    True
    """
    x = np.asarray(x, dtype=float)
    return _Plant(x.shape[0] // 2, params, coupling, False)(t, x, u)


def plant_z(setup):
    """True dynamics in error coordinates, ż = f(z, u) (eq. (2)), vectorised, picklable."""
    s = check_setup(setup)
    return _Plant(s.n_agents, s.params, s.coupling, True, s.cross_coupling_only)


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
    >>> coupling_graph(3).upstream == wr.coupling_graph().upstream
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


class Linearization(wr.Linearization):
    """A = ∂f/∂z (2N x 2N) and B = ∂f/∂u (2N x N) at (z, u) = (0, 0), agent-major
    (Section II); :class:`ntgpy.models.walking_robot.Linearization` for N agents."""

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
    >>> np.array_equal(linearization(3).A, wr.linearization().A)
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
        return _hip_drift(th, w), (th, w), {th: 0.0, w: 0.0}
    te, p = knee_parameters(1 if atype.kind == "odd" else 2, params)
    th1, w1 = sp.symbols("theta_hip dtheta_hip", real=True)
    wn = sp.symbols(f"dtheta_nbr0:{atype.n_knee_neighbours}", real=True)
    f = _knee_drift(th, w, te, p, th1 if atype.reads_hip else None, w1, list(wn),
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


def centralized_system(setup):
    """The N oscillators as one flat system: outputs θ_0..θ_{N−1}, states z, inputs u.

    u_i = θ̈_i − f_i(θ, θ̇) by flatness (Section V), z agent-major.
    """
    s = check_setup(setup)
    n = s.n_agents
    xe = equilibrium(n, s.params)

    def states(y, p):
        return [y[i][0] - xe[2 * i] if d == 0 else y[i][1] for i in range(n) for d in (0, 1)]

    def inputs(y, p):
        f = drift([y[i][0] for i in range(n)], [y[i][1] for i in range(n)], s.params,
                  s.coupling, s.cross_coupling_only)
        return [y[i][2] - f[i] for i in range(n)]

    return FlatSystem(states=states, inputs=inputs, nderivs=2, noutputs=n,
                      name=f"oscillator chain N={n} (centralized)",
                      state_names=tuple(f"{v}{i}" for i in range(n) for v in ("z", "dtheta")),
                      input_names=tuple(f"u{i}" for i in range(n)),
                      output_names=tuple(f"theta{i}" for i in range(n)))


class _TerminalController:
    """u_i = −K_i z_i for all agents (Assumption 2, u = −Kz), vectorised over columns."""

    def __init__(self, K):
        self.K = np.asarray(K, dtype=float).reshape(-1, 2)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return -np.einsum("ij,ij...->i...", self.K, z.reshape((-1, 2) + z.shape[1:]))


def terminal_controller(setup):
    """The decoupled terminal controllers u_i = −K_i z_i of the chain."""
    return _TerminalController(gains(setup)[:, 0, :])


class _OutputMapAll:
    def __init__(self, theta_e):
        self.theta_e = np.asarray(theta_e, dtype=float)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return z[0::2] + self.theta_e.reshape((-1,) + (1,) * (z.ndim - 1))


def output_map(setup):
    """Flat outputs θ_i from z (columns), for the warm start's tail."""
    s = check_setup(setup)
    return _OutputMapAll(equilibrium(s.n_agents, s.params)[0::2])


def agent_system(atype, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """Flat system of one agent type: output θ_i, states z_i, input u_i = θ̈_i − f_i.

    Parameters (the upstream neighbours' states, eq. (3)): the hip's z_0 (if read), then the
    knee neighbours' z_j in increasing index, 2 each; only the velocities θ̇_j enter.
    ``cross_coupling_only``: as in :class:`ChainSetup`.
    """
    if not isinstance(atype, AgentType):
        raise TypeError(f"atype must be an AgentType, got {type(atype).__name__}")
    if atype.kind == "hip":
        te, p = 0.0, None
    else:
        te, p = knee_parameters(1 if atype.kind == "odd" else 2, params)
    k = wr.check_coupling(coupling)
    cross_only = _check_mode(cross_coupling_only, k)
    n_o = atype.n_others

    def states(y, pr):
        return [y[0][0] - te, y[0][1]]

    def inputs(y, pr):
        th, w, acc = y[0]
        if atype.kind == "hip":
            return [acc - _hip_drift(th, w)]
        off = 2 if atype.reads_hip else 0
        th1, w1 = (pr[0], pr[1]) if atype.reads_hip else (None, None)
        wn = [pr[off + 2 * m + 1] for m in range(atype.n_knee_neighbours)]
        return [acc - _knee_drift(th, w, te, p, th1, w1, wn, k, cross_only)]

    name = f"chain agent {atype.kind} (hip={int(atype.reads_hip)}, " \
           f"nbrs={atype.n_knee_neighbours})"
    return FlatSystem(states=states, inputs=inputs, nderivs=2, nparams=2 * n_o, name=name,
                      state_names=("z", "dtheta"), input_names=("u",), output_names=("theta",))


class AgentDynamics:
    """ż_i = f_i(z_i, z_{−i}, u_i) of one agent type (eq. (1)), on plain arithmetic (SymPy
    symbols for :class:`ntgpy.distributed.Agent`); picklable.

    ``z_others`` are the upstream neighbours' states (hip first if read, then the knee
    neighbours in increasing index, 2 each), the agent's flat-system parameters.
    ``cross_coupling_only``: as in :class:`ChainSetup`.
    """

    def __init__(self, atype, params=STANCE, coupling=1.0, cross_coupling_only=False):
        self.atype = atype
        self.hip = atype.kind == "hip"
        if self.hip:
            self.te, self.p = 0.0, None
        else:
            self.te, self.p = knee_parameters(1 if atype.kind == "odd" else 2, params)
        self.k = wr.check_coupling(coupling)
        self.cross_only = _check_mode(cross_coupling_only, self.k)
        self.off = 2 if atype.reads_hip else 0

    def drift(self, z, zo):
        """f_i from the agent's z_i and its upstream neighbours' stacked states."""
        th = z[0] + self.te
        if self.hip:
            return _hip_drift(th, z[1])
        th1, w1 = (zo[0], zo[1]) if self.atype.reads_hip else (None, None)
        wn = [zo[self.off + 2 * m + 1] for m in range(self.atype.n_knee_neighbours)]
        return _knee_drift(th, z[1], self.te, self.p, th1, w1, wn, self.k, self.cross_only)

    def __call__(self, z, zo, u):
        return [z[1], self.drift(z, zo) + u[0]]


def type_offset(atype, setup):
    """θ_ie of an agent type (the flat output is θ_i = z_i[0] + θ_ie)."""
    if atype.kind == "hip":
        return 0.0
    return knee_parameters(1 if atype.kind == "odd" else 2, check_setup(setup).params)[0]
