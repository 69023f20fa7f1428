"""Exact derivatives and common subexpressions of SymPy expressions, done in symengine (layer 2).

Users write maps in SymPy; the heavy symbolic work of a build miss (first and second
derivatives, common-subexpression elimination) runs in symengine's C++ when it is installed and
can express every expression, else in SymPy. Measured side by side on the same maps
(``bench/build.py``, ``symbolic`` in ``bench/build.json``, one run each on a loaded 2-core
machine, load 3-7): SymPy ``diff`` + ``cse`` 0.13 s / 0.73 s / 9.9 s / 21.6 s for the paper's
centralized map / a kinematic car / a planar VTOL (4th derivatives) / a car with trailer
(nested atan/atan2); :class:`SymbolicMap` (symengine) 0.005 / 0.004 / 0.044 / 0.038 s; CasADi
SX (Jacobian, Hessians, an SX Function and its C code) 0.078 / 0.013 / 0.061 / 0.038 s. All
three give the same sparsity structure; symengine's derivatives equal SymPy's
(``tests/test_codegen_build.py``). symengine is used: as fast as CasADi SX here, and its
results come back as SymPy trees for the printers and structure of :mod:`ntgpy.codegen`,
where CasADi's would be a second code generator.

The results are returned as SymPy expressions in the caller's symbols (assumptions kept), so
the printers of :mod:`ntgpy.codegen.c` and :mod:`ntgpy.codegen.numpy_gen` are unchanged.
SymPy is used instead of symengine for a map when symengine is not installed, cannot convert an
expression, or leaves an unevaluated derivative (for instance ``Abs`` of a real symbol, whose
derivative SymPy knows from the assumption).
"""

from __future__ import annotations

import sympy

__all__ = ["ENGINE", "SymbolicMap", "common_subexpressions", "derivatives", "sympy_derivatives"]

try:
    import symengine as _se
except ImportError:  # pragma: no cover - symengine is a dependency; SymPy is the fallback
    _se = None

#: The engine used when it can express a map: ``"symengine"`` or ``"sympy"``.
ENGINE = "sympy" if _se is None else "symengine"


def sympy_derivatives(exprs, variables):
    """Structurally nonzero first and second derivatives by SymPy (the reference path):
    ``[(f, v, ∂f/∂v)]`` and ``[(f, v, w, ∂²f/∂v∂w)]`` with ``w <= v``."""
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
        exprs = [sympy.sympify(e) for e in exprs]
        names = [s.name for s in self.symbols]
        if (len(set(names)) == len(names)
                and all(type(s) is sympy.Symbol for s in self.symbols)):
            # Distinct plain symbols: converted by name, then renamed in symengine (C++), 8x
            # faster than SymPy's xreplace first (11 -> 1.4 ms for a planar VTOL's maps).
            plain = dict(zip(map(_se.Symbol, names), self.se))
            out = [_se.sympify(e).xreplace(plain) for e in exprs]
            if all(e.free_symbols <= set(self.se) for e in out):
                return out
        return [_se.sympify(e.xreplace(self.to_plain)) for e in exprs]

    def backward(self, exprs):
        """SymPy expressions of symengine ones, in the caller's symbols, built unevaluated.

        Unevaluated (``evaluate=False``) because the trees are already in canonical form and
        SymPy's evaluation (flattening, assumptions) is most of the cost of a conversion.
        """
        back = dict(zip(self.se, self.symbols))
        memo = {}
        return [_to_sympy(e, back, memo) for e in exprs]


_SE_CONSTANTS = {"Pi": sympy.pi, "Exp1": sympy.E}


def _to_sympy(e, back, memo):
    """One symengine expression as an unevaluated SymPy tree (``memo``: shared subtrees)."""
    r = memo.get(e)
    if r is not None:
        return r
    if e.is_Symbol:
        r = back[e]
    elif e.is_Integer:
        r = sympy.Integer(int(e))
    elif e.is_Rational:
        num, den = e.get_num_den()
        r = sympy.Rational(int(num), int(den))
    elif isinstance(e, _se.RealDouble):
        r = sympy.Float(float(e))
    elif type(e).__name__ in _SE_CONSTANTS:
        r = _SE_CONSTANTS[type(e).__name__]
    else:
        args = [_to_sympy(a, back, memo) for a in e.args]
        if e.is_Add:
            r = sympy.Add(*args, evaluate=False)
        elif e.is_Mul:
            r = sympy.Mul(*args, evaluate=False)
        elif e.is_Pow:  # symengine writes exp(x) as E**x
            r = (sympy.exp(args[1], evaluate=False) if args[0] is sympy.E
                 else sympy.Pow(*args, evaluate=False))
        elif e.is_Function and type(e).__name__ in _SE_FUNCTIONS:
            r = _SE_FUNCTIONS[type(e).__name__](*args, evaluate=False)
        else:  # Derivative, Subs, or a function without a counterpart here
            raise ValueError(f"cannot convert {type(e).__name__} from symengine")
    memo[e] = r
    return r


_SE_FUNCTIONS = {name: getattr(sympy, name) for name in (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh",
    "acosh", "atanh", "exp", "log", "sign", "Abs", "sec", "csc", "cot")}


class SymbolicMap:
    """The symbolic work of a build miss on one map: derivatives and common subexpressions.

    Expressions stay in the engine's own form (symengine's when it can express the map) until
    :meth:`cse` returns SymPy trees of the reduced, shared code for printing.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
    variables : sequence of sympy.Symbol
        Differentiate with respect to these.
    params : sequence of sympy.Symbol
        The other free symbols.
    derivatives : bool
        False: no derivatives (``jac`` and ``hess`` empty), for a map whose values alone are
        compiled. The engine is still the one the map with derivatives would use (so the
        values code is the same): the derivatives are taken, and dropped, when the map holds
        a function whose derivative symengine may leave unevaluated.

    Attributes
    ----------
    engine : {"symengine", "sympy"}
    exprs : list
        The expressions (engine form).
    jac : list of (f, v, expr)
        ``∂g_f/∂x_v`` for each pair where it is not identically zero, f-major, v ascending.
    hess : list of (f, v, w, expr)
        ``∂²g_f/∂x_v∂x_w``, ``w <= v``, where not identically zero, in the same order.
    """

    def __init__(self, exprs, variables, params=(), derivatives=True):
        self.variables, self.params = tuple(variables), tuple(params)
        exprs = [sympy.sympify(e) for e in exprs]
        if _se is not None:
            try:
                self._init_symengine(exprs, derivatives)
                return
            except (TypeError, ValueError, RuntimeError, NotImplementedError, AttributeError):
                pass
        self.engine, self._tr = "sympy", None
        self.exprs = exprs
        self.jac, self.hess = (sympy_derivatives(exprs, self.variables) if derivatives
                               else ([], []))
        self._index = {s: k for k, s in enumerate(self.variables + self.params)}

    def _init_symengine(self, exprs, derivatives):
        tr = _Translation(self.variables + self.params)
        sx = tr.forward(exprs)
        sv = tr.se[:len(self.variables)]
        jac, hess = [], []
        check = derivatives or not all(_closed_form(e, set()) for e in sx)
        for f, e in enumerate(sx if check else ()):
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
        seen = set()
        if any(_unevaluated(e, seen) for e in [j[2] for j in jac] + [h[3] for h in hess]):
            raise ValueError("symengine left an unevaluated derivative")
        self.engine, self._tr = "symengine", tr
        self.exprs, self.jac, self.hess = sx, (jac if derivatives else []), (
            hess if derivatives else [])
        self._index = {s: k for k, s in enumerate(tr.se)}

    def reads(self, e):
        """Indices (variables first, then parameters) of the symbols ``e`` reads."""
        return {self._index[s] for s in e.free_symbols}

    def cse(self, exprs):
        """``(replacements, reduced)`` of expressions of this map, as SymPy trees.

        As :func:`sympy.cse`, the subexpressions named ``c0, c1, ...``, in the caller's
        symbols (which must not be called ``c<digits>``).
        """
        exprs = list(exprs)
        if not exprs:
            return [], []
        if self._tr is None:
            return sympy.cse(exprs, symbols=sympy.numbered_symbols("c"), optimizations="basic")
        return _symengine_cse(self._tr, exprs)

    def to_sympy(self, exprs):
        """SymPy trees of expressions of this map (unevaluated for symengine's)."""
        return list(exprs) if self._tr is None else self._tr.backward(exprs)


#: symengine functions whose derivatives symengine writes in closed form (with sums, products,
#: powers, numbers, symbols and the constants): values-only maps of these skip the derivatives.
_CLOSED_FORM = frozenset(("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh",
                          "tanh", "asinh", "acosh", "atanh", "log", "sec", "csc", "cot"))


def _closed_form(e, seen):
    """Whether a symengine tree is made of :data:`_CLOSED_FORM` functions and arithmetic."""
    if e in seen:
        return True
    seen.add(e)
    if e.is_Symbol or e.is_Number or type(e).__name__ in _SE_CONSTANTS:
        return True
    if not (e.is_Add or e.is_Mul or e.is_Pow or type(e).__name__ in _CLOSED_FORM):
        return False
    return all(_closed_form(a, seen) for a in e.args)


def _unevaluated(e, seen):
    """Whether a symengine tree holds a Derivative or Subs (``seen``: visited subtrees)."""
    if e in seen:
        return False
    seen.add(e)
    if type(e).__name__ in ("Derivative", "Subs"):
        return True
    return any(_unevaluated(a, seen) for a in e.args)


def _symengine_cse(tr, sx):
    reps, reduced = _se.cse(sx)
    names = {_se.Symbol(str(s)): sympy.Symbol(f"c{k}") for k, (s, _) in enumerate(reps)}
    if {str(k) for k in names} & {s.name for s in tr.plain}:
        raise ValueError("symengine's subexpression names clash with the symbols")
    memo = {}
    back = {**{s: v for s, v in zip(tr.se, tr.symbols)}, **names}
    rhs = [_to_sympy(e, back, memo) for _, e in reps]
    return ([(names[_se.Symbol(str(s))], e) for (s, _), e in zip(reps, rhs)],
            [_to_sympy(e, back, memo) for e in reduced])


def derivatives(exprs, variables, symbols=None):
    """Structurally nonzero first and lower-triangle second derivatives, as SymPy expressions.

    ``symbols``: every free symbol of ``exprs`` (default ``variables``), variables first.
    Returns ``(jac, hess, engine)`` as the attributes of :class:`SymbolicMap`.
    """
    variables = tuple(variables)
    params = tuple(s for s in (symbols or ()) if s not in variables)
    m = SymbolicMap(exprs, variables, params)
    je = m.to_sympy([j[2] for j in m.jac])
    he = m.to_sympy([h[3] for h in m.hess])
    return ([(f, v, e) for (f, v, _), e in zip(m.jac, je)],
            [(f, v, w, e) for (f, v, w, _), e in zip(m.hess, he)], m.engine)


def common_subexpressions(exprs, symbols):
    """Common subexpressions of SymPy ``exprs`` in ``symbols``: as :func:`sympy.cse`.

    symengine's ``cse`` when it can express every expression, else SymPy's
    (``optimizations="basic"``); the subexpressions are named ``c0, c1, ...``.
    """
    exprs = [sympy.sympify(e) for e in exprs]
    if not exprs:
        return [], []
    if _se is not None:
        try:
            tr = _Translation(symbols)
            return _symengine_cse(tr, tr.forward(exprs))
        except (TypeError, ValueError, RuntimeError, NotImplementedError, AttributeError):
            pass
    return sympy.cse(exprs, symbols=sympy.numbered_symbols("c"), optimizations="basic")
