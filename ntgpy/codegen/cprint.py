"""C text of SymPy expressions for the generated routines (layer 2, :mod:`ntgpy.codegen`).

:class:`CPrinter` is SymPy's C99 printer with integer and half-integer powers as
multiplications and a direct path for the common nodes; :func:`c_assignments` writes the
statements of a routine's loop body (common subexpressions as ``const double`` locals, each
store right after the subexpressions it needs); :data:`C_HEADER` starts every generated source.
Used by :mod:`ntgpy.codegen.c` (the pointwise routines) and :mod:`ntgpy.codegen.rk4`.
"""

from __future__ import annotations

import re

import sympy
from sympy.printing.c import C99CodePrinter

from .cache import UnsupportedExpression
from .numpy_gen import common_subexpressions

__all__ = ["C_HEADER", "MATH_MACROS", "CPrinter", "c_assignments"]

_MAX_INLINE_POWER = 64

def _power_chain(n):
    """C statements computing ``r = x**n`` by repeated squaring (``n >= 2``)."""
    lines, acc, sq, k = [], None, "x", n
    step = 0
    while k:
        if k & 1:
            if acc is None:
                acc = sq
            else:
                lines.append(f"const double r{step} = {acc} * {sq};")
                acc = f"r{step}"
                step += 1
        k >>= 1
        if k:
            lines.append(f"const double s{step} = {sq} * {sq};")
            sq = f"s{step}"
            step += 1
    return lines, acc


class CPrinter(C99CodePrinter):
    """C99 printer with integer and half-integer powers as multiplications.

    ``x**n`` for integer ``2 <= |n| <= 64`` calls a generated ``static inline`` helper
    ``ntg_pow<n>`` (repeated squaring); ``x**(k + 1/2)`` is ``ntg_pow<k>(x) * sqrt(x)``;
    negative exponents take the reciprocal. Integers too large for a C ``int`` print as
    doubles (as numpy converts them).
    """

    def __init__(self):
        super().__init__({"strict": True})
        self.powers = set()

    def _ipow(self, base, n):
        if n == 1:
            return base
        self.powers.add(n)
        return f"ntg_pow{n}({base})"

    def _print_Pow(self, expr):
        b, e = expr.base, expr.exp
        if e.is_Integer and 2 <= abs(int(e)) <= _MAX_INLINE_POWER:
            s = self._ipow(self._print(b), abs(int(e)))
            return s if e > 0 else f"(1.0/{s})"
        if e.is_Rational and e.q == 2 and 3 <= abs(e.p) <= 2 * _MAX_INLINE_POWER + 1:
            base = self._print(b)
            s = f"({self._ipow(base, (abs(int(e.p)) - 1) // 2)}*sqrt({base}))"
            return s if e > 0 else f"(1.0/{s})"
        if e == sympy.Rational(-1, 2):
            return f"(1.0/sqrt({self._print(b)}))"
        return super()._print_Pow(expr)

    def _print_Integer(self, expr):
        if abs(int(expr)) >= 2**31:
            return repr(float(expr))
        return super()._print_Integer(expr)

    # -- the fast path ---------------------------------------------------------------------------
    # SymPy's printers sort every sum and product (``as_ordered_terms``, ``as_ordered_factors``)
    # and query assumptions on the way: ~80 % of printing time, 0.3 s of a planar VTOL's
    # build. ``code`` prints the common nodes directly in the trees' own argument order (the
    # same values to rounding: floating-point sums and products evaluated in another order),
    # and hands any other node to the printer above.
    def code(self, expr, rename):
        """C text of ``expr`` with the symbols in ``rename`` printed as their images.

        Sums, products, powers, numbers, symbols and the functions of ``_C_CALLS`` are
        printed here; any other node as :class:`sympy.printing.c.C99CodePrinter` prints it.
        """
        if expr.is_Symbol:
            return self._print(rename.get(expr, expr))
        if expr.is_Add:
            out = []
            for t in expr.args:
                s = self.code(t, rename)
                if t.is_Add:
                    s = f"({s})"
                if out:
                    out.append(f" - {s[1:]}" if s[0] == "-" else f" + {s}")
                else:
                    out.append(s)
            return "".join(out)
        if expr.is_Mul:
            return self._code_mul(expr, rename)
        if expr.is_Pow:
            return self._code_pow(expr.base, expr.exp, rename)
        if expr.is_Integer:
            return self._print_Integer(expr)
        if expr.is_Rational:
            return f"{_double(expr.p)}/{_double(expr.q)}"
        if expr.is_Float and expr.is_finite:
            return repr(float(expr))
        fn = _C_CALLS.get(type(expr).__name__) if expr.is_Function else None
        if fn is not None and len(expr.args) == (2 if fn == "atan2" else 1):
            return f"{fn}({', '.join(self.code(a, rename) for a in expr.args)})"
        return self.doprint(expr.xreplace(rename))

    def _factor(self, f, rename):
        s = self.code(f, rename)
        return f"({s})" if f.is_Add or (f.is_Mul and s[0] == "-") else s

    def _code_mul(self, expr, rename):
        """A product: ``-a*b/(c*d)`` with the numeric coefficient split into numerator and
        denominator and factors of negative rational exponents in the denominator (as
        SymPy's printer)."""
        sign, num, den = "", [], []
        for f in expr.args:
            if f.is_Number and f.is_extended_real:
                if f.is_negative:
                    sign, f = ("" if sign else "-"), -f
                if f.is_Rational:
                    if f.p != 1:
                        num.append(_double(f.p))
                    if f.q != 1:
                        den.append(_double(f.q))
                    continue
            if f.is_Pow and f.exp.is_Rational and f.exp.is_negative:
                d = self._code_pow(f.base, -f.exp, rename)
                den.append(f"({d})" if f.exp == -1 and (f.base.is_Add or f.base.is_Mul) else d)
            else:
                num.append(self._factor(f, rename))
        text = "*".join(num) or "1.0"
        if den:
            text += "/" + (den[0] if len(den) == 1 else f"({'*'.join(den)})")
        return sign + text

    def _code_pow(self, b, e, rename):
        if e.is_Integer and 2 <= abs(int(e)) <= _MAX_INLINE_POWER:
            s = self._ipow(self.code(b, rename), abs(int(e)))
            return s if e > 0 else f"(1.0/{s})"
        if e.is_Rational and e.q == 2 and 3 <= abs(e.p) <= 2 * _MAX_INLINE_POWER + 1:
            base = self.code(b, rename)
            s = f"({self._ipow(base, (abs(int(e.p)) - 1) // 2)}*sqrt({base}))"
            return s if e > 0 else f"(1.0/{s})"
        if e == 1:
            return self.code(b, rename)
        if e == -1:
            return f"(1.0/{self._factor(b, rename)})"
        if e == sympy.S.Half:
            return f"sqrt({self.code(b, rename)})"
        if e == -sympy.S.Half:
            return f"(1.0/sqrt({self.code(b, rename)}))"
        return self.doprint(sympy.Pow(b, e, evaluate=False).xreplace(rename))

    def helpers(self):
        out = []
        for n in sorted(self.powers):
            lines, r = _power_chain(n)
            body = " ".join(lines)
            out.append(f"static inline double ntg_pow{n}(double x) {{ {body} return {r}; }}")
        return out


#: SymPy functions printed as the C99 function of this name (one argument; atan2 two).
_C_CALLS = {**{k: k for k in ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh",
                              "tanh", "asinh", "acosh", "atanh", "exp", "log")}, "Abs": "fabs"}


def _double(n):
    """An integer as a C double literal (``3.0``), so that ``p/q`` divides in floating point."""
    return repr(float(n))


# The constants SymPy's C printer writes by name (``get_math_macros``), with glibc's values:
# C99 (``-std=c99``) does not define them.
MATH_MACROS = {
    "M_E": "2.7182818284590452354", "M_LOG2E": "1.4426950408889634074",
    "M_LOG10E": "0.43429448190325182765", "M_LN2": "0.69314718055994530942",
    "M_LN10": "2.30258509299404568402", "M_PI": "3.14159265358979323846",
    "M_PI_2": "1.57079632679489661923", "M_PI_4": "0.78539816339744830962",
    "M_1_PI": "0.31830988618379067154", "M_2_PI": "0.63661977236758134308",
    "M_2_SQRTPI": "1.12837916709551257390", "M_SQRT2": "1.41421356237309504880",
    "M_SQRT1_2": "0.70710678118654752440",
}
_MACROS_C = "\n".join(f"#ifndef {k}\n#define {k} {v}\n#endif" for k, v in MATH_MACROS.items())
#: Includes and math constants every generated source starts with (after its comment line).
C_HEADER = "\n".join(["#include <math.h>", "#include <stdint.h>", _MACROS_C])


def c_assignments(exprs, targets, rename, name, indent="    ", cse=None):
    """C statements storing SymPy expressions into C lvalues, sharing common subexpressions.

    One common-subexpression pass over ``exprs`` (``cse``, default ``sympy.cse`` with
    ``optimizations="basic"``);
    the subexpressions become ``const double c0, c1, ...`` locals and each pair a
    ``target = expr;``, printed by the C99 printer of :func:`generate_c` (integer powers as
    multiplications), each store right after the subexpressions it needs (so the expressions
    must not read the targets).

    Parameters
    ----------
    exprs : sequence of sympy.Expr
    targets : sequence of str
        The C lvalue of each expression (``"out[3]"``).
    rename : dict of sympy.Symbol to sympy.Symbol
        Replaces the free symbols by the names of C locals (applied after ``cse``); the
        locals must not be called ``c<digits>``.
    name : str
        For error messages.
    indent : str
    cse : callable, optional
        ``cse(exprs) -> (replacements, reduced)`` as :func:`sympy.cse`, the subexpressions
        named ``c<digits>``.

    Returns
    -------
    lines : list of str
        The statements.
    helpers : list of str
        ``static inline`` power helpers the statements call, to place before the function.

    Raises
    ------
    UnsupportedExpression
        An expression has no C translation.
    """
    exprs, targets = list(exprs), list(targets)
    if len(exprs) != len(targets):
        raise ValueError(f"{name}: {len(exprs)} expressions for {len(targets)} targets")
    printer = CPrinter()
    lines = []
    if exprs:
        reps, reduced = common_subexpressions(exprs, cse)
        try:
            defs = {str(sym): f"{indent}const double {sym} = {printer.code(e, rename)};"
                    for sym, e in reps}
            stores = [f"{indent}{t} = {printer.code(e, rename)};"
                      for t, e in zip(targets, reduced)]
        except NotImplementedError as exc:  # sympy's PrintMethodNotImplementedError
            raise UnsupportedExpression(f"{name}: no C translation: {exc}") from exc
        lines = _demand_order(defs, stores)
    return lines, printer.helpers()


_LOCAL = re.compile(r"\bc\d+\b")


def _demand_order(defs, stores):
    """The statements with each store right after the subexpressions it needs, each
    subexpression just before its first use (depth first): shorter live ranges than all
    subexpressions first, so gcc spends less time in register allocation (~8 % of its time
    on a planar VTOL's routines). The values are unchanged: each statement computes what it
    did, and only the stores' targets are written, which no expression reads."""
    deps = {k: _LOCAL.findall(v.split("=", 1)[1]) for k, v in defs.items()}
    out, done = [], set()

    def emit(roots):
        stack = [(k, False) for k in reversed(roots)]
        while stack:
            k, ready = stack.pop()
            if k in done:
                continue
            if ready:
                done.add(k)
                out.append(defs[k])
            else:
                stack.append((k, True))
                stack.extend((d, False) for d in reversed(deps[k]) if d not in done)

    for line in stores:
        emit(_LOCAL.findall(line.split("=", 1)[1]))
        out.append(line)
    emit(list(defs))   # any subexpression no store reads, in order
    return out
