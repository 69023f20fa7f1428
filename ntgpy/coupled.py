"""Coupled agents as one flat system: the maps of a few agent types, stacked (layer 2).

A centralized problem of N coupled agents (Dunbar, CDC 2006, Section V; eq. (1):
ż_i = f_i(z_i, z_{-i}, u_i)) has maps that are the agents' maps side by side. So
:class:`CoupledFlatSystem` keeps one :class:`ntgpy.flat.FlatSystem` per agent *type* and
index arrays (each agent's own flag entries and its neighbours'); its maps, and the
problem's (:func:`location_map`, used by :class:`ntgpy.ocp.OptimalControlProblem`), are
:class:`ntgpy.codegen.stacked.StackedMap` objects: code generated once per type, evaluated
across all agents of the type. Building grows with the number of types, evaluating linearly
with N.
"""

from __future__ import annotations

import hashlib
import numbers
from functools import partial
from pathlib import Path

import numpy as np
import sympy

from .codegen.pointwise import KeyedExpressions, canonical_key
from .codegen.stacked import StackedGroup, StackedMap
from .flat import FlatSystem, flag_symbols, parameter_symbols

__all__ = ["CoupledFlatSystem", "global_expressions", "local_symbols", "location_map",
           "location_specs", "MONOLITHIC_MAX_AGENTS",
           "per_type"]


class CoupledFlatSystem(FlatSystem):
    """N coupled agents of a few types as one flat system (a centralized problem's system).

    Each agent is an instance of one of ``types``: a :class:`FlatSystem` whose flat outputs are
    the agent's own ``own_outputs`` outputs followed by its neighbours' own outputs (in the
    order of ``neighbours[a]``), and whose states and inputs are the agent's own. So a type's
    maps read its neighbours' flag entries as flag, as the dynamics of coupled agents do
    (Dunbar, CDC 2006, eq. (1): ż_i = f_i(z_i, z_{-i}, u_i)). The coupled system's flat outputs,
    states and inputs are the agents' own, agent after agent.

    Its maps are a :class:`ntgpy.codegen.stacked.StackedMap`: the generated code of each
    *type* (one build per type, cached), evaluated across all agents of the type with their
    neighbours' flag entries gathered by index; so building grows with the number of types
    and evaluating linearly with N. :class:`ntgpy.ocp.OptimalControlProblem` builds the
    centralized problem on it with costs summed over agents (Σ_i J_i) and constraints per
    agent. A :class:`FlatSystem` of the global flag (its ``states`` and ``inputs`` are built
    on request, O(N) SymPy); it is not a dataclass of its own, so ``dataclasses.replace``
    does not apply.

    Parameters
    ----------
    types : sequence of FlatSystem
    agent_types : sequence of int
        The type (index into ``types``) of each agent.
    neighbours : sequence of sequence of int
        Each agent's neighbours (agent indices, distinct, not the agent itself).
    own_outputs : int or sequence of int
        Own flat outputs of each type (the first ones of its system); default 1.
    nparams : int
        Parameters of the coupled system (rows of ``P``).
    param_index : sequence of sequence of int, optional
        Per agent, the coupled system's parameter read as each parameter of its type.
        Default: a type's parameter k is the coupled system's parameter k.
    name : str

    Attributes
    ----------
    noutputs, nstates, ninputs, nflag, nparams : int
    nderivs : tuple of int
        Per global flat output (its type's).
    flag, flag_variables, param_symbols :
        As :class:`FlatSystem`'s, global.
    members : tuple of ndarray
        The agents of each type.
    variable_index, parameter_index : tuple of ndarray (n_τ, ·)
        Per type: the global flag row of each member's local flag variable, the global
        parameter of each member's local parameter.
    state_offsets, input_offsets : ndarray (N,)
        First global state and input of each agent.
    maps : StackedMap
        The states followed by the inputs, with exact derivatives in the flag.

    Examples
    --------
    Two masses, ÿ_a = u_a + (y_b − y_a) (a spring between them):

    >>> mass = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]],
    ...                   inputs=lambda y, p: [y[0][2] - (y[1][0] - y[0][0])],
    ...                   nderivs=(2, 0))
    >>> pair = CoupledFlatSystem([mass], [0, 0], [[1], [0]])
    >>> pair.noutputs, pair.nstates, pair.ninputs
    (2, 4, 2)
    >>> F = np.array([[1.0], [0.0], [0.0], [3.0], [0.0], [0.0]])   # y_0 = 1, y_1 = 3
    >>> pair.inputs_from_flag(F).ravel().tolist()
    [-2.0, 2.0]
    """

    types: tuple
    members: tuple
    variable_index: tuple
    parameter_index: tuple
    _function_index: tuple

    def __init__(self, types, agent_types, neighbours, own_outputs=1, nparams=0,
                 param_index=None, name="coupled"):
        set_ = object.__setattr__
        set_(self, "name", str(name))
        set_(self, "codegen", None)
        types = tuple(types)
        if not types or not all(isinstance(t, FlatSystem) for t in types):
            raise TypeError(f"types must be a non-empty sequence of FlatSystem, got {types!r}")
        kinds = tuple(int(k) for k in agent_types)
        n = len(kinds)
        if n < 1 or min(kinds) < 0 or max(kinds) >= len(types):
            raise ValueError(f"agent_types must be type indices 0..{len(types) - 1}, got "
                             f"{kinds[:20]}")
        own = (tuple(own_outputs) if np.ndim(own_outputs) else (int(own_outputs),) * len(types))
        if len(own) != len(types) or any(not 1 <= o <= t.noutputs for o, t in zip(own, types)):
            raise ValueError(f"own_outputs must be, per type, between 1 and its noutputs, "
                             f"got {own}")
        nbrs = tuple(tuple(int(b) for b in nb) for nb in neighbours)
        if len(nbrs) != n:
            raise ValueError(f"neighbours must have one entry per agent ({n}), got {len(nbrs)}")
        if isinstance(nparams, bool) or not isinstance(nparams, numbers.Integral) or nparams < 0:
            raise ValueError(f"nparams must be a non-negative integer, got {nparams!r}")
        # global flat outputs, agent after agent: agent a's own outputs
        nd = [types[k].nderivs[:own[k]] for k in kinds]
        out_off = np.concatenate([[0], np.cumsum([len(d) for d in nd])])
        nderivs = tuple(r for d in nd for r in d)
        var_off = np.concatenate([[0], np.cumsum([r + 1 for r in nderivs])])
        pidx = param_index
        if pidx is not None and len(pidx) != n:
            raise ValueError(f"param_index must have one entry per agent ({n}), got {len(pidx)}")
        rows_v, rows_p = [[] for _ in types], [[] for _ in types]
        for a, (k, nb) in enumerate(zip(kinds, nbrs)):
            t = types[k]
            if a in nb or len(set(nb)) != len(nb) or any(not 0 <= b < n for b in nb):
                raise ValueError(f"neighbours[{a}] must be distinct agents other than {a}, "
                                 f"got {nb}")
            slots = [(a, j) for j in range(own[k])] + [
                (b, j) for b in nb for j in range(own[kinds[b]])]
            if len(slots) != t.noutputs:
                raise ValueError(f"agent {a}: its type {k} has {t.noutputs} flat outputs, its "
                                 f"own {own[k]} and its neighbours' {len(slots) - own[k]}")
            row = []
            for (b, j), r in zip(slots, t.nderivs):
                if r > types[kinds[b]].nderivs[j]:
                    raise ValueError(f"agent {a} reads derivative {r} of agent {b}'s output "
                                     f"{j}, which has derivatives up to "
                                     f"{types[kinds[b]].nderivs[j]}")
                row.extend(var_off[out_off[b] + j] + np.arange(r + 1))
            rows_v[k].append(row)
            p = range(t.nparams) if pidx is None else tuple(pidx[a])
            if len(p) != t.nparams or any(not 0 <= q < nparams for q in p):
                raise ValueError(f"agent {a}: its type reads {t.nparams} parameter(s); "
                                 f"param_index must give as many of 0..{nparams - 1}, "
                                 f"got {tuple(p)}")
            rows_p[k].append(list(p))
        members = tuple(np.flatnonzero(np.array(kinds) == k) for k in range(len(types)))
        vidx = tuple(np.array(r, dtype=np.intp).reshape(len(r), t.nflag)
                     for r, t in zip(rows_v, types))
        pind = tuple(np.array(r, dtype=np.intp).reshape(len(r), t.nparams)
                     for r, t in zip(rows_p, types))
        st_off = np.concatenate([[0], np.cumsum([types[k].nstates for k in kinds])])
        in_off = np.concatenate([[0], np.cumsum([types[k].ninputs for k in kinds])])
        for f, v in (("types", types), ("agent_types", kinds), ("neighbours", nbrs),
                     ("own_outputs", own), ("nparams", int(nparams)),
                     ("nderivs", nderivs), ("noutputs", len(nderivs)), ("members", members),
                     ("variable_index", vidx), ("parameter_index", pind),
                     ("state_offsets", st_off[:-1]), ("input_offsets", in_off[:-1]),
                     ("_counts", (int(st_off[-1]), int(in_off[-1]))),
                     ("flag", tuple(flag_symbols(nderivs))),
                     ("param_symbols", parameter_symbols(int(nparams)))):
            set_(self, f, v)
        set_(self, "flag_variables", tuple(s for o in self.flag for s in o))
        for attr, cnt, prefix in (("state_names", self.nstates, "x"),
                                  ("input_names", self.ninputs, "u"),
                                  ("param_names", self.nparams, "p")):
            # the types' names with the agent's index (x[k] where a type has default names)
            names = [f"{nm}{a}" for a, k in enumerate(kinds)
                     for nm in getattr(types[k], attr)] if attr != "param_names" else []
            default = any(nm.startswith(f"{prefix}[") for t in types
                          for nm in getattr(t, attr))
            set_(self, attr, tuple(names) if names and not default else
                 tuple(f"{prefix}[{k}]" for k in range(cnt)))
        set_(self, "output_names", tuple(f"{t.output_names[j]}{a}" for a, k in enumerate(kinds)
                                         for t in [types[k]] for j in range(own[k])))
        set_(self, "_function_index", tuple(
            np.hstack([st_off[m][:, None] + np.arange(t.nstates),
                       st_off[-1] + in_off[m][:, None] + np.arange(t.ninputs)])
            for t, m in zip(types, members)))

    @property
    def maps(self) -> StackedMap:  # type: ignore[override]  # the agents' maps side by side
        """The states and inputs of all agents, a :class:`StackedMap` of the types' maps
        (built on first use; the types' maps possibly with a problem's, one library)."""
        m = self.__dict__.get("_maps")
        if m is None:
            groups = [StackedGroup(t.maps, self.variable_index[k], self.parameter_index[k],
                                   self._function_index[k])
                      for k, t in enumerate(self.types) if self.members[k].size]
            m = StackedMap(groups, self.flag_variables, self.param_symbols,
                           self.nstates + self.ninputs)
            object.__setattr__(self, "_maps", m)
        return m

    nstates = property(lambda self: self._counts[0])
    ninputs = property(lambda self: self._counts[1])
    states = property(lambda self: self.state_exprs, doc="The states' expressions (O(N) SymPy).")
    inputs = property(lambda self: self.input_exprs, doc="The inputs' expressions (O(N) SymPy).")

    def member(self, a):
        """``(type, position)`` of agent ``a``: its row in ``members``, ``variable_index`` and
        ``parameter_index`` of its type."""
        k = self.agent_types[a]
        return k, int(np.searchsorted(self.members[k], a))

    def _global_exprs(self, attr):
        out = []
        for a, k in enumerate(self.agent_types):
            t, i = self.types[k], self.member(a)[1]
            sub = dict(zip(t.flag_variables,
                           [self.flag_variables[v] for v in self.variable_index[k][i]]))
            sub.update(zip(t.param_symbols,
                           [self.param_symbols[q] for q in self.parameter_index[k][i]]))
            out.extend(e.xreplace(sub) for e in getattr(t, attr))
        return tuple(out)

    @property
    def state_exprs(self):
        """The states as expressions of the global flag (built on each call: O(N) SymPy)."""
        return self._global_exprs("states")

    @property
    def input_exprs(self):
        """The inputs as expressions of the global flag (built on each call: O(N) SymPy)."""
        return self._global_exprs("inputs")

    def __repr__(self):
        return (f"CoupledFlatSystem(name={self.name!r}, agents={len(self.agent_types)}, "
                f"types={len(self.types)}, noutputs={self.noutputs}, nstates={self.nstates}, "
                f"ninputs={self.ninputs}, nparams={self.nparams})")


def location_map(system, maps, has_cost, counts, symbols, plain, states, inputs):
    """The :class:`StackedMap` of one location of a problem on a coupled system, and a
    callable giving its cost and constraints in the global symbols (:func:`global_expressions`,
    O(N) SymPy: left to when they are read).

    Parameters
    ----------
    system : CoupledFlatSystem
    maps : sequence of PointwiseMap
        Per type with agents, in order: the map of its cost (when ``has_cost[k]``), then its
        constraints' functions, on its own flag. The caller builds them
        (:func:`ntgpy.flat.pointwise_maps`: one library for all locations and types).
    has_cost : sequence of bool
        Per type.
    counts : sequence of ndarray (N,)
        Per constraint: its functions of each agent.
    symbols, plain, states, inputs :
        As :func:`global_expressions`.

    Returns
    -------
    StackedMap, callable
        Function 0 is the cost, the sum over agents (when any type has one), then each
        constraint's functions agent after agent.
    """
    s = system
    nf0 = int(any(has_cost))
    starts = nf0 + np.concatenate([[0], np.cumsum([int(c.sum()) for c in counts])])
    groups, built = [], iter(maps)
    for k, m in enumerate(s.members):
        if not m.size:
            continue
        cols = [np.zeros((m.size, 1), np.intp)] if has_cost[k] else []
        for first, cnt in zip(starts, counts):
            at = first + np.concatenate([[0], np.cumsum(cnt)])[m]
            cols.append(at[:, None] + np.arange(cnt[m[0]]))
        fi = np.hstack(cols) if cols else np.zeros((m.size, 0), np.intp)
        groups.append(StackedGroup(next(built), s.variable_index[k], s.parameter_index[k], fi))
    return (StackedMap(groups, s.flag_variables, s.param_symbols, int(starts[-1])),
            partial(global_expressions, s, symbols, plain, states, inputs))


def local_symbols(system):
    """Plain symbols ``(x, u, p)`` of an agent type's states, inputs and parameters."""
    return (tuple(sympy.Symbol(f"x_{k}", real=True) for k in range(system.nstates)),
            tuple(sympy.Symbol(f"u_{k}", real=True) for k in range(system.ninputs)),
            system.param_symbols)


def per_type(label, value, ntypes, optional=False):
    """One callable per agent type: ``value`` for every type, or a sequence of ``ntypes``
    (None allowed when ``optional``)."""
    if value is None and optional:
        return [None] * ntypes
    if callable(value):
        return [value] * ntypes
    if isinstance(value, (list, tuple)) and len(value) == ntypes and all(
            callable(v) or (optional and v is None) for v in value):
        return list(value)
    raise TypeError(f"{label} of a CoupledFlatSystem must be a callable (x, u, p) or a "
                    f"sequence of {ntypes} (one per agent type), got {value!r}")


def global_expressions(system, symbols, plain, states, inputs):
    """A location's cost (the sum over agents) and constraints (agent after agent) in the
    global plain symbols ``states``, ``inputs`` and the system's parameters, from each type's
    ``plain = [cost (a sequence of one expression) or None, each constraint's functions...]``
    in its ``symbols`` (:func:`local_symbols`)."""
    s = system
    terms, cons = [], [[] for _ in plain[0][1:]]
    for a, k in enumerate(s.agent_types):
        x, u, _ = symbols[k]
        i = s.member(a)[1]
        s0, u0 = s.state_offsets[a], s.input_offsets[a]
        sub = dict(zip(x, states[s0:s0 + len(x)]))
        sub.update(zip(u, inputs[u0:u0 + len(u)]))
        sub.update(zip(s.types[k].param_symbols,
                       [s.param_symbols[q] for q in s.parameter_index[k][i]]))
        if plain[k][0] is not None:
            terms.append(plain[k][0][0].xreplace(sub))
        for c, exprs in zip(cons, plain[k][1:]):
            c.extend(e.xreplace(sub) for e in exprs)
    return (sympy.Add(*terms) if terms else None), tuple(e for c in cons for e in c)


#: Coupled problems of at most this many agents get one monolithic map per location instead of
#: a :class:`StackedMap`, which pays one routine call and one index gather per agent type and
#: location. Measured on the chain (cold build / NLP callbacks per IPOPT iteration, monolithic
#: against stacked, load ~1.3): N = 3 0.39 / 0.22 ms against 0.43 / 0.37 ms; N = 10 0.88 s /
#: 0.81 ms against 0.59 s / 1.28 ms; N = 20 1.55 s / 2.7 ms against 0.63 s / 3.2 ms. The
#: monolithic build grows with N, the callbacks' gain shrinks; 10 keeps its build under 1 s.
MONOLITHIC_MAX_AGENTS = 10

#: This file's bytes, read once as it is imported (the code composing the monolithic maps, in
#: :func:`location_specs`'s key): the code that runs; reading it per location was 0.1 ms of the
#: paper's centralized warm build.
SOURCE: bytes = Path(__file__).read_bytes()


def location_specs(system, local, has_cost, counts, symbols, plain, states, inputs):
    """The map specs of one location of a problem on a coupled system, and
    ``finish(maps) -> (map, functions, has_cost)`` once they are built (``functions()``: the
    location's cost and constraints as written, :func:`global_expressions`).

    Up to :data:`MONOLITHIC_MAX_AGENTS` agents, one map of the global flag: each agent's
    expressions ``local[k]`` with its type's flag and parameters replaced by its global ones,
    the cost summed over agents, then each constraint's functions agent after agent (the rows
    of :func:`location_map`, which serves larger systems).

    Parameters
    ----------
    system : CoupledFlatSystem
    local : sequence of list
        Per type: its cost expression (when ``has_cost[k]``), then its constraints' functions,
        on its own flag.
    has_cost, counts, symbols, plain, states, inputs :
        As :func:`location_map` and :func:`global_expressions`.
    """
    s = system
    functions = partial(global_expressions, s, symbols, plain, states, inputs)
    if len(s.agent_types) > MONOLITHIC_MAX_AGENTS:
        specs = [(local[k], t.flag_variables, t.param_symbols) for k, t in enumerate(s.types)
                 if s.members[k].size]
        return specs, lambda maps: (location_map(s, maps, has_cost, counts, symbols, plain,
                                                 states, inputs)[0], functions, any(has_cost))
    sizes = [[len(fs) for fs in plain[k][1:]] for k in range(len(s.types))]
    for k, t in enumerate(s.types):   # what PointwiseMap checks of expressions it is given
        known = set(t.flag_variables) | set(t.param_symbols)
        for e in local[k]:
            extra = e.free_symbols - known
            if extra:
                raise ValueError(f"a cost or constraint of agent type {k} ({e}) reads unknown "
                                 f"symbols {sorted(map(str, extra))}; expected only its flag "
                                 f"and parameters")
    count = int(any(has_cost)) + sum(sum(sizes[k]) for k in s.agent_types)
    flat = KeyedExpressions(_monolithic_key(s, local, has_cost, sizes), count,
                            partial(_monolithic_expressions, s, local, has_cost, sizes))
    return ([(flat, s.flag_variables, s.param_symbols)],
            lambda maps: (maps[0], functions, any(has_cost)))


def _monolithic_key(s, local, has_cost, sizes):
    """Identifies :func:`_monolithic_expressions` of these arguments exactly: the types'
    expressions (their canonical text), the agents' types and index arrays, the counts, and
    the code composing them (this file's bytes, SymPy's version).

    One canonical text of all types' expressions, flag variables and parameters, one after
    the other, with each type's three lengths (so it splits one way only): the types share
    their flag symbols and many subtrees, written once (0.9 -> 0.5 ms for the paper's
    centralized problem's three locations)."""
    h = hashlib.sha256()
    h.update(SOURCE)
    parts = [sympy.__version__, repr(tuple(s.agent_types)), repr(list(has_cost)), repr(sizes),
             repr([(len(local[k]), len(t.flag_variables), len(t.param_symbols))
                   for k, t in enumerate(s.types)]),
             canonical_key([e for exprs in local for e in exprs],
                           [v for t in s.types for v in t.flag_variables],
                           [q for t in s.types for q in t.param_symbols])]
    for k in range(len(s.types)):
        for a in (s.variable_index[k], s.parameter_index[k]):
            parts.append(f"{a.dtype.str}{a.shape}{a.tobytes().hex()}")
    h.update("\0".join(parts).encode())
    return "monolithic:" + h.hexdigest()


def _monolithic_expressions(s, local, has_cost, sizes):
    """The monolithic map's expressions: each agent's ``local`` expressions with its type's
    flag and parameters replaced by its global ones; the cost summed over agents, then each
    constraint's functions agent after agent."""
    terms, cons = [], [[] for _ in sizes[0]]
    for a, k in enumerate(s.agent_types):
        t, i = s.types[k], s.member(a)[1]
        sub = dict(zip(t.flag_variables, [s.flag_variables[v] for v in s.variable_index[k][i]]))
        sub.update(zip(t.param_symbols, [s.param_symbols[q] for q in s.parameter_index[k][i]]))
        exprs = iter(local[k])
        if has_cost[k]:
            terms.append(next(exprs).xreplace(sub))
        for c, n in zip(cons, sizes[k]):
            c.extend(next(exprs).xreplace(sub) for _ in range(n))
    return ([sympy.Add(*terms)] if any(has_cost) else []) + [e for c in cons for e in c]
