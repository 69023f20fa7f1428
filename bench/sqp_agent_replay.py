"""CPU per agent of ``solve(..., solver="sqp")`` on the chain's captured agent problems
(issue 14): the converged SQP solve and one real-time iteration, replayed in process.

Runs ``--updates`` updates of the chain of ``--n`` oscillators (the distributed controller with
the SQP back end, nominal: the state is the previous plans' prediction) and captures every
agent solve of updates 2 … ``--updates`` (update 1 left out, as bench/blockstep_profile.py
does): problem, guess, multipliers, the bound NLP's parameters and bounds. Then it solves each
captured instance ``--repeat`` times with the same arguments, converged and with
``fixed_iterations=1`` (as :class:`SQPOptions`, which the distributed update passes), and
reports the ``time.process_time`` of ``solve()`` and of its back end
(``SolveResult.solve_cpu_s``): min over the repeats, median over the instances, in µs.
``--dump`` writes the results (coefficients, multipliers, costs, KKT residuals, iterations) to
an ``.npz`` file; ``--compare`` prints the largest differences between two trees' dumps.

    PYTHONPATH=<tree> python bench/sqp_agent_replay.py [--n 300] [--dump out.npz]
    python bench/sqp_agent_replay.py --compare a.npz b.npz
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import ntgpy  # noqa: E402
import ntgpy.distributed.update as update  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.nlp import NLP  # noqa: E402
from ntgpy.solvers import SQPOptions  # noqa: E402


def capture(n, updates, first=2):
    """The agent solves of updates ``first`` … ``updates``: ``(problem, guess, multipliers,
    block_params, cl, cu)`` each."""
    s = oc.PAPER_CHAIN if n == 3 else oc.ChainSetup(n)
    ctrl = cr.distributed_rhc(s, options=DistributedOptions(solver="sqp"))
    got, on = [], [False]
    inner = update.solve

    def spy(prob, guess, **kw):
        nlp = kw.get("bound_nlp")
        if on[0] and nlp is not None and kw.get("solver") == "sqp":
            mult = kw.get("multipliers")
            got.append((prob, np.array(guess), None if mult is None else np.array(mult),
                        [np.array(P) for P in nlp.block_params], nlp.cl.copy(), nlp.cu.copy()))
        return inner(prob, guess, **kw)

    update.solve = spy
    try:
        z = s.z0()
        ctrl.start(0.0, z)
        ctrl.accept(ctrl.update(0.0, z))
        for k in range(1, updates + 1):
            on[0] = k >= first
            t = k * oc.PAPER_CHAIN.delta
            z = np.concatenate([p.states(t)[:, 0] for p in ctrl.plans])
            ctrl.accept(ctrl.update(t, z))
    finally:
        update.solve = inner
    return got


def replay(instances, options, repeat):
    """``(solve() CPU s, back-end CPU s, results)`` per instance, min over ``repeat``."""
    calls, backs, results = [], [], []
    nlps = {}
    for prob, guess, mult, P, cl, cu in instances:
        nlp = nlps.get(id(prob))
        if nlp is None:
            nlp = nlps[id(prob)] = NLP(prob.transcription, P, cl, cu)
        best, bb, res = np.inf, np.inf, None
        for _ in range(repeat):
            nlp.rebind(P, cl, cu)
            c0 = time.process_time()
            r = ntgpy.solve(prob, guess, solver="sqp", options=options, multipliers=mult,
                            warn=False, bound_nlp=nlp)
            c = time.process_time() - c0
            best, bb, res = min(best, c), min(bb, r.solve_cpu_s), r
        calls.append(best)
        backs.append(bb)
        results.append(res)
    return np.array(calls), np.array(backs), results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dump", default=None)
    ap.add_argument("--compare", nargs=2, default=None)
    a = ap.parse_args(argv)
    if a.compare:
        A, B = (np.load(f) for f in a.compare)
        diff = {k: float(np.max(np.abs(A[k] - B[k]), initial=0.0)) for k in A.files}
        print(json.dumps(diff, indent=1))
        return
    inst = capture(a.n, a.updates)
    out = {"tree": str(Path(ntgpy.__file__).parent.parent), "n": a.n,
           "instances": len(inst), "load_avg_start": os.getloadavg()}
    dump = {}
    for name, opts in (("sqp", SQPOptions()), ("rti", SQPOptions(fixed_iterations=1))):
        calls, backs, res = replay(inst, opts, a.repeat)
        out[name] = {"solve_cpu_us_median": 1e6 * float(np.median(calls)),
                     "backend_cpu_us_median": 1e6 * float(np.median(backs)),
                     "outside_backend_us_median": 1e6 * float(np.median(calls - backs)),
                     "iterations_median": float(np.median([r.iterations for r in res])),
                     "n_success": int(sum(r.success for r in res))}
        dump[f"{name}_coefs"] = np.concatenate([r.coefs for r in res])
        dump[f"{name}_mult"] = np.concatenate([r.multipliers for r in res])
        dump[f"{name}_cost"] = np.array([r.cost for r in res])
        dump[f"{name}_viol"] = np.array([r.max_violation for r in res])
        dump[f"{name}_kkt"] = np.array([[r.kkt.stationarity, r.kkt.primal_feasibility,
                                         r.kkt.complementarity] if r.kkt else [np.nan] * 3
                                        for r in res])
        dump[f"{name}_iter"] = np.array([r.iterations for r in res], dtype=float)
        dump[f"{name}_status"] = np.array([r.status for r in res], dtype=float)
    out["load_avg_end"] = os.getloadavg()
    if a.dump:
        np.savez(a.dump, **dump)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
