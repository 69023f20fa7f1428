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

The workers start under ``ntgpy.distributed.worker_memory.block_worker_config()`` (heap
allocations up to 32 MiB; ``--dask-malloc``: Dask's own settings, for the comparison), recorded
in ``worker_malloc``, and the cluster under ``quiet_cluster_config()`` (less background work;
``--dask-background``: Dask's own), both in ``cluster_config``; the blocks' replies come
through ``/dev/shm`` (``replies_shared`` per block: ``ntgpy.distributed.dask_engine``), the
calls over a Unix socket where the tree has it (``direct_calls`` per block).

Also the round trip of one call per worker with no work: Dask actors (what ``DaskBlocks``
uses) against tasks pinned to the workers. Every configuration runs updates k = 1 … 6 (the
same indices at every N; 4 with IPOPT); k = 1, whose SQP solves start without multipliers, is
reported in ``per_update`` but not in the medians; medians over k ≥ 2, over the transient
(k = 2, 3: at N ≥ 300 the terminal constraint, radius ε/(2√N), is active in many agents'
plans, counted in ``terminal_active``) and over the steady state (k ≥ 4), and every update's
own numbers (its RTI fallbacks among them). The state at each update is the previous plans'
prediction (no plant: nominal closed loop). The load (``os.getloadavg``) before and
after. Run ``python bench/distributed_engine.py`` (``--quick`` for a smoke run); writes
``bench/distributed.json``. (Not ``bench/distributed.py``: with ``bench/`` on ``sys.path``, as
a script's own folder or a test's import of a bench module, that name would shadow Dask's
``distributed`` package.)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import ntgpy
from ntgpy.distributed import DaskBlocks, DistributedOptions
from ntgpy.distributed.worker_memory import (block_worker_config, quiet_cluster_config,
                                             worker_malloc_settings)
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


def _terminal_active(ctrl, tol=1e-6):
    """Agents whose plan ends on its terminal set's boundary (‖z_i(t_k + T)‖_{P_i} ≥
    (1 − tol) r_i): at large N the radius ε/(2√N) makes the terminal constraint active in the
    first updates, so their solves are different instances from N = 3's."""
    agents = ctrl.coupled.agents
    return int(sum(math.sqrt(p.x[:, -1] @ a.terminal.P @ p.x[:, -1]) >= (1 - tol)
                   * a.terminal.radius for p, a in zip(ctrl.plans, agents)))


def _drive(ctrl, setup, n_updates):
    """Start, then updates k = 1 … ``n_updates`` (the same indices at every N); per update:
    its wall, the agents' records, the blocks' (wall, CPU) times, and after it the number of
    agents whose new plan has the terminal constraint active. Update 1 (the first SQP solves,
    without multipliers) is recorded but left out of the medians."""
    z = setup.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))  # the initial plan (Assumption 4)
    ups = []
    for k in range(1, n_updates + 1):
        t = k * DELTA
        z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
        w0, c0 = time.perf_counter(), time.process_time()
        dec = ctrl.update(t, z)
        w, c = time.perf_counter() - w0, time.process_time() - c0
        ctrl.accept(dec)
        ups.append({"k": k, "wall": w, "cpu": c, "recs": dec.record.agents,
                    "busy": ctrl.block_times, "terminal_active": _terminal_active(ctrl)})
    return ups


def _med(v):
    return float(np.median(v)) if len(v) else None


def _solve_stats(recs):
    ok = [r for r in recs if not r.fallback]
    return {"agent_solve_s": _med([r.solve_wall_s for r in ok]),
            "agent_solve_cpu_s": _med([r.solve_cpu_s for r in ok]),
            "agent_solve_per_iteration_s": _med([r.solve_wall_s / r.iterations for r in ok
                                                 if r.iterations]),
            "agent_iterations": _med([r.iterations for r in recs]),
            "fallbacks": int(sum(r.fallback for r in recs))}


def _stats(n, ups, transient):
    """Medians over the timed updates (k ≥ 2), and separately over the transient
    (2 ≤ k ≤ ``transient``) and the steady state (k > ``transient``); every update's own
    numbers in ``per_update``."""
    timed = [u for u in ups if u["k"] >= 2]
    recs = [r for u in timed for r in u["recs"]]
    row = {"n": n, "update_s": _med([u["wall"] for u in timed]), "updates_timed": len(timed),
           "update_cpu_s": _med([u["cpu"] for u in timed]), **_solve_stats(recs)}
    for name, sel in (("transient", [u for u in timed if u["k"] <= transient]),
                      ("steady", [u for u in timed if u["k"] > transient])):
        rs = [r for u in sel for r in u["recs"]]
        row[name] = {"updates": [u["k"] for u in sel],
                     "update_s": _med([u["wall"] for u in sel]), **_solve_stats(rs)}
    row["per_update"] = [{"k": u["k"], "update_s": u["wall"], **_solve_stats(u["recs"]),
                          "terminal_active": u["terminal_active"]} for u in ups]
    return row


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


def _ratios(rows, key):
    """``key``'s ratio to N = 3's (all timed updates, transient, steady state)."""
    r0 = rows[0]
    for r in rows:
        r[f"{key}_ratio_to_n3"] = r[key] / r0[key]
        for part in ("transient", "steady"):
            a, b = r[part].get(key), r0[part].get(key)
            r[part][f"{key}_ratio_to_n3"] = a / b if a and b else None


def per_agent(ns, solver, n_updates, transient):
    rows = []
    for n in ns:
        s = _setup(n)
        ctrl = cr.distributed_rhc(s, options=_options(solver))
        row = _stats(n, _drive(ctrl, s, n_updates), transient)
        row["agent_step_s"] = row["update_s"] / n  # in-process: the agents one after another
        # CPU seconds (this process's): less sensitive to other processes on the cores
        row["agent_step_cpu_s"] = row["update_cpu_s"] / n
        row["step_cpu_over_solve_cpu"] = row["agent_step_cpu_s"] / row["agent_solve_cpu_s"]
        for part in ("transient", "steady"):
            u = row[part]["update_s"]
            row[part]["agent_step_s"] = u / n if u is not None else None
        rows.append(row)
    _ratios(rows, "agent_solve_s")
    _ratios(rows, "agent_step_s")
    return rows


def distributed_update(ns, solver, n_updates, transient, client, step_in_process):
    rows = []
    for n in ns:
        s = _setup(n)
        ctrl = cr.distributed_rhc(s, options=_options(solver),
                                  executor=DaskBlocks(client))
        ups = _drive(ctrl, s, n_updates)
        row = _stats(n, ups, transient)
        row["replies_shared"] = list(ctrl.engine.shared)  # through /dev/shm (dask_engine)
        if hasattr(ctrl.engine, "direct"):  # over a Unix socket, not actor calls
            row["direct_calls"] = ctrl.engine.direct
        # the blocks' own time on their workers: the update's wall less the slowest block's
        # is what the engine and the driver add (load-independent, unlike the ratios)
        timed = [u for u in ups if u["k"] >= 2]
        walls = np.array([u["wall"] for u in timed])
        b = np.array([u["busy"] for u in timed], dtype=float)  # (updates, blocks, (wall, cpu))
        row["slowest_block_s"] = float(np.median(b[:, :, 0].max(axis=1)))
        row["engine_overhead_s"] = float(np.median(walls - b[:, :, 0].max(axis=1)))
        row["blocks_cpu_over_wall"] = float(np.median(b[:, :, 1].sum(axis=1) / b[:, :, 0].sum(
            axis=1)))
        # the blocks' CPU seconds per agent against the agents' own solve CPU seconds: what
        # the block step costs around the solves, little affected by other processes' load
        # (unlike every wall time here); 2 δ / (block CPU per agent) is the N two free cores
        # could update within δ before the engine's and the driver's own costs
        per_agent_cpu = float(np.median(b[:, :, 1].sum(axis=1))) / n
        row["block_cpu_per_agent_s"] = per_agent_cpu
        row["block_cpu_over_solve_cpu"] = per_agent_cpu / row["agent_solve_cpu_s"]
        row["n_within_delta_from_block_cpu"] = int(2 * DELTA / per_agent_cpu)
        for part in ("", "transient", "steady"):
            r = row[part] if part else row
            if r["update_s"] is None or r["agent_solve_s"] is None:
                continue
            r["ideal_from_solve_s"] = n * r["agent_solve_s"] / 2
            r["ratio_to_ideal_from_solve"] = r["update_s"] / r["ideal_from_solve_s"]
        if step_in_process is not None:
            row["ideal_from_step_s"] = n * step_in_process / 2
            row["ratio_to_ideal_from_step"] = row["update_s"] / row["ideal_from_step_s"]
        row["within_delta"] = row["update_s"] <= DELTA
        rows.append(row)
        ctrl.engine.close()
    return rows


def per_task_pool(ns, solver, n_updates, transient):
    """The route before the engine: one task per agent and update on a 2-process pool."""
    rows = []
    with ProcessPoolExecutor(max_workers=2) as pool:
        for n in ns:
            s = _setup(n)
            ctrl = cr.distributed_rhc(s, options=_options(solver),
                                      executor=pool)
            rows.append(_stats(n, _drive(ctrl, s, n_updates), transient))
    return rows


def real_time_n(rows, solver, n_updates, transient, client, max_probes):
    """Largest N with a median update ≤ δ: the grid's, then bisection towards the next."""
    ok = [r["n"] for r in rows if r["update_s"] <= DELTA]
    bad = [r["n"] for r in rows if r["update_s"] > DELTA and (not ok or r["n"] > max(ok))]
    lo, hi = (max(ok) if ok else None), (min(bad) if bad else None)
    probes = []
    while lo is not None and hi is not None and hi - lo > max(2, lo // 10) and max_probes > 0:
        mid = (lo + hi) // 2
        r = distributed_update([mid], solver, n_updates, transient, client, None)[0]
        probes.append({"n": mid, "update_s": r["update_s"],
                       "steady_update_s": r["steady"]["update_s"],
                       "transient_update_s": r["transient"]["update_s"]})
        lo, hi = (mid, hi) if r["update_s"] <= DELTA else (lo, mid)
        max_probes -= 1
    return {"largest_n_within_delta": lo, "smallest_n_over_delta": hi, "delta_s": DELTA,
            "bisection": probes}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small N only (smoke run)")
    ap.add_argument("--updates", type=int, default=6,
                    help="updates k = 1..UPDATES per configuration (k = 1 untimed; IPOPT: at "
                         "most 4)")
    ap.add_argument("--transient", type=int, default=3,
                    help="updates 2..TRANSIENT are the transient, later ones the steady state")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--dask-malloc", action="store_true",
                    help="workers with Dask's own allocator settings (MALLOC_TRIM_THRESHOLD_ "
                         "only), not block_worker_config()'s")
    ap.add_argument("--dask-background", action="store_true",
                    help="Dask's own background work (profiler, tick and system monitors, "
                         "work stealing), not quiet_cluster_config()'s")
    args = ap.parse_args(argv)
    import dask
    import dask.distributed as dd

    q = args.quick
    n_agent = [3, 30] if q else [3, 30, 300, 1000]
    n_update = [3, 10, 30] if q else [3, 10, 30, 100, 300, 1000]
    n_ipopt = [3, 10] if q else [3, 10, 30]
    k, tr = args.updates, args.transient
    k_ip = min(k, 4)
    if k < 2 or not 2 <= tr <= k:
        raise SystemExit("--updates must be >= 2 and 2 <= --transient <= --updates")
    load0 = os.getloadavg()
    w0 = time.perf_counter()
    out = {"what": __doc__.split("\n\n")[0], "ntgpy": ntgpy.__version__,
           "python": platform.python_version(), "cpus": os.cpu_count(), "delta_s": DELTA,
           "updates": k, "updates_ipopt": k_ip,
           "timing": (f"updates k = 1..{k} at every N ({k_ip} with IPOPT), the same indices "
                      "at every N; k = 1 (the first solves, without multipliers) is in "
                      "per_update only; medians over k >= 2 ('update_s', 'agent_solve_s'), "
                      f"over the transient k = 2..{tr} and over the steady state k > {tr} "
                      "('transient', 'steady'); 'terminal_active' counts the agents whose "
                      "new plan ends on its terminal set's boundary (radius eps/(2 sqrt N): "
                      "the large-N instances differ from N = 3's while it is > 0)"),
           "load_before": load0}
    per_agent([3], "sqp", 2, 2)  # warm-up: the first build in a process compiles and caches
    out["per_agent_sqp"] = per_agent(n_agent, "sqp", k, tr)
    out["per_agent_rti"] = per_agent(n_agent[:3], "rti", k, tr)
    out["per_agent_ipopt"] = per_agent(n_ipopt[:2], "ipopt", k_ip, min(tr, k_ip))
    step = {r["n"]: r["agent_step_s"] for r in out["per_agent_sqp"]}
    step_rti = {r["n"]: r["agent_step_s"] for r in out["per_agent_rti"]}
    step_ip = {r["n"]: r["agent_step_s"] for r in out["per_agent_ipopt"]}
    config = {**({} if args.dask_malloc else block_worker_config()),
              **({} if args.dask_background else quiet_cluster_config())}
    out["cluster_config"] = {k: v for k, v in config.items()}
    with dask.config.set(config), \
            dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                            dashboard_address=None) as cluster, dd.Client(cluster) as client:
        out["worker_malloc"] = worker_malloc_settings(client)
        out["round_trip"] = round_trips(client)
        for solver, ns, steps, probes, ku in (
                ("sqp", n_update, step, 3, k),
                ("rti", n_update, step_rti, 3, k),  # to N = 1000: bounded from above
                ("ipopt", n_ipopt, step_ip, 2, k_ip)):
            # the in-process agent step of the nearest measured N at or below
            rows = [distributed_update([n], solver, ku, min(tr, ku), client,
                                       steps[max(m for m in steps if m <= n)])[0] for n in ns]
            out[f"update_{solver}_dask_blocks"] = rows
            out[f"real_time_{solver}"] = real_time_n(rows, solver, ku, min(tr, ku), client,
                                                     0 if q else probes)
    out["update_sqp_per_agent_tasks_pool"] = per_task_pool(n_update[:4], "sqp", k, tr)
    out["update_ipopt_per_agent_tasks_pool"] = per_task_pool(n_ipopt[:2], "ipopt", k_ip,
                                                             min(tr, k_ip))
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["peak_rss_includes"] = (f"every run above in this process, up to N = {max(n_update)}"
                                " (in-process and driving two Dask workers)")
    p1 = next(r for r in out["per_agent_sqp"] if r["n"] == max(n_agent))
    u1 = out["update_sqp_dask_blocks"][-1]
    out["targets"] = {
        "nmax": p1["n"],
        "agent_solve_ratio_nmax_to_n3": p1["agent_solve_s_ratio_to_n3"],
        "agent_solve_ratio_nmax_to_n3_transient": p1["transient"]["agent_solve_s_ratio_to_n3"],
        "agent_solve_ratio_nmax_to_n3_steady": p1["steady"]["agent_solve_s_ratio_to_n3"],
        "agent_solve_ratio_target": 1.3,
        "update_ratio_nmax_to_ideal_from_solve": u1["ratio_to_ideal_from_solve"],
        "update_ratio_nmax_to_ideal_from_solve_transient":
            u1["transient"].get("ratio_to_ideal_from_solve"),
        "update_ratio_nmax_to_ideal_from_solve_steady":
            u1["steady"].get("ratio_to_ideal_from_solve"),
        "update_ratio_nmax_to_ideal_from_step": u1.get("ratio_to_ideal_from_step"),
        "update_ratio_target": 1.3,
        "real_time_n_sqp": out["real_time_sqp"]["largest_n_within_delta"],
        "real_time_n_rti": out["real_time_rti"]["largest_n_within_delta"],
        "real_time_n_ipopt": out["real_time_ipopt"]["largest_n_within_delta"],
        "real_time_n_target": 300,
        "block_cpu_over_solve_cpu_nmax_sqp": u1["block_cpu_over_solve_cpu"],
        "n_within_delta_from_block_cpu": {
            s: {r["n"]: r["n_within_delta_from_block_cpu"]
                for r in out[f"update_{s}_dask_blocks"]} for s in ("sqp", "rti")},
        "peak_rss_mb": out["peak_rss_mb"], "peak_rss_target_mb": 1024}
    out["load_after"] = os.getloadavg()
    out["bench_wall_s"] = time.perf_counter() - w0
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["targets"], indent=1))


if __name__ == "__main__":
    main()
