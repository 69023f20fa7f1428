"""python-control's spline bases as ntgpy spline spaces (:mod:`ntgpy.interop.control`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..bspline import BSplineBasis, BSplineProduct

__all__ = ["BSplineFamily", "as_basis"]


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
