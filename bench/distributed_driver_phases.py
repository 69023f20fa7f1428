"""Where one distributed update's time outside the blocks goes (issue 14, the driver's part).

The chain at N (default 300 and 1000) with the SQP back end on two Dask workers
(``DaskBlocks``, as ``bench/distributed_engine.py`` builds them), updates k = 1 … 6, medians
over k ≥ 2 of: the update's wall and CPU (the driver's process, all threads), the slowest
block's own wall on its worker, ``wall_minus_slowest`` (what the engine and the driver add),
and the wall / CPU of the driver's phases, timed by wrapping the functions that do them (a
profiling harness: it reaches into the modules' internals, which is why it is not a test):
``driver.update`` (requests, the blocks' work, replies, unstacking, and on this branch the
control segment's rows fitted as each reply arrives, ``blockfit``), ``unstack``,
``read_shared``, ``segment`` (the control segment; on this branch only the assembly), ``accept``.
Run with ``PYTHONPATH=<tree>`` to profile that tree: ``python bench/distributed_driver_phases.py
300,1000``; prints JSON. Works on trees without ``input_spline`` (no ``blockfit`` row).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from ntgpy.distributed import DaskBlocks, DistributedOptions
from ntgpy.distributed import algorithm as alg
from ntgpy.distributed import dask_engine as de
from ntgpy.distributed import engine as eng

try:
    from ntgpy.distributed import block_driver as bd
except ImportError:  # a tree before the driver's module
    bd = None
from ntgpy.distributed.worker_memory import block_worker_config
from ntgpy.models import chain_rhc as cr
from ntgpy.models import oscillator_chain as oc

PHASES: dict = {}


def _wrap(obj, name, key):
    f = getattr(obj, name)

    def timed(*a, **k):
        w, c = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc = PHASES.setdefault(key, [0.0, 0.0])
            acc[0] += time.perf_counter() - w
            acc[1] += time.process_time() - c
    setattr(obj, name, timed)


def _instrument():
    _wrap(alg.DistributedRHC, "_segment", "segment")
    _wrap(alg.DistributedRHC, "accept", "accept")
    drv = getattr(eng, "BlockDriver", None) or bd.BlockDriver  # moved on the driver branch
    mod = eng if hasattr(eng, "BlockDriver") else bd
    _wrap(drv, "_unstack", "unstack")
    _wrap(drv, "update", "driver.update")
    if hasattr(mod, "input_spline"):
        _wrap(mod, "input_spline", "blockfit")
    if hasattr(de, "_read_shared"):
        _wrap(de, "_read_shared", "read_shared")
    else:  # moved on the driver branch
        from ntgpy.distributed import shared_reply as sr
        _wrap(sr, "read_shared_reply", "read_shared")
        de.read_shared_reply = sr.read_shared_reply


def profile(ns, n_updates=6):
    import dask
    import dask.distributed as dd
    try:
        from ntgpy.distributed.worker_memory import quiet_cluster_config
        config = {**block_worker_config(), **quiet_cluster_config()}
    except ImportError:  # a tree without it: Dask's own background settings
        config = block_worker_config()
    out = {}
    with dask.config.set(config), dd.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True,
            dashboard_address=None) as cluster, dd.Client(cluster) as client:
        for n in ns:
            s = oc.ChainSetup(n)
            ctrl = cr.distributed_rhc(s, options=DistributedOptions(solver="sqp"),
                                      executor=DaskBlocks(client))
            z = s.z0()
            ctrl.start(0.0, z)
            ctrl.accept(ctrl.update(0.0, z))
            rows = []
            for k in range(1, n_updates + 1):
                t = k * oc.PAPER_CHAIN.delta
                z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
                PHASES.clear()
                w, c = time.perf_counter(), time.process_time()
                dec = ctrl.update(t, z)
                w, c = time.perf_counter() - w, time.process_time() - c
                ctrl.accept(dec)
                if k >= 2:
                    slowest = max(b[0] for b in ctrl.block_times)
                    rows.append({"update": w, "update_cpu": c, "slowest_block": slowest,
                                 "wall_minus_slowest": w - slowest,
                                 **{p: v[0] for p, v in PHASES.items()},
                                 **{p + "_cpu": v[1] for p, v in PHASES.items()}})
            keys = sorted(set().union(*rows))
            out[n] = {p: round(1e3 * float(np.median([r.get(p, 0.0) for r in rows])), 2)
                      for p in keys}
            ctrl.engine.close()
    return out


if __name__ == "__main__":
    _instrument()
    ns = [int(x) for x in (sys.argv[1] if len(sys.argv) > 1 else "300,1000").split(",")]
    res = profile(ns)
    print(json.dumps({"unit": "ms (medians over updates 2..6)", "load": os.getloadavg(),
                      **{str(n): r for n, r in res.items()}}, indent=1))
