"""A sparse product stored once per class of shifted blocks instead of entry by entry (layer 2).

The Hessian of a transcription (:class:`ntgpy.nlp.Transcription`) is
:math:`H_{nz} = B\\, r`, where column :math:`k T + t` of :math:`B` holds the products
:math:`M_{vT+t,a} M_{wT+t,b}` of the flag matrix rows of variable pair ``k = (v, w)`` at time
``t``. Pairs of one *class* (every agent's copy of one pair of a type's variables) have the same
products, only placed at shifted Hessian entries. :class:`ClassProducts` keeps each class's
products once, as a small sparse matrix :math:`X_c` (local entries × T), and evaluates

.. math:: H_{nz} = S \\, \\operatorname{vec}_c\\!\\left( X_c\\, R_c^{\\mathsf T} \\right),

with :math:`R_c` the rows of :math:`r` (reshaped pairs × T) of the class's pairs and :math:`S`
the fixed 0/1 matrix adding each class's local entries to their Hessian entries. Same
products and sums as :math:`B r` (in another order, so equal to rounding); memory grows with
the Hessian's entries, not with the products (at the chain's N = 1000, :math:`B` holds 64
million).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["CLASS_PRODUCTS_MIN", "ClassProducts", "hessian_products", "pair_classes"]


class ClassProducts:
    """``H = S vec_c(X_c R_c^T)``: a sparse product held per class (module docstring).

    Parameters
    ----------
    shape : (int, int)
        ``(nnz_hess, len(r))``, the shape of the matrix :math:`B` it stands for.
    classes : sequence of (offset, npairs, T, rows, X)
        Per class: its block's first entry of ``r`` (``offset``), the block's pairs
        (``npairs``) and points (``T``), so that ``r[offset:offset + npairs*T]`` reshaped
        ``(npairs, T)`` are the block's pairs; ``rows`` the class's pairs (intp);
        ``X`` a sparse ``(nlocal, T)`` matrix of the class's products.
    sum_matrix : sparse (nnz_hess, Σ nlocal_c n_c)
        :math:`S`; the local results of class after class, each ``(nlocal, n_c)`` row-major.

    Examples
    --------
    >>> X = sp.csr_array(np.array([[1.0, 2.0]]))
    >>> P = ClassProducts((2, 4), [(0, 2, 2, np.array([0, 1]), X)], sp.identity(2, format="csr"))
    >>> (P @ np.array([1.0, 1.0, 3.0, 4.0])).tolist()
    [3.0, 11.0]
    """

    def __init__(self, shape, classes, sum_matrix):
        self.shape = (int(shape[0]), int(shape[1]))
        self.classes = tuple((int(o), int(n), int(T), np.asarray(rows, dtype=np.intp),
                              sp.csr_array(X)) for o, n, T, rows, X in classes)
        self.sum_matrix = sp.csr_array(sum_matrix)
        sizes = [X.shape[0] * rows.size for _, _, _, rows, X in self.classes]
        self._slices = tuple(slice(a, b) for a, b in zip(np.cumsum([0] + sizes[:-1]),
                                                        np.cumsum(sizes)))
        self.nlocal = int(sum(sizes))
        if self.sum_matrix.shape != (self.shape[0], self.nlocal):
            raise ValueError(f"sum_matrix must have shape ({self.shape[0]}, {self.nlocal}), "
                             f"got {self.sum_matrix.shape}")

    @property
    def nnz(self):
        """Stored numbers: the classes' products and the sum matrix's entries."""
        return sum(X.nnz for *_, X in self.classes) + self.sum_matrix.nnz

    def __matmul__(self, r):
        r = np.asarray(r, dtype=float)
        if r.shape != (self.shape[1],):
            raise ValueError(f"r must have shape ({self.shape[1]},), got {r.shape}")
        local = np.empty(self.nlocal)
        for (o, n, T, rows, X), s in zip(self.classes, self._slices):
            R = r[o:o + n * T].reshape(n, T)[rows]           # (n_c, T)
            local[s] = (X @ R.T).ravel()                     # (nlocal, n_c)
        return self.sum_matrix @ local


#: Above this many stored products, :class:`ntgpy.nlp.Transcription` keeps the Hessian's
#: products per class of shifted pairs (:class:`ClassProducts`) instead of as one sparse
#: matrix B: the chain's B has 6.4 million entries (99 MB) at N = 100 and 64 million at
#: N = 1000. Below it B, whose single product has its sums in the committed order (the
#: paper's problems and the car stay bit-identical).
CLASS_PRODUCTS_MIN = 2_000_000


def hessian_products(classes: list, n: int, npairs_total: int) -> tuple:
    """The Hessian's structure and its products ``B`` (sparse) or :class:`ClassProducts`.

    Parameters
    ----------
    classes : list of (qp, npairs, T, cls)
        Every block's pair classes, blocks in order: the block's first column of ``B``
        (``qp``), its pairs and points, and a class of :func:`pair_classes`.
    n : int
        Number of coefficients (the Hessian is ``n x n``).
    npairs_total : int
        Columns of ``B``: pairs times points, summed over the blocks.

    Returns
    -------
    rows, cols : ndarray of intp
        Lower-triangle Hessian entries, sorted by ``row n + col``.
    products : csc_array or ClassProducts
        ``B``, entry by entry up to :data:`CLASS_PRODUCTS_MIN` products (its indices 32-bit
        where they fit), else per class.
    """
    total = sum(c[0].size * c[1].size for *_, c in classes)
    if total <= CLASS_PRODUCTS_MIN:   # B, entry by entry: column k T + t, key rows
        ek, hk, hq, hv, nk = [], [], [], [], 0
        for qp, _, T, (ks, t, x, li, keys) in classes:
            ek.append((nk + np.arange(ks.size)[:, None] * keys.shape[1] + li).ravel())
            hk.append(keys.ravel())
            nk += keys.size
            hq.append(qp + (ks[:, None] * T + t).ravel())
            hv.append(np.tile(x, ks.size))
        ukey, e = np.unique(_cat(hk), return_inverse=True)
        e = np.asarray(e, dtype=np.intp).ravel()[_cat(ek)]
        hq_all = _cat(hq)
        # 32-bit indices where they fit (scipy keeps the coordinates' dtype): the same numbers
        # and products; half the index bytes to read per Hessian, and the cached entry's
        # indices are used as stored (64-bit ones were widened from 32 on each load: 0.5 ms
        # of the paper's centralized warm build)
        if max(ukey.size, npairs_total, e.size) < 2**31:
            e, hq_all = e.astype(np.int32), hq_all.astype(np.int32)
        B = sp.csc_array((_cat(hv, float), (e, hq_all)), shape=(ukey.size, npairs_total))
        return *np.divmod(ukey, n), B
    # per class: X (local entries x T) once; local results (nlocal, n_c) row-major
    keys = _cat([c[4].T.ravel() for *_, c in classes])
    ukey, e = np.unique(keys, return_inverse=True)
    S = sp.csr_array((np.ones(keys.size), (np.asarray(e).ravel(), np.arange(keys.size))),
                     shape=(ukey.size, keys.size))
    parts = [(qp, npairs, T, ks, sp.csr_array((x, (li, t)), shape=(k.shape[1], T)))
             for qp, npairs, T, (ks, t, x, li, k) in classes]
    return *np.divmod(ukey, n), ClassProducts((ukey.size, npairs_total), parts, S)


def _cat(parts, dt=np.intp):
    return np.concatenate(parts).astype(dt, copy=False) if parts else np.zeros(0, dt)


def pair_classes(mt: np.ndarray, mcol: np.ndarray, mval: np.ndarray, starts: np.ndarray,
                 pairs: np.ndarray, n: int) -> list:
    """The products :math:`M_{vT+t,a} M_{wT+t,b}` of :math:`B` of one block's distinct
    variable pairs ``(v, w)`` (lower triangle; doubled on the diagonal for ``v != w``), once
    per *class* of pairs whose rows are equal up to a column shift (every agent's) and
    vectorised over the class: Python work grows with the classes, not the pairs. Per class:
    its pairs ``ks``; per product its time ``t``, value ``x`` and local entry ``li``; and the
    keys ``r n + c`` of the local entries of each pair, ``(len(ks), nlocal)``."""
    sig: dict = {}
    first: list[int] = []
    span, cls = [], []
    for v in range(len(starts) - 1):
        s = slice(starts[v], starts[v + 1])
        first.append(int(mcol[s].min()) if s.stop > s.start else 0)
        span.append(int(mcol[s].max(initial=first[-1])) - first[-1])
        cls.append(sig.setdefault((mt[s].tobytes(), (mcol[s] - first[-1]).tobytes(),
                                   mval[s].tobytes()), len(sig)))
    col0 = np.array(first, dtype=np.intp)
    groups: dict = {}
    for k, (v, w) in enumerate(pairs.T):
        d = col0[w] - col0[v]   # column blocks apart (1: w's above, -1: below) or overlapping
        rel = 1 if d > span[v] else -1 if -d > span[w] else ("near", int(d))
        groups.setdefault((cls[v], cls[w], v == w, rel), []).append(k)
    out = []
    for (_, _, diag, rel), ks in groups.items():
        ks = np.array(ks, dtype=np.intp)
        v, w = pairs[0, ks[0]], pairs[1, ks[0]]
        s1, s2 = slice(starts[v], starts[v + 1]), slice(starts[w], starts[w + 1])
        t1, c1, a1, t2, c2, a2 = mt[s1], mcol[s1], mval[s1], mt[s2], mcol[s2], mval[s2]
        i1, i2 = _same_time_pairs(t1, t2)
        t, ca, cb, x = t1[i1], c1[i1], c2[i2], a1[i1] * a2[i2]
        if diag:
            keep = ca >= cb
            t, ca, cb, x = t[keep], ca[keep], cb[keep], x[keep]
        else:
            x = np.where(ca == cb, 2.0 * x, x)
        # the class's entries, shifted by each pair's column bases
        r, c = {1: (1, 0), -1: (0, 1)}.get(rel, (0, 0))
        br, bc = col0[pairs[r, ks]], col0[pairs[c, ks]]
        W = 2 * n + 1   # local (row, column) offsets in -n..n, as one key
        uk, li = np.unique((np.maximum(ca, cb) - br[0]) * W + np.minimum(ca, cb) - bc[0] + n,
                           return_inverse=True)
        ur, uc = uk // W, uk % W - n
        out.append((ks, t, x, np.ravel(li).astype(np.intp),
                    (br[:, None] + ur) * n + bc[:, None] + uc))
    return out


def _same_time_pairs(t1, t2):
    """Index pairs (i, j) with ``t1[i] == t2[j]`` (all pairs of entries at one time)."""
    o1 = np.argsort(t1, kind="stable")
    o2 = np.argsort(t2, kind="stable")
    s1, s2 = t1[o1], t2[o2]
    T = int(max(s1.max(initial=-1), s2.max(initial=-1))) + 1
    c1 = np.bincount(s1, minlength=T)
    c2 = np.bincount(s2, minlength=T)
    st1 = np.concatenate([[0], np.cumsum(c1)])
    st2 = np.concatenate([[0], np.cumsum(c2)])
    npair = c1 * c2
    tot = int(npair.sum())
    tt = np.repeat(np.arange(T), npair)
    within = np.arange(tot) - np.repeat(np.concatenate([[0], np.cumsum(npair)[:-1]]), npair)
    cc2 = np.repeat(c2, npair)
    a = within // np.maximum(cc2, 1)
    b = within % np.maximum(cc2, 1)
    return o1[st1[tt] + a], o2[st2[tt] + b]
