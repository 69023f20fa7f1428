"""ntgpy benchmarks (``make bench``): Fig. 4's claim with modern solvers, and at scale.

Dunbar (CDC 2006), Section V, Fig. 4: each agent's problem (27 variables) solved 43–58 times
faster than the centralized one (81 variables), 50× on average (MATLAB ``fmincon``, timed with
``cputime``; the text does not say how fmincon's gradients were obtained). This script
measures, with BLAS pinned to one thread (``OPENBLAS_NUM_THREADS=1`` and threadpoolctl):

1. **The paper's problems (N = 3).** The NLP callback time per IPOPT iteration of the
   81-variable problem (objective, constraints, gradient, Jacobian and Hessian at a new point);
   the centralized problem of update 5 and the three agents' Problem 1 of update 2, captured
   from the closed loops of Figs. 2 and 3 (:func:`ntgpy.models.chain_rhc.run_centralized`,
   :func:`~ntgpy.models.chain_rhc.run_distributed` from
   :func:`~ntgpy.models.chain_rhc.initial_solve`, with a capturing ``solver`` callable) and
   solved repeatedly from the same warm start by ntgpy + IPOPT, by CasADi + IPOPT on the
   *identical* NLP (the problem exported by :func:`ntgpy.interop.casadi.export`: the same
   collocation matrices, 121 timepts, trapezoid weights, constraints and bounds;
   ``nlpsol("ipopt")`` with the exact Hessian; skipped if casadi is not installed), and by
   scipy SLSQP with finite differences (our stand-in for fmincon: an assumption, since the
   paper does not say how fmincon's gradients were obtained).
2. **A chain of N oscillators** (:mod:`ntgpy.models.oscillator_chain`) for N = 3, 10, 30, 100,
   300, 1000: Assumption 2–3 checks; the warm per-update centralized solve time (up to the
   largest N where one solve takes under 60 s and building the problem fits the build
   budget); the median and max per-agent solve time; the wall time of one distributed update
   (:meth:`ntgpy.distributed.DistributedRHC.update`: the assumed trajectories, every agent's
   feasible pair and Problem 1, run by :func:`ntgpy.closed_loop.run`) with the in-process
   executor, a 2-process ``ProcessPoolExecutor`` and a dask
   ``LocalCluster(n_workers=2, threads_per_worker=1)`` (``client.get_executor``); peak memory.
   The pool is forked at start-up (its workers run the code this process imported) and kept;
   the dask cluster too; every worker builds each agent type's Problem 1 (one warm-up
   :func:`ntgpy.distributed.agent_step` per type) before the timed update.

All chain runs of Algorithm 1 start from the same kind of initial plan, the default of
:func:`ntgpy.models.chain_rhc.distributed_rhc` (:func:`ntgpy.distributed.saturated_terminal_plan`:
the coupled plant under the saturated terminal controllers), so that N is the only thing that
changes (a centralized t_0 solve is impossible at large N).

Memory. The recorded peaks are per N and per process: this (driving) process's peak RSS
during the N's distributed updates (``VmHWM``, reset through ``/proc/self/clear_refs`` before
them), the pool's and dask's workers' peaks over the same span, and the peak of the separate
process that builds and runs the centralized problem (spawned per N, so that its symbolic
build, ~1 GB at N = 100, is not charged to the engine's distributed updates). Each process's
cache of built local problems is cleared after each N.

Writes ``bench/results.json``, ``bench/README_performance.md`` (the "Performance" section of
docs/developers.md, which includes it: generated, never hand-typed) and ``figures/scaling.png``;
prints a table.

Centralized problem: built and timed for increasing N while the last warm solve and the
predicted next one (power law through the last two N) stay under 60 s and the predicted build
time stays under ``--build-budget`` (240 s). An N with no smaller N measured in the same run
(e.g. ``--n 1000`` alone) has no prediction: it is built only up to N = 30
(``CENTRALIZED_UNPREDICTED_MAX_N``) and skipped, with that reason, beyond. Building, not
solving, is the limit: with a warm compiled-code cache N = 100 built in ~100 s (200–300 s cold),
N = 300 was predicted at ~400 s. ``--full`` removes the build budget and the unpredicted-N rule.

Duration on this 2-core machine: ~9 min (quiet, warm cache) to ~15 min (loaded, cold cache);
``--n 3 10 30``: ~1.5 min, ``--quick`` (the same N, fewer repeats): ~1 min (load 2–5);
``--from-json``: seconds
(regenerates the report from ``bench/results.json``).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS; workers inherit it

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import multiprocessing as mp  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_info, threadpool_limits  # noqa: E402

import ntgpy  # noqa: E402
from callbacks import callback_seconds  # noqa: E402  (bench/, the script's folder)
from ntgpy.closed_loop import RunOptions, run  # noqa: E402
from ntgpy.distributed import DistributedOptions, agent_step  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import chain_linear as cl  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.results import jsonable  # noqa: E402
from ntgpy.rhc import WARM_START_IPOPT_OPTIONS, RHCOptions  # noqa: E402

BENCH = ROOT / "bench"
FIGURES = Path(os.environ.get("NTGPY_FIGURES", ROOT / "figures"))
N_LIST = (3, 10, 30, 100, 300, 1000)
N_QUICK = (3, 10, 30)
SOLVE_LIMIT_S = 60.0
CENTRALIZED_UNPREDICTED_MAX_N = 30  # largest N built without a smaller N to predict from
QUIET = RunOptions(progress=False)
IPOPT_OPTIONS = {"tol": 1e-8, "hessian_approximation": "exact"}  # = ntgpy's defaults


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------
def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info():
    import cyipopt
    import scipy

    info = {"platform": platform.platform(), "cpu": cpu_model(), "cores": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "cyipopt": cyipopt.__version__,
            "ipopt": ".".join(map(str, cyipopt.IPOPT_VERSION)),
            "blas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
            "loadavg_start": os.getloadavg()}
    try:
        import casadi
        info["casadi"] = casadi.__version__
        info["casadi_ipopt"] = _casadi_ipopt_version(casadi)
    except ImportError:
        info["casadi"] = None
    try:
        import dask
        info["dask"] = dask.__version__
    except ImportError:
        info["dask"] = None
    return info


def _casadi_ipopt_version(casadi):
    """The version of the Ipopt library casadi bundles (read from its banner string)."""
    import glob
    import re

    for path in sorted(glob.glob(os.path.join(os.path.dirname(casadi.__file__), "libipopt*"))):
        try:
            with open(path, "rb") as f:
                m = re.search(rb"This is Ipopt version (\d+\.\d+\.\d+)", f.read())
        except OSError:
            continue
        if m:
            return m.group(1).decode()
    return None


def maxrss_mb(who=resource.RUSAGE_SELF):
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux: kilobytes


def _proc_status_mb(field):
    """``VmHWM`` (peak RSS since the last reset) or ``VmRSS`` of this process, MB (Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def reset_peak_rss():
    """Reset this process's peak RSS (``VmHWM``) to its current RSS (Linux >= 4.0:
    ``echo 5 > /proc/self/clear_refs``), so that a later peak belongs to what ran after.
    Returns the current RSS (MB), or None where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return None
    return _proc_status_mb("VmRSS")


def peak_rss_mb():
    """Peak RSS since the last :func:`reset_peak_rss` (``VmHWM``; ``ru_maxrss`` elsewhere)."""
    v = _proc_status_mb("VmHWM")
    return maxrss_mb() if v is None else v


def _clear_worker_cache():
    """Forget this process's built local problems (the previous N's agents)."""
    from ntgpy.distributed.executors import WORKER_CACHE  # the worker's own, not a pickled copy

    WORKER_CACHE.clear()
    return os.getpid()


def stats(x):
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return None
    return {"median": float(np.median(x)), "min": float(np.min(x)), "max": float(np.max(x)),
            "mean": float(np.mean(x)), "n": int(x.size)}


class TimedUpdates:
    """A controller for :func:`ntgpy.closed_loop.run` that records the wall time of each of its
    inner controller's updates (``kinds`` and ``walls``); everything else is the inner one's."""

    def __init__(self, inner):
        self.inner, self.kinds, self.walls = inner, [], []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def update(self, t, x):
        w = time.perf_counter()
        dec = self.inner.update(t, x)
        self.walls.append(time.perf_counter() - w)
        self.kinds.append(dec.record.kind)
        return dec

    def solve_walls(self):
        """Wall times of the updates that solved (not the initial plan)."""
        return [w for k, w in zip(self.kinds, self.walls) if k == "solve"]


def warm_up_tasks(setup, executor):
    """One agent task per agent type at the first solving update t_0 + δ, for a controller on
    ``executor`` (so their payloads are what that executor's workers receive)."""
    ctrl = cr.distributed_rhc(setup, executor=executor)
    t0 = 0.0
    ctrl.start(t0, setup.z0())
    t1 = t0 + setup.delta
    z1 = np.asarray(ctrl.initial_plan.states(np.array([t1])), dtype=float)[:, 0]
    first = {}
    for task in ctrl.tasks(t1, z1):
        first.setdefault(task.key, task)
    return list(first.values()), ctrl


def _warm_agents(tasks):
    """Run each task once in this process: builds (and caches) each agent type's Problem 1 and
    RK4; returns (wall, sum of the solves' wall) in seconds."""
    w = time.perf_counter()
    solves = sum(agent_step(task)[1].solve_wall_s for task in tasks)
    return time.perf_counter() - w, solves


def _power_extrapolate(points, n):
    """Extrapolate y(n) from the last two (n, y) points by a power law (None if < 1 point)."""
    if not points:
        return None
    if len(points) == 1:
        (n0, y0), = points
        return y0 * (n / n0) ** 1.5
    (n0, y0), (n1, y1) = points[-2:]
    p = math.log(max(y1, 1e-9) / max(y0, 1e-9)) / math.log(n1 / n0)
    return y1 * (n / n1) ** max(p, 1.0)


# ---------------------------------------------------------------------------------------------
# 1. the paper's problems: capture the NLPs of the closed loops
# ---------------------------------------------------------------------------------------------
class CaptureSolves:
    """A ``solver`` callable (:func:`ntgpy.solve`'s signature, for ``RHCOptions`` and
    ``DistributedOptions`` alike) that solves with :func:`ntgpy.solve` and keeps the NLP data
    (problem, warm start, bounds, parameters at the timepts) of the calls numbered in ``keep``.

    A callable solver is not given the warm-start IPOPT options the built-in ``"ipopt"`` adds
    (:data:`ntgpy.rhc.WARM_START_IPOPT_OPTIONS`), so it adds them to the calls from
    ``warm_from`` on (the centralized controller's first solve is cold, the agents' never),
    and the captured closed loops are those of Figs. 2 and 3.
    """

    def __init__(self, keep, warm_from=0):
        self.keep, self.warm_from, self.calls, self.data = set(keep), warm_from, 0, {}

    def __call__(self, problem, initial_guess=None, *, options=None, params=None, bounds=None,
                 **kw):
        k = self.calls
        self.calls += 1
        if k >= self.warm_from:
            options = {**WARM_START_IPOPT_OPTIONS, **(options or {})}
        if k in self.keep:
            P = None if params is None else np.asarray(params(problem.timepts), dtype=float)
            self.data[k] = {"problem": problem, "guess": np.array(initial_guess),
                            "bounds": dict(bounds or {}), "params": P}
        return ntgpy.solve(problem, initial_guess, options=options, params=params,
                           bounds=bounds, **kw)


CAPTURED_CENTRALIZED_UPDATE = 5  # update k = 5 of Fig. 2's closed loop (k = 0 solves cold)
CAPTURED_AGENT_UPDATE = 2        # update k = 2 of Fig. 3's (k = 0 is the initial plan)


def capture_paper_nlps():
    """The NLPs of update 5 of Fig. 2's closed loop and of the three agents at update 2 of
    Fig. 3's (the in-process executor runs agents 0, 1, 2 in turn: calls 3, 4, 5)."""
    kc = CAPTURED_CENTRALIZED_UPDATE
    cen = CaptureSolves(keep=[kc], warm_from=1)
    cr.run_centralized(n_updates=kc + 1, options=RHCOptions(solver=cen), run_options=QUIET)
    n = oc.PAPER_CHAIN.n_agents
    first = n * (CAPTURED_AGENT_UPDATE - 1)
    ag = CaptureSolves(keep=range(first, first + n))
    cr.run_distributed(n_updates=CAPTURED_AGENT_UPDATE + 1, initial=cr.initial_solve(),
                       options=DistributedOptions(solver=ag), run_options=QUIET)
    return cen.data[kc], [ag.data[first + i] for i in range(n)]


def callback_time(problem, bounds, params, x, n_points=1000, repeats=5, seed=0):
    """Objective + constraints + gradient + Jacobian + Hessian at a new point (per IPOPT
    iteration), seconds: median over repeats of the mean over ``n_points`` points."""
    nlp = problem.nlp(params=params, bounds=bounds)
    rng = np.random.default_rng(seed)
    lam = rng.normal(size=nlp.m)
    wall, cpu = callback_seconds(
        nlp, lambda: x + 1e-3 * rng.normal(size=(n_points, nlp.n)), lam, repeats)
    return {"wall_s": wall, "cpu_s": cpu,
            "n_points": n_points, "repeats": repeats, "nvars": nlp.n, "ncons": nlp.m}


def ntgpy_solve_timed(d, **kw):
    res = ntgpy.solve(d["problem"], d["guess"], params=d["params"], bounds=d["bounds"], **kw)
    return {"wall_s": res.solve_wall_s, "cpu_s": res.solve_cpu_s, "iterations": res.iterations,
            "success": bool(res.success), "cost": res.cost, "x": res.coefs}


# -- CasADi: the identical NLP, exported by ntgpy.interop.casadi -------------------------------
_TIMING_KEYS = {"OverallAlgorithm": "total", "ComputeSearchDirection": "search_direction",
                "Function Evaluations": "function_evaluations"}


def _ipopt_timing(path):
    """CPU seconds of IPOPT's ``print_timing_statistics`` report (total, linear algebra of the
    search direction, function evaluations = the NLP callbacks as IPOPT sees them)."""
    out = {}
    try:
        with open(path) as f:
            for line in f:
                key = line.split(".", 1)[0].strip()
                if key in _TIMING_KEYS and ":" in line:
                    out[_TIMING_KEYS[key]] = float(line.split(":", 1)[1].split()[0])
    except (OSError, ValueError, IndexError):
        pass
    return out


def casadi_compare(d, repeats, label):
    """Solve the captured NLP ``d`` with ntgpy + IPOPT and CasADi + IPOPT, interleaved.

    CasADi's NLP is the problem's own export (:func:`ntgpy.interop.casadi.export`): the same
    collocation matrices, timepts, weights, constraint rows and bounds."""
    from ntgpy.interop.casadi import export

    t0 = time.perf_counter()
    cnlp = export(d["problem"], params=d["params"], bounds=d["bounds"])
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes"}
    opts.update({f"ipopt.{k}": v for k, v in IPOPT_OPTIONS.items()})
    solver = cnlp.nlpsol(f"bench_{label}", options=opts)
    fg = cnlp.function()
    build_s = time.perf_counter() - t0
    nlp = d["problem"].nlp(params=d["params"], bounds=d["bounds"])
    # the same NLP: objective and constraints at the warm start and at random points
    rng = np.random.default_rng(7)
    dev_f, dev_g = 0.0, 0.0
    for x in [d["guess"]] + [d["guess"] + 1e-2 * rng.normal(size=nlp.n) for _ in range(3)]:
        fv, gv = fg(x, cnlp.p_value)
        fv, gv = float(fv), np.asarray(gv).ravel()
        dev_f = max(dev_f, abs(fv - nlp.objective(x)) / max(1.0, abs(fv)))
        dev_g = max(dev_g, float(np.max(np.abs(gv - nlp.constraints(x)))))
    ours, theirs = [], []
    kw = cnlp.arguments(d["guess"])
    for _ in range(repeats):
        ours.append(ntgpy_solve_timed(d))
        w0, c0 = time.perf_counter(), time.process_time()
        sol = solver(**kw)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        st = solver.stats()
        theirs.append({"wall_s": wall, "cpu_s": cpu, "iterations": int(st["iter_count"]),
                       "success": bool(st["success"]), "cost": float(sol["f"]),
                       "x": np.asarray(sol["x"]).ravel()})
    dx = float(np.max(np.abs(ours[-1]["x"] - theirs[-1]["x"])))
    # where the time goes inside IPOPT (its own timing statistics, CPU seconds), one more solve
    timing = {}
    with tempfile.TemporaryDirectory() as tmp:
        f_ours, f_theirs = os.path.join(tmp, "ntgpy.out"), os.path.join(tmp, "casadi.out")
        ntgpy.solve(d["problem"], d["guess"], params=d["params"], bounds=d["bounds"],
                    options={"print_timing_statistics": "yes", "output_file": f_ours,
                             "file_print_level": 3})
        diag = cnlp.nlpsol(f"bench_{label}_timing", options=dict(
            opts, **{"ipopt.print_timing_statistics": "yes", "ipopt.output_file": f_theirs,
                     "ipopt.file_print_level": 3}))
        diag(**kw)
        timing = {"ntgpy": _ipopt_timing(f_ours), "casadi": _ipopt_timing(f_theirs)}
    out = {"nvars": nlp.n, "ncons": nlp.m, "casadi_build_s": build_s,
           "identical_nlp": {"max_rel_objective_difference": dev_f,
                             "max_abs_constraint_difference": dev_g},
           "solution_max_abs_difference": dx, "ipopt_timing_statistics_cpu_s": timing}
    for name, runs in (("ntgpy", ours), ("casadi", theirs)):
        out[name] = {"wall_s": stats([r["wall_s"] for r in runs]),
                     "cpu_s": stats([r["cpu_s"] for r in runs]),
                     "iterations": [r["iterations"] for r in runs],
                     "success": all(r["success"] for r in runs), "cost": runs[-1]["cost"]}
    for clock in ("wall_s", "cpu_s"):
        out[f"ratio_{clock}"] = out["ntgpy"][clock]["median"] / out["casadi"][clock]["median"]
    return out


def bench_paper(args):
    log("paper problems: capturing the NLPs of the closed loops (Figs. 2, 3)")
    cen, agents = capture_paper_nlps()
    res = {"captured": {"centralized_update": CAPTURED_CENTRALIZED_UPDATE,
                        "agent_update": CAPTURED_AGENT_UPDATE}}
    log("paper problems: NLP callback time per IPOPT iteration")
    x_c = ntgpy.solve(cen["problem"], cen["guess"], bounds=cen["bounds"]).coefs
    res["callbacks_centralized"] = callback_time(cen["problem"], cen["bounds"], None, x_c,
                                                 n_points=args.cb_points)
    a0 = agents[0]
    x_a = ntgpy.solve(a0["problem"], a0["guess"], params=a0["params"], bounds=a0["bounds"]).coefs
    res["callbacks_agent"] = callback_time(a0["problem"], a0["bounds"], a0["params"], x_a,
                                           n_points=args.cb_points)
    # IPOPT per-iteration time of the same solves
    r = ntgpy_solve_timed(cen)
    res["ipopt_centralized_per_iteration_s"] = r["wall_s"] / max(r["iterations"], 1)
    import importlib.util

    have_casadi = importlib.util.find_spec("casadi") is not None
    if not have_casadi:
        res["casadi"] = {"skipped": "casadi is not installed (pip install .[bench])"}
    if have_casadi:
        log("paper problems: ntgpy + IPOPT vs CasADi + IPOPT on the identical NLPs")
        res["casadi"] = {"centralized": casadi_compare(cen, args.repeats, "cen")}
        res["casadi"]["agents"] = [casadi_compare(agents[i], args.repeats, f"agent{i}")
                                   for i in range(3)]
        for clock in ("wall_s", "cpu_s"):
            res["casadi"][f"agent_ratio_{clock}"] = float(np.median(
                [a[f"ratio_{clock}"] for a in res["casadi"]["agents"]]))
    log("paper problems: scipy SLSQP with finite differences (our stand-in for fmincon)")
    kw = dict(solver="scipy", method="SLSQP", derivatives="finite-difference")
    sl_c = [ntgpy_solve_timed(cen, **kw) for _ in range(args.slsqp_repeats)]
    sl_a = [[ntgpy_solve_timed(a, **kw) for _ in range(args.slsqp_repeats)] for a in agents]
    ip_c = [ntgpy_solve_timed(cen) for _ in range(args.repeats)]
    ip_a = [[ntgpy_solve_timed(a) for _ in range(args.repeats)] for a in agents]
    for name, C, A in (("slsqp_fd", sl_c, sl_a), ("ipopt", ip_c, ip_a)):
        cen_med = {k: float(np.median([r[k] for r in C])) for k in ("wall_s", "cpu_s")}
        ag_med = [{k: float(np.median([r[k] for r in runs])) for k in ("wall_s", "cpu_s")}
                  for runs in A]
        res[name] = {
            "centralized": dict(cen_med, iterations=[r["iterations"] for r in C],
                                success=all(r["success"] for r in C)),
            "agents": [dict(m, iterations=[r["iterations"] for r in runs],
                            success=all(r["success"] for r in runs))
                       for m, runs in zip(ag_med, A)],
            # the agents solve in parallel: the update waits for the slowest
            "ratio_cpu": cen_med["cpu_s"] / max(m["cpu_s"] for m in ag_med),
            "ratio_wall": cen_med["wall_s"] / max(m["wall_s"] for m in ag_med),
            "ratio_cpu_mean_agent": cen_med["cpu_s"] / np.mean([m["cpu_s"] for m in ag_med]),
        }
    return res


# ---------------------------------------------------------------------------------------------
# 2. the chain of N oscillators
# ---------------------------------------------------------------------------------------------
def _agent_records(results, types):
    """Per-agent statistics over one or more closed loops (``results``) of one distributed
    update; ``types`` labels each agent (its :class:`~ntgpy.models.oscillator_chain.AgentType`)."""
    ups = [up.agents for res in results for up in res.updates if up.kind == "solve"]
    recs = [r for up in ups for r in up]
    labels = [types[i] for up in ups for i in range(len(up))]
    by_type = {}
    for lab, r in zip(labels, recs):
        by_type.setdefault(lab, []).append(r)
    return {"n_solves": len(recs),
            "by_type": {lab: {"count": len(rs),
                              "solve_wall_s_median": float(np.median([r.solve_wall_s
                                                                      for r in rs])),
                              "iterations_median": float(np.median([r.iterations for r in rs]))}
                        for lab, rs in by_type.items()},
            "solve_wall_s": stats([r.solve_wall_s for r in recs]),
            "solve_cpu_s": stats([r.solve_cpu_s for r in recs]),
            "iterations": stats([r.iterations for r in recs]),
            "wall_per_iteration_s": stats([r.solve_wall_s / max(r.iterations, 1)
                                           for r in recs]),
            "n_fallbacks": int(sum(r.fallback for r in recs)),
            "n_failed": int(sum(not r.success for r in recs)),
            "status_counts": {str(k): int(v) for k, v in zip(*np.unique(
                [r.status for r in recs], return_counts=True))}}


_BARRIER = None  # set in each pool worker by _pool_init (a multiprocessing.Barrier)


def _pool_init(barrier):
    global _BARRIER
    _BARRIER = barrier


def _on_each_worker(fn, *args):
    """Run in a pool worker, then wait until every worker runs one (one task per worker)."""
    out = fn(*args)
    _BARRIER.wait(timeout=600)
    return out


def start_pool(n_workers=2):
    """A 2-process pool, forked now (before dask and any solve: its workers run the code this
    process imported) with a barrier, so that :func:`on_each_worker` reaches every worker."""
    ctx = mp.get_context("fork")
    barrier = ctx.Barrier(n_workers)
    pool = ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_pool_init,
                               initargs=(barrier,))
    pool.n_workers = n_workers
    on_each_worker(pool, os.getpid)
    return pool


def on_each_worker(pool, fn, *args):
    futs = [pool.submit(_on_each_worker, fn, *args) for _ in range(pool.n_workers)]
    return [f.result() for f in futs]


def _centralized_job(N, n_updates):
    """Build the centralized problem for N agents and run a short closed loop (in a process of
    its own: its peak memory is its own, not the distributed engine's)."""
    warnings.filterwarnings("ignore")
    with threadpool_limits(limits=1):
        s = oc.ChainSetup(N)
        t = time.perf_counter()
        ocp = cr.centralized_problem(s)
        build = time.perf_counter() - t
        r = cr.run_centralized(s, n_updates=n_updates, problem=ocp, run_options=QUIET)
    warm = r.updates[1:]
    return {"nvars": ocp.nvars, "ncons": ocp.ncons, "build_s": build, "n_updates": n_updates,
            "cold_solve_wall_s": r.updates[0].solve_wall_s,
            "warm_solve_wall_s": stats([u.solve_wall_s for u in warm]),
            "warm_solve_cpu_s": stats([u.solve_cpu_s for u in warm]),
            "warm_iterations": [u.iterations for u in warm],
            "success": all(u.success for u in r.updates),
            "process_peak_rss_mb": maxrss_mb()}


def centralized_skip_reason(N, args, state):
    """Why the centralized problem is not built at this N (None: build it), and the
    predicted build and solve times."""
    pred_build = _power_extrapolate(state["cen_build"], N)
    pred_solve = _power_extrapolate(state["cen_solve"], N)
    reason = None
    if state["cen_solve"] and state["cen_solve"][-1][1] >= SOLVE_LIMIT_S:
        reason = f"a solve at N={state['cen_solve'][-1][0]} already took >= {SOLVE_LIMIT_S} s"
    elif pred_solve is not None and pred_solve > SOLVE_LIMIT_S:
        reason = f"predicted solve {pred_solve:.0f} s > {SOLVE_LIMIT_S:.0f} s"
    elif pred_build is not None and pred_build > args.build_budget:
        reason = (f"predicted build {pred_build:.0f} s > build budget {args.build_budget:.0f} s"
                  f" (--full raises it)")
    elif (pred_build is None and N > CENTRALIZED_UNPREDICTED_MAX_N
          and math.isfinite(args.build_budget)):
        reason = (f"no smaller N was built in this run to predict its build time from, and "
                  f"without a prediction only N <= {CENTRALIZED_UNPREDICTED_MAX_N} is built "
                  f"(its build time grows steeply with N; --full builds it)")
    return reason, pred_build, pred_solve


def bench_chain_n(N, args, pool, client, state):
    s = oc.ChainSetup(N)
    rec = {"N": N, "loadavg": os.getloadavg()}
    log(f"N={N}: Assumptions 2-3")
    t = time.perf_counter()
    ch = cl.assumption_checks(s)
    rec["assumptions"] = {
        "seconds": time.perf_counter() - t,
        "assumption2_holds": ch["assumption2"]["holds"],
        "max_real_eig_Ac": ch["assumption2"]["max_real_eig_Ac"],
        "Ac_lyapunov_bound": ch["assumption2"]["Ac_lyapunov_bound"],
        "max_real_eig_Ad": ch["assumption2"]["max_real_eig_Ad"],
        "assumption3_Qhat": ch["assumption3"]["Qhat"]["max_eig"],
        "assumption3_Q": ch["assumption3"]["Q"]["max_eig"],
        "assumption3_holds": ch["assumption3"]["Qhat"]["holds"],
        "agent_blocks": [b["count"] for b in ch["assumption2"]["blocks"]],
        "terminal_radius": ch["terminal_radius"]}
    # -- centralized, in a process of its own -------------------------------------------------
    reason, pred_build, pred_solve = centralized_skip_reason(N, args, state)
    if reason is None:
        n_up = args.cen_updates if N < 100 else 3
        log(f"N={N}: centralized problem ({27 * N} variables): build and {n_up} updates, in a "
            f"separate process")
        with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as one:
            rec["centralized"] = one.submit(_centralized_job, N, n_up).result()
        c = rec["centralized"]
        log(f"N={N}: centralized: built in {c['build_s']:.1f} s, warm solve "
            f"{c['warm_solve_wall_s']['median']:.2f} s, process peak "
            f"{c['process_peak_rss_mb']:.0f} MB")
        state["cen_build"].append((N, c["build_s"]))
        state["cen_solve"].append((N, c["warm_solve_wall_s"]["median"]))
    else:
        rec["centralized"] = {"skipped": reason, "predicted_build_s": pred_build,
                              "predicted_solve_s": pred_solve}
        log(f"N={N}: centralized skipped: {reason}")
    # -- distributed --------------------------------------------------------------------------
    rss = {"main_at_start": reset_peak_rss()}
    if pool is not None:
        on_each_worker(pool, reset_peak_rss)
    if client is not None:
        client.run(reset_peak_rss)
    main_peak = 0.0
    t = time.perf_counter()
    tasks, ctrl0 = warm_up_tasks(s, pool)  # payloads as the workers receive them
    rec["agent_types"] = len(tasks)
    rec["initial"] = {"kind": "saturated_terminal_plan (saturated terminal controllers)",
                      "seconds": time.perf_counter() - t,
                      "max_terminal_norm": float(np.max(ctrl0.initial_terminal_norms)),
                      "terminal_radius": ctrl0.coupled.agents[0].terminal.radius,
                      "reaches_terminal_sets": bool(np.all(
                          ctrl0.initial_terminal_norms
                          <= ctrl0.coupled.agents[0].terminal.radius))}
    plan = ctrl0.initial_plan  # computed once: every run below starts from it
    del ctrl0
    wall, solves = _warm_agents(tasks)
    rec["agent_build_s"] = wall - solves  # build + feasible pair of one agent per type
    labels = [f"{t.kind}/hip={int(t.reads_hip)}/nbrs={t.n_knee_neighbours}"
              for t in oc.agent_types(s, oc.coupling_graph(N, s.params, s.coupling))]
    execs = (["in_process"] + (["process_pool_2"] if pool is not None else [])
             + (["dask_localcluster_2"] if client is not None else []))
    runs = {}
    for name in execs:
        if name == "process_pool_2":
            on_each_worker(pool, _warm_agents, tasks)  # every worker builds each type once
            ex = pool
        elif name == "dask_localcluster_2":
            client.run(_warm_agents, tasks)
            ex = client.get_executor(pure=False)
        else:
            ex = None  # the default, ntgpy.distributed.InProcessExecutor
        # small N: repeat the (identical) update in-process so the per-agent statistics rest on
        # at least ~30 solves
        reps = max(1, math.ceil(30 / N)) if name == "in_process" else 1
        log(f"N={N}: one distributed update, {name}" + (f" (x{reps})" if reps > 1 else ""))
        reset_peak_rss()
        ctrl = TimedUpdates(cr.distributed_rhc(s, initial=plan, executor=ex))
        t = time.perf_counter()
        out = [run(ctrl, oc.plant_z(s), s.z0(), n_updates=2, options=QUIET)
               for _ in range(reps)]
        total = (time.perf_counter() - t) / reps
        walls = ctrl.solve_walls()
        runs[name] = dict(_agent_records(out, labels), update_wall_s=float(np.median(walls)),
                          update_wall_s_all=walls, run_wall_s=total,
                          main_peak_rss_mb=peak_rss_mb())
        main_peak = max(main_peak, runs[name]["main_peak_rss_mb"])
        del out, ctrl
        log(f"N={N}: {name}: update {runs[name]['update_wall_s']:.2f} s (run {total:.1f} s), "
            f"agent median {runs[name]['solve_wall_s']['median'] * 1e3:.1f} ms, main peak "
            f"{runs[name]['main_peak_rss_mb']:.0f} MB")
    del plan
    rec["distributed"] = runs
    ip = runs["in_process"]
    rec["agent_task_wall_s"] = ip["update_wall_s"] / N  # solve + feasible pair + overhead
    rec["ideal_2_workers_s"] = N * ip["solve_wall_s"]["median"] / 2
    if "warm_solve_wall_s" in rec["centralized"]:
        rec["ratio_centralized_to_agent"] = (rec["centralized"]["warm_solve_wall_s"]["median"]
                                             / ip["solve_wall_s"]["median"])
        rec["ratio_centralized_to_agent_cpu"] = (
            rec["centralized"]["warm_solve_cpu_s"]["median"] / ip["solve_cpu_s"]["median"])
    rss["main"] = max(main_peak, peak_rss_mb())
    if pool is not None:
        rss["pool_workers"] = max(on_each_worker(pool, peak_rss_mb))
    if client is not None:
        rss["dask_workers"] = max(client.run(peak_rss_mb).values())
    if "process_peak_rss_mb" in rec["centralized"]:
        rss["centralized_process"] = rec["centralized"]["process_peak_rss_mb"]
    rec["maxrss_mb"] = rss
    # the next N's agents differ (the terminal radius shrinks with N): free this N's
    _clear_worker_cache()
    if pool is not None:
        on_each_worker(pool, _clear_worker_cache)
    if client is not None:
        client.run(_clear_worker_cache)
    return rec


def start_dask():
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        return None, None
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return cluster, Client(cluster)


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------
def targets(results):
    ch = {r["N"]: r for r in results["chain"]}
    out = []

    def add(name, value, limit, ok, note=""):
        out.append({"target": name, "measured": value, "limit": limit,
                    "met": None if ok is None else bool(ok), "note": note})

    Ns = sorted(ch)
    n_hi, n_lo = Ns[-1], Ns[0]
    a_lo = ch[n_lo]["distributed"]["in_process"]["solve_wall_s"]["median"]
    a_hi = ch[n_hi]["distributed"]["in_process"]["solve_wall_s"]["median"]
    add(f"per-agent solve N={n_hi} / N={n_lo} (median, wall)", a_hi / a_lo, "<= 1.3",
        a_hi / a_lo <= 1.3)
    if 30 in ch and "ratio_centralized_to_agent" in ch[30]:
        v = ch[30]["ratio_centralized_to_agent"]
        add("centralized / agent, IPOPT, N=30 (median wall)", v, ">= 40", v >= 40)
    else:
        add("centralized / agent, IPOPT, N=30", None, ">= 40", None, "not measured")
    p = results["paper"]
    add("centralized / slowest agent, SLSQP-FD, N=3 (CPU)", p["slsqp_fd"]["ratio_cpu"],
        ">= 10", p["slsqp_fd"]["ratio_cpu"] >= 10)
    cb = p["callbacks_centralized"]["cpu_s"] * 1e3
    add("NLP callbacks per IPOPT iteration, 81 variables (ms CPU)", cb, "< 0.3", cb < 0.3)
    cas = p.get("casadi", {})
    if "centralized" in cas:
        v = cas["centralized"]["ratio_wall_s"]
        add("ntgpy / CasADi+IPOPT, centralized (median wall)", v, "<= 1.0", v <= 1.0)
        v = cas["agent_ratio_wall_s"]
        add("ntgpy / CasADi+IPOPT, agent (median wall)", v, "<= 1.2", v <= 1.2)
    else:
        add("ntgpy / CasADi+IPOPT", None, "<= 1.0 / 1.2", None, cas.get("skipped", ""))
    dk = ch[n_hi]["distributed"].get("dask_localcluster_2")
    if dk is not None:
        lim = 1.3 * ch[n_hi]["ideal_2_workers_s"]
        add(f"dask 2 workers, one update, N={n_hi} (s)", dk["update_wall_s"],
            f"<= 1.3 x N x agent / 2 = {lim:.1f} s", dk["update_wall_s"] <= lim)
    mem = ch[n_hi]["maxrss_mb"]["main"]
    add(f"peak RSS of the driving process, distributed, N={n_hi} (MB)", mem,
        "<= 1000 at N=1000 (issue 13)", mem <= 1000 if n_hi == 1000 else None,
        "" if n_hi == 1000 else "the target is at N=1000")
    return out


def _f(v, scale=1.0, fmt="{:.1f}"):
    return "—" if v is None else fmt.format(v * scale)


def table_rows(results):
    rows = []
    for r in results["chain"]:
        c = r["centralized"]
        d = r["distributed"]
        ip = d["in_process"]
        cen = (_f(c["warm_solve_wall_s"]["median"], 1e3) if "warm_solve_wall_s" in c
               else "skipped")
        rows.append([
            str(r["N"]), cen, _f(ip["solve_wall_s"]["median"], 1e3),
            _f(ip["solve_wall_s"]["max"], 1e3), _f(ip["iterations"]["median"], 1, "{:.0f}"),
            _f(ip["wall_per_iteration_s"]["median"], 1e3, "{:.2f}"),
            _f(r.get("ratio_centralized_to_agent"), 1, "{:.1f}"),
            _f(ip["update_wall_s"], 1, "{:.2f}"),
            _f(d.get("process_pool_2", {}).get("update_wall_s"), 1, "{:.2f}"),
            _f(d.get("dask_localcluster_2", {}).get("update_wall_s"), 1, "{:.2f}"),
            _f(r["ideal_2_workers_s"], 1, "{:.2f}"),
            _f(r["maxrss_mb"]["main"], 1, "{:.0f}")])
    return rows


HEAD = ["N", "centralized warm solve (ms)", "agent solve median (ms)", "agent max (ms)",
        "agent IPOPT iter.", "agent ms / iter.", "centralized / agent", "update in-process (s)",
        "update 2-proc pool (s)", "update dask 2 workers (s)", "N x agent / 2 (s)",
        "peak RSS main (MB)"]


def markdown_table(head, rows):
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def print_table(head, rows):
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(w[i]) for i, h in enumerate(head)))
    for r in rows:
        print("  ".join(v.rjust(w[i]) for i, v in enumerate(r)))


def paper_rows(p):
    rows = []
    for name, label in (("ipopt", "ntgpy + IPOPT (exact derivatives)"),
                        ("slsqp_fd", "ntgpy + scipy SLSQP (finite differences)")):
        d = p[name]
        rows.append([label, _f(d["centralized"]["cpu_s"], 1e3),
                     _f(max(a["cpu_s"] for a in d["agents"]), 1e3),
                     _f(d["ratio_cpu"], 1, "{:.1f}"),
                     str(int(np.median(d["centralized"]["iterations"]))),
                     str(int(np.median([np.median(a["iterations"]) for a in d["agents"]])))])
    cas = p.get("casadi", {})
    if "centralized" in cas:
        c = cas["centralized"]
        ag = cas["agents"]
        rows.append(["CasADi + IPOPT (identical NLP)", _f(c["casadi"]["cpu_s"]["median"], 1e3),
                     _f(max(a["casadi"]["cpu_s"]["median"] for a in ag), 1e3),
                     _f(c["casadi"]["cpu_s"]["median"]
                        / max(a["casadi"]["cpu_s"]["median"] for a in ag), 1, "{:.1f}"),
                     str(int(np.median(c["casadi"]["iterations"]))),
                     str(int(np.median([np.median(a["casadi"]["iterations"]) for a in ag])))])
    rows.append(["paper: MATLAB fmincon (gradients not stated), cputime", "—", "—",
                 "43–58 (mean 50)",
                 "—", "—"])
    return rows


PAPER_HEAD = ["solver (N = 3: 81 / 27 variables)", "centralized solve (ms CPU)",
              "slowest agent (ms CPU)", "centralized / agent", "IPOPT/SLSQP iter. centr.",
              "iter. agent"]


def write_readme(results, path):
    m = results["machine"]
    p = results["paper"]
    lines = ["<!-- generated by bench/run.py (make bench); do not edit by hand -->",
             "## Performance", "",
             f"Measured by `bench/run.py` (`make bench`) on {results['date']}: {m['cpu']}, "
             f"{m['cores']} cores, "
             f"{m['platform']}; Python {m['python']}, numpy {m['numpy']}, Ipopt {m['ipopt']} "
             f"(cyipopt {m['cyipopt']}), casadi {m['casadi']}, dask {m['dask']}. BLAS on one "
             f"thread (threadpoolctl, `OPENBLAS_NUM_THREADS=1`). The machine is shared: load "
             f"average {m['loadavg_start'][0]:.1f} at the start, "
             f"{m['loadavg_end'][0]:.1f} at the end (2 cores), so wall times carry noise; "
             f"CPU times less so. Medians over repeated solves unless stated."
             + (" Run with `--quick` (fewer repeats)." if results["settings"]["quick"] else "")
             + ("" if tuple(results["settings"]["N"]) == N_LIST else
                " A reduced run: chain N = " + ", ".join(map(str, results["settings"]["N"]))
                + " only (`make bench` runs N = " + ", ".join(map(str, N_LIST)) + ")."), "",
             "### The paper's problems (Fig. 4: centralized / agent)", "",
             markdown_table(PAPER_HEAD, paper_rows(p)), ""]
    cb = p["callbacks_centralized"]
    lines.append(
        f"NLP callbacks per IPOPT iteration (objective, constraints, gradient, Jacobian, "
        f"Hessian at a new point), 81-variable problem: {cb['cpu_s'] * 1e3:.3f} ms CPU "
        f"({cb['wall_s'] * 1e3:.3f} ms wall); 27-variable agent problem: "
        f"{p['callbacks_agent']['cpu_s'] * 1e3:.3f} ms CPU. A whole IPOPT iteration of the "
        f"centralized problem takes {p['ipopt_centralized_per_iteration_s'] * 1e3:.2f} ms.")
    cas = p.get("casadi", {})
    if "centralized" in cas:
        c = cas["centralized"]
        dev = max(x["identical_nlp"]["max_rel_objective_difference"]
                  for x in [c] + cas["agents"])
        lines += ["", "### ntgpy against CasADi + IPOPT on the identical NLP", "",
                  "Same collocation matrices, timepts, trapezoid weights, constraints, bounds, "
                  f"warm start and IPOPT options (objectives agree to {dev:.1e} relative); the "
                  "two tools solve in turn, so the ratio compares like with like. The last two "
                  "columns are IPOPT's own timing statistics (one extra solve each, CPU): "
                  "function evaluations (the NLP callbacks as IPOPT sees them) and the search "
                  "direction (MUMPS linear algebra), ntgpy / CasADi.", ""]
        rows = []
        for lab, x in [("centralized (81 var.)", c)] + [
                (f"agent {i + 1} (27 var.)", a) for i, a in enumerate(cas["agents"])]:
            t = x.get("ipopt_timing_statistics_cpu_s", {})

            def part(key, t=t):
                try:
                    return (f"{1e3 * t['ntgpy'][key]:.0f} / {1e3 * t['casadi'][key]:.0f} ms")
                except (KeyError, TypeError):
                    return "—"

            rows.append([lab, _f(x["ntgpy"]["wall_s"]["median"], 1e3),
                         _f(x["casadi"]["wall_s"]["median"], 1e3),
                         _f(x["ratio_wall_s"], 1, "{:.2f}"), _f(x["ratio_cpu_s"], 1, "{:.2f}"),
                         f"{int(np.median(x['ntgpy']['iterations']))} / "
                         f"{int(np.median(x['casadi']['iterations']))}",
                         part("function_evaluations"), part("search_direction")])
        lines += [markdown_table(["problem", "ntgpy (ms wall)", "CasADi (ms wall)",
                                  "ntgpy / CasADi (wall)", "(CPU)", "iterations",
                                  "function evaluations", "search direction"], rows), "",
                  f"ntgpy runs cyipopt-wheels' Ipopt {m['ipopt']}; CasADi its own Ipopt "
                  f"{m.get('casadi_ipopt') or '?'}; both with MUMPS."]
    lines += ["", "### Chain of N oscillators (`ntgpy.models.oscillator_chain`), IPOPT", "",
              markdown_table(HEAD, table_rows(results)), "",
              "Agent solves in-process, one at a time (wall); centralized: median of the "
              "warm-started updates of a short closed loop; \"update\": wall time of one "
              "distributed update (`DistributedRHC.update`: the assumed trajectories, all agents' "
              "feasible trajectories and Problem 1 solves); "
              "N x agent / 2 is the ideal 2-worker time from the median agent solve. All chain "
              "runs start from `ntgpy.distributed.saturated_terminal_plan` (the coupled plant "
              "under the saturated terminal laws). Peak RSS main: the driving process "
              "during the N's distributed updates (reset per N); the centralized problem is "
              "built and run in a separate process. The terminal sets Ω_i(ε/2) shrink as "
              "ε/(2√N): radius "
              + ", ".join(f"{r['assumptions']['terminal_radius']:.4f} (N={r['N']})"
                          for r in results["chain"]) + ".", ""]
    lo, hi = results["chain"][0], results["chain"][-1]
    bt_lo = lo["distributed"]["in_process"]["by_type"]
    bt_hi = hi["distributed"]["in_process"]["by_type"]
    common = [k for k in bt_hi if k in bt_lo]
    if common and lo is not hi:
        lines += ["Per agent type (median solve, median IPOPT iterations), N="
                  f"{lo['N']} → N={hi['N']}: " + "; ".join(
                      f"{k}: {bt_lo[k]['solve_wall_s_median'] * 1e3:.0f} → "
                      f"{bt_hi[k]['solve_wall_s_median'] * 1e3:.0f} ms "
                      f"({bt_lo[k]['iterations_median']:.0f} → {bt_hi[k]['iterations_median']:.0f}"
                      " iter.)" for k in common) + ".", ""]
    skipped = [f"N={r['N']}: {r['centralized']['skipped']}" for r in results["chain"]
               if "skipped" in r["centralized"]]
    if skipped:
        lines += ["Centralized problem skipped at " + "; ".join(skipped) + ".", ""]
    lines += ["### Targets", "", markdown_table(
        ["target", "measured", "limit", "met"],
        [[t["target"], _f(t["measured"], 1, "{:.2f}"), t["limit"],
          {True: "yes", False: "**no**", None: "—"}[t["met"]]] for t in results["targets"]]),
        ""]
    lines.append(f"Full numbers: `bench/results.json`; plot: `figures/scaling.png`. The whole "
                 f"benchmark took {results['wall_s'] / 60:.1f} min.")
    path.write_text("\n".join(lines) + "\n")


def plot_scaling(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ch = results["chain"]
    N = np.array([r["N"] for r in ch], dtype=float)
    fig, ax = plt.subplots(figsize=(7.5, 5), constrained_layout=True)
    cen = [(r["N"], r["centralized"]["warm_solve_wall_s"]["median"]) for r in ch
           if "warm_solve_wall_s" in r["centralized"]]
    if cen:
        ax.plot(*zip(*cen), "ks-", label="centralized solve (warm, median)")
    ip = [r["distributed"]["in_process"] for r in ch]
    ax.plot(N, [d["solve_wall_s"]["median"] for d in ip], "o-", color="C0",
            label="agent solve (median)")
    ax.plot(N, [d["solve_wall_s"]["max"] for d in ip], "o:", color="C0", label="agent solve (max)")
    for key, c, lab in (("in_process", "C1", "one update, in-process"),
                        ("process_pool_2", "C2", "one update, 2-process pool"),
                        ("dask_localcluster_2", "C3", "one update, dask LocalCluster (2)")):
        pts = [(r["N"], r["distributed"][key]["update_wall_s"]) for r in ch
               if key in r["distributed"]]
        if pts:
            ax.plot(*zip(*pts), "^-", color=c, label=lab)
    ax.plot(N, [r["ideal_2_workers_s"] for r in ch], "--", color="0.5",
            label="N x agent median / 2")
    ax.set(xscale="log", yscale="log", xlabel="number of agents N",
           ylabel="wall time (s)", title="Chain of N coupled oscillators: time vs N (IPOPT)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description="ntgpy benchmarks (make bench)")
    ap.add_argument("--quick", action="store_true", help="N = 3, 10, 30 and fewer repeats")
    ap.add_argument("--full", action="store_true",
                    help="no build budget for the centralized problem (slow)")
    ap.add_argument("--n", type=int, nargs="*", help="chain sizes (default 3 ... 1000)")
    ap.add_argument("--build-budget", type=float, default=240.0,
                    help="skip the centralized problem when its predicted build time exceeds "
                         "this (s; default 240)")
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--from-json", action="store_true",
                    help="measure nothing: regenerate the targets, bench/README_performance.md "
                         "and figures/scaling.png from bench/results.json")
    ap.add_argument("--paper-only", action="store_true",
                    help="only the paper's problems (N = 3), no chain (for development)")
    ap.add_argument("--centralized-only", action="store_true",
                    help="only the centralized problem at each --n, whatever its predicted time "
                         "(N = 300 and 1000 take 5-20 min each); writes "
                         "bench/centralized_large.json")
    args = ap.parse_args(argv)
    if args.full:
        args.build_budget = float("inf")
    args.repeats = 3 if args.quick else 7
    args.slsqp_repeats = 1 if args.quick else 2
    args.cb_points = 300 if args.quick else 1000
    args.cen_updates = 4
    Ns = tuple(args.n) if args.n else (N_QUICK if args.quick else N_LIST)
    warnings.filterwarnings("ignore")
    t_start = time.perf_counter()
    results = {"generated_by": "bench/run.py",
               "date": datetime.datetime.now().isoformat(timespec="seconds"),
               "machine": machine_info(),
               "settings": {"quick": args.quick, "full": args.full, "N": Ns,
                            "build_budget_s": args.build_budget, "repeats": args.repeats,
                            "slsqp_repeats": args.slsqp_repeats, "ipopt_options": IPOPT_OPTIONS,
                            "solve_limit_s": SOLVE_LIMIT_S,
                            "centralized_unpredicted_max_n": CENTRALIZED_UNPREDICTED_MAX_N}}
    if args.from_json:
        results = json.loads((BENCH / "results.json").read_text())
        results["targets"] = targets(results)
        (BENCH / "results.json").write_text(json.dumps(jsonable(results), indent=1) + "\n")
        report(results)
        return
    if args.paper_only:
        with threadpool_limits(limits=1):
            paper = bench_paper(args)
        print(json.dumps(jsonable(paper), indent=1))
        print()
        print_table(PAPER_HEAD, paper_rows(paper))
        return
    if args.centralized_only:
        centralized_only(Ns, results, t_start)
        return
    pool = start_pool()
    with threadpool_limits(limits=1):
        results["paper"] = bench_paper(args)
        cluster, client = (None, None) if args.no_dask else start_dask()
        try:
            state = {"cen_build": [], "cen_solve": []}
            results["chain"] = [bench_chain_n(N, args, pool, client, state) for N in Ns]
        finally:
            if client is not None:
                client.close()
                cluster.close()
            pool.shutdown(wait=True)
        results["blas"] = [{k: v for k, v in lib.items()
                            if k in ("internal_api", "num_threads", "version", "filepath")}
                           for lib in threadpool_info()]
    results["machine"]["loadavg_end"] = os.getloadavg()
    results["targets"] = targets(results)
    results["wall_s"] = time.perf_counter() - t_start
    (BENCH / "results.json").write_text(json.dumps(jsonable(results), indent=1) + "\n")
    report(results)


def centralized_only(Ns, results, t_start):
    """The centralized problem at each N (build, one cold and two warm IPOPT solves, each N in a
    process of its own), beside the agents' IPOPT solves of the same N in bench/results.json
    (another run: its load is quoted with it), written to bench/centralized_large.json."""
    try:
        agents = {r["N"]: r for r in json.loads((BENCH / "results.json").read_text())["chain"]}
    except (OSError, KeyError, ValueError):
        agents = {}
    results["chain"] = []
    for N in Ns:
        log(f"N={N}: centralized problem ({27 * N} variables), in a separate process")
        load = os.getloadavg()
        with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as one:
            cen = one.submit(_centralized_job, N, 3).result()
        rec = {"N": N, "loadavg": load, "loadavg_end": os.getloadavg(), "centralized": cen}
        a = agents.get(N, {}).get("distributed", {}).get("in_process")
        if a:
            rec["agent_ipopt_from_results_json"] = {
                "solve_wall_s_median": a["solve_wall_s"]["median"],
                "solve_cpu_s_median": a["solve_cpu_s"]["median"],
                "loadavg": agents[N].get("loadavg")}
            rec["ratio_centralized_to_agent"] = (cen["warm_solve_wall_s"]["median"]
                                                 / a["solve_wall_s"]["median"])
            rec["ratio_centralized_to_agent_cpu"] = (cen["warm_solve_cpu_s"]["median"]
                                                     / a["solve_cpu_s"]["median"])
        log(f"N={N}: built in {cen['build_s']:.1f} s, cold solve {cen['cold_solve_wall_s']:.1f} s, "
            f"warm {cen['warm_solve_wall_s']['median']:.1f} s wall / "
            f"{cen['warm_solve_cpu_s']['median']:.1f} s CPU, ratio to an agent (CPU) "
            f"{rec.get('ratio_centralized_to_agent_cpu', float('nan')):.0f}")
        results["chain"].append(rec)
    results["wall_s"] = time.perf_counter() - t_start
    (BENCH / "centralized_large.json").write_text(json.dumps(jsonable(results), indent=1) + "\n")


def report(results):
    """Plot, performance section and the printed tables, from a results dict."""
    FIGURES.mkdir(parents=True, exist_ok=True)
    plot_scaling(results, FIGURES / "scaling.png")
    write_readme(results, BENCH / "README_performance.md")
    print()
    print_table(PAPER_HEAD, paper_rows(results["paper"]))
    print()
    print_table(HEAD, table_rows(results))
    print()
    for t in results["targets"]:
        met = {True: "met", False: "MISSED", None: "n/a"}[t["met"]]
        print(f"  {met:7s} {t['target']}: {_f(t['measured'], 1, '{:.2f}')} ({t['limit']}) "
              f"{t['note']}")
    print(f"\nbench: {results['wall_s']:.0f} s; wrote bench/results.json, "
          f"bench/README_performance.md, figures/scaling.png")


if __name__ == "__main__":
    main()
