"""The sparse transcription of a collocated problem and its NLP callbacks (layer 3).

A collocated problem (:class:`ntgpy.ocp.OptimalControlProblem`) evaluates pointwise functions
of the flag at the points of a few *blocks* (NTG's initial point, trajectory timepts and final
point). This module turns such blocks into the NLP that IPOPT solves over the stacked spline
coefficients ``c`` (Milam, Mushambi and Murray's NTG transcription, used in Section V of
Dunbar, CDC 2006):

* :class:`CollocationBlock`: the points of one block, its flag collocation matrix and its
  pointwise functions (:class:`ntgpy.flat.PointwiseMap`);
* :class:`Transcription`: the fixed sparse matrices of the chain rule, built once per problem
  (the maths is in its docstring);
* :class:`NLP`: the callbacks of one solve (cyipopt's ``problem_obj`` protocol), each one
  pointwise evaluation plus one sparse product.

This module knows nothing of constraint names or costs by name: :mod:`ntgpy.ocp` builds the
blocks, the bounds and the parameter values, and calls :class:`NLP`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import scipy.sparse as sp

from .bspline import BSplineBasis, BSplineProduct, flag_collocation
from .codegen.products import ClassProducts, hessian_products, pair_classes
from .flat import FlatSystem, PointwiseMap
from .nlp_callbacks import (SparseMatvec, TransposeProduct, dense_out, dense_positions,
                            point_key)

__all__ = ["CollocationBlock", "Transcription", "NLP", "flag_collocation_matrix"]


def flag_collocation_matrix(basis: BSplineBasis | BSplineProduct, system: FlatSystem,
                            times: np.ndarray | list) -> sp.csr_array:
    """Matrix ``M`` mapping stacked coefficients to the flag at ``times``.

    Row ``v * T + t`` of ``M @ c`` is flag entry ``v`` (``system.flag_index[v] = (j, d)``: the
    ``d``-th derivative of flat output ``j``) at ``times[t]``: the block ``(v, j)`` of ``M`` is
    ``bases[j].collocation(times, d)`` (``bases = basis.output_bases(noutputs)``), every
    other block is zero.

    Parameters
    ----------
    basis : BSplineBasis or BSplineProduct
        One space shared by every flat output, or one per output.
    system : FlatSystem
    times : array_like (T,)

    Returns
    -------
    scipy.sparse.csr_array, shape (nflag * T, sum of the outputs' ncoef)

    Notes
    -----
    Built in ``O(nnz)``, from the nonzero blocks alone (:func:`ntgpy.bspline.flag_collocation`).
    """
    noutputs = cast(int, system.noutputs)     # an int once the FlatSystem is built
    return flag_collocation(basis, system.flag_index, np.asarray(times, dtype=float), noutputs)


@dataclass(frozen=True, eq=False)
class CollocationBlock:
    """Pointwise functions of the flag evaluated at the points of one block.

    Attributes
    ----------
    name : str
        ``"initial"``, ``"trajectory"`` or ``"final"`` in an optimal control problem.
    times : ndarray (T,)
    flag_matrix : scipy.sparse.csr_array (nflag * T, nvars)
        Flag at the points from the coefficients (:func:`flag_collocation_matrix`).
    functions : PointwiseMap
        The block's cost integrand or point cost first (when ``has_cost``), then its
        constraint functions.
    has_cost : bool
    cost_weights : ndarray (T,)
        Quadrature weights of the cost over the points (ones at a single point).
    first_row : int
        Row of the block's first constraint value in the NLP constraint vector; the block's
        rows are function-major, time-minor (row ``first_row + f * T + t``).
    """

    name: str
    times: np.ndarray
    flag_matrix: sp.csr_array
    functions: PointwiseMap
    has_cost: bool
    cost_weights: np.ndarray
    first_row: int

    def __post_init__(self):
        T = np.size(self.times)
        nflag = len(self.functions.variables)
        if self.flag_matrix.shape[0] != nflag * T:
            raise ValueError(f"block {self.name!r}: flag_matrix has {self.flag_matrix.shape[0]} "
                             f"rows, expected nflag * T = {nflag} * {T}")
        if np.shape(self.cost_weights) != (T,):
            raise ValueError(f"block {self.name!r}: cost_weights must have shape ({T},), got "
                             f"{np.shape(self.cost_weights)}")
        if self.has_cost and self.functions.nfun < 1:
            raise ValueError(f"block {self.name!r}: has_cost but no function")

    @property
    def npoints(self):
        return int(np.size(self.times))

    @property
    def nrows(self):
        """Constraint rows of this block: (functions − cost) × points."""
        return (self.functions.nfun - int(self.has_cost)) * self.npoints


def _readonly(a, sparse_format=sp.csr_array):
    """``a`` (an array or a sparse matrix, as ``sparse_format``) with its arrays read-only."""
    if sp.issparse(a):
        a = sparse_format(a)
        for part in (a.data, a.indices, a.indptr):
            part.setflags(write=False)
        return a
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Transcription:
    r"""The fixed sparse chain rule from pointwise derivatives to the NLP's derivatives.

    Built once per problem by :meth:`build`; immutable (its arrays are read-only) and shared by
    every :class:`NLP` of the problem, also across threads.

    Notes
    -----
    In block ``b`` with points :math:`t_1..t_T`, flag entry :math:`v` at :math:`t` is
    :math:`F_{vt} = M_{vT+t}\, c` (:attr:`CollocationBlock.flag_matrix`). A pointwise
    function :math:`g_f(F_{:,t}, P_{:,t})` has, by the chain rule,

    .. math::

        \frac{\partial g_f(t)}{\partial c} = \sum_v \frac{\partial g_f}{\partial v}(t)\,
        M_{vT+t}, \qquad
        \frac{\partial^2 g_f(t)}{\partial c^2} = \sum_{v,w}
        \frac{\partial^2 g_f}{\partial v \partial w}(t)\, M_{vT+t}^\top M_{wT+t}.

    Only the pointwise factors change with :math:`c`; the sums over the structurally nonzero
    pairs :math:`(f, v)` and triples :math:`(f, v, w)` (:attr:`PointwiseMap.jac_fun` etc.)
    are fixed linear maps. Let :math:`j` stack every block's pointwise first derivatives
    (entry :math:`q = q_b + kT + t` for pair :math:`k`) and :math:`h` its pointwise second
    derivatives. Then

    * objective gradient and Jacobian nonzeros together:
      :math:`(\nabla f, J_{nz}) = A\, j` (:attr:`gradient_jacobian`), the cost rows weighted
      by the quadrature weights :math:`w_t`;
    * Hessian of the Lagrangian :math:`\sigma \nabla^2 f + \sum_i \lambda_i \nabla^2 g_i`,
      lower-triangle nonzeros: :math:`H_{nz} = B\, R\, (h \odot \mu)` with
      :math:`\mu_q = (\lambda_1, \dots, \lambda_m, \sigma)[\,` :attr:`hessian_multiplier_index`
      :math:`_q]`. :math:`R` (:attr:`hessian_pair_sum`) sums the values of one variable pair
      :math:`(v, w)` at one time over the functions, with weight :math:`w_t` for the cost and
      1 for a constraint; :math:`B` (:attr:`hessian_products`) holds the fixed products
      :math:`M_{vT+t,a} M_{wT+t,b}` placed at :math:`(\max(a,b), \min(a,b))` (doubled on the
      diagonal when :math:`v \ne w`, which stands for both orders).

    So each callback is one pointwise evaluation and one sparse product (the Hessian two,
    :math:`B (R\,\cdot)`, which needs fewer operations than their product; for large
    problems :math:`B` per class of pairs, see :attr:`hessian_products`).

    Attributes
    ----------
    blocks : tuple of CollocationBlock
    nvars, ncons : int
    flag_matrix : csr_array
        The blocks' flag matrices stacked; ``flag_slices[b]`` are block ``b``'s rows.
    jacobian_value_slices, hessian_value_slices : tuple of slice
        Block ``b``'s pointwise first (second) derivatives in :math:`j` (:math:`h`), each
        ``(len(jac_fun), T)`` (``(len(hess_fun), T)``) row-major.
    gradient_jacobian : csr_array (nvars + nnz_jac, len(j))
    jacobian_rows, jacobian_cols : ndarray of int
        The constraint Jacobian's structure, in the order of its values.
    hessian_rows, hessian_cols : ndarray of int
        Lower triangle (rows >= cols) of the Hessian's structure.
    hessian_products : csc_array or ClassProducts, shape (nnz_hess, npairs)
        :math:`B`. CSC: its product is ~18 % faster than CSR's here, with the same sums in
        the same order (every entry is added in increasing column order either way). Above
        :data:`~ntgpy.codegen.products.CLASS_PRODUCTS_MIN` products, the same products held
        once per class of shifted pairs (:class:`~ntgpy.codegen.products.ClassProducts`,
        equal to rounding):
        the chain at N = 100 stores 0.39 million numbers (7 MB) instead of 6.35 million
        (99 MB), builds the transcription in 0.16 s instead of 0.49 s and evaluates the
        Hessian in 9.7 ms instead of 18.4 ms.
    hessian_pair_sum : csr_array (npairs, len(h))
    hessian_multiplier_index : ndarray of int (len(h),)
        Index into ``(λ_1, ..., λ_m, σ)``: the constraint row of each pointwise second
        derivative, or ``m`` (σ) for the cost.
    """

    blocks: tuple
    nvars: int
    ncons: int
    flag_matrix: sp.csr_array
    flag_slices: tuple
    jacobian_value_slices: tuple
    hessian_value_slices: tuple
    gradient_jacobian: sp.csr_array
    jacobian_rows: np.ndarray
    jacobian_cols: np.ndarray
    hessian_rows: np.ndarray
    hessian_cols: np.ndarray
    hessian_products: sp.csc_array | ClassProducts
    hessian_pair_sum: sp.csr_array
    hessian_multiplier_index: np.ndarray

    @property
    def njacobian_values(self):
        """Length of the stacked pointwise first derivatives :math:`j`."""
        return self.gradient_jacobian.shape[1]

    @property
    def nhessian_values(self):
        """Length of the stacked pointwise second derivatives :math:`h`."""
        return self.hessian_pair_sum.shape[1]

    @classmethod
    def build(cls, blocks, nvars):
        """Assemble the chain-rule matrices of ``blocks`` over ``nvars`` coefficients.

        Parameters
        ----------
        blocks : sequence of CollocationBlock
            Their constraint rows must tile ``0 .. ncons`` in order.
        nvars : int
        """
        blocks = tuple(blocks)
        if not all(isinstance(b, CollocationBlock) for b in blocks):
            raise TypeError("blocks must be CollocationBlock objects")
        row = 0
        for b in blocks:
            if b.first_row != row:
                raise ValueError(f"block {b.name!r} starts at row {b.first_row}, expected {row} "
                                 f"(blocks must tile the constraint rows in order)")
            if b.flag_matrix.shape[1] != nvars:
                raise ValueError(f"block {b.name!r}: flag_matrix has {b.flag_matrix.shape[1]} "
                                 f"columns, expected nvars={nvars}")
            row += b.nrows
        return cls(blocks=blocks, nvars=int(nvars), ncons=row, **_assemble(blocks, nvars))


def _assemble(blocks, n):
    """The sparse matrices of :class:`Transcription` (see its Notes for the maths)."""
    jrows, jcols, jq, jvals = [], [], [], []     # constraint Jacobian
    gcols, gq, gvals = [], [], []                # objective gradient
    classes = []                                 # Hessian lower triangle, per pair class
    hmult, rrow, rw = [], [], []                 # per pointwise second derivative
    flag_slices, jslices, hslices = [], [], []
    qj = qh = qp = off = 0
    for b in blocks:
        T, m, w = b.npoints, b.functions, b.cost_weights
        flag_slices.append(slice(off, off + b.flag_matrix.shape[0]))
        off += b.flag_matrix.shape[0]
        Mcoo = b.flag_matrix.tocoo()
        mvar, mt = np.divmod(Mcoo.row, T)
        order = np.argsort(mvar, kind="stable")
        mvar, mt, mcol, mval = mvar[order], mt[order], Mcoo.col[order], Mcoo.data[order]
        starts = np.searchsorted(mvar, np.arange(len(m.variables) + 1))
        cost_f = 0 if b.has_cost else -1

        def conrow(f, t, b=b, T=T):
            """Row of constraint function f (counting the cost) at time t."""
            return b.first_row + (f - int(b.has_cost)) * T + t

        for k, (f, v) in enumerate(zip(m.jac_fun, m.jac_var)):
            s = slice(starts[v], starts[v + 1])
            t, col, val = mt[s], mcol[s], mval[s]
            q = qj + k * T + t
            if f == cost_f:
                gcols.append(col); gq.append(q); gvals.append(val * w[t])  # noqa: E702
            else:
                jrows.append(conrow(f, t)); jcols.append(col); jq.append(q)  # noqa: E702
                jvals.append(val)
        jslices.append(slice(qj, qj + len(m.jac_fun) * T))
        qj += len(m.jac_fun) * T
        # Second derivatives of different functions w.r.t. the same pair (v, w) are summed
        # first (R), so B works on distinct pairs only.
        nh = len(m.hess_fun)
        pairs, pidx = np.unique(np.stack([m.hess_var, m.hess_var2]).reshape(2, -1), axis=1,
                                return_inverse=True)
        pidx = np.asarray(pidx).ravel()
        classes += [(qp, pairs.shape[1], T, c) for c in
                    pair_classes(mt, mcol, mval, starts, pairs, n)]
        if nh:
            ff = np.repeat(m.hess_fun, T)
            tt = np.tile(np.arange(T), nh)
            is_cost = ff == cost_f
            hmult.append(np.where(is_cost, -1, conrow(ff, tt)))
            rw.append(np.where(is_cost, w[tt], 1.0))
            rrow.append(qp + np.repeat(pidx, T) * T + tt)
        hslices.append(slice(qh, qh + nh * T))
        qh += nh * T
        qp += pairs.shape[1] * T

    def cat(parts, dt=float):
        return np.concatenate(parts).astype(dt, copy=False) if parts else np.zeros(0, dt)

    ncons = sum(b.nrows for b in blocks)
    jrows, jcols, jq = cat(jrows, np.intp), cat(jcols, np.intp), cat(jq, np.intp)
    ukey, e = np.unique(jrows * n + jcols, return_inverse=True)
    jac_rows, jac_cols = np.divmod(ukey, n)
    A_jac = sp.csr_array((cat(jvals), (e, jq)), shape=(ukey.size, qj))
    A_grad = sp.csr_array((cat(gvals), (cat(gcols, np.intp), cat(gq, np.intp))), shape=(n, qj))
    hess_rows, hess_cols, B = hessian_products(classes, n, qp)
    R = sp.csr_array((cat(rw), (cat(rrow, np.intp), np.arange(qh))), shape=(qp, qh))
    mult = cat(hmult, np.intp)
    mult = np.where(mult < 0, ncons, mult)
    return dict(
        flag_matrix=_readonly(sp.vstack([b.flag_matrix for b in blocks])),
        flag_slices=tuple(flag_slices), jacobian_value_slices=tuple(jslices),
        hessian_value_slices=tuple(hslices),
        # gradient and Jacobian values in one product (IPOPT asks for both at each iterate)
        gradient_jacobian=_readonly(sp.vstack([A_grad, A_jac])),
        jacobian_rows=_readonly(jac_rows), jacobian_cols=_readonly(jac_cols),
        hessian_rows=_readonly(hess_rows), hessian_cols=_readonly(hess_cols),
        hessian_products=(_readonly(B, sp.csc_array) if sp.issparse(B) else B),
        hessian_pair_sum=_readonly(R),
        hessian_multiplier_index=_readonly(mult))


class NLP:
    """Callbacks of a transcribed problem for one solve (cyipopt's ``problem_obj`` protocol).

    Built by :meth:`ntgpy.ocp.OptimalControlProblem.nlp`, which resolves the parameters and the
    bounds. Holds the per-solve data and small caches keyed on the last ``x``; it shares the
    :class:`Transcription` with its problem, so many NLPs of one problem can be solved at once
    in different threads.

    Parameters
    ----------
    transcription : Transcription
    block_params : sequence of ndarray
        Parameter values ``(nparams, T)`` at the points of each block.
    cl, cu : array_like (ncons,)
        Constraint bounds.

    Attributes
    ----------
    n, m : int
        Numbers of variables and constraints.
    cl, cu : ndarray (m,)
        Constraint bounds.
    transcription : Transcription
    block_params : tuple of ndarray
    nfev, ndev : int
        Pointwise evaluations of the values and of the derivatives so far.
    """

    def __init__(self, transcription, block_params, cl, cu):
        if not isinstance(transcription, Transcription):
            raise TypeError(f"transcription must be a Transcription, got "
                            f"{type(transcription).__name__}")
        tr = transcription
        self.transcription = tr
        self.n, self.m = tr.nvars, tr.ncons
        # Persistent output buffers (constant rows filled once). The per-block derivative
        # buffers are views into one vector each: the inputs of the sparse products.
        self._jall = np.empty(tr.njacobian_values)
        self._hall = np.empty(tr.nhessian_values)
        self._buffers = []  # per block: (values, jac view, hess view)
        self._cost = []  # per block with a cost: (its values, its weights)
        self._rows = []  # per block: its constraint values
        for b, js, hs in zip(tr.blocks, tr.jacobian_value_slices, tr.hessian_value_slices):
            vb, jb, hb = b.functions.buffers(b.npoints)
            jv = self._jall[js].reshape(jb.shape)
            hv = self._hall[hs].reshape(hb.shape)
            jv[...] = jb
            hv[...] = hb
            self._buffers.append((vb, jv, hv))
            if b.has_cost:
                self._cost.append((vb[0], b.cost_weights))
            self._rows.append(vb[int(b.has_cost):])
        self._lam = np.zeros(self.m + 1)
        # the fixed products, bitwise scipy's ``@`` without its dispatch (ntgpy.nlp_callbacks)
        self._flag_mv, self._gj_mv = (SparseMatvec(tr.flag_matrix),
                                      SparseMatvec(tr.gradient_jacobian))
        self._B_mv, self._R_mv = (SparseMatvec(tr.hessian_products),
                                  SparseMatvec(tr.hessian_pair_sum))
        self._pairs = np.empty(tr.hessian_pair_sum.shape[0])  # R (h ⊙ μ)
        self._Fall = np.empty(tr.flag_matrix.shape[0])  # the flags at a point, and per block
        self._Fblocks = [self._Fall[fs].reshape(-1, b.npoints)
                         for b, fs in zip(tr.blocks, tr.flag_slices)]
        self._jt = TransposeProduct(tr.jacobian_rows, tr.jacobian_cols, (self.m, self.n))
        self._dense_index = None  # flat indices of the structures in dense arrays, on demand
        self.rebind(block_params, cl, cu)

    def rebind(self, block_params, cl, cu) -> "NLP":
        """Give this NLP new parameter values and bounds; its buffers are kept and its caches
        cleared, so one NLP serves many solves of its problem without being rebuilt.

        Parameters are as the constructor's. Returns ``self``. The caller must own the NLP:
        rebinding one that a solve is still using changes that solve's problem.
        """
        tr = self.transcription
        block_params = tuple(np.ascontiguousarray(P, dtype=float) for P in block_params)
        if len(block_params) != len(tr.blocks):
            raise ValueError(f"block_params must have one array per block "
                             f"({len(tr.blocks)}), got {len(block_params)}")
        for b, P in zip(tr.blocks, block_params):
            if P.shape != (len(b.functions.params), b.npoints):
                raise ValueError(f"block_params of block {b.name!r} must have shape "
                                 f"({len(b.functions.params)}, {b.npoints}), got {P.shape}")
        cl = np.array(cl, dtype=float)
        cu = np.array(cu, dtype=float)
        if cl.shape != (self.m,) or cu.shape != (self.m,):
            raise ValueError(f"cl and cu must have shape ({self.m},), got {cl.shape} "
                             f"and {cu.shape}")
        self.block_params, self.cl, self.cu = block_params, cl, cu
        # per block: (flag slice, T, functions, P, values, jac view, hess view)
        self._work = [(fs, b.npoints, b.functions, P, *buf) for b, P, fs, buf in
                      zip(tr.blocks, block_params, tr.flag_slices, self._buffers)]
        # cache keys (point_key) of the last points of flags, values, derivatives, products
        self._k_flag = self._k_val = self._k_der = self._k_gj = None
        self._F = None
        self._gj = None
        self._g = None  # the constraint vector at _k_val, once asked for
        self.nfev = 0
        self.ndev = 0
        return self

    # -- pointwise evaluation with caches -----------------------------------------------------
    def _flags(self, x, k):
        if k != self._k_flag:
            if x.ndim == 1:  # into the buffer the block views see (read right after this)
                self._F = self._Fblocks
                self._flag_mv.into(x, self._Fall)
            else:
                Fall = self._flag_mv(x)
                self._F = [Fall[fs].reshape(-1, T) for fs, T, *_ in self._work]
            self._k_flag = k
        return self._F

    def _values(self, x):
        x, k = point_key(x)
        if k != self._k_val:
            for F, (_, _, fun, P, vb, _, _) in zip(self._flags(x, k), self._work):
                fun.value_routine(F, P, vb)
            self._k_val = k
            self._g = None
            self.nfev += 1

    def _derivatives(self, x, k):
        """Pointwise first and second derivatives at ``x`` (computed together, cached)."""
        if k != self._k_der:
            for F, (_, _, fun, P, _, jv, hv) in zip(self._flags(x, k), self._work):
                fun.derivatives_routine(F, P, jv, hv)
            self._k_der = k
            self.ndev += 1

    # -- callbacks ----------------------------------------------------------------------------
    def objective(self, x):
        """Quadrature of the integral cost plus the initial and terminal costs."""
        self._values(x)
        total = 0.0
        for v, w in self._cost:
            total += float(v @ w)
        return total

    def _grad_jac(self, x):
        x, k = point_key(x)
        if k != self._k_gj:
            self._derivatives(x, k)
            self._gj = self._gj_mv(self._jall)
            self._k_gj = k
        return self._gj

    def gradient(self, x):
        return self._grad_jac(x)[: self.n]

    def constraints(self, x):
        """Constraint values, block by block, function-major and time-minor (read-only: the
        same array for the same ``x``, a new one at a new ``x``)."""
        self._values(x)
        if self._g is None:
            g = np.concatenate([v.ravel() for v in self._rows]) if self._rows else np.zeros(0)
            g.setflags(write=False)
            self._g = g
        return self._g

    def jacobianstructure(self):
        return self.transcription.jacobian_rows, self.transcription.jacobian_cols

    def jacobian(self, x):
        """Nonzeros of the constraint Jacobian, in :meth:`jacobianstructure` order."""
        return self._grad_jac(x)[self.n:]

    def jacobian_transpose(self, x, v):
        """``J(x)ᵀ v`` for ``v`` of length m: ``np.bincount(cols, weights=self.jacobian(x) *
        v[rows], minlength=n)`` (rows, cols of :meth:`jacobianstructure`), bitwise, faster."""
        return self._jt(self.jacobian(x), np.asarray(v, dtype=float))

    def hessianstructure(self):
        return self.transcription.hessian_rows, self.transcription.hessian_cols

    def hessian(self, x, lagrange, obj_factor):
        """Lower triangle of ``obj_factor ∇²f + Σ λ_i ∇²g_i``, in :meth:`hessianstructure` order."""
        tr = self.transcription
        if tr.nhessian_values == 0:
            return np.zeros(tr.hessian_products.shape[0])
        self._derivatives(*point_key(x))
        lam = self._lam
        lam[: self.m] = lagrange
        lam[self.m] = obj_factor
        mu = lam[tr.hessian_multiplier_index]
        mu *= self._hall
        return self._B_mv(self._R_mv.into(mu, self._pairs))

    # -- dense matrices for the SQP back end ----------------------------------------------------
    def _dense_positions(self):
        if self._dense_index is None:  # once per NLP (ntgpy.nlp_callbacks.dense_positions)
            tr = self.transcription
            self._dense_index = dense_positions(tr.jacobian_rows, tr.jacobian_cols,
                                                tr.hessian_rows, tr.hessian_cols, self.n)
        return self._dense_index

    def jacobian_dense(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The constraint Jacobian as a dense ``(m, n)`` array.

        Parameters
        ----------
        x : ndarray (n,)
        out : ndarray (m, n), optional
            C-contiguous, filled in place at the structure's positions only: its other entries
            must be zero (an array this method filled before, or ``np.zeros``)."""
        out = dense_out(out, (self.m, self.n))
        out.ravel()[self._dense_positions()[0]] = self.jacobian(x)
        return out

    def hessian_dense(self, x: np.ndarray, lagrange: np.ndarray, obj_factor: float,
                      out: np.ndarray | None = None) -> np.ndarray:
        """The Hessian of the Lagrangian (:meth:`hessian`) as a dense symmetric ``(n, n)``
        array; ``out`` as for :meth:`jacobian_dense`."""
        _, lower, off, upper = self._dense_positions()
        out, v = dense_out(out, (self.n, self.n)), self.hessian(x, lagrange, obj_factor)
        out.ravel()[lower], out.ravel()[upper] = v, v[off]
        return out

    # -- sparse matrices for the scipy back ends ------------------------------------------------
    def jacobian_sparse(self, x):
        r, c = self.jacobianstructure()
        return sp.csr_array((self.jacobian(x), (r, c)), shape=(self.m, self.n))

    def hessian_sparse(self, x, lagrange, obj_factor):
        r, c = self.hessianstructure()
        L = sp.coo_array((self.hessian(x, lagrange, obj_factor), (r, c)), shape=(self.n, self.n))
        D = sp.diags_array(L.diagonal())
        return sp.csr_array(L + L.T - D)
