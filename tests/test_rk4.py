"""Tests of the compiled RK4 loop of eq. (6) (ntgpy.codegen.rk4) against an RK4 written here.

Tolerance: 1e-13 relative to max |Z| (``RTOL``). The C back end, the numpy back end and the
reference loop below perform the RK4 combination in the same order; they differ only in how
the right-hand side is evaluated (SymPy's expression trees after ``cse``, printed to C or
numpy, against the model's numpy code), a few ulp per evaluation. Over the ~600 steps of a
window those differences are propagated by the (damped) linearised flow; measured at most
4e-16 relative, so 1e-13 leaves a factor of 250. Against the exact solution of a linear
system, the test is the RK4 global error bound (Lady Windermere's fan), not 1e-13.
"""

import math
import pickle

import numpy as np
import pytest
import scipy.linalg
import sympy

from ntgpy import codegen
from ntgpy.codegen import RK4, compile_rk4
from ntgpy.distributed.exchange import rk4_fixed_grid
from ntgpy.models import walking_robot as wr

RTOL = 1e-13
BACKENDS = ["c", "numpy"]
K_AGENT = np.array([[2.0, 5.0]])  # the paper's K_2 = K_3 (Section V; wl.PAPER.gains())


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A private C cache directory for the module."""
    path = tmp_path_factory.mktemp("ntgpy-rk4-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NTGPY_CACHE_DIR", str(path))
        mp.delenv("NTGPY_CODEGEN", raising=False)
        yield path


@pytest.fixture(scope="module")
def no_c(cache_dir):
    """Why the C back end cannot build here ("" when it can)."""
    x = sympy.Symbol("x")
    try:
        compile_rk4([-x], [x], [], [], np.zeros((0, 1)), codegen="c")
    except codegen.CompilerUnavailable as exc:
        return str(exc)
    return ""


@pytest.fixture(params=BACKENDS)
def backend(request, no_c):
    if request.param == "c" and no_c:
        pytest.skip(f"no working C compiler: {no_c}")
    return request.param


# -- reference -------------------------------------------------------------------------------
# The Python loop of ntgpy.distributed.feasible_trajectory (checked against closed-form
# solutions of eqs. (6)-(7) in tests/distributed/test_equations.py): the compiled loop must
# reproduce it operation for operation.
reference_rk4 = rk4_fixed_grid


def grid(N=616, h=0.01, t0=2.25, uneven=False, seed=0):
    """Plan grid (like the driver's: N points, step h) and its midpoints."""
    if uneven:
        steps = h * np.random.default_rng(seed).uniform(0.5, 1.5, N - 1)
        tg = t0 + np.concatenate(([0.0], np.cumsum(steps)))
    else:
        tg = t0 + h * np.arange(N)
    return tg, 0.5 * (tg[:-1] + tg[1:])


def assert_close(Z, Zref, rtol=RTOL):
    scale = np.max(np.abs(Zref))
    np.testing.assert_allclose(Z, Zref, rtol=0, atol=rtol * scale)


# -- (a) linear system, exact solution -----------------------------------------------------------
A = np.array([[0.0, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.0]])
E = np.array([[0.0, 0.0], [0.5, -0.2]])
KLIN = np.array([[1.0, 0.8]])


def linear_rk4(backend):
    z, zo, u = sympy.symbols("x v"), sympy.symbols("w0 w1"), sympy.symbols("u")
    zs, zos = sympy.Matrix(z), sympy.Matrix(zo)
    rhs = sympy.Matrix(A) * zs + sympy.Matrix(B) * u + sympy.Matrix(E) * zos
    return compile_rk4(list(rhs), z, zo, [u], KLIN, codegen=backend)


def linear_case(N, h, switch):
    """Constant forcing w, input u up to tg[switch] then u = −K z; exact final state.

    Both phases are linear with constant forcing, z' = M z + c, solved exactly as the
    augmented systems (z, 1)' = [[M, c], [0, 0]] (z, 1) by the matrix exponential.
    """
    tg, tm = grid(N, h, t0=0.0)
    w, uc = np.array([0.3, -0.6]), 0.4
    Og, Om = np.repeat(w[:, None], N, 1), np.repeat(w[:, None], N - 1, 1)
    Ug, Um = np.full((1, N), uc), np.full((1, N - 1), uc)
    head = tm <= tg[switch] + 1e-9
    z0 = np.array([1.0, -0.5])
    Ma, Mf = np.zeros((3, 3)), np.zeros((3, 3))
    Ma[:2, :2], Ma[:2, 2] = A, (B * uc).ravel() + E @ w
    Mf[:2, :2], Mf[:2, 2] = A - B @ KLIN, E @ w
    zs = scipy.linalg.expm(Ma * tg[switch]) @ np.append(z0, 1.0)
    zT = (scipy.linalg.expm(Mf * (tg[-1] - tg[switch])) @ zs)[:2]
    return (z0, tg, Og, Om, Ug, Um, head), zT, Ma, Mf


def rk4_bound(Ma, Mf, h, T, zmax):
    """Global RK4 error bound for the two phases: steps × local error × sup ‖e^{Ms}‖².

    Lady Windermere's fan: each step's local error ‖R(hM) − e^{hM}‖ ‖(z, 1)‖ (R the RK4
    stability polynomial, exact for linear systems) is carried to the end by at most one
    propagator of each phase.
    """

    def local(M):
        X = h * M
        R = np.eye(len(M)) + X + X @ X / 2 + X @ X @ X / 6 + X @ X @ X @ X / 24
        return np.linalg.norm(R - scipy.linalg.expm(X), 2)

    s = np.linspace(0.0, T, 61)
    prop = max(np.linalg.norm(scipy.linalg.expm(M * t), 2) for M in (Ma, Mf) for t in s)
    return (T / h) * max(local(Ma), local(Mf)) * prop**2 * zmax


def test_linear_matches_exact_solution_to_rk4_bound(backend):
    rk = linear_rk4(backend)
    assert rk.backend == backend
    N, h, switch = 601, 0.01, 300
    args, zT, Ma, Mf = linear_case(N, h, switch)
    Z = rk(*args)
    ref = reference_rk4(lambda z, zo, u: A @ z + B @ u + E @ zo, KLIN, *args)
    assert_close(Z, ref)
    err = np.max(np.abs(Z[:, -1] - zT))
    bound = rk4_bound(Ma, Mf, h, 6.0, 1.0 + np.max(np.abs(Z)))
    assert 0 < err <= bound, (err, bound)
    # fourth order: halving the step divides the error by about 16
    args2, zT2, _, _ = linear_case(2 * N - 1, h / 2, 2 * switch)
    err2 = np.max(np.abs(rk(*args2)[:, -1] - zT2))
    assert 12 < err / err2 < 20, err / err2


def test_non_uniform_grid(backend):
    rk = linear_rk4(backend)
    tg, tm = grid(400, uneven=True, seed=3)
    rng = np.random.default_rng(4)
    Og, Om = rng.normal(size=(2, 400)), rng.normal(size=(2, 399))
    Ug, Um = rng.normal(size=(1, 400)), rng.normal(size=(1, 399))
    head = rng.random(399) < 0.5       # switching back and forth is allowed too
    args = (np.array([0.2, 0.1]), tg, Og, Om, Ug, Um, head)
    ref = reference_rk4(lambda z, zo, u: A @ z + B @ u + E @ zo, KLIN, *args)
    assert_close(rk(*args), ref)


# -- (b) the walking robot's agent 1 (0-based), neighbours 0 and 2 --------------------------------
def agent_exprs(i, params=wr.STANCE):
    """ż_i of oscillator i in error coordinates, the other agents' z as neighbour symbols."""
    xe = wr.equilibrium(params)
    z = sympy.symbols(f"z{i}_0 z{i}_1")
    others = [j for j in range(3) if j != i] if i else []
    zo = sympy.symbols(" ".join(f"z{j}_0 z{j}_1" for j in others)) if others else ()
    u = sympy.Symbol(f"u{i}")
    th, w = [0.0] * 3, [0.0] * 3
    th[i], w[i] = z[0] + xe[2 * i], z[1]
    for k, j in enumerate(others):
        th[j], w[j] = zo[2 * k] + xe[2 * j], zo[2 * k + 1]
    return [z[1], wr.drift(th, w, params)[i] + u], z, zo, [u], others


def neighbour_forcing(t):
    """Smooth stand-ins for ẑ_0 and ẑ_2 (decaying oscillations)."""
    d = np.exp(-0.3 * (t - t[0]))
    return np.vstack([0.4 * d * np.cos(1.1 * t), -0.44 * d * np.sin(1.1 * t),
                      0.1 * d * np.sin(2.0 * t), 0.2 * d * np.cos(2.0 * t)])


def agent_case(N=616, switch=308, no=4, uneven=False):
    tg, tm = grid(N, uneven=uneven)
    Og, Om = neighbour_forcing(tg)[:no], neighbour_forcing(tm)[:no]
    Ug = (0.8 * np.sin(3.0 * tg) * np.exp(-0.5 * (tg - tg[0])))[None]
    Um = (0.8 * np.sin(3.0 * tm) * np.exp(-0.5 * (tm - tg[0])))[None]
    head = tm <= tg[switch] + 1e-9
    Ug[:, switch + 1:] = 0.0    # as feasible_trajectory leaves them after the switch
    Um[:, ~head] = 0.0
    return np.array([0.15, -0.3]), tg, Og, Om, Ug, Um, head


@pytest.mark.parametrize("uneven", [False, True])
def test_walking_robot_agent_with_switch(backend, uneven):
    exprs, z, zo, u, others = agent_exprs(1)
    rk = compile_rk4(exprs, z, zo, u, K_AGENT, codegen=backend)
    args = agent_case(uneven=uneven)
    assert args[-1].any() and not args[-1].all()
    f = wr.agent_rhs(1, others, wr.STANCE, 1.0)   # the model's numpy dynamics
    Z = rk(*args)
    assert Z.shape == (2, 616) and np.all(np.isfinite(Z))
    np.testing.assert_array_equal(Z[:, 0], args[0])
    assert_close(Z, reference_rk4(f, K_AGENT, *args))


def test_c_and_numpy_agree(no_c, cache_dir):
    if no_c:
        pytest.skip(f"no working C compiler: {no_c}")
    exprs, z, zo, u, _ = agent_exprs(1)
    args = agent_case()
    Zc = compile_rk4(exprs, z, zo, u, K_AGENT, codegen="c")(*args)
    Zn = compile_rk4(exprs, z, zo, u, K_AGENT, codegen="numpy")(*args)
    assert_close(Zc, Zn)


# -- (c) no neighbours ----------------------------------------------------------------------------
def test_no_neighbours(backend):
    exprs, z, zo, u, others = agent_exprs(0)
    assert zo == () and others == []
    K0 = np.array([[3.6, 5.3]])  # the paper's K_1
    rk = compile_rk4(exprs, z, zo, u, K0, codegen=backend)
    assert rk.n_o == 0
    z0, tg, _, _, Ug, Um, head = agent_case(N=300, switch=100)
    args = (z0, tg, np.zeros((0, 300)), np.zeros((0, 299)), Ug, Um, head)
    f = wr.agent_rhs(0, (), wr.STANCE, 1.0)
    assert_close(rk(*args), reference_rk4(f, K0, *args))


def test_no_input(backend):
    """m = 0 (K is (0, n)): a forced pendulum; head and feedback steps are then alike."""
    x, v, w = sympy.symbols("x v w")
    rk = compile_rk4([v, -sympy.sin(x) - 0.1 * v + w], [x, v], [w], [], [], codegen=backend)
    assert rk.K.shape == (0, 2)
    tg, tm = grid(200)
    args = (np.array([1.0, 0.0]), tg, np.cos(tg)[None], np.cos(tm)[None], np.zeros((0, 200)),
            np.zeros((0, 199)), tm < tg[80])
    ref = reference_rk4(lambda z, zo, u: np.array([z[1], -np.sin(z[0]) - 0.1 * z[1] + zo[0]]),
                        np.zeros((0, 2)), *args)
    assert_close(rk(*args), ref)


def test_single_point_and_all_feedback(backend):
    exprs, z, zo, u, others = agent_exprs(1)
    rk = compile_rk4(exprs, z, zo, u, K_AGENT, codegen=backend)
    z0, tg, Og, Om, Ug, Um, head = agent_case(N=50, switch=10)
    Z1 = rk(z0, tg[:1], Og[:, :1], Om[:, :0], Ug[:, :1], Um[:, :0], head[:0])
    np.testing.assert_array_equal(Z1, z0[:, None])
    off = np.zeros(49, dtype=bool)
    f = wr.agent_rhs(1, others, wr.STANCE, 1.0)
    assert_close(rk(z0, tg, Og, Om, Ug, Um, off),
                 reference_rk4(f, K_AGENT, z0, tg, Og, Om, Ug, Um, off))


# -- (d) pickling, back ends, argument handling ---------------------------------------------------
def test_pickle_round_trip(backend):
    exprs, z, zo, u, _ = agent_exprs(1)
    rk = compile_rk4(exprs, z, zo, u, K_AGENT, codegen=backend)
    rk2 = pickle.loads(pickle.dumps(rk))
    assert isinstance(rk2, RK4) and rk2.backend == backend and rk2.codegen == backend
    assert rk2.exprs == rk.exprs and rk2.zo_syms == rk.zo_syms
    np.testing.assert_array_equal(rk2.K, K_AGENT)
    if backend == "c":
        assert not rk2.__compiled__ and rk2.__library__ == rk.__library__  # disk cache hit
    args = agent_case(N=200, switch=50)
    np.testing.assert_array_equal(rk2(*args), rk(*args))


def test_codegen_environment(monkeypatch, no_c, cache_dir):
    """codegen=None reads $NTGPY_CODEGEN at construction and again on unpickling."""
    x = sympy.Symbol("x")
    monkeypatch.setenv("NTGPY_CODEGEN", "numpy")
    rk = compile_rk4([-x], [x], [], [], np.zeros((0, 1)))
    assert rk.codegen is None and rk.backend == "numpy" and rk.__library__ is None
    monkeypatch.setenv("NTGPY_CODEGEN", "auto")
    assert pickle.loads(pickle.dumps(rk)).backend == ("numpy" if no_c else "c")
    monkeypatch.setenv("NTGPY_CODEGEN", "bogus")
    with pytest.raises(ValueError, match="NTGPY_CODEGEN"):
        compile_rk4([-x], [x], [], [], np.zeros((0, 1)))


def test_auto_falls_back_without_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent/cc")
    x, u = sympy.symbols("x u")
    rk = compile_rk4([-x + u], [x], [], [u], [[0.5]], codegen="auto")
    assert rk.backend == "numpy"
    with pytest.raises(codegen.CompilerUnavailable):
        compile_rk4([-x + u], [x], [], [u], [[0.5]], codegen="c")
    tg = np.linspace(0, 1, 11)
    Z = rk([1.0], tg, np.zeros((0, 11)), np.zeros((0, 10)), np.zeros((1, 11)),
           np.zeros((1, 10)), np.zeros(10, dtype=bool))
    # z' = -1.5 z: each RK4 step multiplies by R(-0.15) = sum_{k<=4} (-0.15)^k / k!
    r = sum((-0.15)**k / math.factorial(k) for k in range(5))
    np.testing.assert_allclose(Z[0], r ** np.arange(11), rtol=1e-14)


def test_unsupported_expression_falls_back(monkeypatch, no_c, cache_dir):
    """codegen="auto" takes numpy when an expression has no C translation; "c" raises."""
    if no_c:
        pytest.skip(f"no working C compiler: {no_c}")

    def unsupported(*args, **kwargs):
        raise codegen.UnsupportedExpression("rk4: no C translation: (simulated)")

    monkeypatch.setattr(codegen.c, "c_assignments", unsupported)
    x = sympy.Symbol("x")
    assert compile_rk4([-x], [x], [], [], np.zeros((0, 1)), codegen="auto").backend == "numpy"
    with pytest.raises(codegen.UnsupportedExpression):
        compile_rk4([-x], [x], [], [], np.zeros((0, 1)), codegen="c")


def test_converts_arguments_like_the_fast_path(backend):
    exprs, z, zo, u, _ = agent_exprs(1)
    rk = compile_rk4(exprs, z, zo, u, K_AGENT, codegen=backend)
    z0, tg, Og, Om, Ug, Um, head = agent_case(N=120, switch=60)
    ref = rk(z0, tg, Og, Om, Ug, Um, head)
    big = np.zeros((4, 240))
    big[:, ::2] = Og
    strided = np.repeat(Um, 2, axis=1)[:, ::2]
    assert not strided.flags.c_contiguous and not np.asfortranarray(Om).flags.c_contiguous
    Z = rk(z0.tolist(), list(tg), big[:, ::2], np.asfortranarray(Om), Ug.tolist(), strided,
           head.astype(int))
    np.testing.assert_array_equal(Z, ref)
    bad = dict(z0=z0[:1], tg=tg[:, None], Og=Og[:3], Om=Om[:, :5], Ug=Ug[:, 1:], Um=np.zeros(
        (2, 119)), head_m=head[1:])
    good = dict(z0=z0, tg=tg, Og=Og, Om=Om, Ug=Ug, Um=Um, head_m=head)
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            rk(**{**good, name: value})
    with pytest.raises(ValueError, match="tg"):
        rk(z0, tg[:0], Og[:, :0], Om[:, :0], Ug[:, :0], Um[:, :0], head[:0])


def test_bad_construction():
    x, y, u = sympy.symbols("x y u")
    with pytest.raises(ValueError, match="K must have shape"):
        compile_rk4([y, u], [x, y], [], [u], [[1.0, 2.0, 3.0]], codegen="numpy")
    with pytest.raises(ValueError, match="one expression per state"):
        compile_rk4([y], [x, y], [], [u], [[1.0, 2.0]], codegen="numpy")
    with pytest.raises(ValueError, match="reads symbols"):
        compile_rk4([y, u + sympy.Symbol("q")], [x, y], [], [u], [[1.0, 2.0]], codegen="numpy")
    with pytest.raises(ValueError, match="distinct"):
        compile_rk4([y, u], [x, y], [x], [u], [[1.0, 2.0]], codegen="numpy")
    with pytest.raises(TypeError, match="z_syms"):
        compile_rk4([y, u], ["x", y], [], [u], [[1.0, 2.0]], codegen="numpy")
    with pytest.raises(ValueError, match="codegen"):
        compile_rk4([y, u], [x, y], [], [u], [[1.0, 2.0]], codegen="fortran")
    with pytest.raises(ValueError, match="finite"):
        compile_rk4([y, u], [x, y], [], [u], [[1.0, np.nan]], codegen="numpy")
