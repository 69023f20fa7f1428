"""Agents of a coupled system and their terminal laws (Dunbar, CDC 2006, Sections II–III).

Agent i has states z_i ∈ R^n, inputs u_i ∈ R^m and dynamics ż_i = f_i(z_i, z_{−i}, u_i),
eq. (1), where z_{−i} are the states of its *upstream* neighbours N_i^u \\ {i} (the agents
whose states f_i reads). An :class:`Agent` is everything Algorithm 1 needs to know about one
agent; it holds no global index, so identical agents (the knees of a chain) share one object,
one local problem and one cache entry. :class:`CoupledAgents` puts agents on a graph.

Conventions (used everywhere in :mod:`ntgpy.distributed`):

* the flat system's and the dynamics' *neighbour* arguments are the upstream neighbours' states
  other than the agent itself, stacked in increasing agent index, n_j entries each;
* the terminal law is u_i = −K_i z_i with terminal set Ω_i = {z : z^T P_i z ≤ r_i²}
  (Assumption 2, eq. (8)); :func:`terminal_set_from_linearization` builds it from a
  linearisation (the paper's construction: P_i from the Lyapunov equation of A_di = A_ii −
  B_i K_i with Q̂_i = Q_i + K_i^T R_i K_i).
"""

from __future__ import annotations

import hashlib
import math
import numbers
import pickle
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
import scipy.linalg
import sympy

from ..bspline import BSplineBasis
from ..flat import FlatSystem, symbolic_call_error
from ..ocp import Constraint

__all__ = ["TerminalSet", "terminal_set_from_linearization", "Agent", "CoupledAgents",
           "quadratic_form"]


def quadratic_form(v, M):
    """v^T M v as a sum of products (works on numbers and SymPy expressions).

    The order of the terms is fixed (row-major), so the same data gives the same expression.
    """
    n = len(v)
    return sum(M[r, c] * v[r] * v[c] for r in range(n) for c in range(n))


def _matrix(name, value, shape=None):
    a = np.array(value, dtype=float)
    if a.ndim != 2 or (shape is not None and a.shape != shape):
        raise ValueError(f"{name} must be a {'x'.join(map(str, shape)) if shape else '2-D'} "
                         f"array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class TerminalSet:
    """The terminal law u = −K z and the terminal set {z : z^T P z ≤ radius²} of one agent.

    Parameters
    ----------
    K : array_like (m, n)
        Terminal gain, applied as u = −K z (Assumption 2).
    P : array_like (n, n)
        Symmetric positive definite weight of the set (the Lyapunov matrix P_i).
    radius : float
        r in eq. (8): Problem 1 asks z_i(t_k + T) ∈ Ω_i(ε/2), radius ε/(2√N_a) in the paper.
    A_d : array_like (n, n)
        The decoupled closed-loop matrix A_di = A_ii − B_i K_i; the assumed trajectory's tail
        follows ż = A_di z (eq. (4)).
    """

    K: np.ndarray
    P: np.ndarray
    radius: float
    A_d: np.ndarray

    def __post_init__(self):
        P = _matrix("P", self.P)
        n = P.shape[0]
        if P.shape != (n, n) or not np.allclose(P, P.T) or np.linalg.eigvalsh(P)[0] <= 0:
            raise ValueError(f"P must be a symmetric positive definite square matrix, got {P}")
        K = _matrix("K", self.K)
        if K.shape[1] != n:
            raise ValueError(f"K must have shape (m, {n}) (n from P), got {K.shape}")
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "A_d", _matrix("A_d", self.A_d, (n, n)))
        r = self.radius
        if isinstance(r, bool) or not isinstance(r, numbers.Real) or not (0 < r < math.inf):
            raise ValueError(f"radius must be a positive finite number, got {r!r}")
        object.__setattr__(self, "radius", float(r))

    @property
    def n(self) -> int:
        return self.P.shape[0]

    @property
    def m(self) -> int:
        return self.K.shape[0]


def terminal_set_from_linearization(A, B, Q, R, radius, K=None) -> TerminalSet:
    """A :class:`TerminalSet` from the agent's linearisation at its equilibrium.

    With ``K`` None, K is the LQR gain of (A, B, Q, R) (``scipy.linalg.solve_continuous_are``);
    then A_d = A − B K must be Hurwitz and P solves the Lyapunov equation of Section III,

    .. math:: P A_d + A_d^T P = -\\hat Q, \\qquad \\hat Q = Q + K^T R K,

    (``scipy.linalg.solve_continuous_lyapunov``). ``radius`` is that of Ω(ε/2), eq. (8).

    Examples
    --------
    >>> ts = terminal_set_from_linearization([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[1]], 0.1)
    >>> np.round(ts.K, 4).tolist()
    [[1.0, 1.7321]]
    """
    A = _matrix("A", A)
    n = A.shape[0]
    B = _matrix("B", B)
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows (A is {n}x{n}), got shape {B.shape}")
    Q = _matrix("Q", Q, (n, n))
    R = _matrix("R", R, (B.shape[1], B.shape[1]))
    if K is None:
        X = scipy.linalg.solve_continuous_are(A, B, Q, R)
        K = np.linalg.solve(R, B.T @ X)
    K = _matrix("K", K, (B.shape[1], n))
    A_d = A - B @ K
    if np.max(np.linalg.eigvals(A_d).real) >= 0:
        raise ValueError(f"A - B K is not Hurwitz (eigenvalues {np.linalg.eigvals(A_d)}); "
                         "the terminal law u = -K z must stabilise the linearisation")
    Qh = Q + K.T @ R @ K
    P = scipy.linalg.solve_continuous_lyapunov(A_d.T, -Qh)
    return TerminalSet(K=K, P=0.5 * (P + P.T), radius=radius, A_d=A_d)


def _exprs(name, value):
    if isinstance(value, (sympy.Basic, numbers.Number)):
        value = [value]
    try:
        return tuple(sympy.sympify(v) for v in value)
    except (TypeError, sympy.SympifyError) as exc:
        raise TypeError(f"{name} must return SymPy expressions (write it with +, -, *, /, ** "
                        f"and sympy functions), got {value!r}") from exc


@dataclass(frozen=True, eq=False)
class Agent:
    """One agent of Algorithm 1: flat system, dynamics, cost, constraints, terminal law.

    Parameters
    ----------
    system : FlatSystem
        States z_i, inputs u_i; its parameters are the upstream neighbours' states
        (``nparams = n × number of upstream neighbours other than i``), the assumed ẑ_{−i} of
        eq. (3) in Problem 1.
    dynamics : callable
        ``dynamics(z, z_others, u)`` → ż_i, written with ``+ - * / **`` and ``sympy``
        functions; called once on SymPy symbols (``z``: n, ``z_others``: ``nparams``, ``u``: m)
        and compiled, for the feasible trajectory of eq. (6) and the assumed trajectories.
    terminal : TerminalSet
        u_i = −K_i z_i, Ω_i and A_di.
    basis : BSplineBasis
        Spline space of the flat outputs over the window [0, T] (local time).
    timepts : array_like
        Collocation timepts in [0, T].
    integral_cost : callable, optional
        ``L(x, u, p)`` → one expression; ``x``, ``u`` the agent's own state and input
        expressions, ``p`` the neighbour parameters. J_i = ∫ L + V (Section III).
    terminal_cost : callable, optional
        ``V(x, u, p)`` at the window's end.
    input_bounds : (array_like, array_like), optional
        ``lb <= u_i <= ub`` at every timept (the set U of Assumption 1).
    constraints : sequence of Constraint, optional
        Further constraints at every timept (state constraints, ...).
    output_map : callable, optional
        Flat outputs from states, ``y = h(z)`` on columns (numpy): the warm start fits the
        agent's assumed trajectory (eq. (4)) through it. Without it, the warm start is the
        previous prediction's flat outputs, shifted.
    name : str

    Costs and constraints are evaluated on symbols at construction and kept as expressions,
    so an agent pickles (it is sent to worker processes) whatever callables built it.
    """

    system: FlatSystem
    dynamics: Callable | tuple
    terminal: TerminalSet
    basis: BSplineBasis
    timepts: np.ndarray
    integral_cost: Callable | None = field(default=None, repr=False)
    terminal_cost: Callable | None = field(default=None, repr=False)
    input_bounds: tuple | None = None
    constraints: tuple = field(default=(), repr=False)
    output_map: Callable | None = field(default=None, repr=False)
    name: str = "agent"
    integral_cost_expr: object = field(init=False, repr=False, default=None)
    terminal_cost_expr: object = field(init=False, repr=False, default=None)
    constraint_exprs: tuple = field(init=False, repr=False, default=())

    def __post_init__(self):
        set_ = object.__setattr__
        s = self.system
        if not isinstance(s, FlatSystem):
            raise TypeError(f"system must be a FlatSystem, got {type(s).__name__}")
        if not isinstance(self.terminal, TerminalSet):
            raise TypeError(f"terminal must be a TerminalSet, got {type(self.terminal).__name__}")
        if not isinstance(self.basis, BSplineBasis):
            raise TypeError(f"basis must be a BSplineBasis, got {type(self.basis).__name__}")
        n, m = s.nstates, s.ninputs
        if self.terminal.n != n or self.terminal.m != m:
            raise ValueError(f"agent {self.name!r}: its system has {n} states and {m} inputs, "
                             f"but the terminal gain K is {self.terminal.K.shape}")
        if s.nparams % n:
            raise ValueError(
                f"agent {self.name!r}: its flat system reads nparams={s.nparams} parameters, "
                f"not a multiple of the state dimension n={n} (one state per upstream "
                "neighbour)")
        tp = np.asarray(self.timepts, dtype=float)
        t0, t1 = self.basis.interval
        if tp.ndim != 1 or tp.size < 2 or abs(tp[0] - t0) > 1e-12 or abs(tp[-1] - t1) > 1e-12:
            raise ValueError(f"timepts must be a 1-D grid from {t0} to {t1} (the basis "
                             f"interval), got {tp if tp.size < 6 else tp.shape}")
        set_(self, "timepts", tp)
        if not isinstance(self.dynamics, tuple):
            if not callable(self.dynamics):
                raise TypeError("dynamics must be a callable (z, z_others, u) -> dz/dt")
            z, zo, u = self.symbols
            try:
                f = self.dynamics(z, zo, u)
            except (TypeError, AttributeError) as exc:
                raise symbolic_call_error("dynamics(z, z_others, u)", exc) from None
            set_(self, "dynamics", _exprs("dynamics", f))
        if len(self.dynamics) != n:
            raise ValueError(f"dynamics must return {n} expressions (one per state), got "
                             f"{len(self.dynamics)}")
        known = set().union(*map(set, self.symbols))
        for e in self.dynamics:
            extra = e.free_symbols - known
            if extra:
                raise ValueError(f"dynamics read symbols {sorted(map(str, extra))} that are not "
                                 "z, z_others or u")
        if self.input_bounds is None:
            set_(self, "input_bounds", (np.full(m, -np.inf), np.full(m, np.inf)))
        else:
            try:
                lb, ub = self.input_bounds
            except (TypeError, ValueError):
                raise ValueError(f"input_bounds must be a pair (lb, ub), got "
                                 f"{self.input_bounds!r}") from None
            lb = np.broadcast_to(np.asarray(lb, dtype=float), (m,)).copy()
            ub = np.broadcast_to(np.asarray(ub, dtype=float), (m,)).copy()
            if np.any(np.isnan(lb)) or np.any(np.isnan(ub)) or np.any(lb > ub):
                raise ValueError(f"input_bounds must satisfy lb <= ub without NaN, got {lb}, "
                                 f"{ub}")
            set_(self, "input_bounds", (lb, ub))
        # costs and constraints are kept as expressions in plain state/input symbols (the
        # local problem substitutes its own), so the agent pickles whatever built them
        x, uu = self.cost_symbols
        p = s.param_symbols
        for attr, fn in (("integral_cost_expr", self.integral_cost),
                         ("terminal_cost_expr", self.terminal_cost)):
            if fn is not None:
                if not callable(fn):
                    raise TypeError(f"{attr[:-5]} must be a callable (x, u, p) -> expression")
                try:
                    v = fn(x, uu, p)
                except (TypeError, AttributeError) as exc:
                    raise symbolic_call_error(f"{attr[:-5]}(x, u, p)", exc) from None
                e = _exprs(attr[:-5], v)
                if len(e) != 1:
                    raise ValueError(f"{attr[:-5]} must return one expression, got {len(e)}")
                set_(self, attr, e[0])
        cons = []
        for c in tuple(self.constraints):
            if not isinstance(c, Constraint):
                raise TypeError(f"constraints must be Constraint objects, got {c!r}")
            if not c.name:
                raise ValueError("an agent's constraints need names (Constraint(..., name=))")
            cons.append((c.name, _exprs(f"constraint {c.name!r}", c.fun(x, uu, p)), c.lb, c.ub))
        set_(self, "constraint_exprs", tuple(cons))
        # the callables are not needed any more (and may not pickle)
        set_(self, "integral_cost", None)
        set_(self, "terminal_cost", None)
        set_(self, "constraints", ())
        if self.output_map is not None and not callable(self.output_map):
            raise TypeError("output_map must be a callable z -> flat outputs")

    @property
    def n(self) -> int:
        return self.system.nstates

    @property
    def m(self) -> int:
        return self.system.ninputs

    @property
    def n_neighbours(self) -> int:
        """Upstream neighbours other than the agent itself (``nparams // n``)."""
        return self.system.nparams // self.n

    @property
    def cost_symbols(self):
        """The symbols ``(x, u)`` the costs and constraints are kept in."""
        return (tuple(sympy.symbols(f"agent_x0:{self.n}", real=True)),
                tuple(sympy.symbols(f"agent_u0:{self.m}", real=True)))

    def substitute(self, expr, x, u):
        """``expr`` (in :attr:`cost_symbols`) with the states ``x`` and inputs ``u``."""
        xs, us = self.cost_symbols
        return sympy.sympify(expr).xreplace({**dict(zip(xs, x)), **dict(zip(us, u))})

    @property
    def symbols(self):
        """The symbols ``(z, z_others, u)`` the dynamics are written in."""
        z = sympy.symbols(f"z0:{self.n}", real=True)
        zo = sympy.symbols(f"w0:{self.system.nparams}", real=True) if self.system.nparams else ()
        u = sympy.symbols(f"u0:{self.m}", real=True)
        return tuple(z), tuple(zo), tuple(u)

    @cached_property
    def key(self) -> str:
        """Content hash of what the local problem depends on: equal agents share one built
        problem per process (the output map is not part of it)."""
        parts = (self.system, self.dynamics, self.terminal, self.basis, self.timepts,
                 self.integral_cost_expr, self.terminal_cost_expr, self.input_bounds,
                 self.constraint_exprs, self.name)
        return hashlib.sha256(pickle.dumps(parts)).hexdigest()

    def __getstate__(self):
        # the content key travels with the agent (it names its built problem everywhere);
        # the lambdified dynamics do not pickle and are rebuilt on demand
        state = dict(self.__dict__)
        state.pop("_f", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    @cached_property
    def _f(self):
        z, zo, u = self.symbols
        return sympy.lambdify((z, zo, u), list(self.dynamics), modules="numpy")

    def dynamics_value(self, z, z_others, u) -> np.ndarray:
        """ż_i = f_i(z_i, z_{−i}, u_i) in numpy (columns: a trailing time axis), eq. (1)."""
        z = np.asarray(z, dtype=float)
        vals = self._f(z, np.asarray(z_others, dtype=float), np.asarray(u, dtype=float))
        return np.array([np.broadcast_to(v, z.shape[1:]) for v in vals], dtype=float)


@dataclass(frozen=True, eq=False)
class CoupledAgents:
    """N_a agents on a coupling graph, and the true coupled dynamics (eq. (2)).

    Parameters
    ----------
    agents : sequence of Agent
        May repeat one object for identical agents.
    upstream : sequence of sequence of int
        N_i^u for every agent (0-based; must contain i). Agent i's neighbour parameters are the
        states of ``upstream[i]`` without i, in increasing index.
    plant : callable, optional
        The true dynamics ``plant(t, z, u) -> ż`` of all agents, z and u agent-major. Default:
        the agents' own dynamics side by side (:meth:`plant_from_agents`). When given, the
        graph is checked against it by perturbation.
    """

    agents: tuple
    upstream: tuple
    plant: Callable | None = None

    def __post_init__(self):
        agents = tuple(self.agents)
        if not agents or not all(isinstance(a, Agent) for a in agents):
            raise TypeError("agents must be a non-empty sequence of Agent")
        object.__setattr__(self, "agents", agents)
        N = len(agents)
        try:
            ups_in = [tuple(int(j) for j in up) for up in self.upstream]
        except TypeError:
            raise TypeError(f"upstream must be a sequence of sequences of agent indices, got "
                            f"{self.upstream!r}") from None
        if len(ups_in) != N:
            raise ValueError(f"upstream must have one entry per agent ({N}), got {len(ups_in)}")
        ups = []
        for i, up in enumerate(ups_in):
            for j in up:
                if not 0 <= j < N:
                    raise ValueError(f"upstream[{i}] names unknown agent {j}; agents are "
                                     f"0..{N - 1}")
            if i not in up:
                raise ValueError(f"upstream[{i}] must contain agent {i} itself (Section II)")
            up = tuple(sorted(set(up)))
            a = agents[i]
            n_nb = sum(agents[j].n for j in up if j != i)
            if a.system.nparams != n_nb:
                raise ValueError(
                    f"agent {i} ({a.name!r}) reads nparams={a.system.nparams} neighbour states, "
                    f"but its upstream neighbours {tuple(j for j in up if j != i)} have {n_nb}")
            ups.append(up)
        object.__setattr__(self, "upstream", tuple(ups))
        if self.plant is None:
            object.__setattr__(self, "plant", AgentsPlant(agents, tuple(ups)))
        elif not callable(self.plant):
            raise TypeError("plant must be None or a callable plant(t, z, u) -> dz/dt")

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def downstream(self) -> tuple:
        """N_j^d = {i : j ∈ N_i^u} (Section II)."""
        return tuple(tuple(i for i, up in enumerate(self.upstream) if j in up)
                     for j in range(self.n_agents))

    def neighbours(self, i) -> tuple:
        """N_i^u without i, in the order of agent i's neighbour parameters."""
        return tuple(j for j in self.upstream[i] if j != i)

    @property
    def state_offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum([a.n for a in self.agents])]).astype(int)

    @property
    def input_offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum([a.m for a in self.agents])]).astype(int)

    @property
    def nstates(self) -> int:
        return int(self.state_offsets[-1])

    @property
    def ninputs(self) -> int:
        return int(self.input_offsets[-1])

    def verify_graph(self, z, rng_seed=0):
        """Raise if agent i's true dynamics read a state outside N_i^u (perturbation test)."""
        offs = self.state_offsets
        N = self.n_agents
        rng = np.random.default_rng(rng_seed)
        u = np.zeros(self.ninputs)
        owner = np.repeat(np.arange(N), np.diff(offs))
        reads = [set(up) for up in self.upstream]
        for _ in range(2):
            zz = np.asarray(z, dtype=float) + 0.1 * rng.normal(size=offs[-1])
            f0 = np.asarray(self.plant(0.0, zz, u), dtype=float)
            if f0.shape != zz.shape:
                raise ValueError(f"plant(t, z, u) must return shape {zz.shape}, got {f0.shape}")
            for j in range(N):
                dz = zz.copy()
                dz[offs[j]:offs[j + 1]] += 0.05 * (1 + rng.random(offs[j + 1] - offs[j]))
                df = np.asarray(self.plant(0.0, dz, u), dtype=float) - f0
                for i in np.unique(owner[np.abs(df) > 1e-12]):
                    if j not in reads[i]:
                        raise ValueError(
                            f"agent {i}'s dynamics read the state of agent {j}, but the graph "
                            f"omits it (upstream[{i}] = {self.upstream[i]}); add {j} to "
                            f"upstream[{i}]")


class AgentsPlant:
    """ż = f(z, u) of all agents from their own dynamics (eq. (2)), picklable.

    Agents that are the same object are evaluated together, their neighbours' states gathered
    by index: one vectorised call per distinct agent, so the cost grows with N only through
    the array sizes.
    """

    def __init__(self, agents, upstream):
        groups = {}
        for i, a in enumerate(agents):
            groups.setdefault(id(a), (a, []))[1].append(i)
        offs = np.concatenate([[0], np.cumsum([a.n for a in agents])]).astype(int)
        uoffs = np.concatenate([[0], np.cumsum([a.m for a in agents])]).astype(int)
        self.n = int(offs[-1])
        self.groups = []
        for a, idx in groups.values():
            zi = np.array([np.arange(offs[i], offs[i + 1]) for i in idx]).T      # (n, k)
            ui = np.array([np.arange(uoffs[i], uoffs[i + 1]) for i in idx]).T    # (m, k)
            nb = [np.concatenate([np.arange(offs[j], offs[j + 1])
                                  for j in upstream[i] if j != i] or [np.zeros(0, int)])
                  for i in idx]
            oi = np.array(nb, dtype=int).T.reshape(a.system.nparams, len(idx))
            self.groups.append((a, zi, oi, ui))

    def __call__(self, t, z, u):
        z = np.asarray(z, dtype=float)
        u = np.asarray(u(t) if callable(u) else u, dtype=float)
        out = np.empty_like(z)
        for a, zi, oi, ui in self.groups:
            out[zi] = a.dynamics_value(z[zi], z[oi], u[ui])
        return out
