"""A spline space per flat output (:class:`BSplineProduct`) and the maps from stacked
coefficients to outputs and their derivatives at timepts (layer 1; see :mod:`ntgpy.bspline`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .basis import BSplineBasis, check_derivatives, check_int

__all__ = ["BSplineProduct", "output_slices", "flag_collocation", "fit_outputs"]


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

    >>> from ntgpy.bspline import uniform_breakpoints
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
            lengths.add(check_int("noutputs", noutputs, 1))
        if len(lengths) > 1:
            raise ValueError(f"breakpoints, degree, smoothness and noutputs give different "
                             f"numbers of flat outputs: {sorted(lengths)}")
        n = lengths.pop() if lengths else 1
        degrees = _per_output("degree", degree, n)
        if smoothness is None:
            smoothness = [check_int(f"degree[{j}]", d, 1) - 1 for j, d in enumerate(degrees)]
        smooths = _per_output("smoothness", smoothness, n)
        bps = tuple(bp) if per_output_bp else (bp,) * n
        return cls([BSplineBasis(b, d, s) for b, d, s in zip(bps, degrees, smooths)])

    def output_bases(self, noutputs: int,
                     nderivs: Sequence[int] | None = None) -> tuple[BSplineBasis, ...]:
        """The space of each flat output, checked against the system's ``noutputs`` (and the
        derivatives ``nderivs`` it reads, against each degree)."""
        noutputs = check_int("noutputs", noutputs, 1)
        if noutputs != len(self._bases):
            raise ValueError(f"the basis has {len(self._bases)} spaces (one per flat output), "
                             f"but the system has noutputs={noutputs}")
        return check_derivatives(self._bases, nderivs)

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
