"""Warm rebuilds side by side (issue 13: a warm rebuild in a new process <= 20 ms).

For each problem of ``bench/build.py`` named (default: the paper's centralized and agent
problems and the car lane change), each tree measured (this one, then each ``--baseline``)
gets one cold build into a cache directory of its own (``XDG_CACHE_HOME``); then
``--repeats`` rounds, each one warm build per tree in a new process (``bench/build.py
--child`` with the tree's ntgpy on ``PYTHONPATH``), the trees interleaved within a round.
``bench/build_warm.json`` records per problem and tree the medians of

* ``engine_s``: wall seconds inside ``FlatSystem``, ``CoupledFlatSystem`` and
  ``OptimalControlProblem`` construction (the target's measure, as ``bench/build.py``);
* ``engine_cpu_s``: this process's CPU seconds over the same spans (on the shared 2-core
  machine the wall time is mostly the other processes' at load 3-5; CPU time much less so);
* ``engine_gc_cpu_s``, ``engine_gc_passes``: the garbage collector's CPU seconds and passes
  inside those spans (a tree that does not record them, an older ``bench/build.py``, has none);

each run's values, the ratios of each tree's medians to this tree's, and the machine load
(``os.getloadavg``) before and after.

Run ``python bench/build_warm.py [--repeats 9] [--baseline /work/main] [--only paper_agent]``
(~1 s per build).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import build  # noqa: E402  (bench/build.py: the problems and the child process)

DEFAULT = ("paper_centralized", "paper_agent", "car_lane_change")
KEYS = ("engine_s", "engine_cpu_s", "engine_gc_cpu_s", "engine_gc_passes", "total_s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--baseline", action="append", default=[],
                    help="another ntgpy tree measured beside this one (repeatable)")
    ap.add_argument("--only", nargs="*", default=list(DEFAULT))
    ap.add_argument("--output", default=os.path.join(HERE, "build_warm.json"))
    args = ap.parse_args()
    trees = [build.ROOT] + [os.path.abspath(t) for t in args.baseline]
    record = {"load_before": os.getloadavg(), "repeats": args.repeats, "trees": trees,
              "target_warm_s": 0.020, "problems": {}}
    with tempfile.TemporaryDirectory(prefix="ntgpy-warm-") as tmp:
        caches = [os.path.join(tmp, str(i)) for i in range(len(trees))]
        for name in args.only:
            for tree, cache in zip(trees, caches):   # the cold build filling each cache
                build._spawn(name, cache, casadi=False, root=tree)
            runs = [[] for _ in trees]
            for _ in range(args.repeats):
                for i, (tree, cache) in enumerate(zip(trees, caches)):
                    r = build._spawn(name, cache, casadi=False, root=tree)
                    if not r["cached"]:
                        raise RuntimeError(f"{name} on {tree}: a warm build was not cached")
                    runs[i].append(r)
            rec = {}
            for tree, rs in zip(trees, runs):
                rec[tree] = {k: statistics.median(r[k] for r in rs) for k in KEYS
                             if all(k in r for r in rs)}
                rec[tree]["runs"] = {k: [r[k] for r in rs if k in r] for k in KEYS}
            base = rec[trees[0]]
            for tree in trees[1:]:
                rec[tree]["over_this_tree"] = {k: rec[tree][k] / base[k] for k in KEYS
                                               if k in rec[tree] and k in base}
            record["problems"][name] = rec
            print(f"{name}: " + "; ".join(
                f"{os.path.basename(t)} engine {rec[t]['engine_s'] * 1e3:.1f} ms wall"
                + (f", {rec[t]['engine_cpu_s'] * 1e3:.1f} ms CPU" if "engine_cpu_s" in rec[t]
                   else "") for t in trees), flush=True)
    record["load_after"] = os.getloadavg()
    with open(args.output, "w") as fh:
        json.dump(record, fh, indent=1)
    print(f"wrote {args.output}; load {record['load_before']} -> {record['load_after']}")


if __name__ == "__main__":
    main()
