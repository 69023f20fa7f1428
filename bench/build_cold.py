"""Cold builds split by phase, and compiler flags side by side (issue 13, cold build <= 1 s).

For each problem of ``bench/build.py`` named (default: the paper's agent and centralized
problems, the car lane change, the planar VTOL, the car with trailer), a cold build (empty
``XDG_CACHE_HOME``) in a new process, ``--repeats`` times, interleaved over the variants, and
records in ``bench/build_cold.json`` the medians of:

* ``engine_s``: the build inside ntgpy (as ``bench/build.py``), wall seconds;
* its phases (wall): ``symbolic_s`` (derivatives and common subexpressions,
  :class:`ntgpy.codegen.symbolic.SymbolicMap`), ``print_s`` (C printing,
  :func:`ntgpy.codegen.c.c_assignments`), ``compile_s`` (the compiler runs, in parallel
  translation units where the source is large), ``load_s`` (``dlopen``);
* ``compiler_cpu_s``: the compilers' CPU seconds (user + system, all units), the machine load
  aside;
* ``c_bytes``: the bytes of C compiled (all libraries of the build), the load aside too;
* ``callbacks_s``, ``callbacks_cpu_s``: one IPOPT iteration's callbacks (objective,
  constraints, gradient, Jacobian, Hessian at a new point; ``bench/callbacks.py``) of the built
  problem, wall and CPU seconds.

Variants are extra compiler flags (``$NTGPY_CFLAGS``, after the fixed ones, so ``-O2``
overrides ``-Og``): ``--variant NAME=FLAGS`` (repeatable; default the fixed flags alone), and
``--baseline TREE``: another ntgpy tree built beside (e.g. the main branch).
The machine load (``os.getloadavg``) is recorded before and after.

Run ``python bench/build_cold.py [--repeats 5] [--only pvtol car_trailer]
[--variant O2=-O2]`` (~1 min per variant on the 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.environ.get("NTGPY_BENCH_ROOT", ROOT))

PROBLEMS = ("paper_agent", "paper_centralized", "car_lane_change", "pvtol", "car_trailer")
#: phase -> module and the functions timed (``a|b``: the first that exists, for older trees)
PHASES = {"symbolic_s": ("ntgpy.codegen.symbolic", "SymbolicMap.__init__", "SymbolicMap.cse"),
          "print_s": ("ntgpy.codegen.c", "c_assignments"),
          "compile_s": ("ntgpy.codegen.cache", "compile_units|_run"),
          "load_s": ("ntgpy.codegen.c", "load_library")}


def _timed(acc, key, owner, attr):
    attr = next(a for a in attr.split("|") if hasattr(owner, a))
    fn = getattr(owner, attr)

    def timed(*a, **k):
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            acc[key] = acc.get(key, 0.0) + time.perf_counter() - t

    setattr(owner, attr, timed)


def child(name):
    """One cold build in this process: its phases, compiler CPU time and callbacks (JSON)."""
    import importlib

    import build   # bench/build.py: the problems and the engine timer

    acc = {}
    for key, (module, *attrs) in PHASES.items():
        mod = importlib.import_module(module)
        for attr in attrs:
            owner, _, leaf = attr.rpartition(".")
            _timed(acc, key, getattr(mod, owner) if owner else mod, leaf)
    _count_c_bytes(acc)
    engine = build._engine_timer()
    problem_of = build.problem_builders()[name]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    problem = problem_of()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = {"engine_s": engine[0], **acc,
           "compiler_cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
           "cached": all(getattr(b.functions, "cached", False)
                         for b in problem.transcription.blocks),
           **dict(zip(("callbacks_s", "callbacks_cpu_s"), _callbacks(problem)))}
    print(json.dumps(out))


def _count_c_bytes(acc):
    """``acc["c_bytes"]``: the bytes of C source each compiler run of the build compiles."""
    from ntgpy.codegen import cache

    fn = cache.compile_units if hasattr(cache, "compile_units") else None
    if fn is None:   # an older tree: no count
        return

    def counted(cmd, flags, source, *a, **k):
        acc["c_bytes"] = acc.get("c_bytes", 0) + len(source)
        return fn(cmd, flags, source, *a, **k)

    cache.compile_units = counted


def _callbacks(problem, repeats=9, points=5):
    """Wall and CPU seconds of one IPOPT iteration's callbacks (as ``bench/build.py``)."""
    import numpy as np
    from callbacks import callback_seconds

    params = (np.zeros((problem.system.nparams, problem.timepts.size))
              if problem.system.nparams else None)
    nlp = problem.nlp(params=params)
    rng = np.random.default_rng(0)
    lam = rng.normal(size=nlp.m)
    return callback_seconds(nlp, lambda: 0.01 * rng.normal(size=(points, nlp.n)), lam, repeats)


def _spawn(name, flags, root=ROOT):
    with tempfile.TemporaryDirectory(prefix="ntgpy-cold-") as cache:
        env = dict(os.environ, XDG_CACHE_HOME=cache, PYTHONPATH=root, NTGPY_BENCH_ROOT=root,
                   OPENBLAS_NUM_THREADS="1", NTGPY_CFLAGS=flags)
        for k in ("NTGPY_CODEGEN", "NTGPY_CACHE_DIR"):
            env.pop(k, None)
        res = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True,
                             text=True, env=env, check=False, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(f"{name} ({flags!r}): {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", nargs="*", help=f"problems (default: {' '.join(PROBLEMS)})")
    ap.add_argument("--variant", action="append", default=[],
                    help="NAME=FLAGS: extra compiler flags (repeatable)")
    ap.add_argument("--baseline", help="another ntgpy tree (e.g. /work/main) built beside, "
                                       "with its own flags, as the variant 'baseline'")
    ap.add_argument("--child")
    ap.add_argument("--output", default=os.path.join(HERE, "build_cold.json"))
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    variants = {k: (f, ROOT) for k, f in (v.split("=", 1) for v in args.variant)}
    variants = variants or {"default": ("", ROOT)}
    if args.baseline:
        variants["baseline"] = ("", args.baseline)
    names = args.only or list(PROBLEMS)
    record = {"load_before": os.getloadavg(), "repeats": args.repeats, "variants": variants,
              "cpus": os.cpu_count(), "builds": {}}
    runs = {(n, v): [] for n in names for v in variants}
    for _ in range(args.repeats):   # interleaved: the load drifts alike over the variants
        for n in names:
            for v, (flags, root) in variants.items():
                r = _spawn(n, flags, root)
                assert not r["cached"], f"{n}: a cold build was a cache hit"
                runs[n, v].append(r)
    for (n, v), rs in runs.items():
        keys = [k for k in rs[0] if k.endswith("_s") or k == "c_bytes"]
        rec = {k: statistics.median(r.get(k, 0.0) for r in rs) for k in keys}
        rec["engine_runs_s"] = [r["engine_s"] for r in rs]
        record["builds"].setdefault(n, {})[v] = rec
        print(f"{n:18s} {v:10s} engine {rec['engine_s']:.3f} s (symbolic "
              f"{rec.get('symbolic_s', 0):.3f}, print {rec.get('print_s', 0):.3f}, compile "
              f"{rec.get('compile_s', 0):.3f} [cpu {rec['compiler_cpu_s']:.3f}, "
              f"{rec.get('c_bytes', 0) / 1e3:.0f} kB of C], load "
              f"{rec.get('load_s', 0):.3f}); callbacks {rec['callbacks_s'] * 1e3:.3f} ms "
              f"[cpu {rec['callbacks_cpu_s'] * 1e3:.3f}]",
              flush=True)
    record["load_after"] = os.getloadavg()
    with open(args.output, "w") as fh:
        json.dump(record, fh, indent=1)
    print(f"wrote {args.output}; load {record['load_before']} -> {record['load_after']}")


if __name__ == "__main__":
    main()
