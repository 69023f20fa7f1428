"""Tests of ntgpy.nlp: the Transcription (the sparse chain rule) and the NLP callbacks."""

import dataclasses
import doctest

import numpy as np
import pytest
import scipy.sparse as sp

import ntgpy.ocp
from ntgpy.nlp import NLP, CollocationBlock, Transcription

from conftest import vdp_problem


@pytest.fixture(scope="module")
def problem():
    return vdp_problem(nparams=1)


def dense_reference(problem, params, x, lam, sigma):
    """Gradient, Jacobian and Hessian of the Lagrangian by the chain rule written out densely.

    Transcription's Notes: ∂g_f(t)/∂c = Σ_v ∂g_f/∂v(t) M_{vT+t} and
    ∂²g_f(t)/∂c² = Σ_{v,w} ∂²g_f/∂v∂w(t) M_{vT+t}ᵀ M_{wT+t}, from the public pointwise
    derivatives of each block's PointwiseMap (no sparse assembly).
    """
    n = problem.nvars
    grad = np.zeros(n)
    jac = np.zeros((problem.ncons, n))
    hess = np.zeros((n, n))
    for b in problem.transcription.blocks:
        T, fun = b.npoints, b.functions
        M = b.flag_matrix.toarray()
        F = (M @ x).reshape(-1, T)
        P = problem.params_at(params, b.times)
        dJ, dH = fun.jacobian(F, P), fun.hessian(F, P)
        nc = int(b.has_cost)
        for t in range(T):
            def weight(f):
                return sigma * b.cost_weights[t] if f < nc else lam[b.first_row + (f - nc) * T + t]
            for k, (f, v) in enumerate(zip(fun.jac_fun, fun.jac_var)):
                d = dJ[k, t] * M[v * T + t]
                if f < nc:
                    grad += b.cost_weights[t] * d
                else:
                    jac[b.first_row + (f - nc) * T + t] += d
            for k, (f, v, w) in enumerate(zip(fun.hess_fun, fun.hess_var, fun.hess_var2)):
                outer = np.outer(M[v * T + t], M[w * T + t])
                if v != w:
                    outer = outer + outer.T
                hess += weight(f) * dH[k, t] * outer
    return grad, jac, hess


def test_sparse_assembly_equals_the_dense_chain_rule(problem, rng):
    # The sparse products sum the same terms as the dense formula in another order: equal to
    # rounding, 1e-12 relative to the largest entry (entries are O(1e2)).
    params = rng.normal(size=(1, problem.timepts.size))
    nlp = problem.nlp(params=params)
    for _ in range(3):
        x = 0.5 * rng.normal(size=nlp.n)
        lam = rng.normal(size=nlp.m)
        sigma = 0.7
        grad, jac, hess = dense_reference(problem, params, x, lam, sigma)
        for got, ref in ((nlp.gradient(x), grad), (nlp.jacobian_sparse(x).toarray(), jac),
                         (nlp.hessian_sparse(x, lam, sigma).toarray(), hess)):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_class_products_equal_the_product_matrix(monkeypatch, rng):
    """Above CLASS_PRODUCTS_MIN the Hessian's products are held per class of shifted pairs:
    the same structure, and the same products summed in another order (equal to rounding,
    1e-13 of the largest entry), on the paper's centralized problem (3 agents, 2 types)."""
    from ntgpy.codegen import products
    from ntgpy.models import chain_rhc

    p = chain_rhc.centralized_problem()
    tr = p.transcription
    assert isinstance(tr.hessian_products, sp.csc_array)
    monkeypatch.setattr(products, "CLASS_PRODUCTS_MIN", 0)
    tk = Transcription.build(tr.blocks, tr.nvars)
    assert isinstance(tk.hessian_products, products.ClassProducts)
    np.testing.assert_array_equal(tk.hessian_rows, tr.hessian_rows)
    np.testing.assert_array_equal(tk.hessian_cols, tr.hessian_cols)
    assert tk.hessian_products.nnz < tr.hessian_products.nnz
    for _ in range(3):
        r = rng.normal(size=tr.hessian_products.shape[1])
        ref = tr.hessian_products @ r
        np.testing.assert_allclose(tk.hessian_products @ r, ref, rtol=0,
                                   atol=1e-13 * np.abs(ref).max())


def test_transcription_is_immutable_and_shared(problem):
    tr = problem.transcription
    assert problem.nlp(params=np.zeros((1, 31))).transcription is tr
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.nvars = 3
    for a in (tr.jacobian_rows, tr.hessian_multiplier_index, tr.gradient_jacobian.data,
              tr.hessian_products.indices):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0
    assert np.all(tr.hessian_rows >= tr.hessian_cols)
    assert tr.ncons == problem.ncons and tr.nvars == problem.nvars
    assert [b.name for b in tr.blocks] == ["initial", "trajectory", "final"]
    # the blocks' rows tile the constraint vector
    assert [b.first_row for b in tr.blocks] == [0, 2, 2 + 2 * 31]


def test_constraint_records(problem):
    c = problem.constraint("path")
    assert (c.location, c.nfun, c.npoints, c.rows) == ("trajectory", 2, 31, slice(2, 64))
    assert problem.constraint_slice("path") == c.rows
    assert c.lb.shape == (2, 31) and not c.lb.flags.writeable
    assert [r.linear for r in problem.constraints] == [True, False, False]
    with pytest.raises(ValueError, match="unknown constraint name 'nope'"):
        problem.constraint("nope")
    cl, cu = problem.constraint_bounds({"xf": (-1, 0.5)})
    assert cl[-1] == -1 and cu[-1] == 0.5
    with pytest.raises(TypeError, match="bounds must be a dict"):
        problem.constraint_bounds([("xf", (0, 1))])


def test_location_functions_are_the_users_expressions(problem):
    f = {lf.location: lf for lf in problem.functions}
    x, u = problem.state_symbols, problem.input_symbols
    assert f["final"].cost == x[0]**4 + x[1]**2
    assert f["initial"].constraints == tuple(x)
    assert f["trajectory"].constraints == (u[0], x[0] * x[1])


def test_bad_blocks_and_nlp_input(problem):
    tr = problem.transcription
    b = tr.blocks[0]
    with pytest.raises(ValueError, match="'trajectory' starts at row 2, expected 0"):
        Transcription.build([tr.blocks[1], tr.blocks[0], tr.blocks[2]], tr.nvars)
    with pytest.raises(ValueError, match="expected nvars=3"):
        Transcription.build(tr.blocks, 3)
    with pytest.raises(ValueError, match="cost_weights"):
        dataclasses.replace(b, cost_weights=np.ones(3))
    with pytest.raises(ValueError, match="flag_matrix has"):
        dataclasses.replace(b, times=np.zeros(2))
    with pytest.raises(TypeError, match="CollocationBlock"):
        Transcription.build(["block"], tr.nvars)
    P = [np.zeros((1, bl.npoints)) for bl in tr.blocks]
    with pytest.raises(TypeError, match="Transcription"):
        NLP(problem, P, np.zeros(tr.ncons), np.zeros(tr.ncons))
    with pytest.raises(ValueError, match="one array per block"):
        NLP(tr, P[:2], np.zeros(tr.ncons), np.zeros(tr.ncons))
    with pytest.raises(ValueError, match="must have shape"):
        NLP(tr, P, np.zeros(3), np.zeros(3))
    assert isinstance(b, CollocationBlock)


def test_callbacks_count_pointwise_evaluations(problem, rng):
    nlp = problem.nlp(params=np.zeros((1, 31)))
    x = rng.normal(size=nlp.n)
    lam = rng.normal(size=nlp.m)
    # one IPOPT iteration asks for all five at one point: one value and one derivative pass
    nlp.objective(x), nlp.constraints(x), nlp.gradient(x), nlp.jacobian(x)
    nlp.hessian(x, lam, 1.0)
    assert (nlp.nfev, nlp.ndev) == (1, 1)
    nlp.gradient(x + 1.0)
    assert (nlp.nfev, nlp.ndev) == (1, 2)
    # the caches follow the point's value, not the array: an equal copy (or a list) hits them,
    # the same array written in place misses them (tolerance 0: the same evaluation)
    f, g = nlp.objective(x), nlp.constraints(x)
    assert nlp.objective(x.copy()) == f and nlp.constraints(list(x)) is g
    assert nlp.nfev == 1
    y = x.copy()
    nlp.objective(y)
    y += 0.5
    assert nlp.objective(y) == nlp.objective(x + 0.5) and nlp.nfev == 2
    assert np.array_equal(nlp.gradient(y), nlp.gradient(x + 0.5))
    assert not np.array_equal(nlp.constraints(y), g)


def test_ocp_docstring_examples():
    assert doctest.testmod(ntgpy.ocp).failed == 0
