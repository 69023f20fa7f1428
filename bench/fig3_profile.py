"""Where the time of a whole Fig. 3 run with ``DistributedOptions(solver="sqp")`` goes (issue 14,
deliverable 4), without a profiler's inflation of Python calls.

Wraps the functions of one run's phases in ``time.perf_counter`` accumulators (nested phases
are included in their parents: each row is the phase's own wall, children included), runs one
warm-up and then ``--runs`` whole runs (67 updates, three agents, plant included), and prints
per run: the closed loop's wall (``ClosedLoopResult.wall_s``, median and min), the process CPU
(median and min), the load, and each phase's mean milliseconds per run. The wrappers cost
~0.3 µs a call (≈ 5 ms per run here). Run it on each tree, interleaved, to compare:

    PYTHONPATH=<tree> python bench/fig3_profile.py [--runs 5] [--out file.json]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from functools import cached_property  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ntgpy  # noqa: E402
import ntgpy.closed_loop as closed_loop  # noqa: E402
import ntgpy.distributed.algorithm as algorithm  # noqa: E402
import ntgpy.distributed.batch as batch  # noqa: E402
import ntgpy.distributed.update as update  # noqa: E402
import ntgpy.solvers as solvers  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from paper_instances import initial_plan  # noqa: E402

#: (label, module or class, attribute): the phases, in the order printed
PHASES = (
    ("controller update (closed_loop._decide)", closed_loop, "_decide"),
    ("  assumed trajectories, eq. (4) (batch.assumed_stack)", algorithm, "assumed_stack"),
    ("  agents' step 2 (update.agents_step)", algorithm, "agents_step"),
    ("    feasible pairs, eqs. (6)-(7) (update._feasible)", update, "_feasible"),
    ("      previous inputs' splines (update._input_values)", update, "_input_values"),
    ("    Theorem 1 checks (update._checks)", update, "_checks"),
    ("    bounds (9)-(10), warm start, solve (update._solve_one)", update, "_solve_one"),
    ("      solve() (NLP rebind, SQP, checks, result)", update, "solve"),
    ("        SQP back end (solvers.solve_sqp)", solvers, "solve_sqp"),
    ("    candidates sampled (update._candidates)", update, "_candidates"),
    ("  all agents' planned control (DistributedRHC._segment)", algorithm.DistributedRHC,
     "_segment"),
    ("  plan checked on [t_k, t_k+1] (closed_loop._check)", closed_loop, "_check"),
    ("plant integration (integration.integrate)", closed_loop, "integrate"),
)


def wrap_phases(acc: dict, phases, clock=time.perf_counter) -> None:
    """Wrap each ``(label, owner, attribute)`` of ``phases`` in an accumulator of ``clock``
    seconds, ``acc[label]`` (also used by ``bench/blockstep_profile.py``)."""
    for label, owner, name in phases:
        fn = getattr(owner, name)

        def timed(*a, _fn=fn, _label=label, **k):
            t0 = clock()
            try:
                return _fn(*a, **k)
            finally:
                acc[_label] = acc.get(_label, 0.0) + clock() - t0
        setattr(owner, name, timed)


def instrument(acc: dict) -> None:
    """Wrap every phase (and the feasible stack's interpolants) in a wall-time accumulator."""
    wrap_phases(acc, PHASES)
    for name in ("hermite", "grid", "mid"):  # TrajectoryStack's lazily built interpolants
        fn = batch.TrajectoryStack.__dict__[name].func
        label = f"      stacks' interpolant values (TrajectoryStack.{name})"

        def prop(self, _fn=fn, _label=label):
            t0 = time.perf_counter()
            try:
                return _fn(self)
            finally:
                acc[_label] = acc.get(_label, 0.0) + time.perf_counter() - t0
        cp = cached_property(prop)
        cp.__set_name__(batch.TrajectoryStack, name)
        setattr(batch.TrajectoryStack, name, cp)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    init = initial_plan()
    acc: dict = {}
    instrument(acc)

    def run():
        return cr.run_distributed(n_updates=67, initial=init,
                                  options=DistributedOptions(solver="sqp"))
    run()
    acc.clear()
    load0 = os.getloadavg()
    walls, cpus = [], []
    for _ in range(a.runs):
        c0 = time.process_time()
        res = run()
        cpus.append(time.process_time() - c0)
        walls.append(float(res.wall_s))
    out = {"tree": str(Path(ntgpy.__file__).parent.parent), "runs": a.runs,
           "load_avg_start": load0, "load_avg_end": os.getloadavg(),
           "median_run_wall_s": float(np.median(walls)), "min_run_wall_s": float(min(walls)),
           "median_run_cpu_s": float(np.median(cpus)), "min_run_cpu_s": float(min(cpus)),
           "phases_ms_per_run": {k: 1e3 * acc.get(k, 0.0) / a.runs
                                 for k in [p[0] for p in PHASES] + sorted(
                                     set(acc) - {p[0] for p in PHASES})}}
    text = json.dumps(out, indent=1)
    if a.out:
        Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
