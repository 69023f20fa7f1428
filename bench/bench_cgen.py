"""Benchmark of the pointwise routines: generated numpy against compiled C (ntgpy.codegen).

Expression set: the walking-robot oscillators of Dunbar (CDC 2006), Section V, as the NLP
sees them. Three coupled Van der Pol oscillators θ̈_i = f_i(θ, θ̇) + u_i with

    f1 = 0.1 (1 − 5.25 θ1²) θ̇1 − θ1
    f2 = 0.01 (1 − 6070 (θ2 + 0.227)²) θ̇2 − 4 (θ2 + 0.227) + 0.057 θ1 θ̇1 + 0.1 (θ̇2 − θ̇3)
    f3 = 0.01 (1 − 192 (θ3 − 0.559)²) θ̇3 − 4 (θ3 − 0.559) + 0.057 θ1 θ̇1 + 0.1 (θ̇3 − θ̇2)

(eq. of motion, Section V, with (θ2e, θ3e, p2, p3) = (−0.227, 0.559, 6070, 192))
flat outputs θ_i (flag: θ_i, θ̇_i, θ̈_i, 9 variables), and the pointwise functions are the
integral cost 30 Σ|z_i|² + 0.1 Σ u_i² (z_i = (θ_i − θ_ie, θ̇_i)) and the inputs
u_i = θ̈_i − f_i (the constrained quantities).

Measured at T = 121 timepts: time per call of the value, jacobian, hessian and derivatives
(jacobian + hessian sharing subexpressions) routines as the NLP calls them (preallocated
buffers, no checks), for both back ends; the bare per-call overhead (a one-row routine at
T = 1); and the one-off cost of building the map (SymPy differentiation, cse, code generation,
and for C the compiler: cold with an empty cache, then cached).

Run ``python bench/bench_cgen.py``; prints a table and writes ``bench/cgen.json``.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import timeit

import numpy as np
import sympy

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from ntgpy.codegen import CompilerUnavailable  # noqa: E402
from ntgpy.codegen.c import generate_c  # noqa: E402
from ntgpy.codegen.cache import cflags, compiler_command  # noqa: E402
from ntgpy.codegen.numpy_gen import generate_numpy  # noqa: E402
from ntgpy.codegen.symbolic import derivatives  # noqa: E402
from ntgpy.flat import PointwiseMap  # noqa: E402

T = 121
HERE = os.path.dirname(os.path.abspath(__file__))


def oscillator_exprs():
    """Cost and inputs of the three coupled oscillators; flag symbols in row order."""
    th = sympy.symbols("th1:4", real=True)
    dth = sympy.symbols("dth1:4", real=True)
    ddth = sympy.symbols("ddth1:4", real=True)
    t2e, t3e = -0.227, 0.559
    f1 = 0.1 * (1 - 5.25 * th[0]**2) * dth[0] - th[0]
    f2 = (0.01 * (1 - 6070 * (th[1] - t2e)**2) * dth[1] - 4 * (th[1] - t2e)
          + 0.057 * th[0] * dth[0] + 0.1 * (dth[1] - dth[2]))
    f3 = (0.01 * (1 - 192 * (th[2] - t3e)**2) * dth[2] - 4 * (th[2] - t3e)
          + 0.057 * th[0] * dth[0] + 0.1 * (dth[2] - dth[1]))
    u = [ddth[i] - f for i, f in enumerate((f1, f2, f3))]
    the = (0, t2e, t3e)
    cost = (30 * sum((th[i] - the[i])**2 + dth[i]**2 for i in range(3))
            + 0.1 * sum(ui**2 for ui in u))
    variables = [s for i in range(3) for s in (th[i], dth[i], ddth[i])]
    return [cost, *u], variables


def per_call_us(fn, repeat=15):
    """Min and median over ``repeat`` timings of ``fn()``, µs per call."""
    timer = timeit.Timer(fn)
    number, _ = timer.autorange()
    number = max(number, 200)
    runs = [t / number * 1e6 for t in timer.repeat(repeat=repeat, number=number)]
    return {"min_us": min(runs), "median_us": statistics.median(runs)}


def routines(m, F, P):
    vb, jb, hb = m.buffers(T)
    return {
        "value": lambda: m._value(F, P, vb),
        "jacobian": lambda: m._jac(F, P, jb),
        "hessian": lambda: m._hess(F, P, hb),
        "derivatives": lambda: m._derivs(F, P, jb, hb),
    }


def build_time(exprs, variables, codegen):
    t0 = time.perf_counter()
    m = PointwiseMap(exprs, variables, codegen=codegen)
    return m, time.perf_counter() - t0


def compiler_version():
    try:
        cmd = compiler_command()
        out = subprocess.run(cmd + ["--version"], capture_output=True, text=True, check=False)
        return {"command": shlex.join(cmd), "version": out.stdout.splitlines()[0]}
    except (CompilerUnavailable, OSError, IndexError):
        return None


def cpu_model():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main():
    exprs, variables = oscillator_exprs()
    rng = np.random.default_rng(0)
    F = np.ascontiguousarray(rng.uniform(-0.5, 0.5, (len(variables), T)))
    P = np.zeros((0, T))
    record = {"T": T, "nvar": len(variables), "nfun": len(exprs),
              "python": sys.version.split()[0], "numpy": np.__version__,
              "sympy": sympy.__version__, "machine": platform.machine(), "cpu": cpu_model(),
              "compiler": compiler_version(), "cflags": cflags()}
    with tempfile.TemporaryDirectory() as cache:
        os.environ["NTGPY_CACHE_DIR"] = cache
        build_time(exprs, variables, "numpy")  # warm SymPy's caches: time the back ends alike
        mn, t_numpy = build_time(exprs, variables, "numpy")
        mc, t_cold = build_time(exprs, variables, "c")
        _, t_cached = build_time(exprs, variables, "c")
        record["structure"] = {"jacobian_rows": int(mn.jac_fun.size),
                               "hessian_rows": int(mn.hess_fun.size),
                               "numpy_source_lines": {k: getattr(mn, a).__source__.count("\n")
                                                      for k, a in (("value", "_value"),
                                                                   ("derivatives", "_derivs"))}}
        # Per-routine compile (cold) in a second empty cache: the compiler's share.
        os.environ["NTGPY_CACHE_DIR"] = os.path.join(cache, "second")
        per_routine = {}
        jac, hess, _ = derivatives(mn.exprs, mn.variables, mn.variables + mn.params)
        je, he = [j[2] for j in jac], [h[3] for h in hess]
        for name, outputs in (("value", {"out": mn.exprs}), ("jacobian", {"out": je}),
                              ("hessian", {"out": he}), ("derivatives", {"jout": je, "hout": he})):
            t0 = time.perf_counter()
            generate_numpy(outputs, mn.variables, mn.params, name)
            t_np = time.perf_counter() - t0
            t0 = time.perf_counter()
            fn = generate_c(outputs, mn.variables, mn.params, name)
            per_routine[name] = {"numpy_s": t_np, "cold_s": time.perf_counter() - t0,
                                 "source_lines": fn.__source__.count("\n")}
            t0 = time.perf_counter()
            generate_c(outputs, mn.variables, mn.params, name)
            per_routine[name]["cached_s"] = time.perf_counter() - t0
        record["build_s"] = {"numpy": t_numpy, "c_cold": t_cold, "c_cached": t_cached,
                             "c_per_routine": per_routine}

        calls = {}
        rn, rc = routines(mn, F, P), routines(mc, F, P)
        for k in rn:
            # Same numbers from both back ends before timing them (1e-13 relative).
            a, b = rn[k](), rc[k]()
            a, b = (r if isinstance(r, tuple) else (r,) for r in (a, b))
            for u, v in zip(a, b):
                np.testing.assert_allclose(v, u, rtol=1e-13, atol=1e-300)
            calls[k] = {"numpy": per_call_us(rn[k]), "c": per_call_us(rc[k])}
            calls[k]["speedup_min"] = calls[k]["numpy"]["min_us"] / calls[k]["c"]["min_us"]
        record["per_call_T121"] = calls

        # Bare overhead: one-row routine, T = 1, through the fast C entry and the slow path.
        x = sympy.Symbol("x")
        tiny = generate_c({"out": [x + 1]}, [x], [], "tiny")
        tiny_np = PointwiseMap([x + 1], [x], codegen="numpy")._value
        F1, P1, o1 = np.ones((1, 1)), np.zeros((0, 1)), np.empty((1, 1))
        F1f = F1.view(type=type("NdarraySubclass", (np.ndarray,), {}))  # takes the slow path
        record["overhead_T1"] = {"c_fast": per_call_us(lambda: tiny(F1, P1, o1)),
                                 "c_slow_path": per_call_us(lambda: tiny(F1f, P1, o1)),
                                 "numpy": per_call_us(lambda: tiny_np(F1, P1, o1))}

    print(f"PointwiseMap of the 3 coupled oscillators: {record['nvar']} flag variables, "
          f"{record['nfun']} functions, {record['structure']['jacobian_rows']} Jacobian rows, "
          f"{record['structure']['hessian_rows']} Hessian rows; T = {T}")
    print(f"{'routine':<12} {'numpy µs':>10} {'C µs':>8} {'speed-up':>9}"
          "   (min of repeats; median)")
    for k, v in calls.items():
        print(f"{k:<12} {v['numpy']['min_us']:>10.1f} {v['c']['min_us']:>8.2f} "
              f"{v['speedup_min']:>8.1f}x   ({v['numpy']['median_us']:.1f} / "
              f"{v['c']['median_us']:.2f})")
    o = record["overhead_T1"]
    print(f"per-call overhead at T = 1: C fast path {o['c_fast']['min_us']:.2f} µs, C slow path "
          f"{o['c_slow_path']['min_us']:.2f} µs, numpy {o['numpy']['min_us']:.2f} µs")
    b = record["build_s"]
    print(f"building the map: numpy {b['numpy']:.3f} s, C cold {b['c_cold']:.3f} s, "
          f"C cached {b['c_cached']:.3f} s")
    for k, v in b["c_per_routine"].items():
        print(f"  {k:<12} numpy {v['numpy_s'] * 1e3:.0f} ms; C cold {v['cold_s']:.3f} s, "
              f"cached {v['cached_s'] * 1e3:.0f} ms, "
              f"{v['source_lines']} lines of C")
    with open(os.path.join(HERE, "cgen.json"), "w") as fh:
        json.dump(record, fh, indent=2)
        fh.write("\n")


if __name__ == "__main__":
    main()
