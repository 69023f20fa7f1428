"""This tree's SQP back end and NLP callbacks against a reference tree's, in one process, on
the chain's captured agent problems (issue 14): CPU per ``solve()`` side by side.

On two shared cores the CPU time of one process varies by 1.5× from run to run, more than
the differences to measure; alternating two implementations solve by solve in one process
exposes both to the same load. The reference tree's ``ntgpy/nlp.py``,
``ntgpy/nlp_callbacks.py`` (if any) and ``ntgpy/solvers/`` are loaded under the package name
``ntgpy_ref``, every other module of it is this tree's (checked: their sources must be
identical in both trees, so both implementations solve the very same problems). The instances
are those of ``bench/sqp_agent_replay.py`` (updates 2 … ``--updates`` of the chain of ``--n``);
each is solved ``--repeat`` times by each implementation, alternating (which goes first
alternates too), converged and with ``fixed_iterations=1``: min over the repeats, median
over the instances, the ratio of the medians and the median of the per-instance ratios, and
the largest differences of the results (coefficients, costs; iterations and statuses equal).

    PYTHONPATH=<this tree> python bench/sqp_agent_ab.py --ref /work/main [--n 300] [--out f.json]
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ntgpy  # noqa: E402
import ntgpy.nlp  # noqa: E402
import ntgpy.solvers  # noqa: E402
from sqp_agent_replay import capture  # noqa: E402

#: the modules compared (the reference's are loaded under ``ntgpy_ref``)
COMPARED = ("ntgpy.nlp", "ntgpy.nlp_callbacks", "ntgpy.solvers")


def _compared(name):
    return any(name == c or name.startswith(c + ".") for c in COMPARED)


def load_reference(ref: Path):
    """``(NLP, solve, SQPOptions)`` of the reference tree, every other module this tree's."""
    here = Path(ntgpy.__file__).resolve().parent
    alias = types.ModuleType("ntgpy_ref")
    alias.__path__ = [str(ref / "ntgpy")]
    sys.modules["ntgpy_ref"] = alias
    for name, mod in list(sys.modules.items()):
        if name.startswith("ntgpy.") and not _compared(name):
            src = getattr(mod, "__file__", None)
            if src is not None:
                other = ref / "ntgpy" / Path(src).resolve().relative_to(here)
                if not other.exists() or other.read_bytes() != Path(src).read_bytes():
                    raise SystemExit(f"{name} differs between the trees: the comparison "
                                     f"needs the same problems (only {COMPARED} may differ)")
            sys.modules["ntgpy_ref" + name[5:]] = mod
    nlp = importlib.import_module("ntgpy_ref.nlp")
    nlp.Transcription = ntgpy.nlp.Transcription  # the problems' (same source, this tree's)
    solvers = importlib.import_module("ntgpy_ref.solvers")
    return nlp.NLP, solvers.solve, solvers.SQPOptions


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", required=True, help="the reference tree (e.g. /work/main)")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=None)
    ap.add_argument("--ref-label", default=None, help="what the reference is (e.g. a commit)")
    a = ap.parse_args(argv)
    inst = capture(a.n, a.updates)
    impls = {"ref": load_reference(Path(a.ref).resolve()),
             "this": (ntgpy.nlp.NLP, ntgpy.solvers.solve, ntgpy.solvers.SQPOptions)}
    out = {"this": str(Path(ntgpy.__file__).parent.parent), "ref": str(Path(a.ref).resolve()),
           "ref_label": a.ref_label,
           "n": a.n, "instances": len(inst), "repeat": a.repeat,
           "load_avg_start": os.getloadavg()}
    for mode in ("rti", "sqp"):
        best = {k: np.full(len(inst), np.inf) for k in impls}
        back = {k: np.full(len(inst), np.inf) for k in impls}
        res = {k: [None] * len(inst) for k in impls}
        nlps: dict = {}
        for rep in range(a.repeat):
            for i, (prob, guess, mult, P, cl, cu) in enumerate(inst):
                for k in (("ref", "this") if (i + rep) % 2 else ("this", "ref")):
                    NLP, solve, Options = impls[k]
                    opts = Options(fixed_iterations=1) if mode == "rti" else Options()
                    nlp = nlps.get((k, id(prob)))
                    if nlp is None:
                        nlp = nlps[k, id(prob)] = NLP(prob.transcription, P, cl, cu)
                    nlp.rebind(P, cl, cu)
                    c0 = time.process_time()
                    r = solve(prob, guess, solver="sqp", options=opts, multipliers=mult,
                              warn=False, bound_nlp=nlp)
                    c = time.process_time() - c0
                    best[k][i] = min(best[k][i], c)
                    back[k][i] = min(back[k][i], r.solve_cpu_s)
                    res[k][i] = r
        row: dict = {k: {"solve_cpu_us_median": 1e6 * float(np.median(best[k])),
                         "backend_cpu_us_median": 1e6 * float(np.median(back[k])),
                         "outside_backend_us_median": 1e6 * float(np.median(best[k] - back[k]))}
                     for k in impls}
        pairs = list(zip(res["ref"], res["this"]))
        row.update(
            ratio_of_medians=row["this"]["solve_cpu_us_median"] / row["ref"]["solve_cpu_us_median"],
            median_of_ratios=float(np.median(best["this"] / best["ref"])),
            max_abs_coef_diff=max(float(np.max(np.abs(p.coefs - q.coefs))) for p, q in pairs),
            max_rel_cost_diff=max(abs(p.cost - q.cost) / max(1.0, abs(p.cost)) for p, q in pairs),
            same_iterations_and_status=all(p.iterations == q.iterations and p.status == q.status
                                           for p, q in pairs),
            same_success=all(p.success == q.success for p, q in pairs))
        out[mode] = row
    out["load_avg_end"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
