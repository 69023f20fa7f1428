"""Compiled classical Runge–Kutta integration of one agent's dynamics for eq. (6).

:func:`compile_rk4` turns SymPy expressions of ż = f(z, z_o, u) into one C function that runs
the whole fixed-grid RK4 loop of :func:`ntgpy.distributed.feasible_trajectory` (eq. (6):
ż̄_i = f_i(z̄_i, ẑ_{−i}(t), ū_i(t)), with ū_i the previous plan's input before the switch and
the terminal law ū_i = −K_i z̄_i after it, eq. (7)), with the dynamics inlined: the ~2,400
right-hand sides of a 6 s window at h = 0.01 s take ~60 µs instead of ~35 ms of numpy calls
(``bench/bench_rk4.py``).

Algorithm (the numpy loop of ``feasible_trajectory``, operation for operation)
    For each step ``j`` with ``h = tg[j+1] − tg[j]`` and forcing ``z_o`` at the stage times
    (``Og[:, j]``, ``Om[:, j]``, ``Om[:, j]``, ``Og[:, j+1]``)::

        y1 = z,             k1 = f(y1, Og_j,   u1)
        y2 = z + (h/2) k1,  k2 = f(y2, Om_j,   u2)
        y3 = z + (h/2) k2,  k3 = f(y3, Om_j,   u3)
        y4 = z + h k3,      k4 = f(y4, Og_j+1, u4)
        z ← z + (h/6) (((k1 + 2 k2) + 2 k3) + k4)

    where, if ``head_m[j]``, (u1, u2, u3, u4) = (Ug_j, Um_j, Um_j, Ug_j+1) (the previous
    control), else u_s = (−K) y_s (the terminal law at each stage state).
    ``0.5 * h`` and ``h / 6.0`` are formed first as numpy does, and ``(−K) y`` is summed in
    column order. Compiled with ``-ffp-contract=off`` (no fused multiply-adds), so the only
    differences from the numpy loop are in the dynamics themselves: the SymPy expression
    trees (after ``cse``) instead of the model's numpy code, and ``x**n`` as multiplications,
    a few ulp per evaluation; the numpy matrix product may use FMA inside BLAS.

Back ends
    ``codegen`` as in :mod:`ntgpy.codegen.backend`: ``"c"`` (C via :mod:`ntgpy.codegen.c`:
    its printer, compiler discovery, flags, disk cache and atomic builds), ``"numpy"`` (the
    same loop in Python, calling a numpy function generated from the expressions by
    :func:`ntgpy.codegen.numpy_gen.generate_numpy`), ``"auto"`` (C when a compiler works and
    every expression has a C translation, else numpy with a warning on ``ntgpy.codegen``), None
    (default: ``$NTGPY_CODEGEN``, default ``"auto"``, read at construction and again on
    unpickling).

Calling
    C-contiguous float64 arrays (``head_m`` bool) of the right shapes go straight to a C entry
    point that checks them (a few ns, :func:`ntgpy.codegen.arrays.array_access_c`) and integrates
    with the GIL released; anything else is converted first (lists, other dtypes, strided
    views) or rejected with ``ValueError`` naming the argument.

Pickling keeps the expressions, symbols and gain; unpickling rebuilds the back end (a disk
cache hit for C), so an integrator can be sent to worker processes.
"""

from __future__ import annotations

import ctypes

import numpy as np
import sympy

from . import c as _cc
from .arrays import array_access_c
from .backend import resolve_codegen, warn_fallback
from .cache import CompilerUnavailable, UnsupportedExpression, c_available, compile_library
from .numpy_gen import generate_numpy

__all__ = ["RK4", "compile_rk4"]

# Bump when the generated C or its interface changes (it is in the source, hence the cache key).
_RK4_VERSION = "1"


def compile_rk4(dyn_exprs, z_syms, zo_syms, u_syms, K, codegen=None):
    """Fixed-grid RK4 integrator of ż = f(z, z_o, u) with a switch to u = −K z (eqs. (6)–(7)).

    Parameters
    ----------
    dyn_exprs : sequence of sympy.Expr, length n
        ż, in the symbols below only.
    z_syms : sequence of sympy.Symbol, length n
        The state.
    zo_syms : sequence of sympy.Symbol, length n_o (may be empty)
        The neighbours' states ẑ_{−i} (external forcing).
    u_syms : sequence of sympy.Symbol, length m
        The input.
    K : array_like, shape (m, n)
        Terminal gain: on feedback steps each stage's input is −K·(stage state).
    codegen : {None, "auto", "c", "numpy"}
        Back end (see the module docstring).

    Returns
    -------
    RK4
        Callable ``rk4(z0, tg, Og, Om, Ug, Um, head_m) -> Z`` (see :meth:`RK4.__call__`).

    Raises
    ------
    ValueError, TypeError
        Bad symbols, expressions reading other symbols, or ``K`` of the wrong shape.
    ntgpy.codegen.CompilerUnavailable
        ``codegen="c"`` without a working C compiler.
    ntgpy.codegen.UnsupportedExpression
        ``codegen="c"`` and an expression with no C translation.

    Examples
    --------
    >>> import sympy
    >>> x, v, u = sympy.symbols("x v u")
    >>> rk4 = compile_rk4([v, u], [x, v], [], [u], [[1.0, 2.0]], codegen="numpy")
    >>> tg = np.linspace(0.0, 1.0, 11)
    >>> Z = rk4([1.0, 0.0], tg, np.zeros((0, 11)), np.zeros((0, 10)), np.zeros((1, 11)),
    ...         np.zeros((1, 10)), np.zeros(10, dtype=bool))
    >>> Z.shape
    (2, 11)
    """
    return RK4(dyn_exprs, z_syms, zo_syms, u_syms, K, codegen)


def _symbols(seq, name):
    try:
        syms = tuple(seq)
    except TypeError as exc:
        raise TypeError(f"{name} must be a sequence of sympy.Symbol, got {seq!r}") from exc
    for s in syms:
        if not isinstance(s, sympy.Symbol):
            raise TypeError(f"{name} must hold sympy.Symbol entries, got {s!r} "
                            f"({type(s).__name__})")
    return syms


class RK4:
    """Compiled (or numpy) RK4 loop of eq. (6); built by :func:`compile_rk4`.

    Attributes
    ----------
    exprs, z_syms, zo_syms, u_syms : tuple
        The dynamics and their symbols.
    K : ndarray, shape (m, n)
        The terminal gain.
    codegen : {None, "auto", "c", "numpy"}
        As requested.
    backend : {"c", "numpy"}
        The back end in use.
    __source__ : str
        The generated C source, or the numpy right-hand side's source.
    __library__ : str or None
        The shared library (C back end).
    __compiled__ : bool
        Whether building ran the compiler (False: cache hit, or the numpy back end).
    """

    def __init__(self, dyn_exprs, z_syms, zo_syms, u_syms, K, codegen=None):
        resolve_codegen(codegen)  # checks the value
        self.z_syms = _symbols(z_syms, "z_syms")
        self.zo_syms = _symbols(zo_syms, "zo_syms")
        self.u_syms = _symbols(u_syms, "u_syms")
        allsyms = self.z_syms + self.zo_syms + self.u_syms
        if len(set(allsyms)) != len(allsyms):
            raise ValueError(f"z_syms, zo_syms and u_syms must be distinct symbols, got "
                             f"{[str(s) for s in allsyms]}")
        n = len(self.z_syms)
        if n == 0:
            raise ValueError("z_syms must hold at least one state symbol, got none")
        try:
            self.exprs = tuple(sympy.sympify(e) for e in dyn_exprs)
        except (TypeError, sympy.SympifyError) as exc:
            raise TypeError(f"dyn_exprs must be a sequence of SymPy expressions, got "
                            f"{dyn_exprs!r}") from exc
        if len(self.exprs) != n:
            raise ValueError(f"dyn_exprs must have one expression per state ({n}), got "
                             f"{len(self.exprs)}")
        known = set(allsyms)
        for k, e in enumerate(self.exprs):
            extra = e.free_symbols - known
            if extra:
                raise ValueError(f"dyn_exprs[{k}] = {e} reads symbols {sorted(map(str, extra))}"
                                 f" that are not in z_syms, zo_syms or u_syms")
        m = len(self.u_syms)
        Karr = np.array(K, dtype=float)
        if Karr.ndim == 1 and m == 1:
            Karr = Karr.reshape(1, -1)
        elif Karr.size == 0 and m == 0:   # no input: K is empty, (0, n)
            Karr = Karr.reshape(0, n)
        if Karr.shape != (m, n):
            raise ValueError(f"K must have shape (m, n) = ({m}, {n}), got {np.shape(K)}")
        if not np.all(np.isfinite(Karr)):
            raise ValueError(f"K must be finite, got {Karr.tolist()}")
        Karr.flags.writeable = False
        self.K = Karr
        self.codegen = codegen
        self._build()

    # -- construction --------------------------------------------------------------------------
    @property
    def n(self):
        return len(self.z_syms)

    @property
    def n_o(self):
        return len(self.zo_syms)

    @property
    def m(self):
        return len(self.u_syms)

    def _build(self):
        self._nK = np.ascontiguousarray(-self.K)  # −K formed first, as ``-K @ z`` does
        self._fast = None
        self.__library__ = None
        self.__compiled__ = False
        mode = resolve_codegen(self.codegen)
        if mode != "numpy":
            if mode == "c" or c_available():
                try:
                    self._build_c()
                    self.backend = "c"
                    return
                except (CompilerUnavailable, UnsupportedExpression) as exc:
                    if mode == "c":
                        raise
                    warn_fallback(str(exc))
            else:
                warn_fallback("no C compiler found")
        self._build_numpy()
        self.backend = "numpy"

    def _build_numpy(self):
        fn = generate_numpy({"out": self.exprs}, self.z_syms, self.zo_syms + self.u_syms, "rk4_rhs")
        self._rhs = fn
        self._rhs_base = np.ascontiguousarray(fn.new_buffer(1)[:, 0])
        self.__source__ = fn.__source__

    def _build_c(self):
        access = array_access_c()
        source = _c_source(self.exprs, self.z_syms, self.zo_syms, self.u_syms, access)
        path, compiled = compile_library(source, "rk4")
        lib = ctypes.CDLL(path)
        cfun = lib["ntgpy_rk4"]
        cfun.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 9
        cfun.restype = None
        self._lib, self._cfun = lib, cfun
        if access is not None:
            fast = lib["ntgpy_rk4_py"]
            fast.argtypes = [ctypes.py_object] * 10
            fast.restype = ctypes.c_int
            self._fast = fast
        self.__source__ = source
        self.__library__ = path
        self.__compiled__ = compiled

    def __getstate__(self):
        # ctypes functions and generated code do not pickle; the expressions do.
        return {k: self.__dict__[k] for k in ("exprs", "z_syms", "zo_syms", "u_syms", "K",
                                               "codegen")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.K.flags.writeable = False
        self._build()

    def __repr__(self):
        return (f"RK4(n={self.n}, n_o={self.n_o}, m={self.m}, backend={self.backend!r})")

    # -- calling -------------------------------------------------------------------------------
    def __call__(self, z0, tg, Og, Om, Ug, Um, head_m):
        """Integrate eq. (6) by classical RK4 on the grid ``tg``; the states ``Z``, (n, N).

        Parameters
        ----------
        z0 : array_like, shape (n,)
            State at ``tg[0]``.
        tg : array_like, shape (N,), N >= 1
            The grid (increasing, non-uniform steps allowed); step j is ``tg[j+1] − tg[j]``.
        Og, Om : array_like, shapes (n_o, N) and (n_o, N − 1)
            Neighbour states at the grid points and at the midpoints of the steps.
        Ug, Um : array_like, shapes (m, N) and (m, N − 1)
            Previous control at the grid points and midpoints (read on head steps only).
        head_m : array_like of bool, shape (N − 1,)
            Per step: True, the stage inputs are ``Ug[:, j], Um[:, j], Um[:, j], Ug[:, j+1]``;
            False, they are ``−K y`` for each stage state ``y`` (the terminal law, eq. (7)).

        Returns
        -------
        ndarray, shape (n, N)
            ``Z[:, 0] = z0`` and ``Z[:, j+1]`` after step j.
        """
        try:
            N = len(tg)
        except TypeError:
            N = -1
        Z = np.empty((self.n, max(N, 0)))
        fast = self._fast
        if fast is not None and N >= 1 and not fast(np.ndarray, z0, tg, Og, Om, Ug, Um,
                                                     head_m, self._nK, Z):
            return Z
        args = self._check(z0, tg, Og, Om, Ug, Um, head_m)
        if self.backend == "c":
            Z = np.empty((self.n, args[1].size))
            self._cfun(args[1].size, *[a.ctypes.data for a in args], self._nK.ctypes.data,
                       Z.ctypes.data)
            return Z
        return self._loop_numpy(*args)

    def _check(self, z0, tg, Og, Om, Ug, Um, head_m):
        """Contiguous float64 (bool) copies of the arguments, shapes checked."""
        tg = np.ascontiguousarray(tg, dtype=float)
        if tg.ndim != 1 or tg.size < 1:
            raise ValueError(f"tg must be a 1-D grid of at least one time, got shape "
                             f"{tg.shape}")
        N = tg.size
        z0 = np.ascontiguousarray(z0, dtype=float)
        if z0.shape != (self.n,):
            raise ValueError(f"z0 must have shape ({self.n},), got {z0.shape}")
        out = [z0, tg]
        for name, a, shape in (("Og", Og, (self.n_o, N)), ("Om", Om, (self.n_o, N - 1)),
                               ("Ug", Ug, (self.m, N)), ("Um", Um, (self.m, N - 1))):
            a = np.ascontiguousarray(a, dtype=float)
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            out.append(a)
        head = np.ascontiguousarray(head_m)
        if head.shape != (N - 1,):
            raise ValueError(f"head_m must have shape ({N - 1},), got {head.shape}")
        if head.dtype != np.bool_:
            if not np.issubdtype(head.dtype, np.number):
                raise TypeError(f"head_m must be an array of bool, got dtype {head.dtype}")
            head = head != 0
        out.append(np.ascontiguousarray(head, dtype=np.bool_))
        return out

    def _loop_numpy(self, z0, tg, Og, Om, Ug, Um, head_m):
        """The RK4 loop of ``feasible_trajectory`` in numpy (the fallback back end)."""
        rhs, base, nK, n = self._rhs, self._rhs_base, self._nK, self.n

        def f(y, p):
            return rhs(y, p, base.copy())

        def fb(y, zo):  # the terminal law's input −K y (``-K @ y``: −K is formed first)
            return f(y, np.concatenate((zo, nK @ y)))

        # The head steps' parameters (forcing, then input) at grid points and midpoints.
        PG, PM = np.vstack((Og, Ug)), np.vstack((Om, Um))
        N = tg.size
        Z = np.empty((n, N))
        z = z0.copy()
        Z[:, 0] = z
        h = np.diff(tg)
        for j in range(N - 1):
            if head_m[j]:
                pm = PM[:, j]
                k1 = f(z, PG[:, j])
                k2 = f(z + 0.5 * h[j] * k1, pm)
                k3 = f(z + 0.5 * h[j] * k2, pm)
                k4 = f(z + h[j] * k3, PG[:, j + 1])
            else:
                om = Om[:, j]
                k1 = fb(z, Og[:, j])
                k2 = fb(z + 0.5 * h[j] * k1, om)
                k3 = fb(z + 0.5 * h[j] * k2, om)
                k4 = fb(z + h[j] * k3, Og[:, j + 1])
            z = z + (h[j] / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            Z[:, j + 1] = z
        return Z


# -- C source ------------------------------------------------------------------------------------
def _c_source(exprs, z_syms, zo_syms, u_syms, access):
    """C source of ``ntgpy_rk4`` (and, with ``access``, its Python entry ``ntgpy_rk4_py``)."""
    n, no, m = len(z_syms), len(zo_syms), len(u_syms)
    rename, loads = {}, []
    used = set().union(*(e.free_symbols for e in exprs))
    for prefix, arr, syms in (("a", "z", z_syms), ("b", "zo", zo_syms), ("w", "u", u_syms)):
        for i, s in enumerate(syms):
            rename[s] = sympy.Symbol(f"{prefix}{i}")
            if s in used:
                loads.append(f"    const double {prefix}{i} = {arr}[{i}];")
    body, helpers = _cc.c_assignments(exprs, [f"out[{i}]" for i in range(n)], rename, "rk4")

    def forcing(src, rows, col):
        return [f"        for (r = 0; r < {no}; ++r) zo[r] = {src}[r*{rows} + {col}];"] if no \
            else []

    def head_input(src, rows, col):
        return f"for (i = 0; i < {m}; ++i) u[i] = {src}[i*{rows} + {col}];" if m else ";"

    def feedback(y):
        return f"ntg_fb(nK, {y}, u);" if m else ";"

    stage = "        for (i = 0; i < NS; ++i) y[i] = z[i] + {c} * {k}[i];"
    parts = [
        f"/* ntgpy.codegen.rk4 v{_RK4_VERSION}: RK4 loop of eq. (6), n={n}, n_o={no}, m={m} */",
        _cc.C_HEADER, *helpers, "",
        f"#define NS {n}", f"#define NO {no}", f"#define NU {m}", "",
        "/* the dynamics: out = f(z, zo, u) */",
        "static inline void ntg_f(const double *z, const double *zo, const double *u, "
        "double *out)", "{",
        "    (void)z; (void)zo; (void)u;", *loads, *body, "}", "",
        "/* u = (-K) y, summed in column order (nK = -K, row-major (NU, NS)) */",
        "static inline void ntg_fb(const double *nK, const double *y, double *u)", "{",
        "    int i, k;", "    for (i = 0; i < NU; ++i) {",
        "        double s = nK[i*NS] * y[0];",
        "        for (k = 1; k < NS; ++k) s += nK[i*NS + k] * y[k];",
        "        u[i] = s;", "    }", "}", "",
        "void ntgpy_rk4(long N, const double *z0, const double *tg, const double *Og,",
        "               const double *Om, const double *Ug, const double *Um,",
        "               const unsigned char *head, const double *nK, double *Z);",
        "void ntgpy_rk4(long N, const double *z0, const double *tg, const double *Og,",
        "               const double *Om, const double *Ug, const double *Um,",
        "               const unsigned char *head, const double *nK, double *Z)", "{",
        f"    double z[NS], y[NS], k1[NS], k2[NS], k3[NS], k4[NS], zo[{max(no, 1)}], "
        f"u[{max(m, 1)}];",
        "    const long M = N - 1;", "    long j;", "    int i, r;",
        "    (void)Og; (void)Om; (void)Ug; (void)Um; (void)nK; (void)r; (void)M;",
        "    for (i = 0; i < NS; ++i) { z[i] = z0[i]; Z[i*N] = z[i]; }",
        "    for (j = 0; j < M; ++j) {",
        "        const double h = tg[j + 1] - tg[j];",
        "        const double hh = 0.5 * h;",
        "        const double h6 = h / 6.0;",
        "        const int hd = head[j] != 0;",
        "        /* stage 1 at tg[j] */",
        *forcing("Og", "N", "j"),
        f"        if (hd) {{ {head_input('Ug', 'N', 'j')} }} else {{ {feedback('z')} }}",
        "        ntg_f(z, zo, u, k1);",
        "        /* stages 2 and 3 at the midpoint */",
        stage.format(c="hh", k="k1"),
        *forcing("Om", "M", "j"),
        f"        if (hd) {{ {head_input('Um', 'M', 'j')} }} else {{ {feedback('y')} }}",
        "        ntg_f(y, zo, u, k2);",
        stage.format(c="hh", k="k2"),
        f"        if (!hd) {{ {feedback('y')} }}",
        "        ntg_f(y, zo, u, k3);",
        "        /* stage 4 at tg[j + 1] */",
        stage.format(c="h", k="k3"),
        *forcing("Og", "N", "j + 1"),
        f"        if (hd) {{ {head_input('Ug', 'N', 'j + 1')} }} else {{ {feedback('y')} }}",
        "        ntg_f(y, zo, u, k4);",
        "        for (i = 0; i < NS; ++i) {",
        "            z[i] = z[i] + h6 * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);",
        "            Z[i*N + j + 1] = z[i];", "        }", "    }", "}",
    ]
    if access is not None:
        dbl, boolean = np.dtype(np.float64).num, np.dtype(np.bool_).num
        parts += [
            access,
            "/* Entry for Python: the arguments are PyObject pointers (ctypes.py_object).",
            "   Returns 0 after integrating, or the 1-based index of the first argument that is",
            "   not a suitable array (the caller then converts, or raises). */",
            "int ntgpy_rk4_py(const void *nd, const char *z0, const char *tg, const char *Og,",
            "                 const char *Om, const char *Ug, const char *Um, const char *head,",
            "                 const char *nK, const char *Z);",
            "int ntgpy_rk4_py(const void *nd, const char *z0, const char *tg, const char *Og,",
            "                 const char *Om, const char *Ug, const char *Um, const char *head,",
            "                 const char *nK, const char *Z)", "{", "    long N;",
            f"    if (!ntg_ok1(tg, nd, -1, {dbl})) return 2;",
            "    N = (long)NTG_DIMS(tg)[0];",
            "    if (N < 1) return 2;",
            f"    if (!ntg_ok1(z0, nd, NS, {dbl})) return 1;",
            "    if (!ntg_ok(Og, nd, NO, N, NTG_IN_FLAGS)) return 3;",
            "    if (!ntg_ok(Om, nd, NO, N - 1, NTG_IN_FLAGS)) return 4;",
            "    if (!ntg_ok(Ug, nd, NU, N, NTG_IN_FLAGS)) return 5;",
            "    if (!ntg_ok(Um, nd, NU, N - 1, NTG_IN_FLAGS)) return 6;",
            f"    if (!ntg_ok1(head, nd, N - 1, {boolean})) return 7;",
            "    if (!ntg_ok(nK, nd, NU, NS, NTG_IN_FLAGS)) return 8;",
            "    if (!ntg_ok(Z, nd, NS, N, NTG_OUT_FLAGS)) return 9;",
            "    ntgpy_rk4(N, (const double *)NTG_DATA(z0), (const double *)NTG_DATA(tg),",
            "              (const double *)NTG_DATA(Og), (const double *)NTG_DATA(Om),",
            "              (const double *)NTG_DATA(Ug), (const double *)NTG_DATA(Um),",
            "              (const unsigned char *)NTG_DATA(head), (const double *)NTG_DATA(nK),",
            "              (double *)NTG_DATA(Z));",
            "    return 0;", "}"]
    return "\n".join(parts) + "\n"
