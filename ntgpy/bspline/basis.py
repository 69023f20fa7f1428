"""One spline space: :class:`BSplineBasis` on breakpoints, with its knots, collocation
matrices of every derivative and least-squares fits (layer 1; see :mod:`ntgpy.bspline`)."""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline

__all__ = ["BSplineBasis", "uniform_breakpoints"]


def check_int(name: str, value: object, minimum: int | None = None) -> int:
    """``value`` as an int, or a TypeError/ValueError naming ``name`` (the package's check)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {value!r} of type {type(value).__name__}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def uniform_breakpoints(t0, t1, nintervals):
    """Breakpoints of ``nintervals`` equal intervals over ``[t0, t1]``.

    Parameters
    ----------
    t0, t1 : float
        Interval ends, ``t0 < t1``, both finite.
    nintervals : int
        Number of intervals, >= 1.

    Returns
    -------
    ndarray, shape (nintervals + 1,)

    Examples
    --------
    >>> uniform_breakpoints(0.0, 6.0, 8)
    array([0.  , 0.75, 1.5 , 2.25, 3.  , 3.75, 4.5 , 5.25, 6.  ])
    """
    nintervals = check_int("nintervals", nintervals, 1)
    t0, t1 = float(t0), float(t1)
    if not (np.isfinite(t0) and np.isfinite(t1)) or not t0 < t1:
        raise ValueError(f"need finite t0 < t1, got t0={t0!r}, t1={t1!r}")
    return np.linspace(t0, t1, nintervals + 1)


def check_derivatives(bases, nderivs):
    """``bases`` (one per output) have the derivatives ``nderivs`` that a system reads."""
    for j, (r, b) in enumerate(zip(nderivs or (), bases)):
        if r > b.degree:
            raise ValueError(f"the flat system reads derivative {r} of flat output {j}, but its "
                             f"spline of degree={b.degree} has only derivatives up to "
                             f"{b.degree}; use a basis of degree >= {r} for that output")
    return bases


class BSplineBasis:
    """Spline space of given degree and interior smoothness on breakpoints.

    Parameters
    ----------
    breakpoints : array_like, shape (ninterv + 1,)
        Strictly increasing, finite breakpoints (the knots without repetition).
    degree : int
        Polynomial degree on each interval (NTG's order minus one), >= 1.
    smoothness : int
        Continuity :math:`C^s` across interior breakpoints, ``0 <= smoothness < degree``
        (NTG's mult minus one). ``smoothness = -1`` (discontinuous) is not supported.

    Attributes
    ----------
    breakpoints : ndarray
    degree, smoothness : int
    order, mult : int
        NTG's names: ``degree + 1`` and ``smoothness + 1``.
    knots : ndarray
        Knot vector: end knots repeated ``degree + 1`` times, interior breakpoints repeated
        ``degree - smoothness`` times.
    ncoef : int
        Dimension of the space, ``ninterv·(order − mult) + mult``.

    Examples
    --------
    The paper's basis (Section V): 8 equal intervals on [0, 6], degree 5 (order 6), C².

    >>> basis = BSplineBasis(uniform_breakpoints(0, 6, 8), degree=5, smoothness=2)
    >>> basis.ncoef
    27
    >>> import numpy as np
    >>> D1 = basis.collocation(np.linspace(0, 6, 121), deriv=1)
    >>> D1.shape
    (121, 27)
    """

    def __init__(self, breakpoints, degree, smoothness):
        bp = np.asarray(breakpoints, dtype=float)
        if bp.ndim != 1 or bp.size < 2:
            raise ValueError(
                f"breakpoints must be a 1-D array of at least 2 values, got shape {bp.shape}")
        if not np.all(np.isfinite(bp)):
            raise ValueError(f"breakpoints must be finite, got {bp!r}")
        if not np.all(np.diff(bp) > 0):
            raise ValueError(f"breakpoints must be strictly increasing, got {bp!r}")
        degree = check_int("degree", degree, 1)
        smoothness = check_int("smoothness", smoothness)
        if not 0 <= smoothness < degree:
            raise ValueError(
                f"smoothness must satisfy 0 <= smoothness < degree={degree}, got {smoothness}")
        bp.setflags(write=False)
        self._breakpoints = bp
        self._degree = degree
        self._smoothness = smoothness
        interior = np.repeat(bp[1:-1], degree - smoothness)
        knots = np.concatenate([np.full(degree + 1, bp[0]), interior, np.full(degree + 1, bp[-1])])
        knots.setflags(write=False)
        self._knots = knots

    @classmethod
    def uniform(cls, t0, t1, nintervals, degree, smoothness):
        """Basis on ``nintervals`` equal intervals over ``[t0, t1]``.

        Examples
        --------
        >>> BSplineBasis.uniform(0, 6, 8, 5, 2).ncoef
        27
        """
        return cls(uniform_breakpoints(t0, t1, nintervals), degree, smoothness)

    @classmethod
    def from_knots(cls, knots: ArrayLike, degree: int) -> BSplineBasis:
        """Basis of a clamped knot vector (end knots repeated ``degree + 1`` times, every
        interior breakpoint repeated the same number of times ``degree - smoothness``).

        ``knots``: e.g. :attr:`knots` of another basis or scipy's ``BSpline.t``. Knots that
        are not clamped, or interior multiplicities that differ (a smoothness varying from
        breakpoint to breakpoint), are a ``ValueError``.

        Examples
        --------
        >>> b = BSplineBasis.uniform(0, 6, 8, 5, 2)
        >>> BSplineBasis.from_knots(b.knots, 5) == b
        True
        """
        degree = check_int("degree", degree, 1)
        t = np.asarray(knots, dtype=float)
        if t.ndim != 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise ValueError(f"knots must be a 1-D, finite, non-decreasing array, got {t!r}")
        bp, mult = np.unique(t, return_counts=True)
        if bp.size < 2 or mult[0] != degree + 1 or mult[-1] != degree + 1:
            raise ValueError(f"knots must be clamped: both end knots repeated degree + 1 = "
                             f"{degree + 1} times, got multiplicities {mult.tolist()}")
        inner = set(mult[1:-1].tolist())
        if len(inner) > 1:
            raise ValueError(f"knots must repeat every interior breakpoint equally often "
                             f"(one smoothness), got multiplicities {mult[1:-1].tolist()}")
        return cls(bp, degree, degree - inner.pop() if inner else degree - 1)

    def output_bases(self, noutputs: int,
                     nderivs: Sequence[int] | None = None) -> tuple[BSplineBasis, ...]:
        """The space of each of ``noutputs`` flat outputs: this basis, shared by all.

        ``nderivs`` (the derivative of each output that a system reads) is checked.

        Examples
        --------
        >>> b = BSplineBasis.uniform(0, 1, 2, 3, 2)
        >>> b.output_bases(2) == (b, b)
        True
        """
        noutputs = check_int("noutputs", noutputs, 1)
        return check_derivatives((self,) * noutputs, nderivs)

    # -- attributes -------------------------------------------------------------------------
    breakpoints = property(lambda self: self._breakpoints)
    degree = property(lambda self: self._degree)
    smoothness = property(lambda self: self._smoothness)
    knots = property(lambda self: self._knots)
    order = property(lambda self: self._degree + 1)
    mult = property(lambda self: self._smoothness + 1)
    nintervals = property(lambda self: self._breakpoints.size - 1)

    @property
    def ncoef(self):
        return self.nintervals * (self.order - self.mult) + self.mult

    @property
    def interval(self):
        """``(t0, t1)``, the ends of the spline's domain."""
        return float(self._breakpoints[0]), float(self._breakpoints[-1])

    def __repr__(self):
        t0, t1 = self.interval
        return (f"BSplineBasis(breakpoints=<{self.nintervals + 1} on [{t0:g}, {t1:g}]>, "
                f"degree={self.degree}, smoothness={self.smoothness}, ncoef={self.ncoef})")

    def __eq__(self, other):
        return (isinstance(other, BSplineBasis) and self.degree == other.degree
                and self.smoothness == other.smoothness
                and np.array_equal(self.breakpoints, other.breakpoints))

    def __hash__(self):
        return hash((self.degree, self.smoothness, self.breakpoints.tobytes()))

    def __reduce__(self):
        return (type(self), (np.array(self._breakpoints), self._degree, self._smoothness))

    # -- evaluation -------------------------------------------------------------------------
    def _timepts(self, timepts):
        x = np.asarray(timepts, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"timepts must be a 1-D array, got shape {x.shape}")
        t0, t1 = self.interval
        if not np.all(np.isfinite(x)):
            raise ValueError("timepts must be finite")
        span = t1 - t0
        if x.size and (x.min() < t0 - 1e-12 * span or x.max() > t1 + 1e-12 * span):
            raise ValueError(
                f"timepts must lie in [{t0:g}, {t1:g}], got values in [{x.min():g}, {x.max():g}]")
        return np.clip(x, t0, t1)

    def collocation(self, timepts, deriv=0):
        """Sparse matrix mapping coefficients to the ``deriv``-th derivative at ``timepts``.

        Parameters
        ----------
        timepts : array_like, shape (T,)
            Times in ``[t0, t1]`` (NTG's collocation "breakpoints").
        deriv : int
            Derivative order, ``0 <= deriv <= degree``.

        Returns
        -------
        scipy.sparse.csr_array, shape (T, ncoef)
            Row ``k`` holds ``d^deriv B_j / dt^deriv (timepts[k])`` for every basis function
            ``B_j``; at most ``degree + 1`` nonzeros per row.

        Examples
        --------
        >>> basis = BSplineBasis.uniform(0, 1, 2, degree=3, smoothness=2)
        >>> M = basis.collocation([0.0, 0.5, 1.0])
        >>> M.sum(axis=1)   # partition of unity
        array([1., 1., 1.])
        """
        deriv = check_int("deriv", deriv, 0)
        if deriv > self.degree:
            raise ValueError(
                f"deriv must be <= degree={self.degree} (higher derivatives vanish), got {deriv}")
        x = self._timepts(timepts)
        k = self.degree
        if deriv == 0:
            return sp.csr_array(BSpline.design_matrix(x, self._knots, k))
        # BSpline.derivative() refuses derivatives past the interior smoothness + 1, where
        # they jump at breakpoints; evaluating the identity-coefficient spline with ``nu``
        # works piecewise (right-continuous, left-continuous at t1) for every order. Entries
        # outside each point's k + 1 active basis functions are exact zeros and are dropped.
        dense = BSpline(self._knots, np.eye(self.ncoef), k, extrapolate=False)(x, nu=deriv)
        out = sp.csr_array(np.nan_to_num(dense, nan=0.0))
        out.eliminate_zeros()
        return out

    def evaluate(self, coefs, timepts, deriv=0):
        """Values (or a derivative) of the spline with ``coefs`` at ``timepts``.

        ``coefs`` may be 1-D (ncoef,) or 2-D (ncoef, p) for p splines at once.
        """
        c = np.asarray(coefs, dtype=float)
        if c.shape[:1] != (self.ncoef,):
            raise ValueError(f"coefs must have leading dimension ncoef={self.ncoef}, got {c.shape}")
        return self.collocation(timepts, deriv) @ c

    def fit(self, timepts, values, deriv_values=None, minimum_norm=False):
        """Least-squares coefficients of a spline through ``values`` at ``timepts``.

        Used to re-project a trajectory onto another window's spline space (the warm start of
        receding horizon control). ``values`` may be (T,) or (T, p).
        ``deriv_values`` optionally maps derivative orders to values to match as well. Fewer
        conditions than coefficients is an error, unless ``minimum_norm`` (then the
        least-squares solution of least norm: fine for a starting guess, not as a fit).
        """
        mats = [self.collocation(timepts)]
        rhs = [np.asarray(values, dtype=float)]
        for d, v in (deriv_values or {}).items():
            mats.append(self.collocation(timepts, d))
            rhs.append(np.asarray(v, dtype=float))
        A = sp.vstack(mats).toarray()
        b = np.concatenate(rhs, axis=0)
        if b.shape[0] != A.shape[0]:
            raise ValueError(f"values must have {A.shape[0]} rows (one per timept and "
                             f"derivative condition), got shape {b.shape}")
        coef, _, rank, _ = np.linalg.lstsq(A, b, rcond=None)
        if rank < self.ncoef and not minimum_norm:
            raise ValueError(f"fit needs the values at enough timepts to determine the "
                             f"{self.ncoef} coefficients (rank {rank} from "
                             f"{np.size(timepts)} timepts); give more timepts, spread over "
                             "every interval")
        return coef

