"""python-control's bases, costs and constraints as ntgpy objects (:mod:`ntgpy.interop.control`).

The costs and constraints are python-control's own objects (callables ``cost(x, u)``, tuples
``(scipy.optimize.LinearConstraint, A, lb, ub)``), made without python-control; they work on
numbers and on SymPy expressions alike.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.optimize as opt
from numpy.typing import ArrayLike

from ..bspline import BSplineBasis, BSplineProduct

__all__ = ["BSplineFamily", "as_basis", "quadratic_cost", "state_range_constraint",
           "input_range_constraint"]


def BSplineFamily(breakpoints: ArrayLike, degree: int | Sequence[int],  # noqa: N802 (its name)
                  smoothness: int | Sequence[int] | None = None,
                  vars: int | None = None) -> BSplineBasis | BSplineProduct:
    """python-control's ``BSplineFamily``: an ntgpy spline space per flat output.

    Parameters
    ----------
    breakpoints : array_like
        Strictly increasing; the first and last are the horizon's ends.
    degree : int or sequence of int
        Per flat output (a sequence needs ``vars``), or one for all.
    smoothness : int or sequence of int, optional
        Continuity at interior breakpoints; default ``degree - 1`` (python-control's).
    vars : int, optional
        Number of flat outputs; ``None``: one space shared by every output.

    Returns
    -------
    BSplineBasis (shared) or BSplineProduct (per output)

    Examples
    --------
    >>> BSplineFamily([0, 2, 4], [4, 6], vars=2).ncoefs
    (6, 8)
    >>> BSplineFamily([0, 2, 4], 6).ncoef
    8
    """
    if vars is None:
        if isinstance(degree, (Sequence, np.ndarray)) or isinstance(smoothness,
                                                                    (Sequence, np.ndarray)):
            raise ValueError(f"vars must give the number of flat outputs when degree or "
                             f"smoothness is per output, got degree={degree!r}, "
                             f"smoothness={smoothness!r}")
        return BSplineBasis(breakpoints, degree, degree - 1 if smoothness is None else smoothness)
    return BSplineProduct.from_values(breakpoints, degree, smoothness, noutputs=vars)


def as_basis(basis: Any, system: Any, t0: float, t1: float) -> BSplineBasis | BSplineProduct:
    """An ntgpy spline space on ``[t0, t1]`` from ntgpy's or python-control's description.

    Parameters
    ----------
    basis : None, BSplineBasis, BSplineProduct, or python-control's BSplineFamily,
        PolyFamily or BezierFamily
        ``None``: python-control's default, polynomials of degree
        ``2 (nstates + ninputs) - 1``. A ``PolyFamily(N)`` or ``BezierFamily(N)`` is the same
        space as one polynomial piece of degree ``N - 1``.
    system : FlatSystem
    t0, t1 : float
        The horizon, which the space must span.

    Raises
    ------
    TypeError
        Another kind of basis.
    ValueError
        A space whose interval is not ``[t0, t1]``.
    """
    if basis is None:  # python-control's default PolyFamily(2 (nstates + ninputs))
        n = 2 * (system.nstates + system.ninputs)
        basis = BSplineBasis([t0, t1], n - 1, n - 2)
    elif not isinstance(basis, (BSplineBasis, BSplineProduct)):
        kind = type(basis).__name__
        if kind == "BSplineFamily" and hasattr(basis, "knotpoints"):
            if basis.nvars is None:
                basis = BSplineBasis(basis.breakpoints, basis.degree[0], basis.smoothness[0])
            else:
                basis = BSplineProduct.from_values(basis.breakpoints, basis.degree,
                                                   basis.smoothness, noutputs=basis.nvars)
        elif kind in ("PolyFamily", "BezierFamily") and getattr(basis, "nvars", None) is None:
            # the same space: polynomials of degree N - 1 on the horizon
            basis = BSplineBasis([t0, t1], basis.N - 1, basis.N - 2)
        else:
            raise TypeError(f"basis must be an ntgpy BSplineBasis/BSplineProduct or "
                            f"python-control's BSplineFamily, PolyFamily or BezierFamily, got "
                            f"{kind}")
    if not np.allclose(basis.interval, (t0, t1), rtol=0, atol=1e-12 * max(1.0, abs(t1))):
        raise ValueError(f"basis must span the horizon [{t0:g}, {t1:g}] of timepts, got "
                         f"{basis.interval}")
    return basis


def _weight(name, W, n):
    W = np.atleast_2d(np.asarray(W, dtype=float))
    if W.size == 1:
        return np.eye(n) * W.item()
    if W.shape != (n, n):
        raise ValueError(f"{name} must be a scalar or an ({n}, {n}) matrix, got shape {W.shape}")
    return W


def quadratic_cost(sys: Any, Q: ArrayLike | None, R: ArrayLike | None, x0: ArrayLike = 0,
                   u0: ArrayLike = 0) -> Callable:
    """``cost(x, u) = (x − x0)ᵀ Q (x − x0) + (u − u0)ᵀ R (u − u0)``, python-control's
    ``quadratic_cost``; works on numbers and on SymPy expressions.

    ``Q`` or ``R`` may be ``None`` (no term) or a scalar (times the identity).
    """
    Q = None if Q is None else _weight("Q", Q, sys.nstates)
    R = None if R is None else _weight("R", R, sys.ninputs)
    x0, u0 = _nominal("x0", x0, sys.nstates), _nominal("u0", u0, sys.ninputs)

    def cost(x, u):
        total = 0
        for W, v, v0 in ((Q, x, x0), (R, u, u0)):
            if W is not None:
                d = np.asarray(v) - v0      # floats, or objects for SymPy expressions
                total = total + d @ W @ d
        return total.item() if isinstance(total, np.ndarray) else total

    return cost


def _nominal(name, value, n):
    try:
        v = np.array(np.broadcast_to(np.asarray(value, dtype=float).ravel(), (n,)))
    except ValueError:
        raise ValueError(f"{name} must be a scalar or {n} values, got {value!r}") from None
    return v


def _range_constraint(kind, sys, lb, ub, first):
    n, m = (sys.nstates, sys.ninputs) if first else (sys.ninputs, sys.nstates)
    lb, ub = np.atleast_1d(np.asarray(lb, dtype=float)), np.atleast_1d(np.asarray(ub, dtype=float))
    if lb.shape != (n,) or ub.shape != (n,):
        raise ValueError(f"lb and ub must have one bound per {kind} ({n}), got shapes "
                         f"{lb.shape} and {ub.shape}")
    A = np.hstack([np.eye(n), np.zeros((n, m))] if first else [np.zeros((n, m)), np.eye(n)])
    return (opt.LinearConstraint, A, lb, ub)


def state_range_constraint(sys: Any, lb: ArrayLike, ub: ArrayLike) -> tuple:
    """``lb <= x <= ub`` as python-control's tuple ``(LinearConstraint, A, lb, ub)``."""
    return _range_constraint("state", sys, lb, ub, first=True)


def input_range_constraint(sys: Any, lb: ArrayLike, ub: ArrayLike) -> tuple:
    """``lb <= u <= ub`` as python-control's tuple ``(LinearConstraint, A, lb, ub)``."""
    return _range_constraint("input", sys, lb, ub, first=False)
