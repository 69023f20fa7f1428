"""Routines of a pointwise map and its exact derivatives, cached before any symbolic work (layer 2).

:func:`pointwise_routines` is the build behind :class:`ntgpy.flat.PointwiseMap`: from SymPy
expressions ``g_f(v, p)`` it makes four routines over ``(n, T)`` arrays (values; structurally
nonzero first derivatives; lower-triangle second derivatives; both derivatives sharing
subexpressions -- two generated routines, values and derivatives) and their sparsity
structure.

Cache key
    A canonical form of the user's expressions, the variables and the parameters (their trees
    with leaves in SymPy's ``srepr``: exact numbers, symbol names and assumptions, arguments
    in SymPy's canonical order) and the symbolic engine, computed *before* differentiation
    and ``cse``. An entry (:mod:`ntgpy.codegen.cache`) holds the structure arrays, the
    constant rows, the linearity flags and, for C, one library with the routines, or, for
    numpy, their sources. So a second build of the same map, in this or a new process
    (unpickling in a worker, the next run), loads the entry and does no symbolic work: no
    ``diff``, no ``cse``.

On a miss
    Derivatives and common subexpressions in symengine (:mod:`ntgpy.codegen.symbolic`), printed
    by the C or numpy printer, one compiler run for the four routines.

Values only
    A map whose values alone are read (a flat system's states and inputs, built with a
    problem's maps: :func:`ntgpy.flat.pointwise_maps`) can be built without derivatives
    (``values_only`` of :func:`grouped_routines`): no ``diff``, no derivative code to compile
    (about half of the C of a planar VTOL's or a car with trailer's problem). Its derivatives
    and structure are built on first use, as the complete map's own cache entry
    (:func:`pointwise_routines`); its values routine is the complete map's (same code).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Collection, Sequence

import numpy as np
import sympy

from . import c as _c
from . import numpy_gen
from .arrays import array_layout_known
from .backend import resolve_codegen, warn_fallback
from .cache import (CodegenError, CompilerUnavailable, UnsupportedExpression, build_entry,
                    entry_name, load_entry)
from .symbolic import ENGINE, SymbolicMap

__all__ = ["ROUTINES", "KeyedExpressions", "PointwiseRoutines", "canonical_key",
           "grouped_routines", "pointwise_routines"]

log = logging.getLogger("ntgpy.codegen")

#: The generated routines of a map: name and output argument names. The Jacobian and Hessian
#: alone are the derivatives routine with the other output discarded (IPOPT asks for both at
#: one point; generating them separately too would double the code to compile).
ROUTINES = {"value": ("out",), "derivatives": ("jout", "hout")}
_STRUCTURE = ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2")
_FLAGS = ("linear", "constant_jacobian", "reads_params")
#: What a values-only build makes on first use (:attr:`PointwiseRoutines.values_only`).
_DERIVED = ("derivatives", "jacobian", "hessian", *_STRUCTURE, *_FLAGS)


class PointwiseRoutines:
    """The built routines and structure of a map (see :func:`pointwise_routines`).

    Attributes
    ----------
    value, jacobian, hessian, derivatives : callable
        ``fn(F, P, *outs)``, each with ``new_buffer(T)``; ``jacobian`` and ``hessian`` run
        ``derivatives``.
    jac_fun, jac_var, hess_fun, hess_var, hess_var2 : ndarray of intp
    linear, constant_jacobian, reads_params : ndarray of bool
    backend : {"c", "numpy"}
    cached : bool
        Whether the build was a cache hit (no symbolic work).
    engine : str or None
        The symbolic engine of a miss (``"symengine"`` or ``"sympy"``); None on a hit.
    values_only : bool
        Whether this build made the values alone: the derivatives' routines and structure are
        then built by ``complete()`` on first access to any of them (and kept).
    """

    def __init__(self, routines, structure, backend, cached, engine, complete=None):
        self.value = routines["value"]
        self.backend, self.cached, self.engine = backend, cached, engine
        self._complete = None
        if structure is None:   # values only
            if complete is None:
                raise ValueError("a values-only build needs complete()")
            self._complete = complete
            return
        self.derivatives = routines["derivatives"]
        self.jacobian = _part(self.derivatives, 0)
        self.hessian = _part(self.derivatives, 1)
        for k in _STRUCTURE:
            setattr(self, k, np.asarray(structure[k], dtype=np.intp))
        for k in _FLAGS:
            setattr(self, k, np.asarray(structure[k], dtype=bool))

    @property
    def values_only(self):
        return "derivatives" not in self.__dict__

    def __getattr__(self, name):
        # Only for names not set: a values-only build's derivatives, built on first use.
        complete = self.__dict__.get("_complete")
        if name not in _DERIVED or complete is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        log.debug("ntgpy.codegen: building the derivatives of a values-only map")
        try:
            full = complete()
        except AttributeError as exc:   # not "no such attribute" to the caller
            raise RuntimeError(f"building the derivatives of a values-only map: {exc}") from exc
        for k in _DERIVED:
            setattr(self, k, getattr(full, k))
        self._complete = None
        return getattr(self, name)


def _part(derivatives, k):
    """Routine ``fn(F, P, out)`` returning output ``k`` of the derivatives routine."""

    def part(F, P, out):
        bufs = list(derivatives.new_buffer(np.shape(F)[1]))
        bufs[k] = out
        return derivatives(F, P, *bufs)[k]

    part.new_buffer = lambda T: derivatives.new_buffer(T)[k]
    for attr in ("backend", "__source__", "__library__", "__compiled__"):
        if hasattr(derivatives, attr):
            setattr(part, attr, getattr(derivatives, attr))
    return part


class KeyedExpressions(Sequence):
    """Expressions that ntgpy composes from others, built on first use, known before by a key.

    For a deterministic composition (a coupled problem's monolithic map: each agent's
    expressions with its global flag substituted, :func:`ntgpy.coupled.location_specs`),
    ``key`` is a text identifying that composition's inputs and code exactly, so
    :func:`canonical_key` needs neither the composition nor a walk of its (large) result:
    on a cache hit the expressions are never built.

    Parameters
    ----------
    key : str
        Identifies the expressions exactly (equal keys, equal expressions).
    count : int
        Their number.
    build : callable
        ``build() -> sequence of sympy.Expr``, called once, on first access.
    """

    def __init__(self, key: str, count: int, build: Callable[[], Sequence]):
        self.key, self._count, self._build, self._values = str(key), int(count), build, None

    def _built(self):
        if self._values is None:
            values = tuple(self._build())
            if len(values) != self._count:
                raise ValueError(f"{len(values)} expressions built, {self._count} announced")
            self._values = values
        return self._values

    def __len__(self):
        return self._count

    def __getitem__(self, i):
        return self._built()[i]

    def __reduce__(self):   # pickles with its key (a worker's build is a hit), values built
        values = self._built()
        return (KeyedExpressions, (self.key, len(values), _Given(values)))


class _Given:
    """A picklable ``build`` returning given values."""

    def __init__(self, values):
        self.values = tuple(values)

    def __call__(self):
        return self.values


def canonical_key(exprs, variables, params):
    """Text identifying a map before any symbolic work: its canonical form and the engine.

    Each tree is written as ``Type(arg, ...)`` down to leaves in SymPy's ``srepr`` (exact
    numbers, symbol names and assumptions); arguments are in SymPy's canonical order, so equal
    expressions built in different processes give the same text. Shared subtrees are written
    once per distinct subtree (memo): 50x faster than ``srepr`` of the whole trees on the
    N = 30 chain's maps (3 ms against 155 ms). :class:`KeyedExpressions` are written as their
    key (``keyed:<key>``, which no tree's text can be), unbuilt.
    """
    memo = {}
    body = ([f"keyed:{exprs.key}"] if isinstance(exprs, KeyedExpressions)
            else [_canonical(e, memo) for e in exprs])
    return "\n".join(["pointwise", ENGINE, *(_canonical(v, memo) for v in variables), "|",
                      *(_canonical(p, memo) for p in params), "|", *body])


def _canonical(e, memo):
    r = memo.get(e)
    if r is None:
        if e.args:
            r = f"{type(e).__name__}({','.join([_canonical(a, memo) for a in e.args])})"
        elif e.is_Float:  # the exact binary value (srepr formats digits: slow)
            r = f"Float{e._mpf_}{e._prec}"
        else:
            r = sympy.srepr(e)
        memo[e] = r
    return r


def _symbolic(exprs, variables, params, derivatives=True):
    """Structure (JSON-ready), the routines' outputs and their cse: the symbolic work of a miss.

    Without ``derivatives``: no structure (None) and the values routine alone.
    """
    sm = SymbolicMap(exprs, variables, params, derivatives=derivatives)
    if not derivatives:
        return None, {"value": {"out": list(sm.exprs)}}, sm
    nvar = len(variables)
    jac, hess = sm.jac, sm.hess
    hf = {h[0] for h in hess}
    structure = {
        "jac_fun": [j[0] for j in jac], "jac_var": [j[1] for j in jac],
        "hess_fun": [h[0] for h in hess], "hess_var": [h[1] for h in hess],
        "hess_var2": [h[2] for h in hess],
        # A function is linear in the flag when it has no second derivative; its Jacobian is
        # then constant unless it depends on parameters.
        "linear": [f not in hf for f in range(len(exprs))],
        "constant_jacobian": [not any(f == j[0] and sm.reads(j[2]) for j in jac)
                              for f in range(len(exprs))],
        "reads_params": [any(k >= nvar for k in sm.reads(e)) for e in sm.exprs]}
    je, he = [j[2] for j in jac], [h[3] for h in hess]
    outputs = {"value": {"out": list(sm.exprs)}, "derivatives": {"jout": je, "hout": he}}
    return structure, outputs, sm


def _routine_meta(outputs):
    return {r: {"sizes": [len(outputs[r][k]) for k in ROUTINES[r]],
                "const": numpy_gen.constant_rows(outputs[r])} for r in outputs}


def _routines_of(structure, routines, backend, cached, engine, spec, codegen):
    """:class:`PointwiseRoutines`; a values-only one (``structure`` None) completes itself by
    :func:`pointwise_routines` of ``spec`` (the complete map's own cache entry)."""
    if set(routines) != (set(ROUTINES) if structure is not None else {"value"}):
        raise ValueError(f"routines {sorted(routines)} do not match the structure")
    complete = (None if structure is not None
                else functools.partial(pointwise_routines, *spec, codegen=codegen))
    return PointwiseRoutines(routines, structure, backend, cached, engine, complete)


def _load_c(path, meta, specs, values, cached, engines, codegen):
    """The routines of every map of a grouped library (one load, one entry per map)."""
    lib = _c.load_library(path)
    fast = meta["fast"]
    if len(meta["maps"]) != len(specs):
        raise ValueError(f"{len(meta['maps'])} maps recorded for {len(specs)}")
    out = []
    for i, (mm, spec, engine) in enumerate(zip(meta["maps"], specs, engines)):
        if (mm["structure"] is None) != (i in values):
            raise ValueError(f"map {i}: values only recorded as {mm['structure'] is None}")
        routines = {r: _c.load_routine(lib, path, f"m{i}_{r}", len(spec[1]), len(spec[2]),
                                       ROUTINES[r], m["sizes"], m["const"], fast,
                                       compiled=not cached)
                    for r, m in mm["routines"].items()}
        out.append(_routines_of(mm["structure"], routines, "c", cached, engine, spec, codegen))
    return out


def _c_routines(keys, specs, values, codegen):
    """C routines of several maps from one cache entry and one library (one compiler run)."""
    fast = array_layout_known()
    name = entry_name("map" if len(specs) == 1 else "maps",
                      "\n<next map>\n".join(keys) + f"\nfast={fast}", compiled=True)
    hit = load_entry(name)
    if hit is not None and hit[0] is not None:
        try:
            return _load_c(hit[0], hit[1], specs, values, True, [None] * len(specs), codegen)
        except (CodegenError, KeyError, TypeError, ValueError, AttributeError) as exc:
            log.warning("ntgpy.codegen cache: corrupt entry %s (%s); rebuilding it", name, exc)
    built = [_symbolic(*spec, derivatives=i not in values) for i, spec in enumerate(specs)]
    source = _c.grouped_library_source(
        [({f"m{i}_{r}": outputs[r] for r in outputs}, variables, params, sm.cse)
         for i, ((_, variables, params), (_, outputs, sm)) in enumerate(zip(specs, built))])
    meta = {"maps": [{"structure": st, "routines": _routine_meta(outputs)}
                     for st, outputs, _ in built], "fast": fast}
    path = build_entry(name, meta, source)
    return _load_c(path, meta, specs, values, False, [sm.engine for _, _, sm in built], codegen)


def _numpy_routines(key, spec, values_only, codegen):
    name = entry_name("map", key, compiled=False)
    hit = load_entry(name)
    meta, engine = (hit[1], None) if hit is not None else (None, None)
    if meta is None or "sources" not in meta:
        structure, outputs, sm = _symbolic(*spec, derivatives=not values_only)
        engine = sm.engine
        sources = {r: numpy_gen.numpy_source(outputs[r], spec[1], spec[2], r, cse=sm.cse)
                   for r in outputs}
        meta = {"structure": structure, "routines": _routine_meta(outputs), "sources": sources}
        build_entry(name, meta)
    routines = {}
    for r, m in meta["routines"].items():
        fn = numpy_gen.load_numpy(meta["sources"][r], r, m["sizes"], m["const"])
        fn.backend = "numpy"
        routines[r] = fn
    return _routines_of(meta["structure"], routines, "numpy", engine is None, engine, spec,
                        codegen)


def pointwise_routines(exprs, variables, params=(), codegen=None):
    """Build (or load from the cache) the routines of a map and its exact derivatives.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        ``g_f(v, p)``, reading only ``variables`` and ``params`` (checked by the caller).
    variables, params : sequence of sympy.Symbol
        Rows of ``F`` and of ``P``.
    codegen : {None, "auto", "c", "numpy"}
        The back end (:mod:`ntgpy.codegen.backend`).

    Returns
    -------
    PointwiseRoutines

    Raises
    ------
    CompilerUnavailable, UnsupportedExpression
        ``codegen="c"`` when C cannot be built; ``"auto"`` falls back to numpy with a warning.
    CodegenError
        The compiler rejected the generated source (a bug).
    """
    return grouped_routines([(exprs, variables, params)], codegen)[0]


def grouped_routines(specs, codegen=None, values_only: Collection[int] = ()):
    """:func:`pointwise_routines` of several maps at once: one cache entry, one library.

    With C, the routines of all maps go into one library: one compiler run on a miss (a
    compiler start costs ~40 ms, about what a small map's code costs to compile) and one
    load on a hit. The entry is keyed on the maps' canonical keys in order, before any
    symbolic work.

    Parameters
    ----------
    specs : sequence of (exprs, variables, params)
        Each map, as the arguments of :func:`pointwise_routines`.
    codegen : {None, "auto", "c", "numpy"}
    values_only : collection of int
        Indices of the maps built without derivatives (module docstring): their routines
        build the derivatives on first use of them.

    Returns
    -------
    list of PointwiseRoutines
        In the order of ``specs``.

    Raises
    ------
    CompilerUnavailable, UnsupportedExpression, CodegenError
        As :func:`pointwise_routines`. Under ``"auto"``, when one map has no C translation,
        each map is built on its own (that one in numpy, with the warning).
    """
    mode = resolve_codegen(codegen)
    specs = [(e if isinstance(e, KeyedExpressions) else tuple(e), tuple(v), tuple(p))
             for e, v, p in specs]
    if not specs:
        return []
    values = frozenset(values_only)
    if not values <= set(range(len(specs))):
        raise ValueError(f"values_only must index the {len(specs)} specs, got {sorted(values)}")
    # a values-only map's key starts with a line no complete map's key has
    keys = [("values only\n" if i in values else "") + canonical_key(*spec)
            for i, spec in enumerate(specs)]
    if mode != "numpy":
        try:
            return _c_routines(keys, specs, values, codegen)
        except UnsupportedExpression as exc:
            if mode == "c":
                raise
            if len(specs) > 1:
                return [grouped_routines([spec], codegen, [0] if i in values else [])[0]
                        for i, spec in enumerate(specs)]
            warn_fallback(str(exc))
        except CompilerUnavailable as exc:
            if mode == "c":
                raise
            warn_fallback(str(exc))
    return [_numpy_routines(key, spec, i in values, codegen)
            for i, (key, spec) in enumerate(zip(keys, specs))]
