"""Compiled C back end for the pointwise routines of :class:`ntgpy.flat.PointwiseMap`.

:func:`generate_c` has the contract of :func:`ntgpy.codegen.numpy_gen.generate_numpy`: given
SymPy expressions for the rows of one or more output arrays, it returns a callable
``fn(F, P, *outs)`` that fills the non-constant rows of ``outs`` (``fn.new_buffer(T)`` makes
output arrays with the constant rows filled in). Instead of one numpy operation per node of the
expression graph (~1 µs each at T ≈ 100, which dominates the NLP callbacks), it writes one C
function that loops over the T points with the common subexpressions (``sympy.cse``) as scalar
locals, compiles it with the system C compiler and loads it with :mod:`ctypes`.

Generated C
    ``void ntgpy_<name>(long T, const double *F, const double *P, double *out0, ...)`` with
    ``F`` ``(nvar, T)``, ``P`` ``(nparam, T)`` and ``outK`` ``(len(exprs_K), T)``, all row-major,
    writing ``outK[i*T + t]`` for the non-constant rows ``i`` only. Integer powers ``x**n``
    (``|n| <= 64``) and half-integer powers become multiplications (and one ``sqrt``) instead of
    ``pow``. Sums, products, numbers and the common functions are printed directly, in the
    trees' own argument order (:class:`ntgpy.codegen.cprint.CPrinter`: SymPy's printer sorts
    every sum and product, most of its time); everything else is SymPy's C99 printer
    (``sign``, ``pow`` for other exponents, ...). A library of more than ``UNIT_BYTES``
    of routines is split into translation units, one per core, compiled in parallel and
    linked into one library.

Compilation
    By :mod:`ntgpy.codegen.cache` (compiler discovery, flags, the disk cache keyed by the source,
    compiler, flags and platform, atomic publication), so rebuilding an identical routine
    (unpickling in a worker process, a second run) only loads the library.

Calling
    The returned callable passes the arrays themselves to a small C entry point that reads
    numpy's (ABI-stable) array struct, checks type, dtype, shape, contiguity and writability in
    a few nanoseconds and runs the loop with the GIL released: about 1 µs of Python overhead per
    call, against ~1.5 µs per array for ``arr.ctypes.data``. The struct layout is verified on
    probe arrays when a function is generated; if it does not match (an unusual Python or numpy
    build) only the slow path below is used. Any argument that fails the checks (not C-contiguous
    float64, a list, an ndarray subclass, ...) goes to a Python slow path which copies inputs to
    contiguous float64, raises ``ValueError`` on wrong shapes and writes through temporaries into
    non-contiguous outputs, so results are always those of the numpy back end. The NLP passes
    C-contiguous float64 arrays of the right shapes and never takes the slow path.

Errors
    :class:`CompilerUnavailable` when no C compiler works or the cache directory is not
    writable; :class:`UnsupportedExpression` when an expression has no C translation (for
    instance ``besselj``); :class:`CodegenError` when a working compiler rejects the generated
    source (a bug here).
"""

from __future__ import annotations

import ctypes
import keyword
import math
import re

import numpy as np
import sympy

from .arrays import array_layout, struct_access_c
from .cache import CodegenError, compile_library
from .cprint import C_HEADER, MATH_MACROS, c_assignments
from .numpy_gen import (argument_loads, common_subexpressions, constant_rows, new_buffer_factory,
                        used_symbols)
from .units import QUICK_COMPILE_BYTES, UNIT_SEPARATOR, parallel_jobs

__all__ = ["C_HEADER", "MATH_MACROS", "c_assignments", "c_name", "generate_c",
           "grouped_library_source", "library_source", "load_library", "load_routine"]

#: Routines of more C than this (bytes) are split into translation units compiled in parallel,
#: one per core (:data:`ntgpy.codegen.units.UNIT_SEPARATOR`): gcc at -O1 takes ~10 ms per kB of
#: these routines, a unit's own compiler start and the link ~20 ms.
UNIT_BYTES = 16_000

#: gcc's register allocator, the most of its time on large generated routines (``-ftime-report``),
#: in its cheaper settings: ~15 % less compile time, the routines ~1-4 % slower; in libraries of
#: more than :data:`ntgpy.codegen.units.QUICK_COMPILE_BYTES` only (compiled at -Og, measurements
#: there). Other compilers skip it.
_GCC_PRAGMAS = ('#if defined(__GNUC__) && !defined(__clang__)\n'
                '#pragma GCC optimize ("ira-algorithm=priority", "ira-region=one")\n#endif')

# -- generator -----------------------------------------------------------------------------------
def generate_c(outputs, variables, params, name):
    """Compile a C function ``fn(F, P, *outs)`` storing expressions into the rows of ``outs``.

    Same contract as :func:`ntgpy.codegen.numpy_gen.generate_numpy`.

    Parameters
    ----------
    outputs : dict of str to sequence of sympy.Expr
        Output argument names (Python identifiers) and the expressions of their rows.
    variables, params : sequence of sympy.Symbol
        Symbols of the rows of ``F`` and ``P``.
    name : str
        Name of the routine (C identifier characters only are kept).

    Returns
    -------
    callable
        ``fn(F, P, *outs)``, ``F`` of shape ``(len(variables), T)``, ``P`` of shape
        ``(len(params), T)``, ``outs[k]`` of shape ``(len(outputs[k]), T)``, writes the rows
        whose expression is not a number and returns the output (a tuple when there are
        several). C-contiguous float64 arrays of the right shapes take the fast path (about
        1 µs); anything else is converted as the numpy back end would. ``fn.new_buffer(T)``
        returns output arrays with the constant rows filled in; ``fn.__source__`` is the C
        source, ``fn.__library__`` the shared library and ``fn.__compiled__`` whether this
        call ran the compiler (False: loaded from the cache).

    Raises
    ------
    CompilerUnavailable
        No working C compiler, or the cache directory is not writable.
    UnsupportedExpression
        An expression has no C translation.
    CodegenError
        The compiler rejected the generated source.
    ValueError
        Bad names, or an expression reading symbols that are neither variables nor params.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    argnames = list(outputs)
    if not argnames:
        raise ValueError(f"{name}: outputs must name at least one output array")
    for k in argnames:
        if not isinstance(k, str) or not k.isidentifier() or keyword.iskeyword(k) or k in (
                "F", "P") or k.startswith("_"):
            raise ValueError(f"output names must be Python identifiers other than F, P and "
                             f"not starting with '_', got {k!r}")
    outputs = {k: [sympy.sympify(e) for e in outputs[k]] for k in argnames}
    variables, params = tuple(variables), tuple(params)
    known = set(variables) | set(params)
    for k in argnames:
        for i, e in enumerate(outputs[k]):
            extra = e.free_symbols - known
            if extra:
                raise ValueError(f"{name}: {k}[{i}] = {e} reads symbols "
                                 f"{sorted(map(str, extra))} that are neither variables nor "
                                 f"params")
    cname = c_name(name)
    layout = array_layout()
    source = library_source({cname: outputs}, variables, params, layout)
    path, compiled = compile_library(source, cname)
    lib = load_library(path)
    return load_routine(lib, path, cname, len(variables), len(params), argnames,
                        [len(outputs[k]) for k in argnames], constant_rows(outputs),
                        fast=layout is not None, source=source, compiled=compiled)


def c_name(name):
    """``name`` with every non-identifier character replaced, not starting with a digit."""
    cname = re.sub(r"\W", "_", name)
    return "_" + cname if cname[0].isdigit() else cname


def load_library(path):
    """The shared library at ``path`` (:class:`ctypes.CDLL`); a failing load is corrupt.

    Raises
    ------
    CodegenError
        The library does not load (for instance a truncated file).
    """
    try:
        return ctypes.CDLL(path)
    except OSError as exc:
        raise CodegenError(f"cannot load the compiled library {path!r}: {exc}") from exc


def load_routine(lib, path, cname, nvar, npar, argnames, sizes, const, fast, source=None,
                 compiled=False):
    """The callable ``fn(F, P, *outs)`` of routine ``cname`` in a loaded library.

    Parameters
    ----------
    lib : ctypes.CDLL
        From :func:`load_library`; it holds ``ntgpy_<cname>`` (and ``ntgpy_<cname>_py`` when
        ``fast``), written by :func:`library_source`.
    path : str
        The library's file.
    nvar, npar : int
        Rows of ``F`` and ``P``.
    argnames, sizes, const : sequence
        Output names, their row counts and constant rows (:func:`constant_rows`).
    fast : bool
        Whether the library has the array-struct entry point.
    source : str, optional
    compiled : bool
        Whether the library was compiled by this build.

    Returns
    -------
    callable
        As :func:`generate_c`.
    """
    argnames = list(argnames)
    written = [np.array(sorted(set(range(n)) - {i for i, _ in cs}), dtype=np.intp)
               for n, cs in zip(sizes, const)]
    cfun = lib[f"ntgpy_{cname}"]
    cfun.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * (2 + len(argnames))
    cfun.restype = None
    slow = _slow_path(cfun, nvar, npar, argnames, sizes, written, cname)
    entry = None
    if fast:
        entry = lib[f"ntgpy_{cname}_py"]
        entry.argtypes = [ctypes.py_object] * (3 + len(argnames))
        entry.restype = ctypes.c_int
    fn = _wrapper(entry, slow, len(argnames))
    fn.__name__ = fn.__qualname__ = cname
    fn._lib = lib  # keep the library loaded as long as the function lives
    fn.__source__ = source
    fn.__library__ = path
    fn.__compiled__ = compiled
    fn.backend = "c"
    fn.new_buffer = new_buffer_factory(sizes, const)
    return fn


def library_source(routines, variables, params, layout=None, cse=None):
    """C source of one library holding several routines over the same ``F`` and ``P``.

    Parameters
    ----------
    routines : dict of str to dict of str to sequence of sympy.Expr
        C name of each routine (:func:`c_name`) and its outputs, as ``outputs`` of
        :func:`generate_c`.
    variables, params : sequence of sympy.Symbol
    layout : dict, optional
        Numpy's array struct layout (:func:`ntgpy.codegen.arrays.array_layout`); with it each
        routine also gets its Python entry ``ntgpy_<name>_py``. Default: the layout verified
        here.
    cse : callable, optional
        As :func:`c_assignments`.

    Raises
    ------
    UnsupportedExpression
        An expression has no C translation.
    """
    return grouped_library_source([(routines, variables, params, cse)], layout)


def grouped_library_source(groups, layout=None):
    """C source of one library holding the routines of several maps, each over its own ``F``
    and ``P`` (one compiler run for all of them).

    Parameters
    ----------
    groups : sequence of (routines, variables, params, cse)
        As the arguments of :func:`library_source`; the C names must differ across groups.
    layout : dict, optional
        As for :func:`library_source`.

    Raises
    ------
    UnsupportedExpression
        An expression has no C translation.
    """
    if layout is None:
        layout = array_layout()
    helpers, bodies, names, seen = set(), [], [], {}
    for routines, variables, params, cse in groups:
        for cname, outputs in routines.items():
            h, body = _source(outputs, variables, params, cname, layout, cse)
            helpers.update(h)
            names.append(cname)
            text = "\n".join(body)
            # A routine identical to an earlier one but for its name (a problem's initial and
            # final constraints on the state, say) calls it instead of being compiled again.
            key = text.replace(f"ntgpy_{cname}(", "ntgpy_(").replace(f"ntgpy_{cname}_py(",
                                                                       "ntgpy__py(")
            if key in seen:
                first, k = seen[key]
                bodies[k] += "\n" + _alias(body, cname, first, len(outputs))
            else:
                seen[key] = cname, len(bodies)
                bodies.append(text)
    units = _units([len(b) for b in bodies])

    def source(pragmas):
        parts = [f"/* ntgpy.codegen: {', '.join(names)} */", C_HEADER, *pragmas,
                 *sorted(helpers), ""]
        if layout is not None:
            parts.append(struct_access_c(layout))
        head = "\n".join(parts)
        return UNIT_SEPARATOR.join("\n".join([head, *(bodies[k] for k in u)]) + "\n"
                                   for u in units)

    text = source([])
    # compiled at -Og (ntgpy.codegen.units): with gcc's cheaper register allocation too
    return source([_GCC_PRAGMAS]) if len(text) > QUICK_COMPILE_BYTES else text


def _units(sizes):
    """Routine indices per translation unit: about ``UNIT_BYTES`` of C each, at most one
    unit per core, balanced (largest routine first into the lightest unit), in order."""
    n = max(1, min(parallel_jobs(), len(sizes), math.ceil(sum(sizes) / UNIT_BYTES)))
    units, load = [[] for _ in range(n)], [0] * n
    for k in sorted(range(len(sizes)), key=lambda k: -sizes[k]):
        j = load.index(min(load))
        units[j].append(k)
        load[j] += sizes[k]
    return [sorted(u) for u in units if u]


def _source(outputs, variables, params, cname, layout, cse=None):
    """Power helpers and C text of ``ntgpy_<cname>`` (and its Python entry ``ntgpy_<cname>_py``)."""
    argnames = list(outputs)
    varying = [(j, i, e) for j, k in enumerate(argnames) for i, e in enumerate(outputs[k])
               if e.free_symbols]
    # Same common-subexpression pass as the numpy generator (numpy_gen.numpy_source), so both
    # evaluate the same expression trees; the locals loaded are those the code reads.
    reduced = common_subexpressions([e for _, _, e in varying], cse)
    rename, loads = argument_loads(
        variables, params, used_symbols(reduced),
        lambda k, i: f"        const double {'v' if k == 'F' else 'p'}{i} = {k}[{_row(i)}t];")
    body, helpers = c_assignments([e for _, _, e in varying],
                                  [f"out{j}[{_row(i)}t]" for j, i, _ in varying], rename, cname,
                                  indent="        ", cse=lambda _: reduced)
    outs = ", ".join(f"double *out{j}" for j in range(len(argnames)))
    sig = f"void ntgpy_{cname}(long T, const double *F, const double *P, {outs})"
    parts = ["", f"{sig};", f"{sig}", "{", "    long t;", "    for (t = 0; t < T; ++t) {",
             *loads, *body, "    }", "}"]
    if layout is not None:
        nvar, npar = len(variables), len(params)
        pyouts = ", ".join(f"const char *o{j}" for j in range(len(argnames)))
        checks = [f"    if (!ntg_ok(P, nd, {npar}, T, NTG_IN_FLAGS)) return 2;"]
        checks += [f"    if (!ntg_ok(o{j}, nd, {len(outputs[k])}, T, NTG_OUT_FLAGS)) "
                   f"return {j + 3};" for j, k in enumerate(argnames)]
        call = ", ".join(["T", "(const double *)NTG_DATA(F)", "(const double *)NTG_DATA(P)"]
                         + [f"(double *)NTG_DATA(o{j})" for j in range(len(argnames))])
        pysig = f"int ntgpy_{cname}_py(const void *nd, const char *F, const char *P, {pyouts})"
        parts += ["/* Entry for Python: the arguments are PyObject pointers (ctypes.py_object).",
                  "   Returns 0 after computing, or the 1-based index of the first argument that",
                  "   is not a suitable array (the caller then takes its slow path). */",
                  f"{pysig};", pysig, "{", "    long T;",
                  f"    if (!ntg_ok(F, nd, {nvar}, -1, NTG_IN_FLAGS)) return 1;",
                  "    T = (long)NTG_DIMS(F)[1];", *checks,
                  f"    ntgpy_{cname}({call});", "    return 0;", "}"]
    return helpers, parts


def _alias(body, cname, first, nout):
    """``ntgpy_<cname>`` (and its Python entry) calling ``ntgpy_<first>``, of the same text
    ``body`` (the lines of :func:`_source`)."""
    outs = ", ".join(f"out{j}" for j in range(nout))
    sig = body[1][:-1]
    lines = ["", f"{sig};", f"{sig} {{ ntgpy_{first}(T, F, P, {outs}); }}"]
    pysig = next((ln[:-1] for ln in body if ln.startswith(f"int ntgpy_{cname}_py(")), None)
    if pysig is not None:
        pyouts = ", ".join(f"o{j}" for j in range(nout))
        lines += [f"{pysig};", f"{pysig} {{ return ntgpy_{first}_py(nd, F, P, {pyouts}); }}"]
    return "\n".join(lines)


def _row(i):
    return "" if i == 0 else f"{i}*T + "


def _wrapper(fast, slow, nout):
    """``fn(F, P, *outs)``: the C entry ``fast`` (numpy's array struct read in C; nonzero when
    it rejects the arguments), else ``slow``; the outputs back, one or a tuple.

    Closures with the routine's number of outputs as positional parameters (1: values,
    2: derivatives; a wrong count is a TypeError): made in ~2 µs, where writing and
    ``compile``-ing the same function as text took ~90 µs a routine, 0.9 ms of the paper's
    centralized warm build (9 routines).
    """
    nd = np.ndarray
    if fast is None:
        if nout == 1:
            def fn1s(F, P, out):
                return slow(F, P, out)
            return fn1s

        def fns(F, P, *outs):
            if len(outs) != nout:
                raise TypeError(f"expected {nout} outputs, got {len(outs)}")
            return slow(F, P, *outs)
        return fns
    if nout == 1:
        def fn1(F, P, out):
            if fast(nd, F, P, out):
                return slow(F, P, out)
            return out
        return fn1
    if nout == 2:
        def fn2(F, P, jout, hout):
            if fast(nd, F, P, jout, hout):
                return slow(F, P, jout, hout)
            return (jout, hout)
        return fn2

    def fnn(F, P, *outs):
        if len(outs) != nout:
            raise TypeError(f"expected {nout} outputs, got {len(outs)}")
        if fast(nd, F, P, *outs):
            return slow(F, P, *outs)
        return outs
    return fnn


def _slow_path(cfun, nvar, npar, argnames, sizes, written, name):
    """Python path for arguments the C entry rejects: convert like numpy, then call C."""

    def slow(F, P, *outs):
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[0] != nvar:
            raise ValueError(f"{name}: F must have shape ({nvar}, T), got {F.shape}")
        T = F.shape[1]
        F = np.ascontiguousarray(F)
        if P is None and npar == 0:
            P = np.zeros((0, T))
        P = np.ascontiguousarray(P, dtype=np.float64)
        if P.shape != (npar, T):
            raise ValueError(f"{name}: P must have shape ({npar}, {T}), got {P.shape}")
        work = []
        for o, n, k in zip(outs, sizes, argnames):
            if (isinstance(o, np.ndarray) and o.dtype == np.float64 and o.dtype.isnative
                    and o.flags.c_contiguous and o.flags.aligned and o.flags.writeable
                    and o.shape == (n, T)):
                work.append(o)
            elif np.shape(o) != (n, T):
                raise ValueError(f"{name}: {k} must have shape ({n}, {T}), got {np.shape(o)}")
            else:
                work.append(np.empty((n, T)))
        cfun(T, F.ctypes.data, P.ctypes.data, *[w.ctypes.data for w in work])
        for o, w, rows in zip(outs, work, written):
            if w is not o and rows.size:
                o[rows] = w[rows]
        return outs[0] if len(outs) == 1 else tuple(outs)

    return slow
