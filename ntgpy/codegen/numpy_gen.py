"""Generated numpy back end of the pointwise routines (layer 2, :mod:`ntgpy.codegen`).

:func:`generate_numpy` writes one Python function per routine that stores SymPy expressions
into the rows of preallocated ``(n, T)`` arrays, with common subexpressions evaluated once
(``sympy.cse``). Written here because ``sympy.lambdify`` returns lists mixing arrays and
unbroadcast scalars, which would need a second, slower assembly step in every NLP callback.
"""

from __future__ import annotations

import numpy as np
import sympy

__all__ = ["argument_loads", "common_subexpressions", "constant_rows", "generate_numpy",
           "load_numpy",
           "new_buffer_factory", "numpy_source", "used_symbols"]

#: The names generated numpy code may call, and what they are bound to.
_NAMESPACE = {"numpy": np, "np": np,
              **{k: getattr(np, k) for k in ("sin", "cos", "tan", "exp", "log", "sqrt",
                                             "arctan2", "arcsin", "arccos", "arctan", "sinh",
                                             "cosh", "tanh", "abs", "sign", "pi", "e")}}


def _printer():
    """SymPy's numpy printer, with floats printed exactly (``repr``; SymPy's prints 15 digits)."""
    from sympy.printing.numpy import NumPyPrinter

    class Printer(NumPyPrinter):
        def _print_Float(self, expr):
            v = float(expr)
            return repr(v) if expr._prec <= 53 and np.isfinite(v) else super()._print_Float(expr)

    return Printer({"fully_qualified_modules": False, "allow_unknown_functions": False})


def numpy_source(outputs, variables, params, name, cse=None):
    """Source of ``def <name>(F, P, *outs)`` storing expressions into rows of ``outs``.

    ``outputs`` maps each output argument name to its expressions. Common subexpressions are
    evaluated once across all outputs (``cse(exprs) -> (replacements, reduced)``, default
    ``sympy.cse`` with ``optimizations="basic"``, subexpressions named ``c<digits>``); rows
    whose expression is a number are not written (see :func:`new_buffer_factory`).
    """
    printer = _printer()
    argnames = list(outputs)
    varying = [(k, i, e) for k in argnames for i, e in enumerate(outputs[k]) if e.free_symbols]
    reps, reduced = reduction = common_subexpressions([e for _, _, e in varying], cse)
    used = used_symbols(reduction)
    rename, loads = argument_loads(
        variables, params, used, lambda k, i: f"    {'v' if k == 'F' else 'p'}{i} = {k}[{i}]")
    lines = [f"def {name}(F, P, {', '.join(argnames)}):", *loads]
    for sym, e in reps:
        lines.append(f"    {sym} = {printer.doprint(e.xreplace(rename))}")
    for (k, i, _), e in zip(varying, reduced):
        lines.append(f"    {k}[{i}] = {printer.doprint(e.xreplace(rename))}")
    lines.append(f"    return {', '.join(argnames)}")
    return "\n".join(lines)


def common_subexpressions(exprs, cse=None):
    """``(replacements, reduced)`` of ``exprs`` by ``cse`` (default: ``sympy.cse``, basic)."""
    exprs = list(exprs)
    if not exprs:
        return [], []
    if cse is None:
        return sympy.cse(exprs, symbols=sympy.numbered_symbols("c"), optimizations="basic")
    return cse(exprs)


def used_symbols(reduction):
    """The free symbols of a ``(replacements, reduced)`` pair (the locals code must load)."""
    reps, exprs = reduction
    return set().union(*(e.free_symbols for _, e in reps), *(e.free_symbols for e in exprs))


def argument_loads(variables, params, used, load):
    """``(rename, lines)``: the flag variables and parameters renamed ``v<i>``/``p<i>``, and
    ``load("F" | "P", i)`` for each one the code reads (both generators load their locals so)."""
    rename, lines = {}, []
    for kind, syms, prefix in (("F", variables, "v"), ("P", params, "p")):
        for i, s in enumerate(syms):
            rename[s] = sympy.Symbol(f"{prefix}{i}")
            if s in used:
                lines.append(load(kind, i))
    return rename, lines


def constant_rows(outputs):
    """For each output, its rows whose expression is a number: ``[(row, value), ...]``."""
    return [[(i, float(e)) for i, e in enumerate(outputs[k]) if not e.free_symbols]
            for k in outputs]


def load_numpy(source, name, sizes, const):
    """The function ``name`` defined by ``source`` (from :func:`numpy_source`), ready to call.

    ``sizes`` and ``const`` are those of :func:`new_buffer_factory`; the function gets
    ``__source__`` and ``new_buffer``.
    """
    namespace = dict(_NAMESPACE)
    code = compile(source, f"<ntgpy.codegen generated {name}>", "exec")
    exec(code, namespace)  # noqa: S102 -- the source is generated from SymPy expressions
    fn = namespace[name]
    fn.__source__ = source
    fn.new_buffer = new_buffer_factory(sizes, const)
    return fn


def generate_numpy(outputs, variables, params, name):
    """A numpy function ``f(F, P, *outs)`` storing expressions into rows of ``outs``.

    Parameters
    ----------
    outputs : dict of str to sequence of sympy.Expr
        Output argument names and the expressions of their rows.
    variables, params : sequence of sympy.Symbol
        Symbols of the rows of ``F`` and ``P``.
    name : str
        A Python identifier.

    Returns
    -------
    callable
        ``f(F, P, *outs)`` returning ``outs`` (one array or a tuple); ``f.new_buffer(T)`` makes
        the output arrays with the constant rows filled in and ``f.__source__`` is the source.
    """
    outputs = {k: [sympy.sympify(e) for e in v] for k, v in outputs.items()}
    return load_numpy(numpy_source(outputs, variables, params, name), name,
                      [len(v) for v in outputs.values()], constant_rows(outputs))


def new_buffer_factory(sizes, const):
    """The ``new_buffer(T)`` of a generated routine (both back ends).

    Parameters
    ----------
    sizes : sequence of int
        Rows of each output array.
    const : sequence of sequence of (int, float)
        For each output, its constant rows and their values.

    Returns
    -------
    callable
        ``new_buffer(T)``: the output arrays (one array, or a tuple for several outputs) of
        shape ``(n, T)`` with the constant rows filled in.
    """

    def new_buffer(T, sizes=tuple(sizes), const=tuple(tuple(map(tuple, c)) for c in const)):
        bufs = []
        for n, cs in zip(sizes, const):
            b = np.empty((n, T))
            for i, c in cs:
                b[i] = c
            bufs.append(b)
        return bufs[0] if len(bufs) == 1 else tuple(bufs)

    return new_buffer
