"""B-spline spaces for flat outputs (layer 1).

A flat output is a spline of given ``degree`` on increasing ``breakpoints`` with continuity
:math:`C^s` (``smoothness`` s) at the interior breakpoints. This is the parameterisation of
Section V of Dunbar (CDC 2006): each angle θ_i is a "C² 6-th order B-spline" on 8 equal
intervals of the 6 s window, which has 27 coefficients.

Vocabulary (python-control's ``flatsys`` beside NTG's):

================  ==========================  =====================================
ntgpy             NTG (Milam et al.)          relation
================  ==========================  =====================================
``degree``        order                       order = degree + 1
``smoothness``    mult                        mult = smoothness + 1
``breakpoints``   knot points / ninterv       ninterv = len(breakpoints) - 1
``timepts``       breakpoints (collocation)   NTG's "breakpoints" are our timepts
``ncoef``         ncoef                       ninterv·(order − mult) + mult
================  ==========================  =====================================

One :class:`BSplineBasis` may be shared by every flat output (the paper's problems), or each
output may have its own space (a degree, smoothness and breakpoints per output, as NTG and
python-control's ``BSplineFamily(breakpoints, degree, smoothness, vars)`` allow):
:class:`BSplineProduct` holds one :class:`BSplineBasis` per output. Both answer
:meth:`~BSplineBasis.output_bases`, the per-output spaces that an optimal control problem
reads.

The basis functions and their derivatives are evaluated by :class:`scipy.interpolate.BSpline`
(``design_matrix`` for values); nothing here re-implements de Boor's recursion.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline

__all__ = ["BSplineBasis", "BSplineProduct", "uniform_breakpoints", "output_slices",
           "flag_collocation", "fit_outputs"]


def _check_int(name, value, minimum=None):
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
    nintervals = _check_int("nintervals", nintervals, 1)
    t0, t1 = float(t0), float(t1)
    if not (np.isfinite(t0) and np.isfinite(t1)) or not t0 < t1:
        raise ValueError(f"need finite t0 < t1, got t0={t0!r}, t1={t1!r}")
    return np.linspace(t0, t1, nintervals + 1)


def _check_derivatives(bases, nderivs):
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
        degree = _check_int("degree", degree, 1)
        smoothness = _check_int("smoothness", smoothness)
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
        degree = _check_int("degree", degree, 1)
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
        noutputs = _check_int("noutputs", noutputs, 1)
        return _check_derivatives((self,) * noutputs, nderivs)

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
        deriv = _check_int("deriv", deriv, 0)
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


def _per_output(name, value, noutputs):
    """``value`` (one int, or one per output) as a tuple of ``noutputs`` entries."""
    if isinstance(value, Sequence) or isinstance(value, np.ndarray):
        values = tuple(value)
        if len(values) != noutputs:
            raise ValueError(f"{name} must have one entry per flat output (noutputs={noutputs}), "
                             f"got {len(values)}: {list(values)!r}")
        return values
    return (value,) * noutputs


class BSplineProduct:
    """One spline space per flat output: the product of :class:`BSplineBasis` spaces.

    Flat output ``j`` is a spline in ``bases[j]``; the stacked coefficients are
    ``(c_0, ..., c_{noutputs-1})`` with ``c_j`` of length ``bases[j].ncoef``. Every space
    must have the same interval (the horizon); degrees, smoothness and breakpoints may differ.
    NTG's per-output ``order``/``mult``/``ninterv`` and python-control's
    ``BSplineFamily(breakpoints, degree, smoothness, vars)`` describe the same spaces.

    Parameters
    ----------
    bases : sequence of BSplineBasis
        One per flat output, at least one.

    Attributes
    ----------
    bases : tuple of BSplineBasis
    noutputs : int
    degree, smoothness, ncoefs : tuple of int
        Per output.
    ncoef : int
        Total number of coefficients, ``sum(ncoefs)``.
    coef_slices : tuple of slice
        Output ``j``'s coefficients in the stacked vector.
    interval : (float, float)

    Examples
    --------
    Degree 5 (C²) for the first output, degree 3 (C¹) for the second, on 4 intervals:

    >>> prod = BSplineProduct.from_values(uniform_breakpoints(0, 2, 4), [5, 3], [2, 1])
    >>> prod.ncoefs, prod.ncoef
    ((15, 10), 25)
    >>> prod.coef_slices[1]
    slice(15, 25, None)
    """

    def __init__(self, bases: Sequence[BSplineBasis]):
        if isinstance(bases, BSplineBasis) or not isinstance(bases, (Sequence, np.ndarray)):
            raise TypeError(f"bases must be a sequence of BSplineBasis, got {bases!r}")
        bases = tuple(bases)
        if not bases:
            raise ValueError("bases must hold at least one BSplineBasis, got none")
        for j, b in enumerate(bases):
            if not isinstance(b, BSplineBasis):
                raise TypeError(f"bases[{j}] must be a BSplineBasis, got {type(b).__name__}")
            if b.interval != bases[0].interval:
                raise ValueError(f"every basis must have the same interval: bases[0] has "
                                 f"{bases[0].interval}, bases[{j}] has {b.interval}")
        self._bases = bases
        stops = np.cumsum([b.ncoef for b in bases])
        self._slices = tuple(slice(int(a), int(b)) for a, b in zip(np.r_[0, stops[:-1]], stops))

    @classmethod
    def from_values(cls, breakpoints: ArrayLike | Sequence[ArrayLike],
                    degree: int | Sequence[int], smoothness: int | Sequence[int] | None = None,
                    noutputs: int | None = None) -> BSplineProduct:
        """Spaces from per-output values (python-control's ``BSplineFamily`` arguments).

        Parameters
        ----------
        breakpoints : array_like (K,) or sequence of array_like
            Shared breakpoints, or one array per output (same first and last value).
        degree : int or sequence of int
            Per output, or one for all.
        smoothness : int or sequence of int, optional
            Per output, or one for all; default ``degree - 1`` (python-control's default).
        noutputs : int, optional
            Number of flat outputs; inferred from a sequence argument otherwise.

        Raises
        ------
        ValueError
            Sequences of different lengths, or a length other than ``noutputs``.
        """
        lengths = {len(v) for v in (degree, smoothness)
                   if isinstance(v, (Sequence, np.ndarray))}
        bp: Any = breakpoints
        per_output_bp = (isinstance(bp, Sequence) and len(bp) > 0
                         and all(np.ndim(b) == 1 for b in bp))
        if per_output_bp:
            lengths.add(len(bp))
        if noutputs is not None:
            lengths.add(_check_int("noutputs", noutputs, 1))
        if len(lengths) > 1:
            raise ValueError(f"breakpoints, degree, smoothness and noutputs give different "
                             f"numbers of flat outputs: {sorted(lengths)}")
        n = lengths.pop() if lengths else 1
        degrees = _per_output("degree", degree, n)
        if smoothness is None:
            smoothness = [_check_int(f"degree[{j}]", d, 1) - 1 for j, d in enumerate(degrees)]
        smooths = _per_output("smoothness", smoothness, n)
        bps = tuple(bp) if per_output_bp else (bp,) * n
        return cls([BSplineBasis(b, d, s) for b, d, s in zip(bps, degrees, smooths)])

    def output_bases(self, noutputs: int,
                     nderivs: Sequence[int] | None = None) -> tuple[BSplineBasis, ...]:
        """The space of each flat output, checked against the system's ``noutputs`` (and the
        derivatives ``nderivs`` it reads, against each degree)."""
        noutputs = _check_int("noutputs", noutputs, 1)
        if noutputs != len(self._bases):
            raise ValueError(f"the basis has {len(self._bases)} spaces (one per flat output), "
                             f"but the system has noutputs={noutputs}")
        return _check_derivatives(self._bases, nderivs)

    bases = property(lambda self: self._bases)
    noutputs = property(lambda self: len(self._bases))
    degree = property(lambda self: tuple(b.degree for b in self._bases))
    smoothness = property(lambda self: tuple(b.smoothness for b in self._bases))
    ncoefs = property(lambda self: tuple(b.ncoef for b in self._bases))
    ncoef = property(lambda self: int(sum(self.ncoefs)))
    coef_slices = property(lambda self: self._slices)
    interval = property(lambda self: self._bases[0].interval)

    def __getitem__(self, j):
        return self._bases[j]

    def __len__(self):
        return len(self._bases)

    def __repr__(self):
        return f"BSplineProduct([{', '.join(map(repr, self._bases))}])"

    def __eq__(self, other):
        return isinstance(other, BSplineProduct) and self._bases == other._bases

    def __hash__(self):
        return hash(self._bases)

    def __reduce__(self):
        return (type(self), (self._bases,))



def output_slices(basis: BSplineBasis | BSplineProduct, noutputs: int) -> tuple[slice, ...]:
    """Each flat output's coefficients in the stacked vector ``(c_0, ..., c_{n-1})``.

    Examples
    --------
    >>> output_slices(BSplineBasis.uniform(0, 1, 2, 3, 2), 2)
    (slice(0, 5, None), slice(5, 10, None))
    """
    stops = np.cumsum([b.ncoef for b in basis.output_bases(noutputs)])
    return tuple(slice(int(a), int(z)) for a, z in zip(np.r_[0, stops[:-1]], stops))


def flag_collocation(basis: BSplineBasis | BSplineProduct, pairs: Sequence[tuple[int, int]],
                     timepts: ArrayLike, noutputs: int) -> sp.csr_array:
    """Sparse matrix from the stacked coefficients to derivative ``d`` of output ``j`` at
    ``timepts``, for each ``(j, d)`` in ``pairs``: rows pair-major, time-minor.

    Built from the nonzeros of the ``len(pairs)`` nonzero blocks alone (``O(nnz)``): the
    zero blocks are never formed, so the cost does not grow with ``noutputs**2``. A space and
    derivative shared by several pairs is collocated once.

    Parameters
    ----------
    basis : BSplineBasis or BSplineProduct
    pairs : sequence of (int, int)
        ``(output, derivative)``, e.g. :attr:`ntgpy.flat.FlatSystem.flag_index`.
    timepts : array_like (T,)
    noutputs : int

    Returns
    -------
    scipy.sparse.csr_array, shape (len(pairs) * T, total ncoef)
    """
    bases = basis.output_bases(noutputs)
    offsets = [s.start for s in output_slices(basis, noutputs)]
    T = np.size(timepts)
    cache: dict = {}
    data, indices, counts = [], [], []
    for j, d in pairs:
        key = (id(bases[j]), d)
        if key not in cache:
            C = sp.csr_array(bases[j].collocation(timepts, d))
            C.sort_indices()
            cache[key] = C
        C = cache[key]
        data.append(C.data)
        indices.append(C.indices + offsets[j])
        counts.append(np.diff(C.indptr))
    indptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))])
    shape = (len(counts) * T, sum(b.ncoef for b in bases))
    idx = np.int32 if max(int(indptr[-1]), *shape) < 2**31 else np.int64  # as scipy does
    return sp.csr_array((np.concatenate(data), np.concatenate(indices).astype(idx),
                         indptr.astype(idx)), shape=shape)


def fit_outputs(basis: BSplineBasis | BSplineProduct, timepts: ArrayLike,
                outputs: ArrayLike) -> np.ndarray:
    """Stacked least-squares coefficients of splines through ``outputs`` ``(noutputs, T)`` at
    ``timepts``, of least norm where the timepts leave some free (a starting guess)."""
    Y = np.asarray(outputs, dtype=float)
    if isinstance(basis, BSplineBasis):  # one space: one fit of every output
        return np.asarray(basis.fit(timepts, Y.T, minimum_norm=True)).T.ravel()
    return np.concatenate([b.fit(timepts, y, minimum_norm=True)
                           for b, y in zip(basis.output_bases(len(Y)), Y)])
