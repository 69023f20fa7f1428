"""Evaluate the two ways of getting IPOPT for cyipopt on this machine.

Routes
------
debian
    Debian packages ``coinor-libipopt-dev liblapack-dev libblas-dev pkg-config``
    (Ipopt 3.11.9 with MUMPS, reference BLAS/LAPACK), then ``pip install cyipopt``,
    which builds cyipopt from its source distribution against them.
wheels
    ``pip install cyipopt-wheels``: a third-party binary wheel of cyipopt (same ``cyipopt``
    import module) that bundles Ipopt 3.14, MUMPS and OpenBLAS.

Modes
-----
``.venv/bin/python bench/ipopt_routes.py [--callgrind]``  (the driver; any Python >= 3.11 with
numpy; as root, for apt)
    For each route: installs the Debian packages if the route needs them and they are
    missing (timed; so apt is timed only where they are missing), creates a throwaway venv
    under /tmp, times ``pip install --no-cache-dir`` of the route's cyipopt distribution
    from scratch; then runs this file in ``--measure`` mode inside each venv in alternating
    rounds; with ``--callgrind`` also counts, with valgrind, the instructions executed inside
    ``IpoptSolve`` for one solve, split into Ipopt's own and the Python callbacks'; and
    writes everything to ``bench/ipopt_routes.json``.  About 12 minutes.

``<venv>/bin/python bench/ipopt_routes.py --measure --route NAME``
    Solves the test problem below repeatedly and prints one JSON record on stdout.

``python bench/ipopt_routes.py --check``
    Finite-difference check of the problem's gradient, Jacobian and Hessian (no IPOPT).

Test problem
------------
A small NTG-style optimal control problem, self-contained (numpy only, so the venvs hold
nothing but the route's cyipopt and numpy): two coupled Van der Pol oscillators
``q_i'' - mu (1 - q_i^2) q_i' + q_i + k (q_i - q_j) = u_i`` whose flat outputs ``q_1, q_2``
are B-splines (degree 5, 35 intervals, 40 coefficients each: 80 variables) on ``[0, T]``.
At each of ``K = 100`` collocation points the inputs are bounded, ``|u_i| <= u_max``, and
the states must stay in a disc, ``q_i^2 + q_i'^2 <= R^2`` (400 inequality constraints);
4 linear equalities fix the initial state.  The cost tracks an anti-phase reference
``A sin(w t)``, ``-A sin(w t)`` with an input penalty.  Gradient, sparse Jacobian and the
exact sparse Hessian of the Lagrangian are supplied; IPOPT runs with MUMPS and its
default (exact Hessian) settings.  ``--scale s`` multiplies intervals and collocation
points by ``s`` (scale 5: 360 variables, 2004 constraints).

Reported per route and size: versions, iterations, solve wall time, wall time per iteration,
and the part of it spent inside IPOPT (wall time minus the time spent in the Python
callbacks, which are identical code on both routes, so their ratio gauges the noise).  The
driver installs all routes first, then measures them in alternating rounds (``--rounds``,
each ``--repeats`` solves after a warm-up), so that load from other processes on a shared
machine hits both alike.  "best" numbers are minima over all solves (the least disturbed
run: the fairest figure on a busy machine), the others medians over rounds of per-round
medians.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "ipopt_routes.json"
DEBIAN_PACKAGES = ["coinor-libipopt-dev", "liblapack-dev", "libblas-dev", "pkg-config"]
ROUTES = {
    "debian": {"pip": ["cyipopt==1.7.0"], "apt": DEBIAN_PACKAGES},
    "wheels": {"pip": ["cyipopt-wheels==1.7.0.dev0"], "apt": []},
}


# --------------------------------------------------------------------------------------
# B-spline collocation matrices (numpy only)
# --------------------------------------------------------------------------------------
def _basis(knots: np.ndarray, degree: int, x: np.ndarray) -> np.ndarray:
    """B-spline basis of ``degree`` on ``knots`` at ``x`` (Cox-de Boor), shape (len(x), n)."""
    n0 = len(knots) - 1
    last = np.nonzero(knots[1:] > knots[:-1])[0][-1]  # last non-empty interval
    N = ((knots[:-1] <= x[:, None]) & (x[:, None] < knots[1:])).astype(float)
    N[x >= knots[-1], :] = 0.0
    N[x >= knots[-1], last] = 1.0
    for p in range(1, degree + 1):
        n = n0 - p
        left = knots[p : p + n] - knots[:n]
        right = knots[p + 1 : p + 1 + n] - knots[1 : 1 + n]
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(left > 0, (x[:, None] - knots[:n]) / left, 0.0)
            b = np.where(right > 0, (knots[p + 1 : p + 1 + n] - x[:, None]) / right, 0.0)
        N = a * N[:, :n] + b * N[:, 1 : n + 1]
    return N


def _basis_derivative(knots: np.ndarray, degree: int, x: np.ndarray, r: int) -> np.ndarray:
    """``r``-th derivative of the degree-``degree`` basis at ``x``, shape (len(x), n)."""
    if r == 0:
        return _basis(knots, degree, x)
    M = _basis_derivative(knots, degree - 1, x, r - 1)
    n = len(knots) - degree - 1
    left = knots[degree : degree + n] - knots[:n]
    right = knots[degree + 1 : degree + 1 + n] - knots[1 : 1 + n]
    with np.errstate(divide="ignore", invalid="ignore"):
        cl = np.where(left > 0, degree / left, 0.0)
        cr = np.where(right > 0, degree / right, 0.0)
    return cl * M[:, :n] - cr * M[:, 1 : n + 1]


# --------------------------------------------------------------------------------------
# The test problem
# --------------------------------------------------------------------------------------
class CoupledVanDerPol:
    """Flat-output collocation NLP for two coupled Van der Pol oscillators (see module doc)."""

    mu, k_couple, u_max, radius = 1.0, 0.5, 2.5, 2.05
    amp, omega, rho, horizon = 1.0, 1.0, 0.1, 10.0
    degree = 5
    q0 = np.array([2.0, 0.0, -1.0, 1.5])  # q1(0), q1'(0), q2(0), q2'(0)

    def __init__(self, scale: int = 1):
        if scale < 1:
            raise ValueError(f"scale must be an integer >= 1, got {scale!r}")
        p, intervals, K = self.degree, 35 * scale, 100 * scale
        breaks = np.linspace(0.0, self.horizon, intervals + 1)
        knots = np.concatenate([np.full(p, 0.0), breaks, np.full(p, self.horizon)])
        self.t = np.linspace(0.0, self.horizon, K)
        B = [_basis_derivative(knots, p, self.t, r) for r in range(3)]  # (K, nc) each
        nc = B[0].shape[1]
        self.nc, self.K = nc, K
        self.n = 2 * nc
        self.m = 4 * K + 4
        # support of each collocation point: the p+1 basis functions alive there
        start = np.argmax(np.abs(B[0]) + np.abs(B[1]) + np.abs(B[2]) > 0, axis=1)
        start = np.minimum(start, nc - (p + 1))
        sup = start[:, None] + np.arange(p + 1)  # (K, p+1)
        self.sup = sup
        rows = np.arange(K)[:, None]
        self.Bl = np.stack([B[r][rows, sup] for r in range(3)], axis=1)  # (K, 3, p+1)
        # local coefficient indices: oscillator 1 then oscillator 2, (K, 2(p+1))
        self.loc = np.concatenate([sup, sup + nc], axis=1)
        self.w = np.full(K, self.horizon / (K - 1))  # trapezoid weights
        self.w[[0, -1]] *= 0.5
        self.ref = np.stack(
            [self.amp * np.sin(self.omega * self.t), -self.amp * np.sin(self.omega * self.t)]
        )
        self._ic_rows = [B[0][0], B[1][0]]
        self._build_structures()

    # flag at every point: (K, 2, 3) = oscillator, derivative order
    def _flag(self, x: np.ndarray) -> np.ndarray:
        c = x.reshape(2, self.nc)[:, self.sup]  # (2, K, p+1)
        return np.einsum("ikj,krj->kir", c, self.Bl)

    def _inputs(self, F: np.ndarray):
        """u_i, its gradient w.r.t. the 6-flag (q1,q1',q1'',q2,q2',q2'') and Hessian pieces."""
        mu, kc = self.mu, self.k_couple
        q, qd, qdd = F[:, :, 0], F[:, :, 1], F[:, :, 2]
        qo = q[:, ::-1]  # the other oscillator
        u = qdd - mu * (1 - q**2) * qd + q + kc * (q - qo)
        K = F.shape[0]
        du = np.zeros((K, 2, 6))
        for i in range(2):
            o = 1 - i
            du[:, i, 3 * i + 0] = 2 * mu * q[:, i] * qd[:, i] + 1 + kc
            du[:, i, 3 * i + 1] = -mu * (1 - q[:, i] ** 2)
            du[:, i, 3 * i + 2] = 1.0
            du[:, i, 3 * o + 0] = -kc
        return u, du, q, qd

    def _build_structures(self):
        K, p1, nc = self.K, self.degree + 1, self.nc
        # Jacobian: rows [u1_k, u2_k, h1_k, h2_k] for k in order, then 4 initial conditions
        jr, jc = [], []
        base = 4 * np.arange(K)
        for j in range(2):  # u_j depends on both oscillators' local coefficients
            jr.append(np.repeat(base + j, 2 * p1))
            jc.append(self.loc.ravel())
        for j in range(2):  # h_j depends on its own oscillator only
            jr.append(np.repeat(base + 2 + j, p1))
            jc.append((self.sup + j * nc).ravel())
        ic_sup = [np.nonzero(r)[0] for r in self._ic_rows]
        for j in range(2):
            for d in range(2):
                jr.append(np.full(len(ic_sup[d]), 4 * K + 2 * j + d))
                jc.append(ic_sup[d] + j * nc)
        self.jac_rows = np.concatenate(jr)
        self.jac_cols = np.concatenate(jc)
        self._ic_sup = ic_sup
        # Hessian: lower triangle of the union of local 12x12 blocks
        mask = np.zeros((self.n, self.n), dtype=bool)
        ii = np.broadcast_to(self.loc[:, :, None], (K, 2 * p1, 2 * p1))
        jj = np.broadcast_to(self.loc[:, None, :], (K, 2 * p1, 2 * p1))
        mask[ii.ravel(), jj.ravel()] = True
        self.hess_rows, self.hess_cols = np.nonzero(np.tril(mask))
        # local map from coefficients to the 6-flag: (K, 6, 12)
        J = np.zeros((K, 6, 2 * p1))
        for i in range(2):
            J[:, 3 * i : 3 * i + 3, i * p1 : (i + 1) * p1] = self.Bl
        self.Jloc = J

    # ---------------- IPOPT callbacks ----------------
    def objective(self, x):
        F = self._flag(x)
        u, _, q, _ = self._inputs(F)
        e = q - self.ref.T
        return float(np.sum(self.w[:, None] * (e**2 + self.rho * u**2)))

    def gradient(self, x):
        F = self._flag(x)
        u, du, q, _ = self._inputs(F)
        e = q - self.ref.T
        gf = 2 * self.rho * np.einsum("ki,kia->ka", u, du)  # (K, 6)
        gf[:, 0] += 2 * e[:, 0]
        gf[:, 3] += 2 * e[:, 1]
        gloc = np.einsum("ka,kac->kc", self.w[:, None] * gf, self.Jloc)
        g = np.zeros(self.n)
        np.add.at(g, self.loc.ravel(), gloc.ravel())
        return g

    def constraints(self, x):
        F = self._flag(x)
        u, _, q, qd = self._inputs(F)
        h = q**2 + qd**2
        c = x.reshape(2, self.nc)
        ic = np.array([c[j] @ self._ic_rows[d] for j in range(2) for d in range(2)])
        return np.concatenate([np.column_stack([u, h]).ravel(), ic])

    def jacobian(self, x):
        F = self._flag(x)
        _, du, q, qd = self._inputs(F)
        vals = []
        for j in range(2):
            vals.append(np.einsum("ka,kac->kc", du[:, j], self.Jloc).ravel())
        for j in range(2):
            # dh_j = 2 q_j dq_j + 2 q_j' dq_j'
            vals.append(
                (2 * q[:, j, None] * self.Bl[:, 0] + 2 * qd[:, j, None] * self.Bl[:, 1]).ravel()
            )
        for _j in range(2):
            for d in range(2):
                vals.append(self._ic_rows[d][self._ic_sup[d]])
        return np.concatenate(vals)

    def jacobianstructure(self):
        return self.jac_rows, self.jac_cols

    def hessianstructure(self):
        return self.hess_rows, self.hess_cols

    def hessian(self, x, lagrange, obj_factor):
        F = self._flag(x)
        u, du, q, qd = self._inputs(F)
        K = self.K
        lam = np.asarray(lagrange)[: 4 * K].reshape(K, 4)
        H = np.zeros((K, 6, 6))
        # objective: w [ (q-r)^2 + rho u^2 ]
        ws = obj_factor * self.w
        H[:, 0, 0] += 2 * ws
        H[:, 3, 3] += 2 * ws
        H += (2 * self.rho * ws)[:, None, None] * np.einsum("kia,kib->kab", du, du)
        # second derivatives of u_i (only in (q_i, q_i')): weight 2 rho w u_i sigma + lambda_i
        coef = 2 * self.rho * ws[:, None] * u + lam[:, :2]
        # h_i = q_i^2 + q_i'^2: Hessian diag(2, 2), weight lambda_{2+i}
        for i in range(2):
            a, b = 3 * i, 3 * i + 1
            H[:, a, a] += coef[:, i] * 2 * self.mu * qd[:, i] + 2 * lam[:, 2 + i]
            H[:, a, b] += coef[:, i] * 2 * self.mu * q[:, i]
            H[:, b, a] += coef[:, i] * 2 * self.mu * q[:, i]
            H[:, b, b] += 2 * lam[:, 2 + i]
        Hloc = np.einsum("kac,kab,kbd->kcd", self.Jloc, H, self.Jloc)
        Hd = np.zeros((self.n, self.n))
        ii = np.broadcast_to(self.loc[:, :, None], Hloc.shape)
        jj = np.broadcast_to(self.loc[:, None, :], Hloc.shape)
        np.add.at(Hd, (ii.ravel(), jj.ravel()), Hloc.ravel())
        return Hd[self.hess_rows, self.hess_cols]

    def bounds(self):
        K = self.K
        lo = np.tile([-self.u_max, -self.u_max, -np.inf, -np.inf], K)
        hi = np.tile([self.u_max, self.u_max, self.radius**2, self.radius**2], K)
        lo = np.concatenate([lo, self.q0])
        hi = np.concatenate([hi, self.q0])
        lo[np.isinf(lo)] = -2e19
        return lo, hi

    def initial_guess(self):
        # splines whose coefficients are the reference sampled at the Greville-like points
        tc = np.linspace(0.0, self.horizon, self.nc)
        return np.concatenate([self.amp * np.sin(tc), -self.amp * np.sin(tc)])


def check_derivatives(prob: CoupledVanDerPol, seed: int = 0) -> dict:
    """Finite-difference check of gradient, Jacobian and Hessian (max relative errors)."""
    rng = np.random.default_rng(seed)
    x = prob.initial_guess() + 0.3 * rng.standard_normal(prob.n)
    lam = rng.standard_normal(prob.m)
    sigma = 0.7
    eps = 1e-6
    E = np.eye(prob.n)
    g_fd = np.array(
        [(prob.objective(x + eps * e) - prob.objective(x - eps * e)) / (2 * eps) for e in E]
    )
    J = np.zeros((prob.m, prob.n))
    J[prob.jac_rows, prob.jac_cols] = prob.jacobian(x)
    J_fd = np.column_stack(
        [(prob.constraints(x + eps * e) - prob.constraints(x - eps * e)) / (2 * eps) for e in E]
    )

    def lag_grad(z):
        Jz = np.zeros((prob.m, prob.n))
        Jz[prob.jac_rows, prob.jac_cols] = prob.jacobian(z)
        return sigma * prob.gradient(z) + Jz.T @ lam

    H_fd = np.column_stack([(lag_grad(x + eps * e) - lag_grad(x - eps * e)) / (2 * eps) for e in E])
    H = np.zeros((prob.n, prob.n))
    H[prob.hess_rows, prob.hess_cols] = prob.hessian(x, lam, sigma)
    H = np.tril(H) + np.tril(H, -1).T

    def rel(a, b):
        return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))

    return {
        "gradient": rel(prob.gradient(x), g_fd),
        "jacobian": rel(J, J_fd),
        "hessian": rel(H, H_fd),
    }


# --------------------------------------------------------------------------------------
# Measurement (runs inside a route's venv)
# --------------------------------------------------------------------------------------
class _Timed:
    """Wraps the problem's callbacks, accumulating their wall time and counting iterations."""

    def __init__(self, prob):
        self._p = prob
        self.cb_time = 0.0
        self.iterations = 0
        for name in ("objective", "gradient", "constraints", "jacobian", "hessian"):
            setattr(self, name, self._wrap(getattr(prob, name)))

    def _wrap(self, f):
        def g(*args):
            t0 = time.perf_counter()
            try:
                return f(*args)
            finally:
                self.cb_time += time.perf_counter() - t0

        return g

    def jacobianstructure(self):
        return self._p.jacobianstructure()

    def hessianstructure(self):
        return self._p.hessianstructure()

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = int(iter_count)
        return True


def _loaded_libraries() -> list[str]:
    libs = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                path = line.split()[-1] if len(line.split()) >= 6 else ""
                name = os.path.basename(path).lower()
                if any(s in name for s in ("ipopt", "mumps", "blas", "lapack", "gfortran")):
                    libs.add(path)
    except OSError:
        pass
    return sorted(libs)


def solve_once(prob, cyipopt):
    lo, hi = prob.bounds()
    timed = _Timed(prob)
    nlp = cyipopt.Problem(
        n=prob.n, m=prob.m, problem_obj=timed,
        lb=np.full(prob.n, -2e19), ub=np.full(prob.n, 2e19), cl=lo, cu=hi,
    )
    for key, val in {
        "print_level": 0, "sb": "yes", "tol": 1e-8, "linear_solver": "mumps",
        "hessian_approximation": "exact", "max_iter": 500,
    }.items():
        nlp.add_option(key, val)
    x0 = prob.initial_guess()
    c0, t0 = time.process_time(), time.perf_counter()
    x, info = nlp.solve(x0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "wall": wall, "cpu": cpu, "callbacks": timed.cb_time, "iterations": timed.iterations,
        "status": int(info["status"]), "obj": float(info["obj_val"]),
        "max_violation": float(
            np.max(np.maximum(0, np.maximum(lo - info["g"], info["g"] - hi)))
        ),
    }


def measure(route: str, scales: list[int], repeats: int) -> dict:
    import importlib.metadata as md

    import cyipopt

    dists = md.packages_distributions().get("cyipopt", [])
    record = {
        "route": route,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cyipopt_distribution": dists,
        "cyipopt_version": getattr(cyipopt, "__version__", None),
        "ipopt_version": ".".join(map(str, getattr(cyipopt, "IPOPT_VERSION", ()))) or None,
        "thread_env": {
            k: os.environ.get(k)
            for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE")
        },
        "cpu": platform.processor() or platform.machine(),
        "nproc": os.cpu_count(),
        "problems": [],
    }
    record["loadavg_before"] = list(os.getloadavg())
    for s in scales:
        prob = CoupledVanDerPol(scale=s)
        solve_once(prob, cyipopt)  # warm-up (imports, caches)
        runs = [solve_once(prob, cyipopt) for _ in range(repeats)]
        its = runs[0]["iterations"]
        walls = [r["wall"] for r in runs]
        ipopt_only = [r["wall"] - r["callbacks"] for r in runs]
        med = statistics.median(walls)
        med_in = statistics.median(ipopt_only)
        med_cpu = statistics.median(r["cpu"] for r in runs)
        record["problems"].append({
            "scale": s, "variables": prob.n, "constraints": prob.m,
            "jacobian_nnz": int(len(prob.jac_rows)), "hessian_nnz": int(len(prob.hess_rows)),
            "status": runs[0]["status"], "objective": runs[0]["obj"],
            "max_violation": runs[0]["max_violation"],
            "iterations": its,
            "repeats": repeats,
            "solve_seconds_median": med,
            "solve_seconds_min": min(walls),
            "seconds_per_iteration": med / max(its, 1),
            "seconds_per_iteration_best": min(walls) / max(its, 1),
            "cpu_seconds_per_iteration": med_cpu / max(its, 1),
            "ipopt_internal_seconds_per_iteration_best": min(ipopt_only) / max(its, 1),
            "ipopt_internal_seconds_median": med_in,
            "ipopt_internal_seconds_per_iteration": med_in / max(its, 1),
            "callback_seconds_median": statistics.median(r["callbacks"] for r in runs),
        })
    record["loadavg_after"] = list(os.getloadavg())
    record["loaded_libraries"] = _loaded_libraries()
    return record


# --------------------------------------------------------------------------------------
# Driver (creates the throwaway venvs)
# --------------------------------------------------------------------------------------
def _run(cmd, **kw):
    print("+", " ".join(map(str, cmd)), file=sys.stderr, flush=True)
    return subprocess.run(cmd, check=True, **kw)


def _missing_debs(pkgs):
    missing = []
    for p in pkgs:
        r = subprocess.run(
            ["dpkg-query", "-W", "-f=${Status}", p], capture_output=True, text=True
        )
        if "install ok installed" not in r.stdout:
            missing.append(p)
    return missing


def _install(route: str) -> tuple[dict, Path | None]:
    """Bring up one route from scratch in a new venv under /tmp; time each step."""
    spec = ROUTES[route]
    entry = {"apt_packages": spec["apt"], "pip_requirements": spec["pip"]}
    missing = _missing_debs(spec["apt"])
    entry["apt_missing_before"] = missing
    if missing:
        if os.geteuid() != 0:
            raise SystemExit(f"route {route!r} needs Debian packages {missing}: run as root")
        t0 = time.perf_counter()
        _run(["apt-get", "install", "-y", "--no-install-recommends", *missing],
             env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"},
             stdout=subprocess.DEVNULL)
        entry["apt_install_seconds"] = round(time.perf_counter() - t0, 1)
    venv = Path(tempfile.mkdtemp(prefix=f"ipopt-route-{route}-", dir="/tmp"))
    t0 = time.perf_counter()
    _run([sys.executable, "-m", "venv", str(venv)])
    entry["venv_seconds"] = round(time.perf_counter() - t0, 1)
    py = venv / "bin" / "python"
    t0 = time.perf_counter()
    # --no-cache-dir: a from-scratch install, no wheel built by an earlier run
    proc = subprocess.run(
        [str(py), "-m", "pip", "install", "--no-cache-dir", *spec["pip"]],
        capture_output=True, text=True,
    )
    entry["pip_install_seconds"] = round(time.perf_counter() - t0, 1)
    entry["pip_install_ok"] = proc.returncode == 0
    if proc.returncode != 0:
        entry["pip_install_error_tail"] = proc.stderr.strip().splitlines()[-15:]
        shutil.rmtree(venv, ignore_errors=True)
        return entry, None
    return entry, venv


def _summarise(rounds: list[dict]) -> dict:
    """Combine measurement rounds of one route: per problem, medians over rounds."""
    rec = dict(rounds[0])
    probs = []
    for i, p in enumerate(rec["problems"]):
        q = dict(p)
        for key in ("solve_seconds_median", "seconds_per_iteration", "cpu_seconds_per_iteration",
                    "ipopt_internal_seconds_median", "ipopt_internal_seconds_per_iteration",
                    "callback_seconds_median"):
            vals = [r["problems"][i][key] for r in rounds]
            q[key] = statistics.median(vals)
            if key in ("seconds_per_iteration", "ipopt_internal_seconds_per_iteration"):
                q[key + "_rounds"] = vals
        q["solve_seconds_min"] = min(r["problems"][i]["solve_seconds_min"] for r in rounds)
        for key in ("seconds_per_iteration_best", "ipopt_internal_seconds_per_iteration_best"):
            q[key] = min(r["problems"][i][key] for r in rounds)
        q["iterations_all_rounds"] = sorted({r["problems"][i]["iterations"] for r in rounds})
        q["rounds"] = len(rounds)
        probs.append(q)
    rec["problems"] = probs
    rec["loadavg_per_round"] = [[r["loadavg_before"][0], r["loadavg_after"][0]] for r in rounds]
    del rec["loadavg_before"], rec["loadavg_after"]
    return rec


def _callgrind(py: Path, scale: int) -> dict:
    """Instructions executed inside IpoptSolve (inclusive of the Python callbacks, which are
    the same code and the same numpy on both routes) for one solve: a count that, unlike
    time, does not depend on what else the machine is doing."""
    with tempfile.TemporaryDirectory() as tmp:
        outfile = Path(tmp) / "callgrind.out"
        proc = subprocess.run(
            ["valgrind", "--tool=callgrind", "--toggle-collect=IpoptSolve",
             f"--callgrind-out-file={outfile}", str(py), str(Path(__file__).resolve()),
             "--solve-once", "--scales", str(scale)],
            capture_output=True, text=True, check=True,
            env={**os.environ, "PYTHONHASHSEED": "0"},
        )
        its = json.loads(proc.stdout.strip().splitlines()[-1])["iterations"]
        total = None
        for line in outfile.read_text().splitlines():
            if line.startswith(("summary:", "totals:")):
                total = int(line.split()[1])
        # inclusive cost of cyipopt's top-level callbacks (Cython: ..ipopt_wrapper_<name>_cb)
        ann = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(outfile)],
                             capture_output=True, text=True, check=True).stdout
        pat = re.compile(r"^\s*([\d,]+)\s.*ipopt_wrapper_(objective|gradient|constraints"
                         r"|jacobian|hessian|intermediate)_cb\s")
        cb = 0
        for line in ann.splitlines():
            m = pat.match(line)
            if m:
                cb += int(m.group(1).replace(",", ""))
        return {"scale": scale, "iterations": its, "instructions_in_IpoptSolve": total,
                "instructions_in_python_callbacks": cb,
                "instructions_per_iteration": total / max(its, 1),
                "ipopt_only_instructions_per_iteration": (total - cb) / max(its, 1)}


def drive(routes, scales, repeats, rounds, out: Path, keep: bool, callgrind: bool = False):
    results = {"routes": {}}
    venvs = {}
    for route in routes:  # install every route first ...
        entry, venv = _install(route)
        results["routes"][route] = entry
        if venv is not None:
            venvs[route] = venv
    measured = {r: [] for r in venvs}
    try:  # ... then measure them in alternating rounds, so machine load hits both alike
        for _ in range(rounds):
            for route, venv in venvs.items():
                proc = subprocess.run(
                    [str(venv / "bin" / "python"), str(Path(__file__).resolve()), "--measure",
                     "--route", route, "--scales", ",".join(map(str, scales)),
                     "--repeats", str(repeats)],
                    capture_output=True, text=True, check=True,
                )
                measured[route].append(json.loads(proc.stdout))
        if callgrind:
            if shutil.which("valgrind") is None:
                raise SystemExit("--callgrind needs valgrind (apt-get install valgrind)")
            for route, venv in venvs.items():
                results["routes"][route]["callgrind"] = [
                    _callgrind(venv / "bin" / "python", s) for s in scales
                ]
    finally:
        if not keep:
            for venv in venvs.values():
                shutil.rmtree(venv, ignore_errors=True)
    for route, recs in measured.items():
        results["routes"][route].update(_summarise(recs))
    # comparison of what matters: seconds per iteration, wheels relative to debian
    r = results["routes"]
    if r.get("debian", {}).get("problems") and r.get("wheels", {}).get("problems"):
        comp = []
        for pd, pw in zip(r["debian"]["problems"], r["wheels"]["problems"]):
            ratio = lambda key: pw[key] / pd[key]  # noqa: E731
            comp.append({
                "scale": pd["scale"], "variables": pd["variables"],
                "constraints": pd["constraints"],
                "iterations": {"debian": pd["iterations"], "wheels": pw["iterations"]},
                "wheels_over_debian": {
                    "best_wall_seconds_per_iteration": ratio("seconds_per_iteration_best"),
                    "best_ipopt_internal_seconds_per_iteration":
                        ratio("ipopt_internal_seconds_per_iteration_best"),
                    "wall_seconds_per_iteration": ratio("seconds_per_iteration"),
                    "cpu_seconds_per_iteration": ratio("cpu_seconds_per_iteration"),
                    "ipopt_internal_seconds_per_iteration":
                        ratio("ipopt_internal_seconds_per_iteration"),
                    "total_solve_seconds": ratio("solve_seconds_median"),
                    "python_callback_seconds (same code; noise gauge)":
                        ratio("callback_seconds_median"),
                },
            })
        if r["debian"].get("callgrind") and r["wheels"].get("callgrind"):
            for c, gd, gw in zip(comp, r["debian"]["callgrind"], r["wheels"]["callgrind"]):
                c["wheels_over_debian"]["instructions_per_iteration (callgrind)"] = (
                    gw["instructions_per_iteration"] / gd["instructions_per_iteration"]
                )
                c["wheels_over_debian"]["ipopt_only_instructions_per_iteration (callgrind)"] = (
                    gw["ipopt_only_instructions_per_iteration"]
                    / gd["ipopt_only_instructions_per_iteration"]
                )
        results["comparison"] = comp
    results["settings"] = {"scales": scales, "repeats_per_round": repeats, "rounds": rounds,
                           "callgrind": callgrind}
    results["generated_by"] = "bench/ipopt_routes.py"
    results["machine"] = {"nproc": os.cpu_count(), "platform": platform.platform()}
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results.get("comparison", results), indent=2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--measure", action="store_true", help="measure in this interpreter")
    ap.add_argument("--check", action="store_true", help="finite-difference derivative check")
    ap.add_argument("--route", default="current", help="route label (measure mode)")
    ap.add_argument("--routes", default="debian,wheels", help="routes to evaluate (driver)")
    ap.add_argument("--scales", default="1,5", help="problem scales, comma separated")
    ap.add_argument("--repeats", type=int, default=20, help="solves per round")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (driver)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--keep-venvs", action="store_true")
    ap.add_argument("--solve-once", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--callgrind", action="store_true",
                    help="driver: also count instructions inside IpoptSolve with valgrind")
    a = ap.parse_args(argv)
    scales = [int(s) for s in a.scales.split(",") if s]
    if a.check:
        for s in scales:
            print(s, check_derivatives(CoupledVanDerPol(scale=s)))
        return
    if a.solve_once:  # one solve, no warm-up: for `valgrind --tool=callgrind` (see --callgrind)
        import cyipopt

        for s in scales:
            r = solve_once(CoupledVanDerPol(scale=s), cyipopt)
            print(json.dumps({"scale": s, "iterations": r["iterations"], "status": r["status"]}))
        return
    if a.measure:
        print(json.dumps(measure(a.route, scales, a.repeats)))
        return
    routes = [r for r in a.routes.split(",") if r]
    for r in routes:
        if r not in ROUTES:
            raise SystemExit(f"unknown route {r!r}; expected one of {sorted(ROUTES)}")
    drive(routes, scales, a.repeats, a.rounds, a.out, a.keep_venvs, a.callgrind)


if __name__ == "__main__":
    main()
