"""Build-time benchmark (issue 13): cold and warm builds in new processes, symbolic engines.

Records, in ``bench/build.json``:

* ``builds``: for each problem, the build (flat system + optimal control problem, as a user
  calls it) in a *new process*, cold (empty cache directory) and warm (the cache of a previous
  cold build), median of ``--repeats`` runs each: ``total_s`` (the model's call, including
  the model's own SymPy work, e.g. the paper's linearisation) and ``engine_s`` (time inside
  ``FlatSystem``, ``CoupledFlatSystem`` and ``OptimalControlProblem`` construction, what
  ntgpy controls; its CPU seconds, ``engine_cpu_s``, are in each child's output and in
  ``bench/build_warm.py``'s side-by-side warm runs). Problems:
  the paper's agent problem (Problem 1 of agent 0) and centralized problem, the kinematic car
  lane change, the planar VTOL (4th derivatives), the car with trailer (nested atan/atan2),
  the chain's centralized problem at N = 3, 10, 30, 100, 300, 1000 (a
  :class:`ntgpy.coupled.CoupledFlatSystem`: code per agent type). Beside each (the chain up
  to ``CASADI_MAX_N``): CasADi's build of the identical NLP (the same maps, collocation
  matrices and rows, as SX, through ``nlpsol`` construction, which forms IPOPT's derivative
  functions), median of the same repeats. ``flag_matrix_s``: the part spent in
  ``flag_collocation_matrix`` (0 on a warm build: the assembled transcription, flag matrices
  included, is loaded from the cache), and ``engine_excl_flag_matrix_s`` the rest (the flag matrix
  was built from noutputs² blocks before it was rewritten in O(nnz): 0.29 s of the chain's
  N = 100 and 2.1 s of its N = 300 cold build then). For the chain, ``callbacks_s``: one
  IPOPT iteration's callbacks (objective, constraints, gradient, Jacobian, Hessian at a new
  point) and ``callbacks_N1000_over_10x_N100`` (target <= 1.2: linear in N).
* ``solve``: one IPOPT solve of the chain's centralized problem at ``--solve-n`` (Assumption
  4's solve at t_0) and the agents' Problem 1 solves of a short distributed run from it,
  ``ratio_centralized_to_agent`` (centralized solve over the median agent solve).
* ``symbolic``: on the same maps, the symbolic work of a cache miss side by side: SymPy
  ``diff`` + ``cse`` of the four routines (ntgpy before this change), symengine
  (:class:`ntgpy.codegen.symbolic.SymbolicMap`: ``diff``, ``cse`` of the two routines, the
  reduced code converted to SymPy for printing) and CasADi SX (Jacobian and each function's
  Hessian as SX, an SX Function and its generated C), with whether the sparsity structures
  agree. One run each.
* the machine load (``os.getloadavg``) before and after.

A warm build's ``engine_s`` is the target's measure: a new process, ntgpy, SymPy, numpy and
scipy already imported (importing them costs 1.4-2.4 s on the loaded 2-core machine, ``python
-X importtime``: SymPy ~0.55 s, scipy.interpolate ~0.35 s), the user's own SymPy (calling the
maps and the costs on symbols) included.

Targets (issue 13): warm rebuild <= 20 ms, cold build of any of these <= 1 s; the chain at
N = 100 cold <= 3 s, at N = 1000 <= 30 s. A cold build has an empty cache directory
(``XDG_CACHE_HOME``).
Run ``python bench/build.py [--repeats 5] [--solve-n 300] [--baseline /work/main]`` (~7 min
on the 2-core machine, quiet).
"""

from __future__ import annotations

import argparse
import gc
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

from callbacks import callback_seconds  # noqa: E402  (bench/callbacks.py, on the path above)

CHAIN_N = (3, 10, 30, 100, 300, 1000)
#: largest chain N built by CasADi too (its N = 100 build took 42 s, N = 30 12 s)
CASADI_MAX_N = 30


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
    """Wrap FlatSystem, CoupledFlatSystem and OptimalControlProblem construction (the
    accumulated seconds, ``acc[0]``, and CPU seconds, ``acc[2]``) and
    ``flag_collocation_matrix`` (``acc[1]``)."""
    import ntgpy.flat as flat
    import ntgpy.ocp as ocp

    try:
        import ntgpy.coupled as coupled
    except ImportError:   # an older tree (--baseline): no coupled systems
        coupled = None

    # acc[3], acc[4]: the garbage collector's CPU seconds and passes inside those spans
    # (gc.callbacks; they were most of the run-to-run spread of a warm build)
    acc, depth, gc_start = [0.0, 0.0, 0.0, 0.0, 0], [0], [0.0]

    def gc_callback(phase, info):
        if depth[0] > 0 and phase == "start":
            gc_start[0] = time.process_time()
        elif depth[0] > 0:
            acc[3] += time.process_time() - gc_start[0]
            acc[4] += 1

    gc.callbacks.append(gc_callback)

    def wrap(fn, slot=0):
        def timed(*a, **k):
            depth[0] += slot == 0
            t, c = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **k)
            finally:
                depth[0] -= slot == 0
                if depth[0] == 0 or slot:
                    acc[slot] += time.perf_counter() - t
                    acc[2] += (time.process_time() - c) * (slot == 0)
        return timed

    flat.FlatSystem.__post_init__ = wrap(flat.FlatSystem.__post_init__)
    if coupled is not None:
        coupled.CoupledFlatSystem.__init__ = wrap(coupled.CoupledFlatSystem.__init__)
    ocp.OptimalControlProblem.__init__ = wrap(ocp.OptimalControlProblem.__init__)
    try:   # the module building the blocks (a cache miss), or an older tree's ocp
        import ntgpy.transcription_cache as where
    except ImportError:
        where = ocp
    where.flag_collocation_matrix = wrap(where.flag_collocation_matrix, 1)
    return acc


def callback_time(problem, repeats=5, points=5):
    """Objective, constraints, gradient, Jacobian and Hessian at a new point (one IPOPT
    iteration's callbacks), seconds: median over repeats of the mean over points."""
    params = (np.zeros((problem.system.nparams, problem.timepts.size))
              if problem.system.nparams else None)
    nlp = problem.nlp(params=params)
    rng = np.random.default_rng(0)
    lam = rng.normal(size=nlp.m)
    return callback_seconds(nlp, lambda: 0.01 * rng.normal(size=(points, nlp.n)), lam,
                            repeats)[0]


def child(name, casadi, callbacks=False):
    acc = _engine_timer()
    build = problem_builders()[name]
    t = time.perf_counter()
    problem = build()
    total = time.perf_counter() - t
    maps = [b.functions for b in problem.transcription.blocks]
    out = {"total_s": total, "engine_s": acc[0], "engine_cpu_s": acc[2],
           "engine_gc_cpu_s": acc[3], "engine_gc_passes": acc[4],
           "flag_matrix_s": acc[1],
           "backend": getattr(problem.system, "backend", None),
           "cached": all(getattr(m, "cached", False) for m in maps),
           # the assembled transcription from the cache too (None: a tree without that cache)
           "transcription_cached": getattr(problem, "transcription_cached", None),
           "nvars": problem.nvars,
           "ncons": problem.ncons, "maxrss_mb": _maxrss_mb()}
    if callbacks:
        out["callbacks_s"] = callback_time(problem)
    if casadi:
        t = time.perf_counter()
        casadi_nlp(problem)
        out["casadi_s"] = time.perf_counter() - t
    print(json.dumps(out))


def solve_child(n, agent_updates):
    """One IPOPT solve of the chain's centralized problem at N (Assumption 4's solve at t_0)
    and the agents' solves of a short distributed run from it, side by side."""
    from ntgpy.models import chain_rhc as cr
    from ntgpy.models import oscillator_chain as oc

    s = oc.ChainSetup(n)
    t = time.perf_counter()
    problem = cr.centralized_problem(s)
    build = time.perf_counter() - t
    res = cr.initial_solve(s, problem=problem)
    out = {"N": n, "build_s": build, "centralized_solve_wall_s": res.solve_wall_s,
           "centralized_iterations": res.iterations, "centralized_success": res.success}
    t = time.perf_counter()
    run = cr.run_distributed(s, n_updates=agent_updates, initial=res)
    walls = [a.solve_wall_s for up in run.updates for a in up.agents
             if getattr(a, "solve_wall_s", None) is not None]
    out.update(distributed_run_s=time.perf_counter() - t, agent_solves=len(walls),
               agent_solve_wall_s_median=float(np.median(walls)) if walls else None)
    if walls:
        out["ratio_centralized_to_agent"] = res.solve_wall_s / out["agent_solve_wall_s_median"]
    out["maxrss_mb"] = _maxrss_mb()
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
    for i, loc in enumerate(problem.transcription.blocks):
        m, T = loc.functions, loc.times.size
        exprs = _block_expressions(problem, i)
        if not exprs:
            continue
        v = ca.SX.sym("v", len(m.variables))
        q = ca.SX.sym("q", len(m.params))
        f = sympy.lambdify([list(m.variables), list(m.params)], exprs, [funcs])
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


def _block_expressions(problem, i):
    """Block ``i``'s functions as expressions of the flag (a coupled system's blocks hold
    stacked per-type maps: composed here from the problem's functions as written)."""
    m = problem.transcription.blocks[i].functions
    if hasattr(m, "exprs"):
        return list(m.exprs)
    s, lf = problem.system, problem.functions[i]
    sub = dict(zip(problem.state_symbols, s.state_exprs))
    sub.update(zip(problem.input_symbols, s.input_exprs))
    return [e.xreplace(sub) for e in ([lf.cost] if lf.cost is not None else [])
            + list(lf.constraints)]


def _maxrss_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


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
        # a coupled system's maps are per type: its global expressions (O(N) SymPy)
        exprs = (list(s.maps.exprs) if hasattr(s.maps, "exprs")
                 else list(s.state_exprs) + list(s.input_exprs))
        var = list(s.flag_variables)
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
def _spawn(name, cache, casadi, root=ROOT, callbacks=False):
    # a cold build: an empty cache directory (the cache honours XDG_CACHE_HOME)
    env = dict(os.environ, XDG_CACHE_HOME=cache, PYTHONPATH=root, NTGPY_BENCH_ROOT=root,
               OPENBLAS_NUM_THREADS="1")
    env.pop("NTGPY_CODEGEN", None)
    env.pop("NTGPY_CACHE_DIR", None)
    res = subprocess.run([sys.executable, __file__, "--child", name]
                         + (["--casadi"] if casadi else [])
                         + (["--callbacks"] if callbacks else []),
                         capture_output=True, text=True, env=env, check=False, timeout=900)
    if res.returncode != 0:
        raise RuntimeError(f"{name}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _median(runs, key):
    vals = [r[key] for r in runs if key in r]
    return statistics.median(vals) if vals else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repeats-large", type=int, default=1,
                    help="repeats for the chain at N >= 30 (a cold build there takes ~30 s)")
    ap.add_argument("--only", nargs="*", help="problem names (default: all)")
    ap.add_argument("--no-symbolic", action="store_true")
    ap.add_argument("--symbolic-only", action="store_true",
                    help="rerun the symbolic comparison into the existing output file")
    ap.add_argument("--child")
    ap.add_argument("--casadi", action="store_true")
    ap.add_argument("--callbacks", action="store_true")
    ap.add_argument("--solve-n", type=int, default=300,
                    help="N of the centralized IPOPT solve beside the agents' (0: none); "
                         "N = 300 takes ~50 s (59 iterations; bench/results.json: 5 s at "
                         "N = 100), so N = 1000 extrapolates to ~10 min: not run by default")
    ap.add_argument("--agent-updates", type=int, default=2)
    ap.add_argument("--solve-child", type=int)
    ap.add_argument("--output", default=os.path.join(HERE, "build.json"))
    ap.add_argument("--baseline", help="another ntgpy tree to measure beside this one, one "
                                       "cold and one warm run per problem (e.g. /work/main)")
    ap.add_argument("--baseline-max-n", type=int, default=100,
                    help="largest chain N built on the baseline tree (its N = 100 takes "
                         "~15 s cold, N = 300 minutes)")
    args = ap.parse_args()
    if args.child:
        child(args.child, args.casadi, args.callbacks)
        return
    if args.solve_child:
        solve_child(args.solve_child, args.agent_updates)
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
              "targets": {"warm_s": 0.020, "cold_s": 1.0, "chain_N100_cold_s": 3.0,
                          "chain_N1000_cold_s": 30.0, "callbacks_N1000_over_10x_N100": 1.2},
              "builds": {}}
    names = args.only or list(problem_builders())
    for name in names:
        cold, warm = [], []
        large = name.startswith("chain_N") and int(name[7:]) >= 30
        repeats = args.repeats_large if large else args.repeats
        chain_n = int(name[7:]) if name.startswith("chain_N") else None
        casadi = have_casadi and (chain_n is None or chain_n <= CASADI_MAX_N)
        for _ in range(repeats):
            with tempfile.TemporaryDirectory(prefix="ntgpy-build-") as cache:
                cold.append(_spawn(name, cache, casadi=casadi))
                warm.append(_spawn(name, cache, casadi=False, callbacks=chain_n is not None))
        assert not any(r["cached"] or r["transcription_cached"] for r in cold)
        assert all(r["cached"] and r["transcription_cached"] is not False for r in warm)
        rec = {"nvars": cold[0]["nvars"], "ncons": cold[0]["ncons"], "repeats": repeats,
               "backend": warm[0]["backend"],
               "cold": {k: _median(cold, k) for k in ("total_s", "engine_s", "flag_matrix_s")},
               "warm": {k: _median(warm, k) for k in ("total_s", "engine_s", "flag_matrix_s")},
               "maxrss_mb": max(r["maxrss_mb"] for r in cold + warm),
               "cold_runs_engine_s": [r["engine_s"] for r in cold],
               "warm_runs_engine_s": [r["engine_s"] for r in warm]}
        rec["cold_over_warm_engine"] = rec["cold"]["engine_s"] / rec["warm"]["engine_s"]
        for c in ("cold", "warm"):   # what ntgpy's own build costs besides the flag matrix
            rec[c]["engine_excl_flag_matrix_s"] = (rec[c]["engine_s"]
                                                   - rec[c]["flag_matrix_s"])
        if chain_n is not None:
            rec["callbacks_s"] = _median(warm, "callbacks_s")
        if casadi:
            rec["casadi_build_s"] = _median(cold, "casadi_s")
            rec["cold_engine_over_casadi"] = rec["cold"]["engine_s"] / rec["casadi_build_s"]
        if args.baseline and (chain_n is None or chain_n <= args.baseline_max_n):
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
              f"ms total)" + (f", casadi {rec['casadi_build_s']*1e3:.0f} ms" if casadi
                              else ""), flush=True)
    chain = {int(k[7:]): v for k, v in record["builds"].items() if k.startswith("chain_N")}
    if 100 in chain and 1000 in chain:
        record["callbacks_N1000_over_10x_N100"] = (chain[1000]["callbacks_s"]
                                                  / (10 * chain[100]["callbacks_s"]))
        print(f"callbacks per iteration: N=100 {chain[100]['callbacks_s']*1e3:.1f} ms, N=1000 "
              f"{chain[1000]['callbacks_s']*1e3:.1f} ms (ratio to 10x N=100: "
              f"{record['callbacks_N1000_over_10x_N100']:.2f})", flush=True)
    if args.solve_n:
        with tempfile.TemporaryDirectory(prefix="ntgpy-build-") as cache:
            env = dict(os.environ, XDG_CACHE_HOME=cache, PYTHONPATH=ROOT,
                       OPENBLAS_NUM_THREADS="1")
            env.pop("NTGPY_CACHE_DIR", None)
            res = subprocess.run([sys.executable, __file__, "--solve-child", str(args.solve_n),
                                  "--agent-updates", str(args.agent_updates)],
                                 capture_output=True, text=True, env=env, check=False,
                                 timeout=900)
        if res.returncode != 0:
            raise RuntimeError(f"solve at N={args.solve_n}: {res.stderr[-2000:]}")
        record["solve"] = json.loads(res.stdout.strip().splitlines()[-1])
        print(f"solve N={args.solve_n}: {record['solve']}", flush=True)
    if not args.no_symbolic and have_casadi:
        record["symbolic"] = symbolic_comparison()
    record["load_after"] = os.getloadavg()
    with open(args.output, "w") as fh:
        json.dump(record, fh, indent=1)
    print(f"wrote {args.output}; load {record['load_before']} -> {record['load_after']}")


if __name__ == "__main__":
    main()
