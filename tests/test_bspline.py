"""Tests of ntgpy.bspline: the spline spaces of the flat outputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline

from ntgpy import BSplineBasis, uniform_breakpoints


def test_paper_basis_has_27_coefficients():
    # Section V: C² 6th-order (degree 5) B-spline on 8 intervals of the 6 s window.
    basis = BSplineBasis.uniform(0, 6, 8, degree=5, smoothness=2)
    assert basis.ncoef == 27
    assert basis.order == 6 and basis.mult == 3
    assert basis.ncoef == basis.nintervals * (basis.order - basis.mult) + basis.mult


spaces = st.tuples(st.integers(1, 9), st.integers(1, 7)).flatmap(
    lambda nd: st.tuples(st.just(nd[0]), st.just(nd[1]), st.integers(0, nd[1] - 1)))


@settings(max_examples=60, deadline=None)
@given(spaces)
def test_ncoef_and_knot_multiplicities(space):
    nint, degree, smooth = space
    basis = BSplineBasis.uniform(-1.0, 2.0, nint, degree, smooth)
    assert basis.ncoef == nint * (degree - smooth) + smooth + 1
    values, counts = np.unique(basis.knots, return_counts=True)
    np.testing.assert_allclose(values, basis.breakpoints)
    assert counts[0] == counts[-1] == degree + 1
    assert np.all(counts[1:-1] == degree - smooth)
    assert basis.knots.size == basis.ncoef + degree + 1


@settings(max_examples=60, deadline=None)
@given(spaces, st.integers(0, 2**31 - 1))
def test_partition_of_unity_and_polynomial_reproduction(space, seed):
    nint, degree, smooth = space
    rng = np.random.default_rng(seed)
    # non-uniform but quasi-uniform breakpoints (interior ones jittered by up to 30 % of the
    # spacing), so that high derivatives stay well conditioned
    bp = uniform_breakpoints(0, 1, nint)
    bp[1:-1] += rng.uniform(-0.3, 0.3, nint - 1) / nint
    basis = BSplineBasis(bp, degree, smooth)
    t = np.linspace(0, 1, 37)
    # Partition of unity, to rounding (values are O(1) sums of degree+1 terms).
    np.testing.assert_allclose(basis.collocation(t).sum(axis=1), 1.0, atol=1e-13)
    # Any polynomial of degree <= `degree` lies in the space: fit it exactly, then every
    # derivative matches the polynomial's. Tolerance: conditioning of the fit grows with
    # degree and derivative order; 1e-7 relative to the derivative's scale is loose enough for
    # degree 7 on short intervals and still catches any wrong basis (errors of O(1)).
    coef_poly = rng.normal(size=degree + 1)
    p = np.polynomial.Polynomial(coef_poly)
    # fit points: degree + 2 in every interval, so the least-squares fit is determined
    tf = np.concatenate([np.linspace(a, b, degree + 2) for a, b in zip(bp[:-1], bp[1:])])
    c = basis.fit(tf, p(tf))
    for d in range(degree + 1):
        pd = p.deriv(d)(t)
        scale = 1 + np.abs(pd).max()
        np.testing.assert_allclose(basis.evaluate(c, t, d), pd, atol=1e-7 * scale * 10**d)


def test_collocation_matches_scipy_for_every_derivative():
    basis = BSplineBasis.uniform(0, 6, 8, 5, 2)
    t = np.linspace(0, 6, 121)
    for d in range(6):
        M = basis.collocation(t, d)
        assert M.shape == (121, 27)
        assert M.format == "csr"
        assert np.diff(M.indptr).max() <= 6  # at most degree + 1 nonzeros per row
        ref = BSpline(basis.knots, np.eye(27), 5)(t, nu=d)
        np.testing.assert_allclose(M.toarray(), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("bp, msg", [
    ([0, 1, 1, 2], "strictly increasing"),
    ([0, 2, 1], "strictly increasing"),
    ([0, np.nan, 1], "finite"),
    ([0, np.inf], "finite"),
    ([0], "at least 2"),
    ([[0, 1]], "1-D"),
])
def test_bad_breakpoints(bp, msg):
    with pytest.raises(ValueError, match=msg):
        BSplineBasis(bp, 3, 1)


@pytest.mark.parametrize("degree, smooth, exc, msg", [
    (3, 3, ValueError, "smoothness"),
    (3, 4, ValueError, "smoothness"),
    (3, -1, ValueError, "smoothness"),
    (0, 0, ValueError, "degree"),
    (3.0, 1, TypeError, "degree"),
    (3, 1.5, TypeError, "smoothness"),
])
def test_bad_degree_or_smoothness(degree, smooth, exc, msg):
    with pytest.raises(exc, match=msg):
        BSplineBasis([0, 1, 2], degree, smooth)


def test_bad_collocation_arguments():
    basis = BSplineBasis.uniform(0, 1, 2, 3, 1)
    with pytest.raises(ValueError, match="deriv"):
        basis.collocation([0.5], deriv=4)
    with pytest.raises(ValueError, match="lie in"):
        basis.collocation([1.5])
    with pytest.raises(ValueError, match="1-D"):
        basis.collocation([[0.5]])
    with pytest.raises(ValueError, match="t0 < t1"):
        uniform_breakpoints(1, 0, 3)
    with pytest.raises(ValueError, match="ncoef"):
        basis.evaluate(np.zeros(3), [0.5])


def test_basis_pickles_and_compares():
    import pickle
    b = BSplineBasis.uniform(0, 6, 8, 5, 2)
    b2 = pickle.loads(pickle.dumps(b))
    assert b2 == b and hash(b2) == hash(b)
    assert b != BSplineBasis.uniform(0, 6, 8, 5, 1)


def test_product_of_bases_per_output_values_and_round_trips():
    import pickle

    from ntgpy.bspline import BSplineProduct, fit_outputs, flag_collocation, output_slices

    bp = uniform_breakpoints(0, 2, 4)
    p = BSplineProduct.from_values(bp, [5, 3], [2, 1])
    assert p.degree == (5, 3) and p.smoothness == (2, 1) and p.ncoefs == (15, 10)
    assert p.coef_slices == (slice(0, 15), slice(15, 25)) and p.interval == (0.0, 2.0)
    # python-control's defaults: one value for all outputs, smoothness = degree - 1
    q = BSplineProduct.from_values(bp, 4, noutputs=3)
    assert q.degree == (4, 4, 4) and q.smoothness == (3, 3, 3)
    assert pickle.loads(pickle.dumps(p)) == p and hash(p) == hash(BSplineProduct(p.bases))
    assert p.output_bases(2) == p.bases
    c = np.arange(25.0)
    F = flag_collocation(p, [(0, 0), (1, 1)], [0.0, 1.0, 2.0], 2) @ c
    assert np.allclose(F, np.r_[p[0].evaluate(c[:15], [0, 1, 2]),
                                p[1].evaluate(c[15:], [0, 1, 2], deriv=1)], atol=1e-12)
    # partition of unity: y = 1 has all coefficients 1 (to the least-squares rounding)
    assert np.allclose(fit_outputs(p, np.linspace(0, 2, 30), [np.zeros(30), np.ones(30)]),
                       np.r_[np.zeros(15), np.ones(10)], atol=1e-12)
    assert output_slices(p, 2) == p.coef_slices
    with pytest.raises(ValueError, match="noutputs=3"):
        p.output_bases(3)
    with pytest.raises(ValueError, match="different numbers of flat outputs"):
        BSplineProduct.from_values(bp, [5, 3], [2, 1, 0])


def test_basis_from_knots_of_scipy_spline():
    from scipy.interpolate import make_interp_spline

    x = np.linspace(0, 1, 9)
    spl = make_interp_spline(x, np.sin(x), k=3)          # not-a-knot: interior knots simple
    b = BSplineBasis.from_knots(spl.t, 3)
    assert (b.degree, b.smoothness, b.ncoef) == (3, 2, spl.c.size)
    assert np.allclose(b.evaluate(spl.c, x), np.sin(x), atol=1e-14)
    with pytest.raises(ValueError, match="one smoothness"):
        BSplineBasis.from_knots([0, 0, 0, 0, 0.5, 0.6, 0.6, 1, 1, 1, 1], 3)
