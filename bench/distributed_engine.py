"""Algorithm 1 on the chain of N oscillators with the agents batched on two workers (issue 14).

The chain (``ntgpy.models.chain_rhc``; N = 3 is Section V of the paper) with the SQP back end
(converged; ``rti``: one SQP step per agent and update) and, for the before/after, IPOPT.
All in one run, on this machine's two cores:

* ``per_agent``: the per-agent solve (``AgentUpdate.solve_wall_s``) and the whole per-agent
  step (feasible pair, solve, sampling: in-process update wall / N) at N = 3, 30, 300, 1000,
  in-process (one core), and their ratios to N = 3;
* ``update``: one distributed update (``DistributedRHC.update``: requests, the blocks' work,
  replies, the control segment) at N = 3 … 1000 on two Dask workers (``DaskBlocks``), against
  N × (agent solve) / 2 and N × (agent step) / 2, the agent times taken from the same updates'
  records; the slowest block's own wall on its worker and what the engine and driver add to
  it (``engine_overhead_s``, independent of the machine's load, unlike the ratios); the CPU
  share the blocks got (``blocks_cpu_over_wall``, < 1 when other processes took the cores);
  the pre-engine route (one task per agent on a 2-process pool) beside it;
* ``real_time_n``: the largest N whose median update is ≤ δ = 0.15 s (grid, then bisection);
* ``peak_rss_mb``: the driving process's peak resident memory (``ru_maxrss``), which includes
  the N = 1000 runs.

Also the round trip of one call per worker with no work: Dask actors (what ``DaskBlocks``
uses) against tasks pinned to the workers. Timed updates follow one untimed one (the first
SQP solves start without multipliers); the state at each update is the previous plans'
prediction (no plant: nominal closed loop). Medians; the load (``os.getloadavg``) before and
after. Run ``python bench/distributed_engine.py`` (``--quick`` for a smoke run); writes
``bench/distributed.json``. (Not ``bench/distributed.py``: with ``bench/`` on ``sys.path``, as
a script's own folder or a test's import of a bench module, that name would shadow Dask's
``distributed`` package.)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import ntgpy
from ntgpy.distributed import DaskBlocks, DistributedOptions
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc

OUT = Path(__file__).resolve().parent / "distributed.json"
DELTA = oc.PAPER_CHAIN.delta


def _options(solver):
    """``"rti"``: one SQP step per agent and update (real-time iteration)."""
    if solver == "rti":
        return DistributedOptions(solver="sqp", solver_options={"fixed_iterations": 1})
    return DistributedOptions(solver=solver)


def _setup(n):
    return oc.PAPER_CHAIN if n == 3 else oc.ChainSetup(n)


def _drive(ctrl, setup, n_timed):
    """Start, one untimed update, then ``n_timed`` timed ones (three times as many up to
    N = 30, one fewer from N = 300: a run stays within minutes); (update walls, agent
    records, the blocks' (wall, CPU) times per update)."""
    if setup.n_agents >= 300:
        n_timed = max(1, n_timed - 1)
    elif setup.n_agents <= 30:
        n_timed *= 3  # cheap: more samples for the medians
    z = setup.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))  # the initial plan (Assumption 4)
    walls, recs, busy = [], [], []
    for k in range(1, n_timed + 2):
        t = k * DELTA
        z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
        w0 = time.perf_counter()
        dec = ctrl.update(t, z)
        w = time.perf_counter() - w0
        ctrl.accept(dec)
        if k > 1:
            walls.append(w)
            recs.extend(dec.record.agents)
            busy.append(ctrl.block_times)
    return walls, recs, busy


def _stats(n, walls, recs):
    solve = [r.solve_wall_s for r in recs if not r.fallback]
    per_it = [r.solve_wall_s / r.iterations for r in recs if not r.fallback and r.iterations]
    return {"n": n, "update_s": float(np.median(walls)), "updates_timed": len(walls),
            "agent_solve_s": float(np.median(solve)) if solve else None,
            "agent_solve_per_iteration_s": float(np.median(per_it)) if per_it else None,
            "agent_iterations": float(np.median([r.iterations for r in recs])),
            "fallbacks": int(sum(r.fallback for r in recs))}


class _Echo:
    """A trivial actor: one call's round trip."""

    def echo(self, x):
        return x


def _echo(x):
    return x


def round_trips(client, repeats=20):
    """One round of calls, one per worker, with no work: Dask actors vs tasks pinned to the
    workers (the two ways to reach worker-resident state once per worker and update)."""
    ws = sorted(client.scheduler_info()["workers"])
    actors = [client.submit(_Echo, actor=True, workers=[w], pure=False).result() for w in ws]
    act, task = [], []
    for k in range(repeats):
        w0 = time.perf_counter()
        [f.result() for f in [a.echo(k) for a in actors]]
        act.append(time.perf_counter() - w0)
        w0 = time.perf_counter()
        client.gather([client.submit(_echo, k, workers=[w], pure=False) for w in ws])
        task.append(time.perf_counter() - w0)
    return {"workers": len(ws), "actor_round_s": float(np.median(act)),
            "pinned_task_round_s": float(np.median(task))}


def per_agent(ns, solver, n_timed):
    rows = []
    for n in ns:
        s = _setup(n)
        ctrl = cr.distributed_rhc(s, options=_options(solver))
        walls, recs, _ = _drive(ctrl, s, n_timed)
        row = _stats(n, walls, recs)
        row["agent_step_s"] = row["update_s"] / n  # in-process: the agents one after another
        rows.append(row)
    for r in rows:
        r["agent_solve_ratio_to_n3"] = r["agent_solve_s"] / rows[0]["agent_solve_s"]
        r["agent_step_ratio_to_n3"] = r["agent_step_s"] / rows[0]["agent_step_s"]
    return rows


def distributed_update(ns, solver, n_timed, client, step_in_process):
    rows = []
    for n in ns:
        s = _setup(n)
        ctrl = cr.distributed_rhc(s, options=_options(solver),
                                  executor=DaskBlocks(client))
        walls, recs, busy = _drive(ctrl, s, n_timed)
        row = _stats(n, walls, recs)
        # the blocks' own time on their workers: the update's wall less the slowest block's
        # is what the engine and the driver add (load-independent, unlike the ratios)
        b = np.array(busy, dtype=float)  # (updates, blocks, (wall, cpu))
        row["slowest_block_s"] = float(np.median(b[:, :, 0].max(axis=1)))
        row["engine_overhead_s"] = float(np.median(np.array(walls) - b[:, :, 0].max(axis=1)))
        row["blocks_cpu_over_wall"] = float(np.median(b[:, :, 1].sum(axis=1) / b[:, :, 0].sum(
            axis=1)))
        row["ideal_from_solve_s"] = n * row["agent_solve_s"] / 2
        row["ratio_to_ideal_from_solve"] = row["update_s"] / row["ideal_from_solve_s"]
        if step_in_process is not None:
            row["ideal_from_step_s"] = n * step_in_process / 2
            row["ratio_to_ideal_from_step"] = row["update_s"] / row["ideal_from_step_s"]
        row["within_delta"] = row["update_s"] <= DELTA
        rows.append(row)
        ctrl.engine.close()
    return rows


def per_task_pool(ns, solver, n_timed):
    """The route before the engine: one task per agent and update on a 2-process pool."""
    rows = []
    with ProcessPoolExecutor(max_workers=2) as pool:
        for n in ns:
            s = _setup(n)
            ctrl = cr.distributed_rhc(s, options=_options(solver),
                                      executor=pool)
            walls, recs, _ = _drive(ctrl, s, n_timed)
            rows.append(_stats(n, walls, recs))
    return rows


def real_time_n(rows, solver, n_timed, client, max_probes):
    """Largest N with a median update ≤ δ: the grid's, then bisection towards the next."""
    ok = [r["n"] for r in rows if r["update_s"] <= DELTA]
    bad = [r["n"] for r in rows if r["update_s"] > DELTA and (not ok or r["n"] > max(ok))]
    lo, hi = (max(ok) if ok else None), (min(bad) if bad else None)
    probes = []
    while lo is not None and hi is not None and hi - lo > max(2, lo // 10) and max_probes > 0:
        mid = (lo + hi) // 2
        r = distributed_update([mid], solver, n_timed, client, None)[0]
        probes.append({"n": mid, "update_s": r["update_s"]})
        lo, hi = (mid, hi) if r["update_s"] <= DELTA else (lo, mid)
        max_probes -= 1
    return {"largest_n_within_delta": lo, "smallest_n_over_delta": hi, "delta_s": DELTA,
            "bisection": probes}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small N only (smoke run)")
    ap.add_argument("--updates", type=int, default=3, help="timed updates per configuration")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    import dask.distributed as dd

    q = args.quick
    n_agent = [3, 30] if q else [3, 30, 300, 1000]
    n_update = [3, 10, 30] if q else [3, 10, 30, 100, 300, 1000]
    n_ipopt = [3, 10] if q else [3, 10, 30]
    k = args.updates
    load0 = os.getloadavg()
    w0 = time.perf_counter()
    out = {"what": __doc__.split("\n\n")[0], "ntgpy": ntgpy.__version__,
           "python": platform.python_version(), "cpus": os.cpu_count(), "delta_s": DELTA,
           "updates_timed": k, "load_before": load0}
    per_agent([3], "sqp", 1)  # warm-up: the first build in a process compiles and caches
    out["per_agent_sqp"] = per_agent(n_agent, "sqp", k)
    out["per_agent_rti"] = per_agent(n_agent[:3], "rti", k)
    out["per_agent_ipopt"] = per_agent(n_ipopt[:2], "ipopt", k)
    step = {r["n"]: r["agent_step_s"] for r in out["per_agent_sqp"]}
    step_rti = {r["n"]: r["agent_step_s"] for r in out["per_agent_rti"]}
    step_ip = {r["n"]: r["agent_step_s"] for r in out["per_agent_ipopt"]}
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None) as cluster, dd.Client(cluster) as client:
        out["round_trip"] = round_trips(client)
        for solver, ns, steps, probes in (("sqp", n_update, step, 3),
                                          ("rti", [n for n in n_update if n <= 300], step_rti,
                                           2),
                                          ("ipopt", n_ipopt, step_ip, 2)):
            # the in-process agent step of the nearest measured N at or below
            rows = [distributed_update([n], solver, k, client,
                                       steps[max(m for m in steps if m <= n)])[0] for n in ns]
            out[f"update_{solver}_dask_blocks"] = rows
            out[f"real_time_{solver}"] = real_time_n(rows, solver, k, client, 0 if q else probes)
    out["update_sqp_per_agent_tasks_pool"] = per_task_pool(n_update[:4], "sqp", k)
    out["update_ipopt_per_agent_tasks_pool"] = per_task_pool(n_ipopt[:2], "ipopt", k)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["peak_rss_includes"] = (f"every run above in this process, up to N = {max(n_update)}"
                                " (in-process and driving two Dask workers)")
    p1 = next(r for r in out["per_agent_sqp"] if r["n"] == max(n_agent))
    u1 = out["update_sqp_dask_blocks"][-1]
    out["targets"] = {
        "agent_solve_ratio_nmax_to_n3": p1["agent_solve_ratio_to_n3"],
        "agent_solve_ratio_target": 1.3,
        "update_ratio_nmax_to_ideal_from_solve": u1["ratio_to_ideal_from_solve"],
        "update_ratio_nmax_to_ideal_from_step": u1.get("ratio_to_ideal_from_step"),
        "update_ratio_target": 1.3,
        "real_time_n_sqp": out["real_time_sqp"]["largest_n_within_delta"],
        "real_time_n_rti": out["real_time_rti"]["largest_n_within_delta"],
        "real_time_n_ipopt": out["real_time_ipopt"]["largest_n_within_delta"],
        "real_time_n_target": 300, "peak_rss_mb": out["peak_rss_mb"], "peak_rss_target_mb": 1024}
    out["load_after"] = os.getloadavg()
    out["bench_wall_s"] = time.perf_counter() - w0
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["targets"], indent=1))


if __name__ == "__main__":
    main()
