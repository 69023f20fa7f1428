"""Benchmark of the RK4 loop of eq. (6): compiled C against the numpy fallback (ntgpy.codegen.rk4).

Workload: the feasible-trajectory integration of ``ntgpy.distributed.feasible_trajectory`` for
the walking robot's agent 1 (0-based; Dunbar, CDC 2006, Section V), whose dynamics read both
neighbours:

    z = (θ2 − θ2e, θ̇2),  ż = (θ̇2, f2(θ, θ̇) + u),
    f2 = 0.01 (1 − 6070 (θ2 + 0.227)²) θ̇2 − 4 (θ2 + 0.227) + 0.057 θ1 θ̇1 + 0.1 (θ̇2 − θ̇3)

on N = 616 grid points (step 0.01 s), neighbour states given at the grid points and the
midpoints, the previous plan's input on the first 600 steps and the terminal law
u = −K_2 z (K_2 = (2, 5)) on the last 15. Measured: time per call of

* ``c``: :func:`ntgpy.codegen.compile_rk4`, C back end, arrays as the driver has them (fast entry);
* ``c_converted``: the same with a list ``z0`` and an int ``head_m`` (the converting path);
* ``numpy``: the numpy back end (the fallback without a compiler);
* ``model_loop``: the loop of ``feasible_trajectory`` today, calling the model's numpy
  dynamics (the paper model's numpy dynamics (``walking_robot.drift``)) 2,460 times;

the per-call overhead (N = 2), and the one-off cost of building (SymPy cse, C generation and
the compiler with an empty cache, then from the cache). All results are checked to agree
(1e-13 relative) before timing.

Run ``OPENBLAS_NUM_THREADS=1 python bench/bench_rk4.py``; prints a table and writes
``bench/rk4.json``.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import tempfile
import time
import timeit

import numpy as np
import sympy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

from bench_cgen import compiler_version, cpu_model  # noqa: E402

from ntgpy.codegen import compile_rk4  # noqa: E402
from ntgpy.codegen.cache import cflags  # noqa: E402
from ntgpy.models import walking_robot as wr  # noqa: E402

N = 616
H = 0.01
SWITCH = 600        # steps j < SWITCH use the previous plan's input
K2 = np.array([[2.0, 5.0]])



def agent1():
    """ż of agent 1 (0-based) with agents 0 and 2 as neighbour symbols."""
    xe = wr.equilibrium(wr.STANCE)
    z = sympy.symbols("z1_0 z1_1")
    zo = sympy.symbols("z0_0 z0_1 z2_0 z2_1")
    u = sympy.Symbol("u1")
    th = [zo[0] + xe[0], z[0] + xe[2], zo[2] + xe[4]]
    w = [zo[1], z[1], zo[3]]
    return [z[1], wr.drift(th, w, wr.STANCE)[1] + u], z, zo, [u]


def workload(n_points=N, switch=SWITCH):
    tg = 0.15 + H * np.arange(n_points)
    tm = 0.5 * (tg[:-1] + tg[1:])

    def nb(t):
        d = np.exp(-0.3 * (t - t[0]))
        return np.vstack([0.4 * d * np.cos(1.1 * t), -0.44 * d * np.sin(1.1 * t),
                          0.1 * d * np.sin(2.0 * t), 0.2 * d * np.cos(2.0 * t)])

    head = tm <= tg[min(switch, n_points - 1)] + 1e-9
    Ug = np.where(tg <= tg[min(switch, n_points - 1)] + 1e-9, 0.8 * np.sin(3.0 * tg), 0.0)[None]
    Um = np.where(head, 0.8 * np.sin(3.0 * tm), 0.0)[None]
    return np.array([0.15, -0.3]), tg, nb(tg), nb(tm), Ug, Um, head


def model_loop(f, K, z0, tg, Og, Om, Ug, Um, head_m):
    """The RK4 loop of ``feasible_trajectory`` as it is, with the model's numpy dynamics."""
    from ntgpy.distributed.exchange import rk4_fixed_grid

    return rk4_fixed_grid(f, K, z0, tg, Og, Om, Ug, Um, head_m)


def per_call_us(fn, repeat=15, min_time=0.2):
    """Min and median over ``repeat`` timings of ``fn()``, µs per call (≥ ``min_time`` each)."""
    timer = timeit.Timer(fn)
    t1 = timer.timeit(1)
    number = max(1, int(min_time / max(t1, 1e-9)))
    runs = [t / number * 1e6 for t in timer.repeat(repeat=repeat, number=number)]
    return {"min_us": min(runs), "median_us": statistics.median(runs), "number": number,
            "repeat": repeat}


def main():
    exprs, z, zo, u = agent1()
    args = workload()
    record = {"N": N, "h": H, "head_steps": int(args[-1].sum()),
              "feedback_steps": int((~args[-1]).sum()), "rhs_calls": 4 * (N - 1),
              "python": sys.version.split()[0], "numpy": np.__version__,
              "sympy": sympy.__version__, "machine": platform.machine(), "cpu": cpu_model(),
              "compiler": compiler_version(), "cflags": cflags(),
              "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
              "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    with tempfile.TemporaryDirectory() as cache:
        os.environ["NTGPY_CACHE_DIR"] = cache
        compile_rk4(exprs, z, zo, u, K2, codegen="numpy")  # warm SymPy's caches
        t0 = time.perf_counter()
        rn = compile_rk4(exprs, z, zo, u, K2, codegen="numpy")
        t_numpy = time.perf_counter() - t0
        t0 = time.perf_counter()
        rc = compile_rk4(exprs, z, zo, u, K2, codegen="c")
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        rc2 = compile_rk4(exprs, z, zo, u, K2, codegen="c")
        t_cached = time.perf_counter() - t0
        assert rc.__compiled__ and not rc2.__compiled__
        record["build_s"] = {"numpy": t_numpy, "c_cold": t_cold, "c_cached": t_cached,
                             "c_source_lines": rc.__source__.count("\n")}

        f = wr.agent_rhs(1, (0, 2), wr.STANCE, 1.0)
        z0, tg, Og, Om, Ug, Um, head = args
        Zm = model_loop(f, K2, *args)
        scale = np.max(np.abs(Zm))
        conv = (z0.tolist(), tg, Og, Om, Ug, Um, head.astype(int))
        agree = {}
        for name, Z in (("c", rc(*args)), ("c_converted", rc(*conv)), ("numpy", rn(*args))):
            agree[name] = float(np.max(np.abs(Z - Zm)) / scale)
            assert agree[name] < 1e-13, (name, agree[name])
        record["max_rel_diff_vs_model_loop"] = agree

        calls = {"c": per_call_us(lambda: rc(*args)),
                 "c_converted": per_call_us(lambda: rc(*conv)),
                 "numpy": per_call_us(lambda: rn(*args), repeat=5, min_time=0.5),
                 "model_loop": per_call_us(lambda: model_loop(f, K2, *args), repeat=5,
                                           min_time=0.5)}
        for k in ("numpy", "model_loop", "c_converted"):
            calls[k]["c_speedup_min"] = calls[k]["min_us"] / calls["c"]["min_us"]
        record["per_call_N616"] = calls
        small = workload(2, 1)
        record["overhead_N2"] = {"c": per_call_us(lambda: rc(*small)),
                                 "numpy": per_call_us(lambda: rn(*small))}
    record["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None

    print(f"RK4 of eq. (6), walking-robot agent 1: N = {N} points, {record['head_steps']} "
          f"head + {record['feedback_steps']} feedback steps, {record['rhs_calls']} "
          f"right-hand sides")
    print(f"{'variant':<14} {'min':>12} {'median':>12} {'vs C':>9}")
    for k, v in calls.items():
        sp = f"{v['c_speedup_min']:>8.1f}x" if "c_speedup_min" in v else f"{'':>9}"
        print(f"{k:<14} {v['min_us']:>10.1f}µs {v['median_us']:>10.1f}µs {sp}")
    o = record["overhead_N2"]
    print(f"per-call overhead at N = 2: C {o['c']['min_us']:.2f} µs, "
          f"numpy {o['numpy']['min_us']:.1f} µs")
    b = record["build_s"]
    print(f"building: numpy {b['numpy'] * 1e3:.0f} ms, C cold {b['c_cold'] * 1e3:.0f} ms, "
          f"C cached {b['c_cached'] * 1e3:.0f} ms ({b['c_source_lines']} lines of C)")
    print("max relative difference from the model loop: "
          + ", ".join(f"{k} {v:.1e}" for k, v in agree.items()))
    print(f"load average at start / end: {record['loadavg_start']} / {record['loadavg_end']}")
    with open(os.path.join(HERE, "rk4.json"), "w") as fh:
        json.dump(record, fh, indent=2)
        fh.write("\n")


if __name__ == "__main__":
    main()
