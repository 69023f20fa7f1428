"""Exact derivatives and common subexpressions of SymPy expressions, done in symengine (layer 2).

Users write maps in SymPy; the heavy symbolic work of a build (first and second derivatives,
common-subexpression elimination) runs in symengine's C++ when it is installed and can express
every expression, else in SymPy. Measured on the same maps (``bench/build.py``,
``symbolic`` records): symengine's ``diff`` + ``cse`` is 3-135x faster than SymPy's
(kinematic car 0.35 s -> 0.024 s, planar VTOL 6.8 s -> 0.42 s, car with trailer 21.6 s ->
0.16 s), with the same sparsity structure and the same derivatives (checked in
``tests/test_codegen_build.py``). CasADi SX was measured too (see ``bench/build.py``); it gives
derivatives as its own expression graphs, not SymPy expressions whose structural zeros SymPy
agrees with, so it is not used here.

The results are returned as SymPy expressions in the caller's symbols (assumptions kept), so
the printers of :mod:`ntgpy.codegen.c` and :mod:`ntgpy.codegen.numpy_gen` are unchanged.
SymPy is used instead of symengine for a map when symengine is not installed, cannot convert an
expression, or leaves an unevaluated derivative (for instance ``Abs`` of a real symbol, whose
derivative SymPy knows from the assumption).
"""

from __future__ import annotations

import sympy

__all__ = ["ENGINE", "common_subexpressions", "derivatives"]

try:
    import symengine as _se
except ImportError:  # pragma: no cover - symengine is a dependency; SymPy is the fallback
    _se = None

#: The engine used when it can express a map: ``"symengine"`` or ``"sympy"``.
ENGINE = "sympy" if _se is None else "symengine"


def _sympy_derivatives(exprs, variables):
    jac, hess = [], []
    for f, e in enumerate(exprs):
        deps = [v for v, s in enumerate(variables) if s in e.free_symbols]
        for v in deps:
            d = sympy.diff(e, variables[v])
            if d != 0:
                jac.append((f, v, d))
                for w in deps:
                    if w <= v:
                        d2 = sympy.diff(d, variables[w])
                        if d2 != 0:
                            hess.append((f, v, w, d2))
    return jac, hess


class _Translation:
    """Renaming between the caller's SymPy symbols and plain symengine symbols."""

    def __init__(self, symbols):
        self.symbols = tuple(symbols)
        self.plain = [sympy.Symbol(f"ntg{k}") for k in range(len(self.symbols))]
        self.to_plain = dict(zip(self.symbols, self.plain))
        self.back = dict(zip(self.plain, self.symbols))
        self.se = [_se.Symbol(s.name) for s in self.plain]

    def forward(self, exprs):
        return [_se.sympify(sympy.sympify(e).xreplace(self.to_plain)) for e in exprs]

    def backward(self, exprs, extra=None):
        back = self.back if extra is None else {**self.back, **extra}
        out = [sympy.sympify(e).xreplace(back) for e in exprs]
        if any(e.has(sympy.Derivative, sympy.Subs) for e in out):
            raise ValueError("symengine left an unevaluated derivative")
        return out


def derivatives(exprs, variables, symbols=None):
    """Structurally nonzero first and lower-triangle second derivatives of ``exprs``.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
    variables : sequence of sympy.Symbol
        Differentiate with respect to these.
    symbols : sequence of sympy.Symbol, optional
        Every free symbol of ``exprs`` (default: ``variables``), e.g. variables and parameters.

    Returns
    -------
    jac : list of (f, v, sympy.Expr)
        ``∂g_f/∂x_v`` for each pair where it is not identically zero, f-major, v ascending.
    hess : list of (f, v, w, sympy.Expr)
        ``∂²g_f/∂x_v∂x_w``, ``w <= v``, where not identically zero, in the same order.
    engine : str
        ``"symengine"`` or ``"sympy"``.
    """
    exprs, variables = list(exprs), list(variables)
    symbols = list(variables) if symbols is None else list(symbols)
    if _se is not None:
        try:
            tr = _Translation(symbols)
            sx = tr.forward(exprs)
            sv = [tr.se[symbols.index(v)] for v in variables]
            jac, hess = [], []
            for f, e in enumerate(sx):
                free = e.free_symbols
                deps = [v for v, s in enumerate(sv) if s in free]
                for v in deps:
                    d = e.diff(sv[v])
                    if d != 0:
                        jac.append((f, v, d))
                        for w in deps:
                            if w <= v:
                                d2 = d.diff(sv[w])
                                if d2 != 0:
                                    hess.append((f, v, w, d2))
            je = tr.backward([j[2] for j in jac])
            he = tr.backward([h[3] for h in hess])
            return ([(f, v, e) for (f, v, _), e in zip(jac, je)],
                    [(f, v, w, e) for (f, v, w, _), e in zip(hess, he)], "symengine")
        except (TypeError, ValueError, RuntimeError, NotImplementedError, AttributeError):
            pass
    jac, hess = _sympy_derivatives(exprs, variables)
    return jac, hess, "sympy"


def common_subexpressions(exprs, symbols):
    """Common subexpressions of ``exprs``: ``(replacements, reduced)`` as :func:`sympy.cse`.

    The subexpressions are named ``c0, c1, ...`` (SymPy symbols); ``symbols`` are the free
    symbols of ``exprs``, which must not be called ``c<digits>``. symengine's ``cse`` when it
    can express every expression, else SymPy's (``optimizations="basic"``).
    """
    exprs = [sympy.sympify(e) for e in exprs]
    if not exprs:
        return [], []
    if _se is not None:
        try:
            tr = _Translation(symbols)
            reps, reduced = _se.cse(tr.forward(exprs))
            names = {sympy.Symbol(str(s)): sympy.Symbol(f"c{k}") for k, (s, _) in enumerate(reps)}
            if set(names) & set(tr.back):
                raise ValueError("symengine's subexpression names clash with the symbols")
            rhs = tr.backward([e for _, e in reps], names)
            return ([(names[sympy.Symbol(str(s))], e) for (s, _), e in zip(reps, rhs)],
                    tr.backward(reduced, names))
        except (TypeError, ValueError, RuntimeError, NotImplementedError, AttributeError):
            pass
    return sympy.cse(exprs, symbols=sympy.numbered_symbols("c"), optimizations="basic")
