"""Tests of ntgpy.ocp: collocated problems and their NLP callbacks."""

import numpy as np
import pytest

from ntgpy import BSplineBasis, Constraint, OptimalControlProblem, quadrature_weights

from conftest import double_integrator, vdp_problem, vdp_system


def _fd(f, x, h=1e-6):
    f0 = np.atleast_1d(f(x))
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        J[:, i] = (np.atleast_1d(f(x + e)) - np.atleast_1d(f(x - e))) / (2 * h)
    return J


@pytest.fixture
def nlp_and_point(rng):
    ocp = vdp_problem(nparams=1)
    nlp = ocp.nlp(params=rng.normal(size=(1, ocp.timepts.size)))
    return ocp, nlp, 0.5 * rng.normal(size=ocp.nvars)


# Tolerances below: central differences with h = 1e-6 on functions whose third derivatives are
# O(1e2) at these points give errors ~1e-8 relative to the O(1e2) entries; 1e-6 relative to the
# largest entry leaves two orders of margin and still catches any wrong chain-rule term, which
# would be O(1).
def test_gradient_matches_finite_differences(nlp_and_point):
    ocp, nlp, x = nlp_and_point
    g = nlp.gradient(x)
    np.testing.assert_allclose(g, _fd(nlp.objective, x)[0], atol=1e-6 * np.abs(g).max())


def test_jacobian_matches_finite_differences(nlp_and_point):
    ocp, nlp, x = nlp_and_point
    J = nlp.jacobian_sparse(x).toarray()
    assert J.shape == (ocp.ncons, ocp.nvars)
    np.testing.assert_allclose(J, _fd(nlp.constraints, x), atol=1e-6 * np.abs(J).max())
    # The declared structure holds every nonzero (nothing falls outside it).
    rows, cols = nlp.jacobianstructure()
    mask = np.zeros_like(J, dtype=bool)
    mask[rows, cols] = True
    assert not np.any(_fd(nlp.constraints, x)[~mask])


def test_hessian_of_lagrangian_matches_finite_differences(nlp_and_point, rng):
    ocp, nlp, x = nlp_and_point
    lam = rng.normal(size=nlp.m)
    sigma = 0.7
    H = nlp.hessian_sparse(x, lam, sigma).toarray()
    lag_grad = lambda z: sigma * nlp.gradient(z) + nlp.jacobian_sparse(z).T @ lam
    np.testing.assert_allclose(H, _fd(lag_grad, x), atol=1e-6 * np.abs(H).max())
    rows, cols = nlp.hessianstructure()
    assert np.all(rows >= cols)  # lower triangle, as IPOPT expects


def test_paper_sized_problem_has_81_variables():
    sys = double_integrator()
    from ntgpy import FlatSystem
    three = FlatSystem(states=lambda y, p: [y[j][k] for j in range(3) for k in range(2)],
                       inputs=lambda y, p: [y[j][2] for j in range(3)], nderivs=2, noutputs=3)
    ocp = OptimalControlProblem(three, BSplineBasis.uniform(0, 6, 8, 5, 2), np.linspace(0, 6, 121),
                                integral_cost=lambda x, u, p: sum(v**2 for v in x + u))
    assert ocp.nvars == 81
    ocp1 = OptimalControlProblem(sys, BSplineBasis.uniform(0, 6, 8, 5, 2), np.linspace(0, 6, 121))
    assert ocp1.nvars == 27


def test_objective_is_trapezoid_rule():
    # ∫_0^1 x² dt with x = t (a spline fitted exactly): trapezoid on 11 points gives
    # 1/3 + h²/6 with h = 0.1 (error formula of the rule for f'' = 2), i.e. 0.335.
    ocp = OptimalControlProblem(double_integrator(), BSplineBasis.uniform(0, 1, 2, 3, 2),
                                np.linspace(0, 1, 11), integral_cost=lambda x, u, p: x[0]**2)
    c = ocp.coefs_from_flat_outputs(np.linspace(0, 1, 50), np.linspace(0, 1, 50)[None])
    assert ocp.nlp().objective(c) == pytest.approx(1 / 3 + 0.01 / 6, rel=1e-12)
    np.testing.assert_allclose(quadrature_weights([0, 0.5, 1], "simpson"), [1 / 6, 2 / 3, 1 / 6])


def test_linear_constraints_are_detected():
    ocp = vdp_problem(nparams=0)
    lin = {c.name: c.linear for c in ocp.constraints}
    assert lin == {"x0": True, "path": False, "xf": False}


def test_bounds_per_solve_and_time_varying(rng):
    ocp = vdp_problem(nparams=0)
    T = ocp.timepts.size
    ub = np.linspace(1, 2, T)
    nlp = ocp.nlp(bounds={"path": (-ub, ub), "x0": ([0.3, 0.1], [0.3, 0.1])})
    sl = ocp.constraint_slice("path")
    np.testing.assert_allclose(nlp.cu[sl], np.concatenate([ub, ub]))
    np.testing.assert_allclose(nlp.cl[ocp.constraint_slice("x0")], [0.3, 0.1])


def test_per_solve_bounds_equal_their_broadcast_and_reject_what_construction_rejects(rng):
    # constraint_bounds writes the given bounds through views (its per-solve path): the vectors
    # must equal the bounds broadcast to (nfun, T) function-major, exactly (tolerance 0: the
    # same numbers copied), and every bound the construction rejects must be rejected with
    # the construction's message
    ocp = vdp_problem(nparams=0)
    T = ocp.timepts.size
    path, x0 = ocp.constraint("path"), ocp.constraint("x0")
    base_l, base_u = ocp.constraint_bounds()
    for lb, ub in [(-1.0, 2.0), (-np.ones(path.nfun), np.ones(path.nfun)),
                   (-np.ones((path.nfun, 1)), 3.0), (-np.linspace(1, 2, T), np.inf),
                   (-np.inf, rng.uniform(1, 2, (path.nfun, T)))]:
        cl, cu = ocp.constraint_bounds({"path": (lb, ub), "x0": ([0.3, 0.1], [0.3, 0.2])})
        want = [np.broadcast_to(np.reshape(v, (-1, 1)) if np.ndim(v) == 1 and np.size(v)
                                == path.nfun else v, (path.nfun, T)).ravel() for v in (lb, ub)]
        assert np.array_equal(cl[path.rows], want[0]) and np.array_equal(cu[path.rows], want[1])
        assert np.array_equal(cl[x0.rows], [0.3, 0.1]) and np.array_equal(cu[x0.rows], [0.3, 0.2])
        rest = np.ones(ocp.ncons, dtype=bool)
        rest[path.rows] = rest[x0.rows] = False
        assert np.array_equal(cl[rest], base_l[rest]) and np.array_equal(cu[rest], base_u[rest])
    for bad, match in [((1.0, 0.0), "lb > ub"), ((np.nan, 1.0), "NaN"), ((0.0, np.nan), "NaN"),
                       ((np.inf, np.inf), "lb may not be"), ((-np.inf, -np.inf), "ub -inf"),
                       ((np.zeros(T + 1), 1.0), "broadcast"),
                       ((np.zeros((1, 1, T)), 1.0), "broadcast"), (("a", 1.0), "could not")]:
        with pytest.raises(ValueError, match=match):
            ocp.constraint_bounds({"path": bad})


def test_bad_problem_input():
    sys = vdp_system()
    basis = BSplineBasis.uniform(0, 6, 8, 5, 2)
    tp = np.linspace(0, 6, 31)
    with pytest.raises(ValueError, match="degree"):
        OptimalControlProblem(sys, BSplineBasis.uniform(0, 6, 8, 1, 0), tp)
    with pytest.raises(ValueError, match="timepts must lie"):
        OptimalControlProblem(sys, basis, np.linspace(0, 7, 31))
    with pytest.raises(ValueError, match="strictly increasing"):
        OptimalControlProblem(sys, basis, tp[::-1])
    with pytest.raises(TypeError, match="FlatSystem"):
        OptimalControlProblem("sys", basis, tp)
    with pytest.raises(ValueError, match="lb > ub"):
        OptimalControlProblem(sys, basis, tp, trajectory=[Constraint(lambda x, u, p: u, 1, -1)])
    with pytest.raises(ValueError, match="NaN"):
        OptimalControlProblem(sys, basis, tp, initial=[Constraint.equality(lambda x, u, p: x,
                                                                           [np.nan, 0])])
    with pytest.raises(ValueError, match="broadcast"):
        OptimalControlProblem(sys, basis, tp, trajectory=[Constraint(lambda x, u, p: u,
                                                                     np.zeros(5), 1)])
    with pytest.raises(ValueError, match="one expression"):
        OptimalControlProblem(sys, basis, tp, integral_cost=lambda x, u, p: [x[0], x[1]])
    with pytest.raises(ValueError, match="duplicate"):
        OptimalControlProblem(sys, basis, tp, trajectory=[
            Constraint(lambda x, u, p: u, name="a"), Constraint(lambda x, u, p: x, name="a")])
    ocp = OptimalControlProblem(sys, basis, tp, trajectory=[Constraint(lambda x, u, p: u, -1, 1,
                                                                       name="u")])
    with pytest.raises(ValueError, match="unknown constraint"):
        ocp.nlp(bounds={"v": (0, 1)})
    with pytest.raises(ValueError, match="lb > ub"):
        ocp.nlp(bounds={"u": (1, 0)})
    with pytest.raises(ValueError, match="quadrature"):
        OptimalControlProblem(sys, basis, tp, quadrature="gauss")
    psys = vdp_system(nparams=1)
    pocp = OptimalControlProblem(psys, basis, tp)
    with pytest.raises(ValueError, match="pass params"):
        pocp.nlp()
    with pytest.raises(ValueError, match="params must have shape"):
        pocp.nlp(params=np.zeros((2, 31)))
    with pytest.raises(ValueError, match="finite"):
        pocp.nlp(params=np.full((1, 31), np.inf))
    with pytest.raises(ValueError, match="coefs must have shape"):
        ocp.flag(np.zeros(3), ocp.timepts)


def test_functions_as_written_are_built_when_read():
    """The user's functions are called on plain symbols only when ``functions`` is read (a
    build needs them on the flat maps alone); one that returns another number of expressions
    there (it inspects its arguments) is a ValueError then."""
    calls = []

    def cost(x, u, p):
        calls.append(u[0].is_Symbol)
        return u[0]**2

    def odd(x, u, p):   # one expression on plain symbols, two on the flat maps
        return [u[0]] if u[0].is_Symbol else [u[0], x[0]]

    ocp = OptimalControlProblem(
        vdp_system(), BSplineBasis.uniform(0, 6, 8, 5, 2), np.linspace(0, 6, 11),
        integral_cost=cost, trajectory=[Constraint(odd, -1, 1, name="odd")])
    assert calls == [False] and ocp.ncons == 2 * 11
    with pytest.raises(ValueError, match="2 expressions on the flat maps but 1 on plain"):
        ocp.functions   # noqa: B018
    assert calls == [False, True]


def test_problem_with_lambdas_pickles():
    """Its functions as written are pickled as expressions (the lambdas are not)."""
    import pickle

    p = vdp_problem()
    q = pickle.loads(pickle.dumps(p))
    assert q.functions == p.functions and q.ncons == p.ncons
