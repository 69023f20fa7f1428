"""Long closed loops keep flat memory and flat per-update time (issue 12).

A 1000-update centralized run (Fig. 2's problem) and a 400-update distributed run (Fig. 3's,
Algorithm 1) of the paper's oscillators through ``ntgpy.closed_loop.run``. A solver callable
(``ntgpy.solve`` itself, so the runs are the figures' own) notes, at every update, the wall
clock and the process's resident memory (``/proc/self/statm``); the JSON gives the median
update time and the RSS over the first and the last 100 updates, and their ratios.

Run ``python bench/long_runs.py [--centralized 1000] [--distributed 400] [--solver ipopt]``;
writes ``bench/long_runs.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import ntgpy
from ntgpy.distributed import DistributedOptions
from ntgpy.models import chain_rhc as cr
from ntgpy.results import jsonable
from ntgpy.rhc import RHCOptions

OUT = Path(__file__).resolve().parent / "long_runs.json"
PAGE = os.sysconf("SC_PAGE_SIZE")


def _rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


class _Probe:
    """``ntgpy.solve`` that notes (time, RSS) at the first solve of each update: every
    ``per_update``-th call (one solve per update centralized, one per agent in Algorithm 1,
    in order on the default in-process executor)."""

    def __init__(self, solver, per_update=1):
        self.solver, self.per_update, self.marks, self.calls = solver, per_update, [], 0

    def __call__(self, problem, guess, **kw):
        if self.calls % self.per_update == 0:
            self.marks.append((time.perf_counter(), _rss_mb()))
        self.calls += 1
        if self.solver == "ipopt" and guess is not None:
            kw["options"] = {**ntgpy.rhc.WARM_START_IPOPT_OPTIONS, **(kw.get("options") or {})}
        return ntgpy.solve(problem, guess, solver=self.solver, **kw)


def _summary(marks, res, window=100):
    t = np.array([m[0] for m in marks])
    rss = np.array([m[1] for m in marks])
    dt = np.diff(t)
    w = min(window, dt.size // 3)
    first, last = np.median(dt[:w]), np.median(dt[-w:])
    return {"n_updates": len(res.updates), "n_fallbacks": res.n_fallbacks,
            "status": res.status, "run_wall_s": res.wall_s, "window": w,
            "update_s_median_first": first, "update_s_median_last": last,
            "update_time_ratio_last_first": last / first,
            "rss_mb_first": float(np.median(rss[:w])), "rss_mb_last": float(np.median(rss[-w:])),
            "rss_growth_mb": float(np.median(rss[-w:]) - np.median(rss[:w])),
            "rss_growth_mb_per_100_updates": float(
                (np.median(rss[-w:]) - np.median(rss[:w])) / max(1, rss.size - w) * 100)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--centralized", type=int, default=1000)
    ap.add_argument("--distributed", type=int, default=400)
    ap.add_argument("--solver", default="ipopt", choices=("ipopt", "sqp"))
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    out = {"what": __doc__.split("\n\n")[0], "solver": args.solver,
           "machine": {"platform": platform.platform(), "cores": os.cpu_count(),
                       "load_start": load0}}
    if args.centralized:
        probe = _Probe(args.solver)
        res = cr.run_centralized(n_updates=args.centralized, options=RHCOptions(solver=probe))
        out["centralized"] = _summary(probe.marks, res)
    if args.distributed:
        probe = _Probe(args.solver, per_update=3)   # the paper's three agents
        res = cr.run_distributed(n_updates=args.distributed, initial=cr.initial_solve(),
                                 options=DistributedOptions(solver=probe))
        out["distributed"] = _summary(probe.marks, res)
    out["machine"]["load_end"] = os.getloadavg()
    args.out.write_text(json.dumps(jsonable(out), indent=1))
    for k in ("centralized", "distributed"):
        if k in out:
            s = out[k]
            print(f"{k}: {s['n_updates']} updates, {s['n_fallbacks']} fallbacks; update time "
                  f"{s['update_s_median_first'] * 1e3:.1f} -> {s['update_s_median_last'] * 1e3:.1f}"
                  f" ms (x{s['update_time_ratio_last_first']:.2f}); RSS {s['rss_mb_first']:.0f} "
                  f"-> {s['rss_mb_last']:.0f} MB")
    print(f"wrote {args.out}; load {load0} -> {out['machine']['load_end']}")


if __name__ == "__main__":
    main()
