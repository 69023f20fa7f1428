"""The costs and constraints of a problem as the user wrote them (layer 3, for :mod:`ntgpy.ocp`).

:class:`ntgpy.ocp.OptimalControlProblem` needs the user's functions on the flat maps
(expressions of the flag) to build; on plain symbols ``x``, ``u``, ``p`` only for
:attr:`~ntgpy.ocp.OptimalControlProblem.functions` (exporters, plots). So the latter are a
:class:`PlainExpressions`, the user's function called when read: a build from the cache calls
each function once, on the flat maps (on the paper's centralized problem the calls on plain
symbols took about 3 ms of a warm build's 20-25 ms).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .flat import as_expressions, symbolic_call_error

__all__ = ["LocationFunctions", "PlainExpressions", "as_written"]


@dataclass(frozen=True)
class LocationFunctions:
    """The cost and constraint functions of one location as the user wrote them.

    Expressions in ``OptimalControlProblem.state_symbols``, ``input_symbols`` and the
    system's ``param_symbols``, before the flat maps are substituted (the NLP evaluates them on
    the flag, ``x = x(flag)``, ``u = u(flag)``). Exporters use them (:mod:`ntgpy.interop`).

    Attributes
    ----------
    location : {"initial", "trajectory", "final"}
    cost : sympy.Expr or None
    constraints : tuple of sympy.Expr
        Every constraint function of the location, in row order.
    """

    location: str
    cost: object
    constraints: tuple



class PlainExpressions(Sequence):
    """A cost's or constraint's expressions on plain symbols ``x``, ``u``, ``p``, computed on
    first use.

    Only :attr:`OptimalControlProblem.functions` (exporters, plots) reads them, so a build
    calls the user's function on plain symbols only then (a build from the cache needs the
    expressions on the flat maps alone). A function that returns another number of
    expressions there than on the flat maps (one that inspects its arguments) is a
    ``ValueError`` when they are read.
    """

    def __init__(self, label, fun, args, count):
        self._label, self._fun, self._args, self._count = label, fun, args, int(count)
        self._values = None

    def _built(self):
        if self._values is None:
            try:
                values = as_expressions(self._label, self._fun(*self._args))
            except (TypeError, AttributeError) as exc:
                raise symbolic_call_error(f"{self._label} (x, u, p)", exc) from None
            if len(values) != self._count:   # a function that inspects its arguments
                raise ValueError(f"{self._label} returned {self._count} expressions on the "
                                 f"flat maps but {len(values)} on plain symbols")
            self._values = tuple(values)
        return self._values

    def __len__(self):
        return self._count

    def __getitem__(self, i):
        return self._built()[i]

    def __getstate__(self):   # pickled as the expressions (the function may be a lambda)
        return {**self.__dict__, "_fun": None, "_args": (), "_values": self._built()}


def as_written(cost, constraints):
    """``(cost or None, constraint functions)`` of a location from its
    :class:`PlainExpressions`: the cost's (one expression, or empty) and each constraint's."""
    return (cost[0] if cost else None), tuple(e for g in constraints for e in g)
