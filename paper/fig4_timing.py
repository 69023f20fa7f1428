"""Fig. 4 of Dunbar (CDC 2006): per-update solve time, centralized (top) and per agent (bottom).

The paper timed, with MATLAB's ``cputime``, each receding horizon update of the centralized
problem (81 variables, the run of Fig. 2) and of each agent's problem (27 variables, solved in
parallel, the run of Fig. 3) with ``fmincon``, and reports the distributed problems solved
43–58 times faster, 50 times on average. The text does not say how fmincon's gradients were
obtained, nor its options, nor how many updates Fig. 4 shows.

This script repeats the measurement for two back ends of :func:`ntgpy.solve`:

* ``slsqp-fd``: scipy's SLSQP with finite-difference gradients (our stand-in for fmincon,
  assuming no user-supplied gradients -- an assumption, not the paper's statement:
  ``solver="scipy", method="SLSQP", derivatives="finite-difference"``);
* ``ipopt``: IPOPT with exact derivatives (ntgpy's default).

Each solve is timed alone (process CPU time, as ``cputime``, and wall time; the numbers are the
back end's ``solve_cpu_s``/``solve_wall_s``) with BLAS pinned to one thread (threadpoolctl and
``OPENBLAS_NUM_THREADS=1``). The distributed run starts from the same back end's centralized
solve at t_0 (Assumption 4), which is also update 0 of its centralized run.

The ratio of update k is the centralized solve time divided by the agents' time "in parallel",
i.e. the slowest agent of that update (``ratio``); ``ratio_mean_agent`` divides by the mean
agent instead. Updates k = 1..K−1 (k = 0 is the centralized initial solve in both runs).

SLSQP with finite differences takes seconds per centralized solve, so by default it runs on
the first ``--slsqp-updates`` (10) updates of the closed loop only; ``--full`` runs the whole
67-update closed loop for both back ends (several minutes). The JSON says which.

Writes ``figures/fig4.png`` and ``figures/fig4.json``. Its results are timings, which differ
at every run: ``make bench`` runs it, not ``make figures`` (so that a re-run of the figures
leaves the tree clean). ``plot`` redraws the PNG from the JSON alone.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads BLAS (threadpoolctl pins it again)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import FIGURES, figure_path, save_figure, write_json  # noqa: E402
from fig2_centralized import N_UPDATES  # noqa: E402

import ntgpy  # noqa: E402
from ntgpy.distributed import AgentUpdate, DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.plot import plot_updates  # noqa: E402
from ntgpy.results import UpdateRecord  # noqa: E402
from ntgpy.rhc import RHCOptions  # noqa: E402

PAPER_RATIO = {"min": 43.0, "mean": 50.0, "max": 58.0}
BACKENDS = ("slsqp-fd", "ipopt")


def _slsqp_fd(problem, initial_guess=None, **kw):
    """:func:`ntgpy.solve` as scipy SLSQP with finite differences (both controllers' solver)."""
    return ntgpy.solve(problem, initial_guess, solver="scipy", method="SLSQP",
                       derivatives="finite-difference", **kw)


def run_backend(name, n_updates):
    """Centralized (Fig. 2) and distributed (Fig. 3) closed loops with one back end."""
    solver = "ipopt" if name == "ipopt" else _slsqp_fd
    w0 = time.perf_counter()
    cen = cr.run_centralized(n_updates=n_updates, options=RHCOptions(solver=solver))
    w1 = time.perf_counter()
    init = cen.plans[0]  # update 0 = the centralized solve at t_0 (Assumption 4)
    if not cen.updates[0].success:
        raise RuntimeError(f"{name}: the centralized solve at t_0 failed")
    dis = cr.run_distributed(n_updates=n_updates, initial=init,
                             options=DistributedOptions(solver=solver))
    w2 = time.perf_counter()
    return cen, dis, (w1 - w0, w2 - w1)


def _stats(x):
    x = np.asarray(x, dtype=float)
    return {"min": float(np.min(x)), "mean": float(np.mean(x)), "median": float(np.median(x)),
            "max": float(np.max(x))}


def summarize(name, cen, dis, run_wall, n_updates, prefix):
    c_cpu = np.array([u.solve_cpu_s for u in cen.updates])
    c_wall = np.array([u.solve_wall_s for u in cen.updates])
    solved = [u.agents for u in dis.updates if u.kind == "solve"]  # update 0: initial plan
    a_cpu = np.array([[r.solve_cpu_s for r in up] for up in solved])    # (K-1, 3)
    a_wall = np.array([[r.solve_wall_s for r in up] for up in solved])
    k = np.arange(1, 1 + a_cpu.shape[0])
    out = {
        "solver": "scipy SLSQP, finite-difference gradients" if name == "slsqp-fd"
        else "IPOPT (cyipopt), exact gradient/Jacobian/Hessian",
        "n_updates": n_updates,
        "closed_loop": "prefix" if prefix else "full",
        "update_times": [float(u.t) for u in cen.updates],
        "centralized": {"n_variables": int(cen.updates[0].coefs.size),
                        "cpu_s": c_cpu, "wall_s": c_wall,
                        "iterations": [u.iterations for u in cen.updates],
                        "success": [u.success for u in cen.updates],
                        # statistics over the warm-started updates k >= 1 (k = 0 starts from 0)
                        "cpu_s_stats": _stats(c_cpu[1:]), "wall_s_stats": _stats(c_wall[1:])},
        "agents": {"n_variables": int(cr.PAPER_COLLOCATION.basis().ncoef),
                   "update_index": k, "cpu_s": a_cpu, "wall_s": a_wall,
                   "iterations": [[r.iterations for r in up] for up in solved],
                   "success": [[r.success for r in up] for up in solved],
                   "n_fallbacks": dis.n_fallbacks,
                   "cpu_s_stats": _stats(a_cpu), "wall_s_stats": _stats(a_wall)},
        "run_wall_s": {"centralized": run_wall[0], "distributed": run_wall[1]},
    }
    for clock, C, A in (("cpu", c_cpu, a_cpu), ("wall", c_wall, a_wall)):
        r = C[k] / A.max(axis=1)
        rm = C[k] / A.mean(axis=1)
        out[f"ratio_{clock}"] = dict(_stats(r), per_update=r)
        out[f"ratio_mean_agent_{clock}"] = dict(_stats(rm), per_update=rm)
    return out


def records(d):
    """A backend's centralized and agent update records, rebuilt from its fig4.json entry (what
    :func:`ntgpy.plot.plot_updates` draws)."""
    t = np.asarray(d["update_times"])
    c = d["centralized"]
    cen = [UpdateRecord(t=t[k], state=np.zeros(0), success=ok, iterations=it,
                        solve_cpu_s=cpu, solve_wall_s=wall)
           for k, (ok, it, cpu, wall) in enumerate(zip(c["success"], c["iterations"],
                                                        c["cpu_s"], c["wall_s"]))]
    a = d["agents"]
    dis = [UpdateRecord(t=t[k], state=np.zeros(0), success=all(oks), agents=tuple(
               AgentUpdate(cost=np.nan, iterations=it, solve_wall_s=wall, solve_cpu_s=cpu,
                           status=0, success=ok, fallback=not ok)
               for ok, it, cpu, wall in zip(oks, its, cpus, walls)))
           for k, oks, its, cpus, walls in zip(a["update_index"], a["success"],
                                               a["iterations"], a["cpu_s"], a["wall_s"])]
    return cen, dis


def plot(data, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(BACKENDS), figsize=(12, 7), sharex="col",
                             constrained_layout=True)
    for col, name in enumerate(BACKENDS):
        d = data["backends"][name]
        t = np.asarray(d["update_times"])
        cen, dis = records(d)
        span = (f"first {d['n_updates']} of {N_UPDATES} updates only (t_k ≤ {t[-1]:.2f} s)"
                if d["closed_loop"] == "prefix" else f"all {d['n_updates']} updates")
        ax = axes[0, col]
        plot_updates(cen, clock="cpu", axes={"solve time": ax},
                     line_kw={"color": "k", "label": "CPU time"})
        plot_updates(cen, clock="wall", axes={"solve time": ax},
                     line_kw={"color": "0.6", "ls": "--", "lw": 0.8, "marker": "",
                              "label": "wall"})
        ax.set(ylabel="centralized solve (ms)")
        ax.set_title(f"{name}: centralized problem ({d['centralized']['n_variables']} "
                     f"variables)\n{span}", fontsize=10,
                     color="C3" if d["closed_loop"] == "prefix" else "k")
        ax = axes[1, col]
        plot_updates(dis, clock="cpu", axes={"solve time": ax})
        for line in ax.get_lines():   # agents 1-based, as in the paper
            if line.get_gid() == "solve time":
                line.set_label(f"agent {int(line.get_label().split()[-1]) + 1} (CPU)")
        r = d["ratio_cpu"]
        ax.set(xlabel="update time t_k (s)", ylabel="agent solve (ms)")
        ax.set_title(f"each agent ({d['agents']['n_variables']} variables), in parallel\n"
                     f"centralized / slowest agent (CPU): {r['min']:.1f}–{r['max']:.1f}×, "
                     f"mean {r['mean']:.1f}×\n({span}; paper: 43–58×, mean 50×)",
                     fontsize=9)
        for a in axes[:, col]:
            a.legend(fontsize=8)
            a.set_ylim(bottom=0)
    fig.suptitle("Fig. 4: computation time per receding horizon update (BLAS on one thread)")
    save_figure(fig, path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true",
                    help=f"run SLSQP-FD over the whole closed loop ({N_UPDATES} updates)")
    ap.add_argument("--slsqp-updates", type=int, default=10,
                    help="updates of the SLSQP-FD prefix (default 10)")
    ap.add_argument("--replot", action="store_true",
                    help="redraw figures/fig4.png from figures/fig4.json (no runs)")
    args = ap.parse_args(argv)
    if args.replot:
        plot(json.loads((FIGURES / "fig4.json").read_text()), figure_path("fig4"))
        return
    from threadpoolctl import threadpool_info, threadpool_limits

    t_start = time.perf_counter()
    n_slsqp = N_UPDATES if args.full else max(2, min(args.slsqp_updates, N_UPDATES))
    data = {"paper": {"ratio": PAPER_RATIO, "clock": "MATLAB cputime", "solver":
                      "fmincon (gradients and options not stated)", "n_variables": [81, 27]},
            "definition": "ratio = centralized solve time / slowest agent's solve time at the "
                          "same update (agents solve in parallel); updates k >= 1",
            "machine": {"platform": platform.platform(), "cores": os.cpu_count(),
                        "python": platform.python_version(), "loadavg_start": os.getloadavg()},
            "backends": {}}
    with threadpool_limits(limits=1):
        for name in BACKENDS:
            n = N_UPDATES if name == "ipopt" else n_slsqp
            cen, dis, wall = run_backend(name, n)
            data["backends"][name] = summarize(name, cen, dis, wall, n, n < N_UPDATES)
        data["blas"] = [{k: v for k, v in lib.items() if k in ("internal_api", "num_threads",
                                                                 "version")}
                        for lib in threadpool_info()]
    data["machine"]["loadavg_end"] = os.getloadavg()
    data["script_wall_s"] = time.perf_counter() - t_start
    write_json("fig4", data, keep_timing=True)
    plot(data, figure_path("fig4"))
    for name in BACKENDS:
        d = data["backends"][name]
        rc, rw = d["ratio_cpu"], d["ratio_wall"]
        print(f"fig4 {name} ({d['closed_loop']}, {d['n_updates']} updates): centralized "
              f"median {d['centralized']['cpu_s_stats']['median'] * 1e3:.1f} ms CPU, agent "
              f"median {d['agents']['cpu_s_stats']['median'] * 1e3:.1f} ms CPU; ratio CPU "
              f"{rc['min']:.1f}–{rc['max']:.1f}× (mean {rc['mean']:.1f}×), wall "
              f"{rw['min']:.1f}–{rw['max']:.1f}× (mean {rw['mean']:.1f}×); paper 43–58× (50×);"
              f" {d['agents']['n_fallbacks']} fallbacks")
    print(f"fig4: {data['script_wall_s']:.1f} s")


if __name__ == "__main__":
    main()
