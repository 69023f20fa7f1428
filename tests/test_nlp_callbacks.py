"""Tests of ntgpy.nlp_callbacks: the NLP's sparse products without scipy's dispatch.

Every product must be *bitwise* scipy's (the same kernel, the same order): IPOPT's iterates
and the paper's figures depend on it, so the tolerance is zero."""

import numpy as np
import pytest
import scipy.sparse as sp

import ntgpy.nlp_callbacks as nc
from ntgpy.codegen.products import ClassProducts
from ntgpy.nlp_callbacks import SparseMatvec, TransposeProduct

from conftest import vdp_problem


@pytest.fixture(scope="module")
def problem():
    return vdp_problem(nparams=1)


@pytest.mark.parametrize("fmt", ["csr", "csc", "coo"])
def test_sparse_matvec_is_bitwise_scipys(fmt, rng):
    A = sp.random_array((40, 70), density=0.2, format=fmt, rng=rng)
    mv = SparseMatvec(A)
    x = rng.normal(size=70)
    assert np.array_equal(mv(x), A @ x)
    out = np.full(40, 7.0)  # into() overwrites, it does not add
    assert mv.into(x, out) is out and np.array_equal(out, A @ x)
    X = rng.normal(size=(70, 3))  # not a vector: scipy's own product
    assert np.array_equal(mv(X), A @ X)


def test_sparse_matvec_falls_back_to_matmul(monkeypatch, rng):
    A = sp.random_array((10, 12), density=0.3, format="csr", rng=rng)
    x = rng.normal(size=12)
    monkeypatch.setattr(nc, "_sparsetools", None)  # a scipy without the private module
    monkeypatch.setattr(nc, "_KERNELS", {})
    mv = SparseMatvec(A)
    assert mv._kernel is None and np.array_equal(mv(x), A @ x)
    out = np.zeros(10)
    assert np.array_equal(mv.into(x, out), A @ x)


def test_kernels_are_checked_before_use(monkeypatch):
    # this scipy's kernels pass the import-time check; a kernel that raises (changed
    # arguments) or computes something else (here: nothing) is not used: ``@`` instead
    assert set(nc._working_kernels()) == {"csr", "csc"} == set(nc._KERNELS)

    class Changed:
        @staticmethod
        def csr_matvec(*args):
            raise TypeError("csr_matvec() takes 7 arguments")

        @staticmethod
        def csc_matvec(*args):
            pass

    monkeypatch.setattr(nc, "_sparsetools", Changed)
    assert nc._working_kernels() == {}


@pytest.mark.parametrize("sorted_rows", [True, False])
def test_transpose_product_is_bitwise_the_bincount(sorted_rows, rng):
    m, n = 30, 9
    J = sp.random_array((m, n), density=0.4, format="coo", rng=rng)
    rows, cols = J.row.astype(np.intp), J.col.astype(np.intp)
    order = np.lexsort((cols, rows)) if sorted_rows else rng.permutation(rows.size)
    rows, cols = rows[order], cols[order]
    values, v = rng.normal(size=rows.size), rng.normal(size=m)
    v[::3] = 0.0
    tp = TransposeProduct(rows, cols, (m, n))
    ref = np.bincount(cols, weights=values * v[rows], minlength=n)
    assert np.array_equal(tp(values, v), ref)
    assert bool(tp._args) == sorted_rows  # unsorted rows: the bincount itself
    values[0] = np.inf  # inf * 0 is nan in both (numpy warns)
    v[rows[0]] = 0.0
    with np.errstate(invalid="ignore"):
        assert np.array_equal(tp(values, v), np.bincount(cols, weights=values * v[rows],
                                                         minlength=n), equal_nan=True)


def test_nlp_callbacks_are_bitwise_scipys_products(problem, rng):
    # the NLP's values against the products written with scipy's @ (the reference arithmetic)
    tr = problem.transcription
    nlp = problem.nlp(params=np.ones((1, problem.timepts.size)))
    x, lam = rng.normal(size=nlp.n), rng.normal(size=nlp.m)
    Fall = tr.flag_matrix @ x
    nlp.objective(x)
    for F, blk in zip(nlp._F, nlp._Fblocks):
        assert F is blk
    assert np.array_equal(nlp._Fall, Fall)
    grad = nlp.gradient(x)  # the pointwise derivatives at x are then in nlp._jall
    gj = tr.gradient_jacobian @ nlp._jall
    assert np.array_equal(grad, gj[:nlp.n])
    assert np.array_equal(nlp.jacobian(x), gj[nlp.n:])
    mu = np.append(lam, 0.5)[tr.hessian_multiplier_index] * nlp._hall
    B = tr.hessian_products
    assert not isinstance(B, ClassProducts)
    assert np.array_equal(nlp.hessian(x, lam, 0.5), B @ (tr.hessian_pair_sum @ mu))
    jr, jc = nlp.jacobianstructure()
    assert np.array_equal(nlp.jacobian_transpose(x, lam),
                          np.bincount(jc, weights=nlp.jacobian(x) * lam[jr], minlength=nlp.n))
    # a new point's gradient is a new array: one returned before keeps its values
    g0 = nlp.gradient(x).copy()
    kept = nlp.gradient(x)
    nlp.gradient(x + 1.0)
    assert np.array_equal(kept, g0)
