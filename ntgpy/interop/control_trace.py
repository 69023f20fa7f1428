"""python-control's numpy maps traced on SymPy symbols (:mod:`ntgpy.interop.control`).

ntgpy differentiates a flat system's maps exactly, so it calls them once on SymPy symbols.
python-control's maps are written for numbers: ``np.zeros(3)`` filled entry by entry,
``np.arctan2``, ``np.cos``. :func:`with_sympy_numpy` calls such a function with the names of
its module that are bound to numpy rebound, for that call only (in a copy of its globals), to
a namespace whose elementary functions are SymPy's and whose arrays hold objects. Only the
function itself is rebound: a helper it calls from elsewhere still sees numpy, and fails with
the message of :func:`ntgpy.flat.symbolic_call_error`.

Written here because no library does this direction: ``sympy.lambdify`` turns expressions
into numpy code, and the array-API or ``__array_function__`` protocols do not reach numpy's
ufuncs on SymPy objects nor the float arrays that ``np.zeros`` allocates.
"""

from __future__ import annotations

import types
from collections.abc import Callable

import numpy as np
import sympy

__all__ = ["SymbolArray", "symbol_array", "expression_list", "with_sympy_numpy",
           "SYMPY_OF_NUMPY"]

# numpy's elementwise functions and their SymPy equivalents
SYMPY_OF_NUMPY = {
    "sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "arcsin": sympy.asin,
    "arccos": sympy.acos, "arctan": sympy.atan, "arctan2": sympy.atan2, "sinh": sympy.sinh,
    "cosh": sympy.cosh, "tanh": sympy.tanh, "exp": sympy.exp, "log": sympy.log,
    "sqrt": sympy.sqrt, "abs": sympy.Abs, "absolute": sympy.Abs,
    "hypot": lambda a, b: sympy.sqrt(a**2 + b**2), "square": lambda a: a**2,
}
_OBJECT_ARRAYS = ("zeros", "ones", "empty", "zeros_like", "ones_like", "empty_like", "full",
                  "array", "asarray")


class SymbolArray(np.ndarray):
    """An object array of SymPy expressions whose scalar results stay 0-d arrays.

    python-control's costs end in ``.item()`` (``((x - x0) @ Q @ (x - x0)).item()``); numpy
    returns the bare SymPy object for a 1-D @ 1-D product of object arrays, which has no
    ``item``. Keeping scalar results as arrays lets those functions run unchanged.
    """

    def __array_wrap__(self, arr, context=None, return_scalar=False):
        return np.asarray(arr).view(SymbolArray)


def symbol_array(values) -> SymbolArray:
    """``values`` (SymPy expressions) as a 1-D :class:`SymbolArray`."""
    return np.array(list(values), dtype=object).view(SymbolArray)


def expression_list(value) -> list:
    """A traced function's value (an array, a sequence or one expression) as a list."""
    if isinstance(value, np.ndarray):
        return list(np.asarray(value, dtype=object).ravel())
    return value


def _elementwise(fun):
    def apply(*args):
        if any(isinstance(a, np.ndarray) for a in args):
            return np.vectorize(fun, otypes=[object])(*args)
        return fun(*args)
    return apply


def _object_array(name):
    make = getattr(np, name)

    def build(*args, dtype=None, **kwargs):
        if name == "empty":                      # no garbage entries in an object array
            return np.zeros(*args, dtype=object, **kwargs)
        return make(*args, dtype=object, **kwargs)
    return build


class _SympyNumpy(types.SimpleNamespace):
    """numpy, with SymPy's elementary functions and object arrays."""

    def __getattr__(self, name):
        if name in SYMPY_OF_NUMPY:
            return _elementwise(SYMPY_OF_NUMPY[name])
        if name in _OBJECT_ARRAYS:
            return _object_array(name)
        return getattr(np, name)


def with_sympy_numpy(fn: Callable) -> Callable:
    """``fn`` (a function or bound method) with its module's numpy names rebound for SymPy.

    A global bound to the numpy module becomes a namespace with SymPy's ``sin``, ``arctan2``
    etc. (:data:`SYMPY_OF_NUMPY`) and object-dtype ``zeros``/``array``; a global bound to one of
    those numpy functions (``from numpy import cos``) becomes SymPy's. The original function and
    its module are not changed. Other callables are returned as they are.
    """
    target = fn.__func__ if isinstance(fn, types.MethodType) else fn
    if not isinstance(target, types.FunctionType):
        return fn
    shim = _SympyNumpy()
    glob = dict(target.__globals__)
    for name, value in target.__globals__.items():
        if value is np:
            glob[name] = shim
        elif (fname := getattr(value, "__name__", None)) in SYMPY_OF_NUMPY and getattr(
                np, str(fname), None) is value:
            glob[name] = getattr(shim, str(fname))
    new = types.FunctionType(target.__code__, glob, target.__name__, target.__defaults__,
                             target.__closure__)
    new.__kwdefaults__ = target.__kwdefaults__
    return types.MethodType(new, fn.__self__) if isinstance(fn, types.MethodType) else new
