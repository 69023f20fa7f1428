"""Clear errors for user maps that fail on SymPy symbols (layer 2, beside the code generator).

Maps, costs and constraints are called once on SymPy symbols and then differentiated and
compiled (:mod:`ntgpy.flat`, :mod:`ntgpy.codegen`); :func:`symbolic_call_error` turns the
errors of a map written for numbers into one that says what to write instead.
"""

from __future__ import annotations

import re
import traceback

__all__ = ["symbolic_call_error"]


def symbolic_call_error(name, exc):
    """A clear ``TypeError`` for a user function that failed on SymPy symbols.

    Maps are called once on SymPy symbols, so they must be written with ``+ - * / **`` and
    ``sympy`` functions; ``math.sin``, ``numpy.sin`` or ``if y > 0`` fail there with errors
    that never mention SymPy. The message names the offending call from the user's source line.
    """
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if "/sympy/" not in f.filename and "/numpy/" not in f.filename]
    line = (frames[-1].line or "").strip() if frames else ""
    m = re.search(r"\b(math|np|numpy)\.(\w+)", line)
    if m:
        what = (f"it calls {m.group(0)}, which cannot take a SymPy symbol: use "
                f"sympy.{m.group(2).replace('arctan', 'atan').replace('arc', 'a')}")
    elif "convert expression to float" in str(exc):
        what = "it calls a math function on a symbol: use the sympy function of that name"
    elif "ufunc" in str(exc):
        what = "it calls a numpy function on a symbol: use the sympy function of that name"
    elif "truth value" in str(exc):
        what = ("it branches on a symbol (if/and/or/min/max on an expression): use "
                "sympy.Piecewise, sympy.Min/Max or a smooth formula")
    else:
        what = f"{type(exc).__name__}: {exc}"
    where = f" (at: {line})" if line else ""
    return TypeError(f"{name} must be written with SymPy (it is called once on SymPy symbols, "
                     f"then differentiated exactly); {what}{where}")
