"""SQP and real-time iteration against ntgpy+IPOPT on the paper's captured NLPs (issue 14).

Captures the updates of a Fig. 2 run (centralized RHC, 67 updates) and a Fig. 3 run
(Algorithm 1, 3 agents x 67 updates) with IPOPT, then solves every captured instance, in one
run and interleaved, with ntgpy+IPOPT (warm start as in the runs), converged SQP and one
SQP step (RTI, also split by :class:`ntgpy.solvers.RealTimeIteration` into preparation and
feedback), each from the same guess and multipliers; min of ``--repeat`` per instance,
medians over instances; BLAS pinned to one thread. Then the Fig. 2 and Fig. 3 closed loops
with IPOPT (the figures'),
converged SQP and RTI: largest |θ| difference to IPOPT's, closed-loop costs, run wall time;
and the Fig. 3 run with the theory's tiny a, b (failed agent solves, IPOPT and SQP).
Writes ``bench/sqp.json``.

    python bench/sqp.py [--repeat 3] [--updates 67]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS (threadpoolctl pins it again)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ntgpy  # noqa: E402
from ntgpy.rhc import WARM_START_IPOPT_OPTIONS  # noqa: E402
from ntgpy.solvers import RealTimeIteration, SQPOptions  # noqa: E402
from paper_instances import (SQPSolver, capture, closed_loop, initial_plan,  # noqa: E402
                             theory_ab_failures)

TARGETS = {"agent": {"sqp_ms": 1.0, "speedup": 15.0, "rti_ms": 0.5},
           "centralized": {"sqp_ms": 5.0, "speedup": 6.0}}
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
                         callbacks_s=res.info.get("callbacks_s"), qp_s=res.info.get("qp_s"))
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
                 "n_success": sum(r["sqp"]["success"] for r in rows)},
         "rti": {"median_ms": 1e3 * med("rti", "backend_s"),
                 "median_call_ms": 1e3 * med("rti", "call_s"),
                 "median_callbacks_ms": 1e3 * med("rti", "callbacks_s"),
                 "median_qp_ms": 1e3 * med("rti", "qp_s"),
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
    # the theory's tiny a, b of (9)-(10): IPOPT finds many agent problems infeasible
    out["theory_ab"] = {}
    for name, solver in (("ipopt", None), ("sqp", SQPSolver())):
        failed, total, status = theory_ab_failures(solver, init)
        out["theory_ab"][name] = {"failed_agent_solves": failed, "agent_solves": total,
                                  "status_counts": status}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--updates", type=int, default=67)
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
    out = {"description": __doc__.splitlines()[0], "repeat": a.repeat, "updates": a.updates,
           "capture_s": t_capture, "load_avg_start": load0,
           "ncpu": os.cpu_count(),
           "results": {k: summarise(v, k) for k, v in rows.items()}}
    out["closed_loops"] = loops
    out["load_avg_end"] = os.getloadavg()
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("results", "closed_loops")}, indent=1))


if __name__ == "__main__":
    main()
