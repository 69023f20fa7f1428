"""The fixed sparse products of the NLP callbacks, without scipy's dispatch (layer 2.85).

Each callback of :class:`ntgpy.nlp.NLP` is one pointwise evaluation and one product of a
fixed sparse matrix with a vector. On the distributed chain's agent problem (27 variables,
366 constraints) scipy's ``A @ x`` spends 4–5 µs in Python (shape and scalar checks,
dtype upcasting, dispatch) around kernels of 3–13 µs, and an SQP iteration makes four such
products. :class:`SparseMatvec` calls the kernel that ``A @ x`` ends in
(``scipy.sparse._sparsetools.csr_matvec`` or ``csc_matvec``, with a zeroed result) directly:
the same arithmetic in the same order, so every value is bitwise the one of ``A @ x``
(IPOPT's iterates and the paper's figures do not move). scipy offers no public call without
the dispatch, hence this small wrapper; without the private module (a future scipy) it falls
back to ``A @ x``.

:class:`TransposeProduct` is ``Jᵀ v`` for the constraint Jacobian's nonzeros, row-sorted: the
same products summed in the same order as ``np.bincount(cols, weights=values * v[rows])``
(the reference expression of the back ends' KKT check) without its two temporaries.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

try:  # the kernels behind scipy.sparse's ``@`` (see the module docstring)
    from scipy.sparse import _sparsetools
except ImportError:  # pragma: no cover - a scipy without the private module
    _sparsetools = None

__all__ = ["SparseMatvec", "TransposeProduct", "dense_out", "dense_positions", "point_key"]



def _working_kernels() -> dict:
    """The kernels of ``A @ x`` by sparse format, each checked once on a small matrix with
    32- and 64-bit indices (products exact in floating point); none without the private
    module, or if a future scipy changed a kernel's arguments or results (then every product
    takes ``@``)."""
    if _sparsetools is None:
        return {}
    # A = [[1.5, 0, -2], [0, 3, 0.25]] by rows (CSR) and by columns (CSC); A x = (-7.25, -2)
    parts = {"csr": ([0, 2, 4], [0, 2, 1, 2], [1.5, -2.0, 3.0, 0.25]),
             "csc": ([0, 1, 2, 4], [0, 1, 0, 1], [1.5, 3.0, -2.0, 0.25])}
    x, expected = np.array([0.5, -1.0, 4.0]), np.array([-7.25, -2.0])
    kernels = {}
    for fmt, (indptr, indices, data) in parts.items():
        kernel = getattr(_sparsetools, f"{fmt}_matvec", None)
        if kernel is None:
            continue
        try:
            ok = True
            for itype in (np.int32, np.int64):
                out = np.zeros(2)
                kernel(2, 3, np.array(indptr, dtype=itype), np.array(indices, dtype=itype),
                       np.array(data), x, out)
                ok = ok and np.array_equal(out, expected)
        except Exception:  # noqa: BLE001 - any failure: fall back to ``@``
            ok = False
        if ok:
            kernels[fmt] = kernel
    return kernels


#: the kernels of ``A @ x`` by sparse format that passed the check above (fixed at import)
_KERNELS = MappingProxyType(_working_kernels())


class SparseMatvec:
    """``A @ x`` for a fixed sparse matrix ``A``, bitwise as scipy computes it.

    Parameters
    ----------
    matrix : sparse array or object with ``@``
        A float CSR or CSC array takes the direct kernel; anything else (another format, a
        :class:`~ntgpy.codegen.products.ClassProducts`) is multiplied with ``@``.
    """

    __slots__ = ("matrix", "shape", "_kernel", "_args")

    def __init__(self, matrix):
        self.matrix = matrix
        self.shape = tuple(matrix.shape)
        kernel = _KERNELS.get(getattr(matrix, "format", None))
        if kernel is not None and (matrix.data.dtype != np.float64 or len(self.shape) != 2):
            kernel = None
        self._kernel = kernel
        self._args = (*self.shape, matrix.indptr, matrix.indices, matrix.data) if kernel else None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``A @ x`` for an array ``x`` (a vector of length ``A.shape[1]`` takes the kernel),
        as a new array."""
        if self._kernel is None or x.ndim != 1:
            return self.matrix @ x
        out = np.zeros(self.shape[0])
        self._kernel(*self._args, x, out)
        return out

    def into(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``A @ x`` written into ``out`` (a float array of length ``A.shape[0]``)."""
        if self._kernel is None:
            out[...] = self.matrix @ x
            return out
        out.fill(0.0)
        self._kernel(*self._args, x, out)
        return out


class TransposeProduct:
    """``Jᵀ v`` from the nonzeros of a sparse ``(m, n)`` matrix ``J`` given by structure.

    Parameters
    ----------
    rows, cols : ndarray of int
        The nonzeros' positions, in the order of the values passed to :meth:`__call__`.
    shape : (int, int)
        ``(m, n)``.

    Notes
    -----
    With the rows sorted (the NLP's Jacobian structure is), the values are ``J``'s CSR data,
    i.e. ``Jᵀ``'s CSC data, and scipy's ``csc_matvec`` adds ``values[k] * v[rows[k]]`` into
    entry ``cols[k]`` in increasing ``k``: what ``np.bincount(cols, weights=values *
    v[rows], minlength=n)`` adds, in the same order. Unsorted rows use that expression.
    """

    __slots__ = ("rows", "cols", "m", "n", "_args")

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple):
        self.m, self.n = (int(s) for s in shape)
        self.rows, self.cols = rows, cols
        self._args: tuple | None = None  # built on first use (an NLP may never need it)

    def _build(self) -> tuple:
        rows = self.rows
        self._args = ()  # unsorted rows (or no kernel): the bincount itself
        if "csc" in _KERNELS and (rows.size == 0 or bool(np.all(rows[1:] >= rows[:-1]))):
            indptr = np.searchsorted(rows, np.arange(self.m + 1)).astype(np.intp, copy=False)
            self._args = (self.n, self.m, indptr, np.asarray(self.cols, dtype=np.intp))
        return self._args

    def __call__(self, values: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``Jᵀ v`` with ``values`` the nonzeros of ``J``, ``v`` of length ``m``."""
        args = self._build() if self._args is None else self._args
        if not args:
            return np.bincount(self.cols, weights=values * v[self.rows], minlength=self.n)
        out = np.zeros(self.n)
        _KERNELS["csc"](*args, values, v, out)
        return out


def dense_out(out, shape):
    """``out`` checked as a C-contiguous float array of ``shape``, or a new zero array."""
    if out is None:
        return np.zeros(shape)
    if not (isinstance(out, np.ndarray) and out.shape == shape and out.dtype == np.float64
            and out.flags.c_contiguous):
        raise ValueError(f"out must be a C-contiguous float array of shape {shape}, got "
                         f"{getattr(out, 'shape', type(out).__name__)}")
    return out


def dense_positions(jac_rows, jac_cols, hess_rows, hess_cols, n):
    """Flat positions of the Jacobian's nonzeros in a dense ``(m, n)`` array, of the Hessian's
    lower triangle in ``(n, n)``, the indices of its off-diagonal entries and their mirrored
    positions (each structure lists an entry once: ``np.unique``)."""
    off = np.flatnonzero(hess_rows != hess_cols)
    return (jac_rows * n + jac_cols, hess_rows * n + hess_cols, off,
            hess_cols[off] * n + hess_rows[off])


def point_key(x):
    """``(x as a float array, its cache key)``: its bytes (and shape unless 1-D), equal iff the
    points are (~50 ns, against ~1.3 µs for ``(x == cached).all()`` at 27 variables)."""
    if type(x) is not np.ndarray or x.dtype != np.float64:
        x = np.asarray(x, dtype=float)
    return x, (x.tobytes() if x.ndim == 1 else (x.shape, x.tobytes()))
