"""One map over many agents: each agent type's routines run across all agents of the type (layer 2).

A coupled system of N agents (:class:`ntgpy.flat.CoupledFlatSystem`) has pointwise functions
that are the agents' own functions side by side: agent ``a`` of type ``τ`` evaluates the map
``g_τ(v, p)`` of its type on its own flag entries and its neighbours', gathered from the global
flag ``F`` (``(nvar, T)``) by an index array, and on its parameters gathered from ``P``. So
:class:`StackedMap` needs the generated code of *one* map per type (built and cached by
:func:`ntgpy.codegen.pointwise.pointwise_routines`: the build grows with the number of types,
not with N), and each evaluation runs a type's routine once on the ``(nv_τ, n_τ T)`` array of
all its agents side by side (vectorised; linear in N).

Layout (what :class:`ntgpy.nlp.Transcription` reads, as from a
:class:`ntgpy.flat.PointwiseMap`):

* values ``(nfun, T)``: global function ``f`` is the sum of the agents' local functions placed
  at ``f`` by ``fun_index`` -- one agent's function for a constraint row, every agent's for a
  cost that is a sum over agents (Σ_i J_i); the sum is one fixed sparse product;
* first derivatives: type after type, local pair after local pair, agent after agent (row
  ``offset_τ + k n_τ + a``): each type's routine writes straight into its rows, no copy. A
  global pair ``(f, v)`` may appear more than once (the cost's ``∂J_i/∂v`` of every agent ``i``
  reading ``v``); the chain rule sums them (:class:`ntgpy.nlp.Transcription` sums repeated
  entries);
* second derivatives likewise, lower triangle ``hess_var >= hess_var2`` in global indices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["StackedGroup", "StackedMap"]
#: Made on first use (:meth:`StackedMap._derivative_structure`), in this order.
_DERIVED = ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2", "linear",
            "constant_jacobian", "reads_params", "_jslices", "_hslices")


def _cat(parts):
    return np.concatenate(parts).astype(np.intp) if parts else np.zeros(0, np.intp)


def _index(name, value, rows, width, bound):
    a = np.asarray(value, dtype=np.intp).reshape(rows, width) if np.size(value) else \
        np.zeros((rows, width), dtype=np.intp)
    if a.size and (a.min() < 0 or a.max() >= bound):
        raise ValueError(f"{name} must index 0..{bound - 1}, got values in "
                         f"[{a.min()}, {a.max()}]")
    return a


@dataclass(frozen=True, eq=False)
class StackedGroup:
    """The agents of one type in a :class:`StackedMap`.

    Attributes
    ----------
    functions : ntgpy.flat.PointwiseMap
        The type's map ``g_τ(v, p)``, its local flag variables ``v`` and parameters ``p``.
    var_index : ndarray of intp (n, nv)
        Row of the global flag ``F`` of each agent's local variable ``v``.
    param_index : ndarray of intp (n, np)
        Row of the global parameters ``P`` of each agent's local parameter.
    fun_index : ndarray of intp (n, nfun)
        Global function each agent's local function adds to.
    """

    functions: object
    var_index: np.ndarray
    param_index: np.ndarray
    fun_index: np.ndarray

    @property
    def size(self):
        """Number of agents of the type."""
        return self.var_index.shape[0]


class StackedMap:
    """A pointwise map over a global flag, evaluated type by type across agents.

    Has the interface of :class:`ntgpy.flat.PointwiseMap` that the NLP reads (``variables``,
    ``params``, ``nfun``, the structures, ``linear``/``constant_jacobian``/``reads_params``,
    :meth:`buffers`, :attr:`value_routine`, :attr:`derivatives_routine`, :meth:`value`,
    :meth:`jacobian`, :meth:`hessian`), laid out as in the module docstring.

    Parameters
    ----------
    groups : sequence of StackedGroup
    variables, params : sequence of sympy.Symbol
        The global flag variables (rows of ``F``) and parameters (rows of ``P``).
    nfun : int
        Number of global functions; each must receive at least one local function.

    Examples
    --------
    Two agents ``g_a = y_a² + y_b`` (``b`` the other agent), one map:

    >>> import sympy
    >>> from ntgpy.flat import PointwiseMap
    >>> v, w = sympy.symbols("v w")
    >>> m = StackedMap([StackedGroup(PointwiseMap([v**2 + w], [v, w]), [[0, 1], [1, 0]],
    ...                              np.zeros((2, 0)), [[0], [1]])],
    ...                sympy.symbols("y0 y1"), (), 2)
    >>> m.value(np.array([[1.0, 2.0], [3.0, 4.0]])).tolist()
    [[4.0, 8.0], [10.0, 18.0]]
    """

    def __init__(self, groups, variables, params, nfun):
        self.groups = tuple(groups)
        self.variables, self.params = tuple(variables), tuple(params)
        self._nfun = int(nfun)
        nvar, npar = len(self.variables), len(self.params)
        fixed = []
        for k, g in enumerate(self.groups):
            if not isinstance(g, StackedGroup):
                raise TypeError(f"groups[{k}] must be a StackedGroup, got {type(g).__name__}")
            m, n = g.functions, np.shape(g.var_index)[0]
            fixed.append(StackedGroup(
                m, _index(f"groups[{k}].var_index", g.var_index, n, len(m.variables), nvar),
                _index(f"groups[{k}].param_index", g.param_index, n, len(m.params), npar),
                _index(f"groups[{k}].fun_index", g.fun_index, n, m.nfun, self._nfun)))
            vi = fixed[-1].var_index
            if any(np.unique(r).size != r.size for r in vi):
                raise ValueError(f"groups[{k}].var_index: an agent reads one global variable "
                                 f"twice")
        self.groups = tuple(fixed)
        self._structure()

    def _structure(self):
        vrows, self._vslices, qv = [], [], 0
        for g in self.groups:
            self._vslices.append(slice(qv, qv + g.functions.nfun * g.size))
            qv += g.functions.nfun * g.size
            vrows.append(g.fun_index.T.ravel())   # local function-major, agent-minor
        rows = _cat(vrows)
        if np.unique(rows).size != self._nfun:
            raise ValueError(f"every one of the nfun={self._nfun} functions must receive a "
                             f"local function; missing: "
                             f"{sorted(set(range(self._nfun)) - set(rows.tolist()))[:10]}")
        # values: global = S @ (local values stacked), a sum where agents share a function
        self._sum = sp.csr_array((np.ones(rows.size), (rows, np.arange(rows.size))),
                                 shape=(self._nfun, rows.size))
        self._nlocal = rows.size
        backends = {g.functions.backend for g in self.groups}
        self.backend = "c" if backends == {"c"} else "numpy"
        self.cached = all(g.functions.cached for g in self.groups)

    def __getattr__(self, name):
        # The derivatives' structure, made on first use (the types' maps may be values-only
        # builds, their derivatives built then: ntgpy.codegen.pointwise)
        if name not in _DERIVED or "groups" not in self.__dict__:
            raise AttributeError(f"'StackedMap' object has no attribute {name!r}")
        self._derivative_structure()
        return self.__dict__[name]

    def _derivative_structure(self):
        jf, jv, hf, hv, hw, jsl, hsl = [], [], [], [], [], [], []
        qj = qh = 0
        lin = np.ones(self._nfun, bool)
        cjac = np.ones(self._nfun, bool)
        rpar = np.zeros(self._nfun, bool)
        for g in self.groups:
            m, n = g.functions, g.size
            fi, vi = g.fun_index, g.var_index
            jf.append(fi[:, m.jac_fun].T.ravel())
            jv.append(vi[:, m.jac_var].T.ravel())
            hf.append(fi[:, m.hess_fun].T.ravel())
            a, b = vi[:, m.hess_var].T.ravel(), vi[:, m.hess_var2].T.ravel()
            hv.append(np.maximum(a, b))
            hw.append(np.minimum(a, b))
            jsl.append(slice(qj, qj + m.jac_fun.size * n))
            hsl.append(slice(qh, qh + m.hess_fun.size * n))
            qj, qh = qj + m.jac_fun.size * n, qh + m.hess_fun.size * n
            np.logical_and.at(lin, fi.ravel(), np.tile(m.linear, n))
            np.logical_and.at(cjac, fi.ravel(), np.tile(m.constant_jacobian, n))
            np.logical_or.at(rpar, fi.ravel(), np.tile(m.reads_params, n))
        self.__dict__.update(zip(_DERIVED, (
            _cat(jf), _cat(jv), _cat(hf), _cat(hv), _cat(hw), lin, cjac, rpar, jsl, hsl)))

    @property
    def nfun(self):
        return self._nfun

    def __getstate__(self):
        return {"groups": self.groups, "variables": self.variables, "params": self.params,
                "nfun": self._nfun}

    def __setstate__(self, state):
        self.__init__(state["groups"], state["variables"], state["params"], state["nfun"])

    def _gather(self, g, F, P, T):
        m, n = g.functions, g.size
        G = F.take(g.var_index.T.ravel(), axis=0).reshape(len(m.variables), n * T)
        Q = P.take(g.param_index.T.ravel(), axis=0).reshape(len(m.params), n * T)
        return G, Q

    def _value(self, F, P, out):
        T = F.shape[1]
        V = np.empty((self._nlocal, T))
        for g, vs in zip(self.groups, self._vslices):
            m = g.functions
            fn = m.value_routine
            vb = fn(*self._gather(g, F, P, T), fn.new_buffer(g.size * T))
            V[vs] = vb.reshape(-1, T)
        out[...] = self._sum @ V
        return out

    def _derivatives(self, F, P, jout, hout):
        T = F.shape[1]
        if not (jout.flags.c_contiguous and hout.flags.c_contiguous):
            raise ValueError("jout and hout must be C-contiguous (the routines write into "
                             "their rows)")
        for g, js, hs in zip(self.groups, self._jslices, self._hslices):
            if js.stop == js.start and hs.stop == hs.start:
                continue
            m, nT = g.functions, g.size * T
            jv = jout[js].reshape(-1, nT)
            hv = hout[hs].reshape(-1, nT)
            m.derivatives_routine(*self._gather(g, F, P, T), jv, hv)
        return jout, hout

    @property
    def value_routine(self):
        """``fn(F, P, out) -> out``, ``out`` of shape ``(nfun, T)``."""
        return self._value

    @property
    def derivatives_routine(self):
        """``fn(F, P, jout, hout) -> (jout, hout)``, C-contiguous buffers of :meth:`buffers`."""
        return self._derivatives

    def buffers(self, T):
        """Output arrays ``(value, jacobian, hessian)`` for T points, constant rows filled."""
        jb = np.empty((self.jac_fun.size, T))
        hb = np.empty((self.hess_fun.size, T))
        for g, js, hs in zip(self.groups, self._jslices, self._hslices):
            _, j, h = g.functions.buffers(g.size * T)
            jb[js] = j.reshape(-1, T)
            hb[hs] = h.reshape(-1, T)
        return np.zeros((self._nfun, T)), jb, hb

    def _check(self, F, P):
        F = np.ascontiguousarray(F, dtype=float)
        if F.ndim != 2 or F.shape[0] != len(self.variables):
            raise ValueError(f"F must have shape ({len(self.variables)}, T), got {F.shape}")
        P = np.zeros((0, F.shape[1])) if P is None else np.ascontiguousarray(P, dtype=float)
        if P.shape != (len(self.params), F.shape[1]):
            raise ValueError(f"P must have shape ({len(self.params)}, {F.shape[1]}), got "
                             f"{P.shape}")
        return F, P

    def value(self, F, P=None):
        """Values at each point, shape ``(nfun, T)``."""
        F, P = self._check(F, P)
        return self._value(F, P, np.empty((self._nfun, F.shape[1])))

    def derivatives(self, F, P=None):
        """First and second derivatives at each point (module docstring's layout)."""
        F, P = self._check(F, P)
        _, jb, hb = self.buffers(F.shape[1])
        return self._derivatives(F, P, jb, hb)

    def jacobian(self, F, P=None):
        """Structurally nonzero first derivatives, shape ``(len(jac_fun), T)``."""
        return self.derivatives(F, P)[0]

    def hessian(self, F, P=None):
        """Structurally nonzero second derivatives (lower triangle), ``(len(hess_fun), T)``."""
        return self.derivatives(F, P)[1]
