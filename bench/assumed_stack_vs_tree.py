"""eq. (4)'s assumed trajectories for stacked plans (``ntgpy.distributed.batch.assumed_stack``,
issue 14): this tree's against another tree's (default ``/work/main``), in one process, on the
arguments captured from a run of the chain (``--n`` agents, SQP, ``--updates`` updates).

The other tree's ``batch.py`` is loaded under a private name (its relative imports resolve to
this tree's lower layers, which it must share); the two are timed alternately on the same
inputs (CPU time, ``--reps`` rounds, medians) and their results compared bit for bit. JSON out:

    PYTHONPATH=<tree> python bench/assumed_stack_vs_tree.py [--n 300] [--against /work/main]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import ntgpy  # noqa: E402
import ntgpy.distributed.algorithm as algorithm  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.distributed import batch  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402


def other_batch(tree: str):
    """``ntgpy/distributed/batch.py`` of ``tree`` as a module of this tree's package."""
    path = Path(tree) / "ntgpy" / "distributed" / "batch.py"
    mod = types.ModuleType("ntgpy.distributed._batch_other")
    mod.__package__ = "ntgpy.distributed"
    exec(compile(path.read_text(), str(path), "exec"), mod.__dict__)
    return mod


def capture(n: int, updates: int) -> list:
    """The arguments of every ``assumed_stack`` call of a closed-loop chain run (the first
    update has no previous plans, so ``updates`` calls)."""
    calls: list = []
    fn = algorithm.assumed_stack

    def cap(*a):
        calls.append(tuple(np.array(v) if isinstance(v, np.ndarray) else v for v in a))
        return fn(*a)
    algorithm.assumed_stack = cap
    try:
        s = oc.PAPER_CHAIN if n == 3 else oc.ChainSetup(n)
        cr.run_distributed(s, n_updates=updates + 1, options=DistributedOptions(solver="sqp"))
    finally:
        algorithm.assumed_stack = fn
    return calls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--updates", type=int, default=4)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--against", default="/work/main")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    calls = capture(a.n, a.updates)
    fns = {"this": batch.assumed_stack, "against": other_batch(a.against).assumed_stack}
    cpu: dict = {k: [] for k in fns}
    equal = True
    for rep in range(a.reps):
        for args in calls:
            got = {}
            for name in (("this", "against") if rep % 2 else ("against", "this")):
                c0 = time.process_time()
                got[name] = fns[name](*args)
                cpu[name].append(time.process_time() - c0)
            equal &= all(np.array_equal(p, q) and np.array_equal(np.signbit(p), np.signbit(q))
                         for p, q in zip(got["this"], got["against"]))
    med = {k: 1e3 * float(np.median(v)) for k, v in cpu.items()}
    out = {"tree": str(Path(ntgpy.__file__).parent.parent), "against": a.against, "n": a.n,
           "calls": len(calls), "rows": [int(c[0].shape[0]) for c in calls][:1],
           "load_avg": os.getloadavg(), "bitwise_equal": bool(equal),
           "cpu_ms_median": med, "ratio_against_over_this": med["against"] / med["this"],
           "us_per_agent": {k: 1e3 * v / a.n for k, v in med.items()}}
    text = json.dumps(out, indent=1)
    if a.out:
        Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
