"""SQP and real-time iteration against ntgpy+IPOPT on the paper's captured NLPs (issue 14).

Captures the updates of a Fig. 2 run (centralized RHC, 67 updates) and a Fig. 3 run
(Algorithm 1, 3 agents x 67 updates) with IPOPT, then solves every captured instance, in one
run and interleaved, with ntgpy+IPOPT (warm start as in the runs), converged SQP and one
SQP step (RTI, also split by :class:`ntgpy.solvers.RealTimeIteration` into preparation and
feedback), each from the same guess and multipliers; min of ``--repeat`` per instance,
medians over instances; BLAS pinned to one thread. Then the Fig. 2 and Fig. 3 closed loops
with IPOPT (the figures'),
converged SQP and RTI: largest |θ| difference to IPOPT's, closed-loop costs, run wall time;
the Fig. 3 run with the theory's tiny a, b (failed agent solves and the closed loop, IPOPT
and SQP); and the whole Fig. 3 run (67 updates, three agents, plant included) with
``DistributedOptions(solver="sqp")`` beside IPOPT's, ``--runs`` of each interleaved (medians,
ratio), with a cProfile of one SQP run (where its time goes). Writes ``bench/sqp.json``.

    python bench/sqp.py [--repeat 3] [--updates 67] [--runs 5]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS (threadpoolctl pins it again)

import argparse  # noqa: E402
import cProfile  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ntgpy  # noqa: E402
from ntgpy.closed_loop import closed_loop_cost  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_linear as cl  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.rhc import WARM_START_IPOPT_OPTIONS  # noqa: E402
from ntgpy.solvers import RealTimeIteration, SQPOptions  # noqa: E402
from paper_instances import SQPSolver, capture, closed_loop, initial_plan  # noqa: E402

TARGETS = {"agent": {"sqp_ms": 1.0, "speedup": 15.0, "rti_ms": 0.5},
           "centralized": {"sqp_ms": 5.0, "speedup": 6.0},
           "fig3_run_s": 1.0, "closed_loop_theta_rad": 1e-6, "rti_cost_rel": 1e-3}
RTI = SQPOptions(fixed_iterations=1)


def _time(fn, repeat):
    best, res = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, res = dt, r
    return best, res


def run_instance(inst, repeat):
    kw = dict(params=inst.params, bounds=inst.bounds, multipliers=inst.multipliers)
    out = {}
    for name, extra in (("ipopt", dict(options=dict(WARM_START_IPOPT_OPTIONS))),
                        ("sqp", dict(solver="sqp")),
                        ("rti", dict(solver="sqp", options=RTI, feasibility_tol=1e-4))):
        call, res = _time(lambda: ntgpy.solve(inst.problem, inst.guess, **kw, **extra), repeat)
        if name == "rti":
            rti_coefs = res.coefs
        out[name] = dict(call_s=call, backend_s=res.solve_wall_s, success=bool(res.success),
                         iterations=res.iterations, cost=res.cost,
                         max_violation=res.max_violation,
                         kkt=None if res.kkt is None else res.kkt.max(),
                         callbacks_s=res.info.get("callbacks_s"), qp_s=res.info.get("qp_s"),
                         daqp_calls=res.info.get("daqp_calls"))
    def prepared():
        rti = RealTimeIteration(inst.problem, inst.guess, measured="x0", params=inst.params,
                                bounds=inst.bounds, multipliers=inst.multipliers,
                                feasibility_tol=1e-4)
        return rti.feedback(inst.bounds["x0"][0])

    call, res = _time(prepared, repeat)
    out["rti_split"] = dict(call_s=call, preparation_s=res.info["preparation_s"],
                            feedback_s=res.info["feedback_s"], success=bool(res.success),
                            step_diff=float(np.max(np.abs(res.coefs - rti_coefs))))
    return out


def summarise(rows, kind):
    def med(b, key, q=50):
        vals = [r[b][key] for r in rows if r[b]["success"] or b == "rti"]
        return float(np.percentile(vals, q)) if vals else None

    def spread(b):  # the transient's first updates are the hard instances: p90 and max too
        return {"p90_ms": 1e3 * med(b, "backend_s", 90), "max_ms": 1e3 * med(b, "backend_s", 100),
                "max_iterations": med(b, "iterations", 100)}

    ip, sq = med("ipopt", "backend_s"), med("sqp", "backend_s")
    rel = [abs(r["sqp"]["cost"] - r["ipopt"]["cost"]) / abs(r["ipopt"]["cost"]) for r in rows
           if r["sqp"]["success"] and r["ipopt"]["success"]]
    rti_rel = [(r["rti"]["cost"] - r["sqp"]["cost"]) / abs(r["sqp"]["cost"]) for r in rows
               if r["sqp"]["success"]]
    s = {"instances": len(rows),
         "ipopt": {"median_ms": 1e3 * ip, "median_call_ms": 1e3 * med("ipopt", "call_s"),
                   "median_iterations": med("ipopt", "iterations"),
                   "n_success": sum(r["ipopt"]["success"] for r in rows)},
         "sqp": {"median_ms": 1e3 * sq, "median_call_ms": 1e3 * med("sqp", "call_s"),
                 "median_iterations": med("sqp", "iterations"),
                 "median_callbacks_ms": 1e3 * med("sqp", "callbacks_s"),
                 "median_qp_ms": 1e3 * med("sqp", "qp_s"),
                 "median_daqp_calls": med("sqp", "daqp_calls"),
                 "n_success": sum(r["sqp"]["success"] for r in rows)},
         "rti": {"median_ms": 1e3 * med("rti", "backend_s"),
                 "median_call_ms": 1e3 * med("rti", "call_s"),
                 "median_callbacks_ms": 1e3 * med("rti", "callbacks_s"),
                 "median_qp_ms": 1e3 * med("rti", "qp_s"),
                 "median_daqp_calls": med("rti", "daqp_calls"),
                 "max_violation": max(r["rti"]["max_violation"] for r in rows),
                 "median_kkt": med("rti", "kkt"),
                 "n_success_feasibility_tol_1e-4": sum(r["rti"]["success"] for r in rows),
                 "cost_vs_converged_max_rel": float(np.max(np.abs(rti_rel))) if rti_rel else None},
         "speedup_sqp_vs_ipopt": ip / sq,
         "objective_rel_diff_max": float(np.max(rel)) if rel else None}
    t = TARGETS[kind]
    for b in ("ipopt", "sqp", "rti"):
        s[b].update(spread(b))
    split = [r["rti_split"] for r in rows]
    s["rti_prepared"] = {
        "median_preparation_ms": 1e3 * float(np.median([r["preparation_s"] for r in split])),
        "median_feedback_ms": 1e3 * float(np.median([r["feedback_s"] for r in split])),
        "max_feedback_ms": 1e3 * float(np.max([r["feedback_s"] for r in split])),
        "median_call_ms": 1e3 * float(np.median([r["call_s"] for r in split])),
        "n_success": sum(r["success"] for r in split),
        "max_step_diff_vs_one_step_sqp": max(r["step_diff"] for r in split)}
    s["targets"] = {"sqp_ms": t["sqp_ms"], "sqp_ms_met": s["sqp"]["median_ms"] <= t["sqp_ms"],
                    "speedup": t["speedup"],
                    "speedup_met": s["speedup_sqp_vs_ipopt"] >= t["speedup"],
                    "objective_1e-6_met": s["objective_rel_diff_max"] is not None
                    and s["objective_rel_diff_max"] <= 1e-6}
    if "rti_ms" in t:
        s["targets"].update(rti_ms=t["rti_ms"], rti_ms_met=s["rti"]["median_ms"] <= t["rti_ms"])
    return s


def closed_loops():
    """The Figs. 2-3 closed loops with IPOPT, converged SQP and RTI (feasibility_tol 1e-4:
    one step leaves nonlinear constraints violated by up to ~1e-5)."""
    out = {}
    init = initial_plan()
    for kind in ("centralized", "distributed"):
        t, th, cost, nfb, wall = closed_loop(kind, None, init)
        row = {"ipopt": {"closed_loop_cost": cost, "n_fallbacks": nfb, "wall_s": wall}}
        for name, solver in (("sqp", SQPSolver()),
                             ("rti", SQPSolver(RTI, feasibility_tol=1e-4))):
            t2, th2, c2, nfb2, w2 = closed_loop(kind, solver, init)
            row[name] = {"closed_loop_cost": c2, "n_fallbacks": nfb2, "wall_s": w2,
                         "max_abs_theta_diff_vs_ipopt_rad": float(np.max(np.abs(th2 - th))),
                         "cost_rel_diff_vs_ipopt": (c2 - cost) / cost,
                         "n_solves": len(solver.results),
                         "median_solve_ms": 1e3 * float(np.median(
                             [r.solve_wall_s for r in solver.results]))}
        row["rti"]["cost_rel_diff_vs_converged_sqp"] = \
            (row["rti"]["closed_loop_cost"] - row["sqp"]["closed_loop_cost"]) / \
            row["sqp"]["closed_loop_cost"]
        out[kind] = row
    for kind in ("centralized", "distributed"):
        row = out[kind]
        row["targets"] = {
            "sqp_theta_rad": TARGETS["closed_loop_theta_rad"],
            "sqp_theta_met": row["sqp"]["max_abs_theta_diff_vs_ipopt_rad"]
            <= TARGETS["closed_loop_theta_rad"],
            "rti_cost_rel": TARGETS["rti_cost_rel"],
            "rti_cost_met": abs(row["rti"]["cost_rel_diff_vs_converged_sqp"])
            <= TARGETS["rti_cost_rel"]}
    # the theory's tiny a, b of (9)-(10): IPOPT finds many agent problems infeasible
    out["theory_ab"] = theory_ab(init)
    return out


def _fig3(initial, solver, **options):
    """One Fig. 3 run (the paper's Algorithm 1 from the t_0 plan ``initial``)."""
    t0 = time.perf_counter()
    res = cr.run_distributed(n_updates=67, initial=initial,
                             options=DistributedOptions(solver=solver, **options))
    return res, time.perf_counter() - t0


def _theta_cost(res):
    z, u = np.asarray(res.states), np.asarray(res.inputs)
    cost = closed_loop_cost(res.time, cr.stage_costs(z, u, cl.chain_data(oc.PAPER_CHAIN)))
    return z[0::2], float(np.sum(cost))


def theory_ab(init):
    """Fig. 3 with the theory's a, b of (9)-(10), IPOPT and the built-in ``solver="sqp"``:
    failed agent solves (status counts) and the closed loops side by side."""
    a, b = cr.theory_constraint_constants()
    out, theta = {"a": a, "b": b}, {}
    for name in ("ipopt", "sqp"):
        res, call = _fig3(init, name, deviation_bound=a, consistency_bound=b)
        recs = [r for u in res.updates if u.kind == "solve" for r in u.agents]
        status, counts = np.unique([r.status for r in recs], return_counts=True)
        theta[name], cost = _theta_cost(res)
        out[name] = {"failed_agent_solves": sum(not r.success for r in recs),
                     "agent_solves": len(recs),
                     "failed_by_agent": [sum(not u.agents[i].success for u in res.updates
                                             if u.kind == "solve") for i in range(3)],
                     "status_counts": {str(k): int(c) for k, c in zip(status, counts)},
                     "closed_loop_cost": cost, "n_fallbacks": int(res.n_fallbacks),
                     "run_wall_s": float(res.wall_s)}
    out["sqp"]["max_abs_theta_diff_vs_ipopt_rad"] = float(np.max(np.abs(theta["sqp"]
                                                                        - theta["ipopt"])))
    out["sqp"]["cost_rel_diff_vs_ipopt"] = (out["sqp"]["closed_loop_cost"]
                                            - out["ipopt"]["closed_loop_cost"]) \
        / out["ipopt"]["closed_loop_cost"]
    return out


#: what the profile of a Fig. 3 run reports: (label, function name, file suffix); the
#: in-process controller steps its agents as one group (agents_step), the per-agent executors
#: one at a time (agent_step). bench/fig3_profile.py measures the phases without cProfile.
_PROFILED = (("plant integration (ntgpy.integration.integrate)", "integrate", "integration.py"),
             ("  RK23 steps (ntgpy.integration._rk23)", "_rk23", "integration.py"),
             ("  plant right-hand side", "__call__", "oscillator_chain.py"),
             ("agents' updates (Algorithm 1 step 2, agents_step)", "agents_step", "update.py"),
             ("agent updates, one at a time (agent_step)", "agent_step", "update.py"),
             ("  feasible pairs, eqs. (6)-(7)", "_feasible", "update.py"),
             ("  bounds, warm start and solve of each agent", "_solve_one", "update.py"),
             ("  solve (NLP set-up, SQP, result)", "solve", "solvers/__init__.py"),
             ("    SQP back end", "solve_sqp", "sqp.py"),
             ("    per-solve NLP set-up (problem.nlp)", "nlp", "ocp.py"),
             ("  candidates sampled on the exchange grid", "_candidates", "update.py"),
             ("  feasible pair, eqs. (6)-(7) (per agent)", "feasible_trajectory", "exchange.py"),
             ("  warm start fit", "coefs_from_flat_outputs", "ocp.py"),
             ("  prediction sampled", "sample", "trajectory.py"),
             ("assumed trajectories, eq. (4) (stacked)", "assumed_stack", "batch.py"),
             ("assumed trajectories, eq. (4)", "assumed_trajectory", "exchange.py"),
             ("interpolant constructions (cubic Hermite)", "cubic_hermite", "trajectory.py"),
             ("interpolant constructions (make_interp_spline)", "make_interp_spline",
              "_bsplines.py"))


def fig3_runs(init, runs):
    """The whole Fig. 3 run, IPOPT and SQP interleaved ``runs`` times after one warm-up
    each: the closed loop's own wall time (``ClosedLoopResult.wall_s``, what the target is
    on) and the call's (with building the controller); then a cProfile of one SQP run."""
    rows, last = {"ipopt": [], "sqp": []}, {}
    for name in rows:
        _fig3(init, name)
    for _ in range(runs):
        for name in rows:
            last[name], call = _fig3(init, name)
            rows[name].append((float(last[name].wall_s), call))
    th = {name: _theta_cost(res)[0] for name, res in last.items()}
    out = {"runs": runs,
           "max_abs_theta_diff_sqp_vs_ipopt_rad": float(np.max(np.abs(th["sqp"] - th["ipopt"]))),
           "sqp_fallbacks": int(last["sqp"].n_fallbacks)}
    for name, r in rows.items():
        w = np.array(r)
        out[name] = {"median_run_wall_s": float(np.median(w[:, 0])),
                     "min_run_wall_s": float(np.min(w[:, 0])),
                     "median_call_wall_s": float(np.median(w[:, 1])),
                     "run_wall_s": w[:, 0].tolist()}
    out["ratio_ipopt_over_sqp"] = out["ipopt"]["median_run_wall_s"] / \
        out["sqp"]["median_run_wall_s"]
    out["target_s"] = TARGETS["fig3_run_s"]
    out["target_met"] = out["sqp"]["median_run_wall_s"] <= TARGETS["fig3_run_s"]
    prof = cProfile.Profile()
    prof.enable()
    _fig3(init, "sqp")
    prof.disable()
    st = pstats.Stats(prof).stats
    total = max(v[3] for v in st.values())
    where = {"total_s": total, "note": "cProfile cumulative seconds of one SQP run (the "
             "profiler inflates Python-heavy parts)"}
    for label, fn, suffix in _PROFILED:
        hits = [(v[0], v[3]) for (f, _, name), v in st.items()
                if name == fn and f.endswith(suffix)]
        if hits:
            where[label] = {"calls": int(sum(h[0] for h in hits)),
                            "cumulative_s": float(sum(h[1] for h in hits))}
    out["sqp_profile"] = where
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--updates", type=int, default=67)
    ap.add_argument("--runs", type=int, default=5, help="whole Fig. 3 runs of each back end")
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    with threadpool_limits(limits=1):  # one BLAS thread (IPOPT's MUMPS, numpy): 2 shared cores
        t0 = time.perf_counter()
        cen, agents = capture(a.updates, a.updates)
        t_capture = time.perf_counter() - t0
        rows = {"centralized": [run_instance(i, a.repeat) for i in cen],
                "agent": [run_instance(i, a.repeat) for i in agents]}
        loops = closed_loops()
        load1 = os.getloadavg()
        fig3 = fig3_runs(initial_plan(), a.runs)
    out = {"description": __doc__.splitlines()[0], "repeat": a.repeat, "updates": a.updates,
           "capture_s": t_capture, "load_avg_start": load0,
           "ncpu": os.cpu_count(),
           "results": {k: summarise(v, k) for k, v in rows.items()}}
    out["closed_loops"] = loops
    out["fig3_run"] = {**fig3, "load_avg_start": load1, "load_avg_end": os.getloadavg()}
    out["load_avg_end"] = os.getloadavg()
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("results", "closed_loops", "fig3_run")}, indent=1))


if __name__ == "__main__":
    main()
