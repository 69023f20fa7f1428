"""ntgpy.interop.control: python-control's flatsys calls on ntgpy's NLP.

The kinematic car's lane change of python-control's ``examples/kincar-flatsys.py`` (its
``point_to_point`` "approach 3" and ``solve_flat_ocp`` "approach 4"): through the helpers with
python-control's own arguments, through ntgpy's native API, and by python-control itself.
"""

import warnings

import numpy as np
import pytest
import sympy
from numpy import arctan2
from scipy.interpolate import BSpline

import ntgpy
from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem
from ntgpy.bspline import BSplineProduct
from ntgpy.interop import control as nfs
from ntgpy.interop.control_trace import symbol_array, with_sympy_numpy
from ntgpy.nlp import flag_collocation_matrix

ct = pytest.importorskip("control")
fs = pytest.importorskip("control.flatsys")
opt = pytest.importorskip("control.optimal")

B = 3.0                                            # wheelbase (m), the example's default
X0, U0, XF, UF, TF = [0., -2., 0.], [10., 0.], [40., 2., 0.], [10., 0.], 4.0
TIMEPTS = np.linspace(0, TF, 10)
T_EVAL = np.linspace(0, TF, 41)


def forward(x, u, params={}):
    """The example's forward map (numpy; called on numbers only)."""
    thdot = (u[0] / B) * np.tan(u[1])
    return [np.array([x[0], u[0] * np.cos(x[2]), -u[0] * thdot * np.sin(x[2])]),
            np.array([x[1], u[0] * np.sin(x[2]), u[0] * thdot * np.cos(x[2])])]


def reverse_sympy(zflag, params={}):
    """The example's reverse map written with SymPy functions (traceable)."""
    theta = sympy.atan2(zflag[1][1], zflag[0][1])
    v = zflag[0][1] * sympy.cos(theta) + zflag[1][1] * sympy.sin(theta)
    thdot_v = zflag[1][2] * sympy.cos(theta) - zflag[0][2] * sympy.sin(theta)
    return (np.array([zflag[0][0], zflag[1][0], theta]),
            np.array([v, sympy.atan2(thdot_v, v**2 / B)]))


def reverse_numpy(zflag, params={}):
    """The example's reverse map as python-control writes it (numpy; not traceable)."""
    x, u = np.zeros(3), np.zeros(2)
    x[0], x[1] = zflag[0][0], zflag[1][0]
    x[2] = np.arctan2(zflag[1][1], zflag[0][1])
    u[0] = zflag[0][1] * np.cos(x[2]) + zflag[1][1] * np.sin(x[2])
    thdot_v = zflag[1][2] * np.cos(x[2]) - zflag[0][2] * np.sin(x[2])
    u[1] = np.arctan2(thdot_v, u[0]**2 / B)
    return x, u


def update(t, x, u, params):
    return np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], (u[0] / B) * np.tan(u[1])])


def vehicle(reverse):
    return fs.FlatSystem(forward, reverse, update, inputs=("v", "delta"), outputs=("x", "y"),
                         states=("x", "y", "theta"))


CAR_SYMPY, CAR_NUMPY = vehicle(reverse_sympy), vehicle(reverse_numpy)
COST3 = opt.quadratic_cost(CAR_SYMPY, np.diag([0, 0.1, 0]), np.diag([0.1, 1]), x0=XF, u0=UF)
CONSTRAINTS = [opt.input_range_constraint(CAR_SYMPY, [8, -0.1], [12, 0.1])]


def native_car():
    """The same car through ntgpy's own API (flat outputs x, y)."""
    def states(y, p):
        return [y[0][0], y[1][0], sympy.atan2(y[1][1], y[0][1])]

    def inputs(y, p):
        (_, xd, xdd), (_, yd, ydd) = y
        v = sympy.sqrt(xd**2 + yd**2)
        return [v, sympy.atan2(xd * ydd - yd * xdd, v**3 / B)]
    return FlatSystem(states=states, inputs=inputs, nderivs=2, noutputs=2)


def flag(x, u):
    return np.concatenate(forward(x, u))


def native_point_to_point(weights):
    car = native_car()
    basis = BSplineBasis([0, TF / 2, TF], 6, 5)
    lb, ub = np.array([[8.0], [-0.1]]), np.array([[12.0], [0.1]])
    lb, ub = np.repeat(lb, TIMEPTS.size, 1), np.repeat(ub, TIMEPTS.size, 1)
    lb[:, [0, -1]], ub[:, [0, -1]] = -np.inf, np.inf   # python-control: interior timepts
    ocp = OptimalControlProblem(
        car, basis, TIMEPTS, quadrature=weights,
        integral_cost=lambda x, u, p: 0.1 * (x[1] - 2)**2 + 0.1 * (u[0] - 10)**2 + u[1]**2,
        initial=[Constraint.equality(lambda x, u, p: car.flag_variables, flag(X0, U0))],
        final=[Constraint.equality(lambda x, u, p: car.flag_variables, flag(XF, UF))],
        trajectory=[Constraint(lambda x, u, p: u, lb, ub)])
    # a straight line at 10 m/s as the start (not the helpers' minimum-norm one)
    line = np.array([10 * TIMEPTS, -2 + TIMEPTS])
    return ntgpy.solve(ocp, ocp.coefs_from_flat_outputs(TIMEPTS, line))


@pytest.fixture(scope="module")
def lane_change():
    return nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                              constraints=CONSTRAINTS, basis=fs.BSplineFamily([0, TF / 2, TF], 6),
                              cost_sum="control")


def test_point_to_point_matches_native_api(lane_change):
    w = np.zeros(TIMEPTS.size)
    w[1:-1] = np.diff(TIMEPTS)[:-1]
    native = native_point_to_point(w)
    assert lane_change.success and native.success
    # the same NLP (expressions arranged differently), both solved to IPOPT's tol 1e-8 from
    # different starts: measured 5e-14 relative in cost, 2e-11 in the trajectory
    assert lane_change.cost == pytest.approx(native.cost, rel=1e-8)
    xs, us = lane_change.eval(T_EVAL)
    F = native.problem.flag(native.coefs, T_EVAL)
    assert np.allclose(xs, native.problem.system.states_from_flag(F), atol=1e-6)
    assert np.allclose(us, native.problem.system.inputs_from_flag(F), atol=1e-6)


def test_point_to_point_matches_python_control(lane_change):
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # python-control must succeed, not warn
        ref = fs.point_to_point(CAR_NUMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                                constraints=CONSTRAINTS,
                                basis=fs.BSplineFamily([0, TF / 2, TF], 6))
    assert ref.success
    # SLSQP's default ftol 1e-6 bounds python-control's accuracy: measured 8e-8 relative in
    # cost and 7e-5 in states/inputs
    assert lane_change.cost == pytest.approx(ref.cost, rel=1e-6)
    assert lane_change.cost <= ref.cost * (1 + 1e-9)
    for ours, theirs in zip(lane_change.eval(T_EVAL), ref.eval(T_EVAL)):
        assert np.allclose(ours, theirs, atol=1e-3)


def test_solve_flat_ocp_per_output_degrees_matches_python_control_and_native():
    cost = opt.quadratic_cost(CAR_SYMPY, None, np.diag([0.1, 10]), x0=XF, u0=UF)
    terminal = opt.quadratic_cost(CAR_SYMPY, 1e3 * np.eye(3), None, x0=XF)
    basis = fs.BSplineFamily([0, TF / 2, TF], [4, 6], vars=2)
    guess = np.array([X0[i] + (XF[i] - X0[i]) * TIMEPTS / TF for i in (0, 1)])
    kw = dict(cost=cost, constraints=CONSTRAINTS, terminal_cost=terminal, basis=basis,
              initial_guess=guess)
    ours = nfs.solve_flat_ocp(CAR_SYMPY, TIMEPTS, X0, U0, cost_sum="control", **kw)
    ref = fs.solve_flat_ocp(CAR_NUMPY, TIMEPTS, X0, U0, **kw)
    assert ours.success and ref.success
    assert ours.problem.basis.ncoefs == (6, 8)
    # measured: 6e-5 relative in cost (SLSQP stops at ftol 1e-6 of a cost ~1e3 times the
    # optimum early on), 7e-3 in states/inputs; ntgpy's is the lower cost
    assert ours.cost == pytest.approx(ref.cost, rel=1e-3)
    assert ours.cost <= ref.cost
    for a, b in zip(ours.eval(T_EVAL), ref.eval(T_EVAL)):
        assert np.allclose(a, b, atol=0.05)
    # native: the same problem built by hand, solved from ntgpy's default-free start
    car = native_car()
    w = np.r_[np.diff(TIMEPTS), 0.0]
    ocp = OptimalControlProblem(
        car, BSplineProduct.from_values([0, TF / 2, TF], [4, 6], [3, 5]), TIMEPTS, quadrature=w,
        integral_cost=lambda x, u, p: 0.1 * (u[0] - 10)**2 + 10 * u[1]**2,
        terminal_cost=lambda x, u, p: 1e3 * ((x[0] - 40)**2 + (x[1] - 2)**2 + x[2]**2),
        initial=[Constraint.equality(lambda x, u, p: car.flag_variables, flag(X0, U0))],
        trajectory=[Constraint(lambda x, u, p: u, [8, -0.1], [12, 0.1])])
    native = ntgpy.solve(ocp, ocp.coefs_from_flat_outputs(TIMEPTS, guess))
    assert native.success
    # the same NLP to IPOPT's tol 1e-8: measured 1e-11 relative in cost
    assert ours.cost == pytest.approx(native.cost, rel=1e-7)
    assert np.allclose(ours.result.coefs, native.coefs, atol=1e-5 * np.abs(native.coefs).max())
    # the default start (the initial flag continued) reaches the optimum too: measured 1e-5
    # relative above the one from the straight-line guess (IPOPT's tol 1e-8 on a cost scaled
    # by the 1e3 terminal weight)
    default = nfs.solve_flat_ocp(CAR_SYMPY, TIMEPTS, X0, U0, cost_sum="control", **{
        k: v for k, v in kw.items() if k != "initial_guess"})
    assert default.success and default.cost == pytest.approx(ours.cost, rel=1e-4)


def test_trapezoid_is_the_default_and_differs_from_python_controls_sum(lane_change):
    trap = nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                              constraints=CONSTRAINTS, basis=nfs.BSplineFamily([0, 2, 4], 6))
    native = native_point_to_point("trapezoid")
    assert trap.success and trap.problem.quadrature == "trapezoid"
    assert trap.cost == pytest.approx(native.cost, rel=1e-8)
    assert abs(trap.cost - lane_change.cost) > 0.1      # 1.617 vs 1.261: another sum


def test_linear_flat_system_minimum_norm_solution_equals_python_controls():
    di = fs.LinearFlatSystem(ct.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0))
    basis = fs.BSplineFamily([0, 1, 2], 5, 3)
    ours = nfs.point_to_point(di, 2.0, [0, 0], 0, [1, 0], 0, basis=basis)
    ref = fs.point_to_point(di, 2.0, [0, 0], 0, [1, 0], 0, basis=basis)
    # no cost: both return the least-norm coefficients of the boundary flags (an lstsq each)
    assert np.allclose(np.concatenate(ours.coeffs), np.concatenate(ref.coeffs), atol=1e-10)
    for a, b in zip(ours.eval(T_EVAL / 2), ref.eval(T_EVAL / 2)):
        assert np.allclose(a, b, atol=1e-10)


def test_time_response_of_helpers_and_of_a_native_result(lane_change):
    r = lane_change.response(T_EVAL)
    assert isinstance(r, ct.TimeResponseData)
    assert r.states.shape == (3, T_EVAL.size) and r.inputs.shape == (2, T_EVAL.size)
    assert list(r.input_labels) == ["v", "delta"]
    assert np.allclose(r.outputs, r.states[:2])          # outputs (x, y) by sys.output
    native = native_point_to_point("trapezoid")
    rn = nfs.time_response(native, T_EVAL)
    F = native.problem.flag(native.coefs, T_EVAL)
    assert np.allclose(rn.outputs, F[[0, 3]], rtol=0, atol=1e-12)
    assert np.allclose(rn.inputs, native.problem.system.inputs_from_flag(F), atol=1e-12)


def test_per_output_bases_collocate_exactly():
    bp = [0.0, 0.3, 1.1, 2.0]
    # output 0: degree 5, C², on bp; output 1: degree 3, C¹, on its own breakpoints
    prod = BSplineProduct.from_values([bp, [0.0, 1.0, 1.5, 2.0]], [5, 3], [2, 1])
    assert prod.ncoefs == (12, 8)
    sys2 = FlatSystem(states=lambda y, p: [y[0][0], y[1][0]],
                      inputs=lambda y, p: [y[0][2], y[1][2]], nderivs=[3, 2])
    t = np.linspace(0, 2, 17)
    c = np.random.default_rng(1).normal(size=prod.ncoef)
    F = flag_collocation_matrix(prod, sys2, t) @ c
    expect = [BSpline(prod[j].knots, c[prod.coef_slices[j]], prod[j].degree)(t, nu=d)
              for j, d in sys2.flag_index]
    # collocation matrices from scipy's design matrix and BSpline: agree to rounding
    assert np.allclose(F.reshape(len(expect), -1), expect, rtol=0, atol=1e-10)
    # one shared basis gives the matrix of the product of copies of it, entry for entry
    b = BSplineBasis(bp, 5, 2)
    A = flag_collocation_matrix(b, sys2, t)
    P = flag_collocation_matrix(BSplineProduct([b, b]), sys2, t)
    assert (A != P).nnz == 0
    # a polynomial in each output's space is fitted and recovered exactly
    ocp = OptimalControlProblem(sys2, prod, t)
    Y = np.array([t**5 - t**2, t**3])
    coefs = ocp.coefs_from_flat_outputs(np.linspace(0, 2, 40), np.array(
        [np.linspace(0, 2, 40)**5 - np.linspace(0, 2, 40)**2, np.linspace(0, 2, 40)**3]))
    assert np.allclose(ocp.flag(coefs, t)[[0, 4]], Y, atol=1e-9)
    assert np.allclose(ocp.flag(coefs, t)[3], 60 * t**2, atol=1e-8)     # (t⁵)''' = 60 t²


def test_python_controls_own_numpy_reverse_is_traced(lane_change):
    # the example's system itself (np.zeros filled entry by entry, np.arctan2, np.cos): its
    # numpy names are rebound to SymPy's for the one symbolic call
    ours = nfs.point_to_point(CAR_NUMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                              constraints=CONSTRAINTS, basis=fs.BSplineFamily([0, TF / 2, TF], 6),
                              cost_sum="control")
    # the traced expressions are those of the SymPy-written map, term for term, so the
    # generated code and the optimum are the same, bit for bit
    assert ours.problem.system.inputs == lane_change.problem.system.inputs
    assert ours.success and ours.cost == lane_change.cost
    assert np.array_equal(ours.result.coefs, lane_change.result.coefs)
    assert reverse_numpy([np.array([1.0, 2.0, 0.0]), np.array([0.0, 1.0, 0.0])])[0][2] == \
        pytest.approx(np.arctan2(1.0, 2.0))        # the original function is untouched


def test_reverse_that_cannot_be_traced_names_the_line_and_the_fix():
    import math

    def reverse_math(zflag, params={}):
        theta = math.atan2(zflag[1][1], zflag[0][1])
        return [zflag[0][0], zflag[1][0], theta], [zflag[0][1], zflag[1][2]]

    with pytest.raises(TypeError, match=r"reverse\(zflag, params\).*math\.atan2.*sympy\.atan2"):
        nfs.flat_system(vehicle(reverse_math))

    def reverse_float(zflag, params={}):
        x = [0.0] * 3
        x[0] = float(zflag[0][0])
        return x, [0.0, 0.0]

    with pytest.raises(TypeError, match=r"float array.*at: x\[0\] = float"):
        nfs.flat_system(vehicle(reverse_float))


@pytest.mark.parametrize("call, exc, match", [
    (lambda: nfs.BSplineFamily([0, 1], [3, 4]), ValueError, "vars"),
    (lambda: nfs.BSplineFamily([0, 1], [3, 4], vars=3), ValueError, "noutputs"),
    (lambda: nfs.BSplineFamily([0, 1], 3, 3), ValueError, "smoothness"),
    (lambda: nfs.quadratic_cost(CAR_SYMPY, np.eye(2), 1), ValueError, "Q must"),
    (lambda: nfs.input_range_constraint(CAR_SYMPY, [0], [1]), ValueError, "lb and ub"),
    (lambda: nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, bogus=1), TypeError,
     "unrecognized keywords"),
    (lambda: nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                                cost_sum="riemann"), ValueError, "cost_sum"),
    (lambda: nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF,
                                basis=nfs.BSplineFamily([0, 5], 5)), ValueError, "basis must span"),
    (lambda: nfs.point_to_point(CAR_SYMPY, TIMEPTS, [0, 0], U0, XF, UF), ValueError,
     "initial_state"),
    (lambda: nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, basis=fs.PolyFamily(
        8), constraints=[(object, 1, 2, 3)]), TypeError, r"trajectory_constraints\[0\]"),
    (lambda: nfs.point_to_point(native_car(), TIMEPTS, X0, U0, XF, UF), TypeError, "forward"),
    (lambda: nfs.solve_flat_ocp(CAR_SYMPY, TIMEPTS, X0, U0), TypeError, "integral_cost"),
    (lambda: nfs.flat_system(object()), TypeError, "control.flatsys.FlatSystem"),
    (lambda: BSplineProduct([BSplineBasis([0, 1], 3, 2), BSplineBasis([0, 2], 3, 2)]),
     ValueError, "same interval"),
    (lambda: BSplineProduct(BSplineBasis([0, 1], 3, 2)), TypeError, "sequence of BSplineBasis"),
    (lambda: BSplineBasis.from_knots([0, 0, 1, 1], 3), ValueError, "clamped"),
    (lambda: OptimalControlProblem(native_car(), nfs.BSplineFamily([0, 1], [3, 3, 3], vars=3),
                                   [0, 1]), ValueError, "basis: the basis has 3 spaces"),
    (lambda: OptimalControlProblem(native_car(), nfs.BSplineFamily([0, 1], [3, 1], [2, 0],
                                                                   vars=2), [0, 1]),
     ValueError, "flat output 1"),
    (lambda: OptimalControlProblem(native_car(), BSplineBasis([0, 1], 3, 2), [0, 1],
                                   quadrature=[1.0]), ValueError, "quadrature weights"),
    (lambda: OptimalControlProblem(CAR_SYMPY, BSplineBasis([0, 1], 3, 2), [0, 1]), TypeError,
     r"got control\.flatsys\.flatsys\.FlatSystem; convert it by .*flat_system"),
])
def test_bad_input_names_the_argument(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_python_control_polynomial_basis_is_the_same_space():
    ours = nfs.point_to_point(CAR_SYMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                              basis=fs.PolyFamily(8), cost_sum="control")
    b = ours.problem.basis
    assert (b.degree, b.nintervals) == (7, 1)
    ref = fs.point_to_point(CAR_NUMPY, TIMEPTS, X0, U0, XF, UF, cost=COST3,
                            basis=fs.PolyFamily(8))
    # the same polynomial space in another basis: the same optimum (python-control's SLSQP
    # stops at ftol 1e-6; measured 5e-11 relative)
    assert ours.success and ours.cost == pytest.approx(ref.cost, rel=1e-6)


def test_costs_and_constraints_are_python_controls_objects():
    rng = np.random.default_rng(2)
    Q, R = np.diag([1.0, 2.0, 3.0]), np.array([[1.0, 0.2], [0.2, 0.5]])
    ours, theirs = (f(CAR_SYMPY, Q, R, x0=XF, u0=UF) for f in (nfs.quadratic_cost,
                                                               opt.quadratic_cost))
    for _ in range(3):
        x, u = rng.normal(size=3), rng.normal(size=2)
        # the same formula in the same order of operations
        assert ours(x, u) == pytest.approx(theirs(x, u), rel=1e-15)
    assert nfs.quadratic_cost(CAR_SYMPY, None, 2.0)([0, 0, 0], [1, 1]) == 4.0
    for f in ("input_range_constraint", "state_range_constraint"):
        n = 2 if f.startswith("input") else 3
        a, b = getattr(nfs, f)(CAR_SYMPY, -np.ones(n), np.ones(n)), getattr(opt, f)(
            CAR_SYMPY, -np.ones(n), np.ones(n))
        assert a[0] is b[0] and all(np.array_equal(p, q) for p, q in zip(a[1:], b[1:]))


def test_flag_equality_takes_python_controls_zflag_of_unequal_lengths():
    sys2 = FlatSystem(states=lambda y, p: [y[0][0], y[1][0]],
                      inputs=lambda y, p: [y[0][2], y[1][1]], nderivs=[2, 1])
    zflag = [np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0])]
    a = nfs.flag_equality(sys2, zflag, name="z")
    b = nfs.flag_equality(sys2, np.arange(1.0, 6.0))
    assert np.array_equal(a.lb, np.arange(1.0, 6.0)) and np.array_equal(a.lb, b.ub)
    with pytest.raises(ValueError, match=r"lengths \[3, 3\].*\[3, 2\]"):
        nfs.flag_equality(sys2, [np.zeros(3), np.zeros(3)])
    with pytest.raises(ValueError, match="flag must be"):
        nfs.flag_equality(sys2, np.zeros(4))


def numpy_map(z):
    """A map on numpy names: a module global bound to a numpy function and the module."""
    out = np.empty(2)
    out[0] = arctan2(z[0], z[1])
    out[1] = np.abs(z[0]) + np.sqrt(z[1])
    return out


def test_numpy_names_are_rebound_for_the_traced_call_only():
    a, b = sympy.symbols("a b", real=True)
    traced = with_sympy_numpy(numpy_map)(symbol_array([a, b]))
    assert list(traced) == [sympy.atan2(a, b), sympy.Abs(a) + sympy.sqrt(b)]
    assert numpy_map(np.array([1.0, 4.0])).dtype == float      # the function is untouched
    assert np.empty(1).dtype == float and arctan2 is np.arctan2  # and so is its module


def test_a_failed_solve_warns_as_python_control_does():
    # v = 10 m/s at both ends (forward of u0, uf) but 11 <= v <= 12 asked at every timept,
    # the ends included (the trapezoid convention): infeasible
    bad = [nfs.input_range_constraint(CAR_SYMPY, [11, -0.1], [12, 0.1])]
    args = (CAR_SYMPY, TIMEPTS, X0, U0, XF, UF)
    kw = dict(cost=COST3, constraints=bad, basis=nfs.BSplineFamily([0, 2, 4], 6))
    with pytest.warns(ntgpy.SolveWarning, match="unable to solve"):
        traj = nfs.point_to_point(*args, **kw)
    assert not traj.success
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not nfs.point_to_point(*args, warn=False, **kw).success
