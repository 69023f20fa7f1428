"""CPU per agent of one block's step (``ntgpy.distributed.update.agents_step``) at N agents,
by phase (issue 14): the in-process controller steps all N agents as one group, which is the
batched step a block runs. Updates k = 1 … ``--updates`` of the chain, nominal (the state is
the previous plans' prediction); k = 1 is left out. Each phase's CPU (``time.process_time``)
is accumulated by a wrapper (children included in their parents) and reported per agent in µs,
the median over the timed updates. Run on each tree, interleaved, to compare:

    PYTHONPATH=<tree> python bench/blockstep_profile.py [--n 300] [--solver sqp|rti]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import ntgpy  # noqa: E402
import ntgpy.distributed.algorithm as algorithm  # noqa: E402
import ntgpy.distributed.batch as batch  # noqa: E402
import ntgpy.distributed.update as update  # noqa: E402
import ntgpy.solvers as solvers  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fig3_profile import wrap_phases  # noqa: E402

#: (label, module or class, attribute)
PHASES = (
    ("step (agents_step)", algorithm, "agents_step"),
    ("assumed trajectories, eq. (4) (assumed_stack)", algorithm, "assumed_stack"),
    ("feasible (_feasible)", update, "_feasible"),
    ("input splines (_input_values)", update, "_input_values"),
    ("dynamics (_dynamics)", update, "_dynamics"),
    ("checks (_checks)", update, "_checks"),
    ("bounds, warm start, solve (_solve_one)", update, "_solve_one"),
    ("StackParams(...)", update, "StackParams"),
    ("parameters, (9)-(10), bounds per type (_prepare)", update, "_prepare"),
    ("solve()", update, "solve"),
    ("SQP back end (solve_sqp)", solvers, "solve_sqp"),
    ("candidates (_candidates)", update, "_candidates"),
    ("off-grid values (TrajectoryStack.values)", batch.TrajectoryStack, "values"),
)


def instrument(acc: dict) -> None:
    """Wrap every phase in a CPU-time accumulator (the phases the tree has: the same script
    runs on trees before and after a phase was added or removed)."""
    wrap_phases(acc, [p for p in PHASES if hasattr(p[1], p[2])], time.process_time)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--solver", default="sqp", choices=("sqp", "rti"))
    ap.add_argument("--updates", type=int, default=6)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    opts = (DistributedOptions(solver="sqp", solver_options={"fixed_iterations": 1})
            if a.solver == "rti" else DistributedOptions(solver="sqp"))
    s = oc.PAPER_CHAIN if a.n == 3 else oc.ChainSetup(a.n)
    ctrl = cr.distributed_rhc(s, options=opts)
    acc: dict = {}
    instrument(acc)
    z = s.z0()
    ctrl.start(0.0, z)
    ctrl.accept(ctrl.update(0.0, z))
    per, cpu = [], []
    for k in range(1, a.updates + 1):
        t = k * oc.PAPER_CHAIN.delta
        z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
        acc.clear()
        c0 = time.process_time()
        ctrl.accept(ctrl.update(t, z))
        c = time.process_time() - c0
        if k >= 2:
            per.append(dict(acc))
            cpu.append(c)
    us = {lab: 1e6 * float(np.median([p.get(lab, 0.0) for p in per])) / a.n
          for lab, owner, name in PHASES if hasattr(owner, name)}
    us["outside solve() (step - solve())"] = 1e6 * float(np.median(
        [p.get("step (agents_step)", 0.0) - p.get("solve()", 0.0) for p in per])) / a.n
    out = {"tree": str(Path(ntgpy.__file__).parent.parent), "n": a.n, "solver": a.solver,
           "load_avg": os.getloadavg(),
           "update_cpu_us_per_agent": 1e6 * float(np.median(cpu)) / a.n,
           "phases_cpu_us_per_agent": us}
    text = json.dumps(out, indent=1)
    if a.out:
        Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
