"""Build-time benchmark (issue 13): cold and warm builds in new processes, symbolic engines.

Records, in ``bench/build.json``:

* ``builds``: for each problem, the build (flat system + optimal control problem, as a user
  calls it) in a *new process*, cold (empty cache directory) and warm (the cache of a previous
  cold build), median of ``--repeats`` runs each: ``total_s`` (the model's call, including
  the model's own SymPy work, e.g. the paper's linearisation) and ``engine_s`` (time inside
  ``FlatSystem`` and ``OptimalControlProblem`` construction, what ntgpy controls). Problems:
  the paper's agent problem (Problem 1 of agent 0) and centralized problem, the kinematic car
  lane change, the planar VTOL (4th derivatives), the car with trailer (nested atan/atan2),
  the chain's centralized problem at N = 3, 10, 30, 100. Beside each: CasADi's build of the
  identical NLP (the same maps, collocation matrices and rows, as SX, through ``nlpsol``
  construction, which forms IPOPT's derivative functions), median of the same repeats.
* ``symbolic``: on the same maps, the symbolic work of a cache miss side by side: SymPy
  ``diff`` + ``cse`` of the four routines (ntgpy before this change), symengine
  (:class:`ntgpy.codegen.symbolic.SymbolicMap`: ``diff``, ``cse`` of the two routines, the
  reduced code converted to SymPy for printing) and CasADi SX (Jacobian and each function's
  Hessian as SX, an SX Function and its generated C), with whether the sparsity structures
  agree. One run each.
* the machine load (``os.getloadavg``) before and after.

Targets (issue 13): warm rebuild <= 20 ms, cold build of any of these <= 1 s.
Run ``python bench/build.py [--repeats 3] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
# The tree measured: this one, or another (``--baseline``, e.g. the main branch, side by side).
sys.path.insert(0, os.environ.get("NTGPY_BENCH_ROOT", ROOT))

CHAIN_N = (3, 10, 30, 100)


# -- the problems (the model call sites, in one place) ------------------------------------------
def _car_problems():
    """The user problems of ``build_models``: lane change, VTOL climb, trailer lane change."""
    import build_models as bm

    from ntgpy import BSplineBasis, Constraint, OptimalControlProblem

    def ocp(system, degree, smoothness, x0, xf, u_max):
        basis = BSplineBasis.uniform(0.0, 10.0, 8, degree, smoothness)
        n, m = system.nstates, system.ninputs
        return OptimalControlProblem(
            system, basis, np.linspace(0.0, 10.0, 121),
            integral_cost=lambda x, u, p: sum(ui**2 for ui in u),
            initial=[Constraint.equality(lambda x, u, p: list(x), x0[:n], name="x0")],
            trajectory=[Constraint(lambda x, u, p: list(u), -u_max * np.ones(m),
                                   u_max * np.ones(m), name="u")],
            final=[Constraint.equality(lambda x, u, p: list(x), xf[:n], name="xf")])

    return {
        "car_lane_change": lambda: ocp(bm.kinematic_car(), 5, 2, np.array([0.0, -2.0, 0.0]),
                                       np.array([100.0, 2.0, 0.0]), 20.0),
        "pvtol": lambda: ocp(bm.pvtol(), 6, 4, np.zeros(6), np.array([1.0, 1.0, 0, 0, 0, 0]),
                             100.0),
        "car_trailer": lambda: ocp(bm.car_trailer(), 5, 3, np.array([0.0, -2, 0, 0]),
                                   np.array([100.0, 2, 0, 0]), 20.0),
    }


def problem_builders():
    """Name -> callable building the problem (the only place naming the models)."""
    from ntgpy.distributed import local_problem
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models import oscillator_chain as oc

    out = {"paper_agent": lambda: local_problem(cr.coupled_agents().agents[0]),
           "paper_centralized": lambda: cr.centralized_problem()}
    out.update(_car_problems())
    for n in CHAIN_N:
        out[f"chain_N{n}"] = lambda n=n: cr.centralized_problem(oc.ChainSetup(n))
    return out


# -- one build, in this (child) process ------------------------------------------------------
def _engine_timer():
    """Wrap FlatSystem and OptimalControlProblem construction; the accumulated seconds."""
    import ntgpy.flat as flat
    import ntgpy.ocp as ocp

    acc, depth = [0.0], [0]

    def wrap(fn):
        def timed(*a, **k):
            depth[0] += 1
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    acc[0] += time.perf_counter() - t
        return timed

    flat.FlatSystem.__post_init__ = wrap(flat.FlatSystem.__post_init__)
    ocp.OptimalControlProblem.__init__ = wrap(ocp.OptimalControlProblem.__init__)
    return acc


def child(name, casadi):
    acc = _engine_timer()
    build = problem_builders()[name]
    t = time.perf_counter()
    problem = build()
    total = time.perf_counter() - t
    maps = [b.functions for b in problem.transcription.blocks]
    out = {"total_s": total, "engine_s": acc[0],
           "backend": getattr(problem.system, "backend", None),
           "cached": all(getattr(m, "cached", False) for m in maps), "nvars": problem.nvars,
           "ncons": problem.ncons}
    if casadi:
        t = time.perf_counter()
        casadi_nlp(problem)
        out["casadi_s"] = time.perf_counter() - t
    print(json.dumps(out))


def casadi_nlp(problem):
    """CasADi's build of the identical NLP: the problem's maps as SX, through nlpsol."""
    import casadi as ca
    import sympy

    funcs = {k: getattr(ca, k) for k in ("sin", "cos", "tan", "atan", "atan2", "sqrt", "exp",
                                          "log", "asin", "acos", "sinh", "cosh", "tanh")}
    s = problem.system
    c = ca.SX.sym("c", problem.nvars)
    P = ca.SX.sym("p", s.nparams, problem.timepts.size)
    J, g = 0, []
    for loc in problem.transcription.blocks:
        m, T = loc.functions, loc.times.size
        if not m.exprs:
            continue
        v = ca.SX.sym("v", len(m.variables))
        q = ca.SX.sym("q", len(m.params))
        f = sympy.lambdify([list(m.variables), list(m.params)], list(m.exprs), [funcs])
        fn = ca.Function("g", [v, q], [ca.vertcat(*f(ca.vertsplit(v), ca.vertsplit(q)))])
        M = loc.flag_matrix.tocoo()
        Mc = ca.DM(ca.Sparsity.triplet(M.shape[0], M.shape[1], M.row.tolist(), M.col.tolist()),
                   M.data)
        Fl = ca.reshape(ca.mtimes(Mc, c), T, len(m.variables)).T
        Pl = P if loc.name == "trajectory" else (P[:, 0] if loc.name == "initial" else P[:, -1])
        G = fn.map(T)(Fl, Pl)
        row0 = 0
        if loc.has_cost:
            J = J + ca.dot(ca.DM(loc.cost_weights), G[0, :].T)
            row0 = 1
        if G.shape[0] > row0:
            g.append(ca.reshape(G[row0:, :].T, -1, 1))
    ca.nlpsol("s", "ipopt", {"x": c, "p": ca.vec(P), "f": J, "g": ca.vertcat(*g)},
              {"ipopt.print_level": 0, "print_time": 0})


# -- symbolic engines side by side ---------------------------------------------------------------
def symbolic_comparison():
    """SymPy diff+cse vs symengine vs CasADi SX on the same maps (one run each, seconds)."""
    import build_models as bm
    import casadi as ca
    import sympy

    from ntgpy.codegen import symbolic
    from ntgpy.models import chain_systems as cs
    from ntgpy.models import oscillator_chain as oc

    os.environ["NTGPY_CODEGEN"] = "numpy"
    systems = {"paper_centralized_map": cs.centralized_system(oc.PAPER_CHAIN),
               "kinematic_car": bm.kinematic_car(), "pvtol": bm.pvtol(),
               "car_trailer": bm.car_trailer()}
    funcs = {k: getattr(ca, k) for k in ("sin", "cos", "tan", "atan", "atan2", "sqrt", "exp")}
    out = {}
    for name, s in systems.items():
        exprs, var = list(s.maps.exprs), list(s.flag_variables)
        t = time.perf_counter()
        jac, hess = symbolic.sympy_derivatives(exprs, var)
        t_diff = time.perf_counter() - t
        je, he = [j[2] for j in jac], [h[3] for h in hess]
        for group in (exprs, je, he, je + he):
            sympy.cse(group, symbols=sympy.numbered_symbols("c"), optimizations="basic")
        t_sympy = time.perf_counter() - t
        t = time.perf_counter()   # ntgpy's miss path: diff, cse, cse'd code back to SymPy
        sm = symbolic.SymbolicMap(exprs, var, s.param_symbols)
        sm.cse(sm.exprs)
        sm.cse([j[2] for j in sm.jac] + [h[3] for h in sm.hess])
        t_se = time.perf_counter() - t
        jac2, hess2, engine = sm.jac, sm.hess, sm.engine
        same = ([j[:2] for j in jac] == [j[:2] for j in jac2]
                and [h[:3] for h in hess] == [h[:3] for h in hess2])
        # CasADi SX: the maps, their Jacobian and each function's Hessian (lower triangle).
        t = time.perf_counter()
        x = ca.SX.sym("x", len(var))
        p = ca.SX.sym("p", len(s.param_symbols))
        f = sympy.lambdify([var, list(s.param_symbols)], exprs, [funcs])
        g = ca.vertcat(*f(ca.vertsplit(x), ca.vertsplit(p)))
        Jx = ca.jacobian(g, x)
        hs = [ca.tril(ca.hessian(g[k], x)[0]) for k in range(g.shape[0])]
        fd = ca.Function("d", [x, p], [g, Jx, *hs])
        with tempfile.TemporaryDirectory() as tmp:   # its C code, as ours is printed
            cg = ca.CodeGenerator("d.c")
            cg.add(fd)
            cg.generate(tmp + os.sep)
        t_ca = time.perf_counter() - t
        ca_nnz = (Jx.nnz(), sum(h.nnz() for h in hs))
        out[name] = {"njac": len(jac), "nhess": len(hess),
                     "sympy_s": t_sympy, "sympy_diff_s": t_diff, "symengine_s": t_se,
                     "engine_used": engine, "casadi_sx_s": t_ca,
                     "casadi_structure_nnz": ca_nnz,
                     "same_structure_symengine_vs_sympy": same,
                     "same_structure_casadi_vs_sympy": ca_nnz == (len(jac), len(hess)),
                     "ratio_sympy_over_symengine": t_sympy / t_se}
        print(f"  symbolic {name}: sympy {t_sympy:.3f} s, symengine {t_se:.3f} s, "
              f"casadi SX {t_ca:.3f} s; structure same {same} / casadi nnz {ca_nnz} vs "
              f"{(len(jac), len(hess))}", flush=True)
    return out


# -- driver ---------------------------------------------------------------------------------------
def _spawn(name, cache, casadi, root=ROOT):
    env = dict(os.environ, NTGPY_CACHE_DIR=cache, PYTHONPATH=root, NTGPY_BENCH_ROOT=root,
               OPENBLAS_NUM_THREADS="1")
    env.pop("NTGPY_CODEGEN", None)
    res = subprocess.run([sys.executable, __file__, "--child", name]
                         + (["--casadi"] if casadi else []),
                         capture_output=True, text=True, env=env, check=False, timeout=900)
    if res.returncode != 0:
        raise RuntimeError(f"{name}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _median(runs, key):
    vals = [r[key] for r in runs if key in r]
    return statistics.median(vals) if vals else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeats-large", type=int, default=1,
                    help="repeats for the chain at N >= 30 (a cold build there takes ~30 s)")
    ap.add_argument("--only", nargs="*", help="problem names (default: all)")
    ap.add_argument("--no-symbolic", action="store_true")
    ap.add_argument("--symbolic-only", action="store_true",
                    help="rerun the symbolic comparison into the existing output file")
    ap.add_argument("--child")
    ap.add_argument("--casadi", action="store_true")
    ap.add_argument("--output", default=os.path.join(HERE, "build.json"))
    ap.add_argument("--baseline", help="another ntgpy tree to measure beside this one, one "
                                       "cold and one warm run per problem (e.g. /work/main)")
    args = ap.parse_args()
    if args.child:
        child(args.child, args.casadi)
        return
    import importlib.util

    if args.symbolic_only:
        with open(args.output) as fh:
            record = json.load(fh)
        record["symbolic_load_before"] = os.getloadavg()
        record["symbolic"] = symbolic_comparison()
        record["symbolic_load_after"] = os.getloadavg()
        with open(args.output, "w") as fh:
            json.dump(record, fh, indent=1)
        return
    have_casadi = importlib.util.find_spec("casadi") is not None
    record = {"machine": {"python": platform.python_version(), "platform": platform.platform(),
                          "cpus": os.cpu_count()},
              "load_before": os.getloadavg(), "repeats": args.repeats,
              "targets": {"warm_s": 0.020, "cold_s": 1.0}, "builds": {}}
    names = args.only or list(problem_builders())
    for name in names:
        cold, warm = [], []
        large = name.startswith("chain_N") and int(name[7:]) >= 30
        repeats = args.repeats_large if large else args.repeats
        for _ in range(repeats):
            with tempfile.TemporaryDirectory(prefix="ntgpy-build-") as cache:
                cold.append(_spawn(name, cache, casadi=have_casadi))
                warm.append(_spawn(name, cache, casadi=False))
        assert not any(r["cached"] for r in cold) and all(r["cached"] for r in warm)
        rec = {"nvars": cold[0]["nvars"], "ncons": cold[0]["ncons"], "repeats": repeats,
               "backend": warm[0]["backend"],
               "cold": {k: _median(cold, k) for k in ("total_s", "engine_s")},
               "warm": {k: _median(warm, k) for k in ("total_s", "engine_s")},
               "cold_runs_engine_s": [r["engine_s"] for r in cold],
               "warm_runs_engine_s": [r["engine_s"] for r in warm]}
        rec["cold_over_warm_engine"] = rec["cold"]["engine_s"] / rec["warm"]["engine_s"]
        if have_casadi:
            rec["casadi_build_s"] = _median(cold, "casadi_s")
            rec["cold_engine_over_casadi"] = rec["cold"]["engine_s"] / rec["casadi_build_s"]
        if args.baseline:
            with tempfile.TemporaryDirectory(prefix="ntgpy-build-") as cache:
                b_cold = _spawn(name, cache, casadi=False, root=args.baseline)
                b_warm = _spawn(name, cache, casadi=False, root=args.baseline)
            rec["baseline"] = {"tree": args.baseline, "cold_engine_s": b_cold["engine_s"],
                               "warm_engine_s": b_warm["engine_s"],
                               "cold_speedup": b_cold["engine_s"] / rec["cold"]["engine_s"],
                               "warm_speedup": b_warm["engine_s"] / rec["warm"]["engine_s"]}
            print(f"  baseline {args.baseline}: cold {b_cold['engine_s']*1e3:.0f} ms, warm "
                  f"{b_warm['engine_s']*1e3:.0f} ms", flush=True)
        record["builds"][name] = rec
        print(f"{name}: cold {rec['cold']['engine_s']*1e3:.0f} ms engine "
              f"({rec['cold']['total_s']*1e3:.0f} ms total), warm "
              f"{rec['warm']['engine_s']*1e3:.1f} ms engine ({rec['warm']['total_s']*1e3:.1f} "
              f"ms total)" + (f", casadi {rec['casadi_build_s']*1e3:.0f} ms" if have_casadi
                              else ""), flush=True)
    if not args.no_symbolic and have_casadi:
        record["symbolic"] = symbolic_comparison()
    record["load_after"] = os.getloadavg()
    with open(args.output, "w") as fh:
        json.dump(record, fh, indent=1)
    print(f"wrote {args.output}; load {record['load_before']} -> {record['load_after']}")


if __name__ == "__main__":
    main()
