"""Differentially flat systems and exact pointwise derivatives (layer 2).

A system is *flat* when its states and inputs are functions of flat outputs and finitely many of
their derivatives (the *flag*). Dunbar (CDC 2006), Section V, uses this for the walking-robot
oscillators: θ_i is the flat output and the input follows from the dynamics,
u_i = θ̈_i − f_i(θ, θ̇), so the optimiser only chooses the spline coefficients of θ_i.

Users write the maps from the flag to states and inputs as ordinary math: functions that are
called once with :mod:`sympy` symbols (so ``+ - * / **`` work as usual, and ``sympy.sin`` etc.
for transcendental functions), or the expressions themselves in the symbols of
:func:`flag_symbols` and :func:`parameter_symbols`. ntgpy then differentiates them exactly.

Why SymPy and generated code (rather than automatic differentiation or CasADi): the maps are
small closed-form expressions evaluated at ~100 timepts at once; symbolic derivatives give the
exact sparsity pattern (which flag entries each function reads, which second derivatives
vanish) once, at build time. :class:`PointwiseMap` then has routines that fill preallocated
``(n, T)`` arrays with common subexpressions shared, built by :mod:`ntgpy.codegen`: in C,
compiled, when a C compiler works (15-27x faster than numpy on the paper's maps, where
numpy's per-operation overhead dominates), else in numpy; ``NTGPY_CODEGEN=numpy|c|auto``
chooses. The build is cached on the expressions *before* any symbolic work, so rebuilding a
map (a second run, unpickling in a worker) loads the cache entry without differentiating;
on a miss the derivatives and common subexpressions are computed by symengine
(:mod:`ntgpy.codegen.symbolic`).

A map may also read *parameters*: known external trajectories evaluated at the timepts, such as
the neighbours' assumed trajectories ẑ_j of the distributed problem (eq. (3)). They enter as
numbers at evaluation time, so changing them never rebuilds anything.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import sympy

from .codegen.backend import resolve_codegen
from .codegen.pointwise import KeyedExpressions, grouped_routines, pointwise_routines
from .codegen.user_errors import symbolic_call_error

__all__ = ["FlatSystem", "PointwiseMap", "as_expressions", "flag_symbols", "parameter_symbols",
           "pointwise_maps"]
#: A map's attributes read from its routines on first use (a values-only build makes its
#: derivatives then): own name and the routines' name.
_DERIVED = (*((k, k) for k in ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2",
                                "linear", "constant_jacobian", "reads_params")),
            ("_jac", "jacobian"), ("_hess", "hessian"), ("_derivs", "derivatives"))


def as_expressions(name, value):
    """A list of SymPy expressions from a map's value (an expression, a sequence, a matrix).

    Parameters
    ----------
    name : str
        What ``value`` is, for the error message (``"states"``, ``"constraint 'u'"``).
    value : sympy.Expr, number, sequence, sympy.Matrix or numpy array

    Raises
    ------
    TypeError
        An entry that SymPy cannot convert to an expression.
    """
    if isinstance(value, (sympy.Basic, numbers.Number)):
        value = [value]
    elif isinstance(value, sympy.MatrixBase):
        value = list(value)
    elif isinstance(value, np.ndarray):
        value = list(value.ravel())
    try:
        exprs = [sympy.sympify(v) for v in value]
    except (TypeError, sympy.SympifyError) as exc:
        raise TypeError(
            f"{name} must return a SymPy expression or a sequence of them, got {value!r}") from exc
    return exprs


def _call_map(name, fn, flag, params, nderivs, nparams):
    """Call a user map on symbols, turning indexing and non-SymPy mistakes into clear errors."""
    try:
        return fn(flag, params)
    except IndexError as exc:
        raise ValueError(
            f"{name}(flag, params) indexed past what the system declares: the flag has "
            f"{len(nderivs)} output(s) with derivatives 0..{list(nderivs)} (nderivs) and there "
            f"are {nparams} parameter(s) (nparams); raise nderivs/nparams or fix the map "
            f"({exc})") from None
    except (TypeError, AttributeError) as exc:
        raise symbolic_call_error(f"{name}(flag, params)", exc) from None


def flag_symbols(nderivs, prefix="y"):
    """SymPy symbols for the flag of each flat output.

    Parameters
    ----------
    nderivs : sequence of int
        Highest derivative of each flat output that the maps read.
    prefix : str

    Returns
    -------
    list of tuple of sympy.Symbol
        ``flag[j][d]`` stands for the ``d``-th derivative of output ``j``.

    Examples
    --------
    >>> flag_symbols([2])
    [(y0_0, y0_1, y0_2)]
    """
    return [tuple(sympy.Symbol(f"{prefix}{j}_{d}", real=True) for d in range(r + 1))
            for j, r in enumerate(nderivs)]


def parameter_symbols(nparams, prefix="p"):
    """SymPy symbols ``p0, p1, ...`` of the parameters of a :class:`FlatSystem` (real).

    Examples
    --------
    >>> parameter_symbols(2)
    (p0, p1)
    """
    return tuple(sympy.Symbol(f"{prefix}{k}", real=True) for k in range(nparams))


class PointwiseMap:
    """Vector function of the flag (and parameters) with exact derivatives, vectorised over time.

    Given expressions ``g_f(v, p)`` in flag variables ``v`` and parameters ``p``, this compiles
    three numpy routines evaluated at T points at once:

    * ``value(F, P)`` → ``(nfun, T)``,
    * ``jacobian(F, P)`` → ``(len(jac_fun), T)``: the structurally nonzero ``∂g_f/∂v``,
    * ``hessian(F, P)`` → ``(len(hess_fun), T)``: the structurally nonzero ``∂²g_f/∂v∂w``,
      ``v >= w`` (lower triangle),

    with ``F`` of shape ``(nvar, T)`` and ``P`` of shape ``(nparam, T)``. The structures are
    the integer arrays ``jac_fun, jac_var`` and ``hess_fun, hess_var, hess_var2``.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
    variables : sequence of sympy.Symbol
        The flag variables, in the order of the rows of ``F``.
    params : sequence of sympy.Symbol
        The parameters, in the order of the rows of ``P``.
    codegen : {None, "auto", "c", "numpy"}
        Back end of the routines (see :mod:`ntgpy.codegen.backend`): compiled C or
        generated numpy. None (default) reads ``$NTGPY_CODEGEN`` (default ``"auto"``: C when a
        compiler works, else numpy) each time the routines are built, including on unpickling.

    Attributes
    ----------
    backend : {"c", "numpy"}
        The back end in use ("auto" falls back to numpy with a warning on ``ntgpy.codegen``).
    cached : bool
        Whether this build loaded the routines from the cache (no symbolic work).
    jac_fun, jac_var, hess_fun, hess_var, hess_var2 : ndarray of intp
        The structures.
    linear, constant_jacobian, reads_params : ndarray of bool
        Per function: no second derivative; a Jacobian free of flag and parameters; reads a
        parameter.

    Examples
    --------
    >>> a, b = sympy.symbols("a b")
    >>> m = PointwiseMap([a**2 * b], [a, b], [])
    >>> F = np.array([[1.0, 2.0], [3.0, 4.0]])
    >>> m.value(F, np.zeros((0, 2)))
    array([[ 3., 16.]])
    >>> m.jacobian(F, np.zeros((0, 2)))   # d/da = 2ab, d/db = a**2
    array([[ 6., 16.],
           [ 1.,  4.]])
    """

    def __init__(self, exprs, variables, params=(), codegen=None):
        self._setup(exprs, variables, params, codegen)
        self._group = None
        self._build()

    def _setup(self, exprs, variables, params, codegen):
        resolve_codegen(codegen)  # checks the value
        self.codegen = codegen
        self.variables = tuple(variables)
        self.params = tuple(params)
        if isinstance(exprs, KeyedExpressions):   # composed by ntgpy from checked parts
            self.exprs = exprs                    # (built on first use: not on a cache hit)
            return
        self.exprs = tuple(sympy.sympify(e) for e in exprs)
        known = set(self.variables) | set(self.params)
        for k, e in enumerate(self.exprs):
            extra = e.free_symbols - known
            if extra:
                raise ValueError(
                    f"expression {k} ({e}) reads unknown symbols {sorted(map(str, extra))}; "
                    f"expected only flag variables {[str(v) for v in self.variables]} "
                    f"and parameters {[str(p) for p in self.params]}")

    def _build(self, routines=None):
        # Cached on the expressions before any symbolic work (ntgpy.codegen.pointwise): a
        # rebuild of the same map (a second run, unpickling in a worker) only loads the entry.
        # A map built with others (pointwise_maps) rebuilds their shared entry.
        if routines is not None:
            r = routines
        elif self._group is not None:
            specs, k, values = self._group
            r = grouped_routines(specs, self.codegen, values)[k]
        else:
            r = pointwise_routines(self.exprs, self.variables, self.params, self.codegen)
        self._routines, self.backend, self._value = r, r.backend, r.value

    def __getattr__(self, name):
        # The derivatives, from the routines (a values-only build: built on first use, kept)
        attr = dict(_DERIVED).get(name)
        if attr is None or "_routines" not in self.__dict__:
            raise AttributeError(f"'PointwiseMap' object has no attribute {name!r}")
        self.__dict__[name] = value = getattr(self._routines, attr)
        return value

    @property
    def value_routine(self):
        """The raw values routine ``fn(F, P, out) -> out``, ``out`` from :meth:`buffers`.

        No shape checks beyond the back end's own (C: a fast entry for C-contiguous float64
        arrays of the right shapes, else a converting slow path); for the NLP's callbacks.
        """
        return self._value

    @property
    def derivatives_routine(self):
        """The raw routine ``fn(F, P, jout, hout) -> (jout, hout)``: Jacobian and Hessian rows
        at one point, sharing subexpressions (IPOPT asks for both at the same point)."""
        return self._derivs

    @property
    def cached(self):
        """Whether the routines were loaded from the cache (no symbolic work at this build)."""
        return self._routines.cached

    @property
    def nfun(self):
        return len(self.exprs)

    def __getstate__(self):
        # Generated functions do not pickle; the expressions do. Rebuild on unpickling (a cache
        # hit) so that maps can be sent to worker processes (ProcessPoolExecutor, dask).
        return {k: self.__dict__[k] for k in ("codegen", "exprs", "variables", "params",
                                              "_group")}

    def __setstate__(self, state):
        self.__dict__.update({"_group": None, **state})
        self._build()

    def _check(self, F, P):
        F = np.asarray(F, dtype=float)
        if F.ndim != 2 or F.shape[0] != len(self.variables):
            raise ValueError(f"F must have shape ({len(self.variables)}, T), got {F.shape}")
        T = F.shape[1]
        if P is None:
            P = np.zeros((0, T))
        P = np.asarray(P, dtype=float)
        if P.shape != (len(self.params), T):
            raise ValueError(f"P must have shape ({len(self.params)}, {T}), got {P.shape}")
        return F, P

    def buffers(self, T):
        """Output arrays ``(value, jacobian, hessian)`` for T points, constant rows filled.

        The generated routines skip rows whose expression is a constant, so buffers are made
        once and reused (the NLP keeps one set per solve).
        """
        return tuple(fn.new_buffer(T) for fn in (self._value, self._jac, self._hess))

    def value(self, F, P=None):
        """Values ``g_f`` at each point, shape ``(nfun, T)``."""
        F, P = self._check(F, P)
        return self._value(F, P, self._value.new_buffer(F.shape[1]))

    def jacobian(self, F, P=None):
        """Structurally nonzero first derivatives, shape ``(len(jac_fun), T)``."""
        F, P = self._check(F, P)
        return self._jac(F, P, self._jac.new_buffer(F.shape[1]))

    def hessian(self, F, P=None):
        """Structurally nonzero second derivatives (lower triangle), ``(len(hess_fun), T)``."""
        F, P = self._check(F, P)
        return self._hess(F, P, self._hess.new_buffer(F.shape[1]))


def pointwise_maps(specs: Sequence[tuple], codegen: str | None = None,
                   systems: Sequence[FlatSystem] = ()) -> list[PointwiseMap]:
    """Several :class:`PointwiseMap` built at once, their routines in one cached library.

    ``[PointwiseMap(e, v, p, codegen) for e, v, p in specs]`` with one cache entry and, for
    C, one compiler run on a miss and one library load on a hit
    (:func:`ntgpy.codegen.pointwise.grouped_routines`): a problem's locations, or the agent
    types of a coupled system, are a handful of small maps, and a compiler start costs about
    as much as compiling one of them. A map unpickled rebuilds the shared entry (a hit).

    Parameters
    ----------
    specs : sequence of (exprs, variables, params)
        The arguments of each :class:`PointwiseMap`.
    codegen : {None, "auto", "c", "numpy"}
        As for :class:`PointwiseMap`.
    systems : sequence of FlatSystem
        Systems whose :attr:`FlatSystem.maps` are built here too, values only, in the same
        library, when not built yet and of the same ``codegen`` (others, and subclasses with
        maps of their own, are left alone).

    Returns
    -------
    list of PointwiseMap
        In the order of ``specs``.
    """
    todo = []
    for k, s in enumerate(systems):
        if not isinstance(s, FlatSystem):
            raise TypeError(f"systems[{k}] must be a FlatSystem, got {type(s).__name__}")
        if (type(s).maps is FlatSystem.maps   # not a subclass with maps of its own
                and s.__dict__.get("_maps") is None and s.codegen == codegen
                and s not in todo):
            todo.append(s)
    return _grouped_maps(specs, codegen, todo)


def _grouped_maps(specs, codegen, todo):
    """:func:`pointwise_maps` of ``specs``, the maps of the systems ``todo`` (values only) set."""
    maps = []
    for k, spec in enumerate(list(specs) + [s.maps_spec for s in todo]):
        try:
            exprs, variables, params = spec
        except (TypeError, ValueError):
            raise ValueError(f"specs[{k}] must be (exprs, variables, params), got "
                             f"{spec!r}") from None
        maps.append(PointwiseMap.__new__(PointwiseMap))
        maps[-1]._setup(exprs, variables, params, codegen)
    group = tuple((m.exprs, m.variables, m.params) for m in maps)
    values = tuple(range(len(maps) - len(todo), len(maps)))   # the systems' maps
    for k, (m, r) in enumerate(zip(maps, grouped_routines(group, codegen, values))):
        m._group = (group, k, values)
        m._build(r)
    for s, m in zip(todo, maps[len(maps) - len(todo):]):
        object.__setattr__(s, "_maps", m)
    return maps[:len(maps) - len(todo)]


@dataclass(frozen=True, eq=False)
class FlatSystem:
    """A differentially flat system: states and inputs as functions of the flag.

    Parameters
    ----------
    states, inputs : callable or sequence of sympy.Expr
        Either ``states(flag, params)`` and ``inputs(flag, params)``, each returning a sequence
        of expressions, where ``flag[j][d]`` is the ``d``-th derivative of flat output ``j`` (a
        SymPy symbol, :func:`flag_symbols`) and ``params`` the tuple of parameter symbols
        (:func:`parameter_symbols`); they are called once, at construction. Or the expressions
        themselves, in those symbols. After construction both hold tuples of expressions, so
        ``dataclasses.replace(system, nparams=system.nparams + 2)`` gives the same maps with
        two more (unread) parameters.
    nderivs : int or sequence of int
        Highest derivative of each flat output that the maps read (2 for a second-order
        mechanical system). One int applies to every output.
    noutputs : int
        Number of flat outputs (inferred from ``nderivs`` when that is a sequence).
    nparams : int
        Number of external parameter trajectories the maps read (default 0).
    name : str
    state_names, input_names, output_names, param_names : sequence of str, optional
        Default ``x[k]``, ``u[k]``, ``y[k]``, ``p[k]``; default names follow a changed count
        under :func:`dataclasses.replace`, given names must then be given again.
    codegen : {None, "auto", "c", "numpy"}
        Back end of the maps' routines (:func:`ntgpy.codegen.routine_generator`).

    Attributes
    ----------
    flag : tuple of tuple of sympy.Symbol
    param_symbols, flag_variables : tuple of sympy.Symbol
    maps : PointwiseMap
        The states followed by the inputs, with exact derivatives in the flag. Its values are
        built on first use, or with an optimal control problem's maps in its one library
        (:func:`pointwise_maps` with ``systems``), its derivatives on first use of them.
    nstates, ninputs, noutputs, nparams, nflag : int
    nderivs : tuple of int
    backend : {"c", "numpy"}
        The back end of ``maps`` in use.

    Examples
    --------
    A Van der Pol oscillator θ̈ = μ(1 − θ²)θ̇ − θ + u with θ the flat output:

    >>> vdp = FlatSystem(
    ...     states=lambda y, p: [y[0][0], y[0][1]],
    ...     inputs=lambda y, p: [y[0][2] - (0.5 * (1 - y[0][0]**2) * y[0][1] - y[0][0])],
    ...     nderivs=2)
    >>> vdp.nstates, vdp.ninputs
    (2, 1)
    >>> F = np.array([[1.0], [0.0], [2.0]])     # θ = 1, θ̇ = 0, θ̈ = 2
    >>> vdp.inputs_from_flag(F)
    array([[3.]])
    >>> import dataclasses
    >>> dataclasses.replace(vdp, nparams=2).nparams
    2
    """

    states: object
    inputs: object
    nderivs: object = 2
    noutputs: int | None = None
    nparams: int = 0
    name: str = "flatsys"
    state_names: tuple | None = None
    input_names: tuple | None = None
    output_names: tuple | None = None
    param_names: tuple | None = None
    codegen: str | None = None
    flag: tuple = field(init=False, repr=False)
    param_symbols: tuple = field(init=False, repr=False)
    flag_variables: tuple = field(init=False, repr=False)

    def __post_init__(self):
        set_ = object.__setattr__
        nderivs = _check_nderivs(self.nderivs, self.noutputs)
        if (isinstance(self.nparams, bool) or not isinstance(self.nparams, numbers.Integral)
                or self.nparams < 0):
            raise ValueError(f"nparams must be a non-negative integer, got {self.nparams!r}")
        set_(self, "nderivs", nderivs)
        set_(self, "noutputs", len(nderivs))
        set_(self, "nparams", int(self.nparams))
        flag = tuple(flag_symbols(nderivs))
        params = parameter_symbols(self.nparams)
        set_(self, "flag", flag)
        set_(self, "param_symbols", params)
        set_(self, "flag_variables", tuple(s for out in flag for s in out))
        known = set(self.flag_variables) | set(params)
        for label in ("states", "inputs"):
            value = getattr(self, label)
            if callable(value):
                value = _call_map(label, value, flag, params, nderivs, self.nparams)
            elif isinstance(value, (str, bytes)) or not _is_expression_sequence(value):
                raise TypeError(f"{label} must be a callable (flag, params) -> expressions or a "
                                f"sequence of SymPy expressions, got {value!r}")
            exprs = tuple(as_expressions(label, value))
            for e in exprs:
                extra = e.free_symbols - known
                if extra:
                    raise ValueError(
                        f"{label} reads symbols {sorted(map(str, extra))} that are neither flag "
                        f"entries nor parameters (nderivs={nderivs}, nparams={self.nparams})")
            set_(self, label, exprs)
        for attr, n, prefix in (("state_names", len(self.states), "x"),
                                ("input_names", len(self.inputs), "u"),
                                ("output_names", len(nderivs), "y"),
                                ("param_names", self.nparams, "p")):
            names = getattr(self, attr)
            if names is None or _default_names(prefix, names):
                names = _default_names(prefix, n)
            names = tuple(names)
            if len(names) != n:
                raise ValueError(f"{attr} must have {n} entries, got {len(names)}")
            set_(self, attr, names)

    @property
    def maps(self) -> PointwiseMap:
        """The states followed by the inputs as a :class:`PointwiseMap` (built on first use;
        the values only, the derivatives on first use of them)."""
        if self.__dict__.get("_maps") is None:
            _grouped_maps((), self.codegen, [self])
        return self.__dict__["_maps"]

    @property
    def maps_spec(self) -> tuple[tuple, tuple, tuple]:
        """``(exprs, variables, params)`` of :attr:`maps`: states and inputs, flag, params."""
        states, inputs = cast(tuple, self.states), cast(tuple, self.inputs)
        return states + inputs, self.flag_variables, self.param_symbols

    state_exprs = property(lambda self: self.states, doc="The states' expressions (``states``).")
    input_exprs = property(lambda self: self.inputs, doc="The inputs' expressions (``inputs``).")
    nstates = property(lambda self: len(self.states))
    ninputs = property(lambda self: len(self.inputs))
    nflag = property(lambda self: len(self.flag_variables))
    backend = property(lambda self: self.maps.backend)

    @property
    def flag_index(self):
        """Pairs ``(output, derivative)`` of each flag variable, in row order of ``F``."""
        return [(j, d) for j, r in enumerate(self.nderivs) for d in range(r + 1)]

    def states_from_flag(self, F, P=None):
        """States at each point from the flag ``F`` (``(nflag, T)``): shape ``(nstates, T)``."""
        return self.maps.value(F, P)[: self.nstates]

    def inputs_from_flag(self, F, P=None):
        """Inputs at each point from the flag ``F`` (``(nflag, T)``): shape ``(ninputs, T)``."""
        return self.maps.value(F, P)[self.nstates:]

    def __repr__(self):
        return (f"FlatSystem(name={self.name!r}, noutputs={self.noutputs}, "
                f"nderivs={self.nderivs}, nstates={self.nstates}, ninputs={self.ninputs}, "
                f"nparams={self.nparams})")


def _check_nderivs(nderivs, noutputs):
    """``nderivs`` as a tuple of non-negative ints, one per output (``noutputs`` checked)."""
    if isinstance(nderivs, numbers.Integral) and not isinstance(nderivs, bool):
        nout = 1 if noutputs is None else noutputs
        if isinstance(nout, bool) or not isinstance(nout, numbers.Integral) or nout < 1:
            raise ValueError(f"noutputs must be a positive integer, got {noutputs!r}")
        out = (int(nderivs),) * int(nout)
    else:
        try:
            out = tuple(nderivs)
        except TypeError:
            raise TypeError(
                f"nderivs must be an int or a sequence of ints, got {nderivs!r}") from None
        if not out or not all(isinstance(r, numbers.Integral) and not isinstance(r, bool)
                              for r in out):
            raise TypeError(f"nderivs must be an int or a sequence of ints, got {nderivs!r}")
        out = tuple(int(r) for r in out)
        if noutputs is not None and noutputs != len(out):
            raise ValueError(f"noutputs={noutputs} does not match len(nderivs)={len(out)}")
    if any(r < 0 for r in out):
        raise ValueError(f"nderivs must be >= 0, got {out}")
    return out


def _default_names(prefix, n_or_names):
    """The default names ``prefix[k]`` for ``n`` entries; given names: whether they are those."""
    if isinstance(n_or_names, int):
        return tuple(f"{prefix}[{k}]" for k in range(n_or_names))
    names = tuple(n_or_names)
    return names == _default_names(prefix, len(names))


def _is_expression_sequence(value):
    return isinstance(value, (sympy.Basic, sympy.MatrixBase, np.ndarray, list, tuple))
