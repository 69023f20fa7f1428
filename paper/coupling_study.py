"""Beyond the paper: coupling strength κ × update period δ (issue 7).

Section V of Dunbar (CDC 2006) closes with an untested hypothesis: for systems with stronger
dynamic coupling than the walking robot's (β = 0.025), the distributed response stays close to
the centralized one if the update period δ is small enough. This script tests it on the
paper's own model with both coupling terms scaled by κ (``coupling=κ`` of
:func:`ntgpy.models.walking_robot.drift`: the 0.1 (θ̇_2 − θ̇_3) velocity coupling and the
0.057 θ_1 θ̇_1 term), from the paper's initial state θ = (40°, 3°, −3°), T = 6 s, a = b = 0.1
(as the paper ran), IPOPT.

For every grid point (κ, δ):

* theory (:mod:`ntgpy.theory`, linearisation with coupling κ): Assumption 2 (A_di and A_c
  Hurwitz under u = −Kz), Assumption 3 (λ_max(P A_o + A_o^T P − Q̂/2) ≤ 0), conditions
  (11)–(13) for the paper's design (q = 90, r = 6, ε = 0.2) with this δ, in the reading of
  ``paper/conditions.py``: the paper's Lyapunov equation and the paper's time scaling (T → 1,
  δ_scaled = δ/T = δ/6; P, Q̂, K, A_o in seconds; β = β̂/α̂, γ = γ̂/α̂ computed, Euclidean).
  Also: whether *some* design (q, r) satisfies (11)–(13) at this δ
  (:func:`ntgpy.theory.find_certifying_q_r`), and the consistent time scaling
  (σ = α̂ t, NOTES.md erratum 3), which certifies nothing;
* where the terminal gains stop stabilising (A_c, or A_di, not Hurwitz) nothing is run: the
  point is marked. (For κ ≳ 25 A_c is unstable; for κ ≳ 50 even A_d2 = A_d3 are, so the
  theory's P_i do not exist and the paper's problems cannot even be built.)
* otherwise the centralized RHC (81 variables) and the distributed RHC (Algorithm 1, 3 × 27
  variables, initialised by the centralized solve at t_0: Assumption 4) over the same
  horizon; the closed-loop cost C and D (trapezoid integral of Σ_i ‖z_i‖²_{Q_i} + R_i u_i²
  over [0, t_final]), the gap (D − C)/C, max_t |θ_D − θ_C| per angle, the failed solves /
  fallbacks of both runs and the IPOPT statuses of the agents' solves.

The grid points are independent and run in a ``concurrent.futures.ProcessPoolExecutor``
(2 workers by default; ``--workers 1`` runs in-process). Each worker builds the centralized
problem, its t_0 solve and the agents' problems once per κ (they do not depend on δ).

Writes ``figures/coupling_study.json`` and ``figures/coupling_study.png`` (heat map κ × δ,
colour = cost gap, with marks). Not part of ``make figures``; ``make study`` runs the default
grid: 30 points, 20 of them simulated, 10 s each; measured 926 s wall with 2 workers on the
project's shared 2-core machine (load average up to 7 from other jobs) and 771 CPU s in the
workers, i.e. about 6.5 min on an idle machine (the largest point, κ = 10 at δ = 0.0375 s,
takes 254 CPU s). Each run's numbers are in the JSON under ``"timing"``.

Run ``python paper/coupling_study.py [--kappa 1 3 10] [--delta 0.3 0.15] [--t-final 10]
[--workers 2]``; ``--replot`` redraws the PNG from the JSON, ``--from-json PATH`` re-arranges
an earlier run's points (no simulation).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import pathlib
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(HERE), str(ROOT)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import _common  # noqa: E402

from ntgpy import theory  # noqa: E402
from ntgpy.distributed import simulate_distributed  # noqa: E402
from ntgpy.models import walking_robot as wr  # noqa: E402
from ntgpy.models import walking_robot_ocp as wo  # noqa: E402
from ntgpy.rhc import closed_loop_cost  # noqa: E402

DEFAULT_KAPPA = (1.0, 3.0, 5.0, 10.0, 30.0, 100.0)
DEFAULT_DELTA = (0.6, 0.3, 0.15, 0.075, 0.0375)
DEFAULT_T_FINAL = 10.0
DEFAULT_WORKERS = 2
NAME = "coupling_study"
Q_MAX = 10**6
R_MAX = 50
CLOSE_GAP = 0.01       # "close": |(D − C)/C| ≤ 1 %, ...
CLOSE_THETA = 0.05     # ... max_t |θ_D − θ_C| ≤ 0.05 rad (the Fig. 2 test's tolerance) ...
                       # ... and no fallback in either run

READING = ("paper Lyapunov equation P A_d + A_d^T P = -Qhat; paper time scaling (T -> 1, "
           "delta_scaled = delta/T = delta/6 s; P, Qhat, K, A_o unscaled); beta = "
           "beta_hat/alpha_hat, gamma = gamma_hat/alpha_hat computed from the linearisation "
           "with coupling kappa (Euclidean norms); design q = 90, r = 6, epsilon = 0.2, "
           "T = 6 s (the main reading of paper/conditions.py)")


def figures_dir():
    """Output directory: ``$NTGPY_FIGURES`` if set (read at call time), else figures/."""
    env = os.environ.get("NTGPY_FIGURES")
    return pathlib.Path(env) if env else _common.FIGURES


# --------------------------------------------------------------------------------------------
# theory at one grid point (no simulation)
# --------------------------------------------------------------------------------------------
def certifying_design(constants, delta_scaled, n_agents=wr.N_AGENTS, q_max=Q_MAX, r_max=R_MAX):
    """A design {"q", "r"}, q ≤ q_max, r ≤ r_max, satisfying (11)–(13) at δ, or None if none does.

    ``constants`` = (λ, c, γ_K, β) of Theorem 1 in the paper's time scaling (T = 1); the search
    (smallest r that admits some q, and for it the smallest q) is
    :func:`ntgpy.theory.find_certifying_q_r`.
    """
    found = theory.find_certifying_q_r(*constants, 1.0, delta_scaled, n_agents, q_max, r_max)
    return None if found is None else {"q": found[0], "r": found[1]}


def theory_point(kappa, delta, setup=wr.PAPER):
    """Assumptions 2–3 and conditions (11)–(13) at (κ, δ); ``"terminal_gains_stabilise"``
    is False (and the point is not run) when A_c or some A_di is not Hurwitz.

    Returns a JSON-ready dict.
    """
    lin = wr.linearization(setup.params, kappa)
    a2 = theory.assumption2(lin.A, lin.B_blocks, setup.gains(), -1)
    out = {
        "assumption2": {"holds": a2.holds, "max_real_eig_Ac": a2.max_real_Ac,
                        "max_real_eig_Ad": a2.max_real_Ad.tolist()},
        "terminal_gains_stabilise": a2.holds,
        "assumption3": None, "conditions_paper_design": None,
        "conditions_hold_paper_design": False, "certifying_design": None,
        "conditions_hold_consistent_scaling": None,
    }
    if not np.all(a2.max_real_Ad < 0):
        out["note"] = ("A_d not Hurwitz: the Lyapunov matrices P_i of Section III do not exist "
                       "(the paper's problems cannot be built)")
        return out
    spec = wr.paper_spec(coupling=kappa, setup=setup)
    a3 = theory.assumption3(spec, "Qhat")
    design = dataclasses.replace(wr.paper_design(setup), delta=float(delta))
    ev = theory.evaluate_conditions(spec, design, "paper")
    ev_c = theory.evaluate_conditions(spec, design, "consistent")
    c11, c12, c13 = ev.condition11, ev.condition12, ev.condition13
    out.update(
        assumption3={"max_eig": a3.max_eig, "holds": a3.holds},
        conditions_paper_design={
            "delta_scaled": ev.delta, "T_scaled": ev.T, "beta": ev.beta, "gamma": ev.gamma,
            "decay_rate": ev.decay_rate, "c": ev.c.value, "gamma_K": ev.gamma_k,
            "cond11_lower": c11.lower, "cond11_lower_holds": c11.lower_holds,
            "cond11_upper_lhs": c11.upper_lhs, "cond11_upper_rhs": c11.upper_rhs,
            "cond11_upper_holds": c11.upper_holds, "cond11_feasible": c11.feasible,
            "cond11_delta_window_s": [c11.lower * design.T, c11.delta_max * design.T],
            "cond12_lhs": c12.lhs, "cond12_holds": c12.holds,
            "cond13_holds": c13.holds, "cond13": [c13.T, c13.eight_delta, c13.q_plus_1,
                                                  c13.q_bound],
            "holds": ev.holds},
        conditions_hold_paper_design=bool(ev.holds),
        certifying_design=certifying_design(
            (ev.decay_rate, ev.c.value, ev.gamma_k, ev.beta), ev.delta),
        conditions_hold_consistent_scaling=bool(ev_c.holds),
    )
    out["assumptions_and_conditions_hold"] = bool(a2.holds and a3.holds and ev.holds)
    return out


# --------------------------------------------------------------------------------------------
# simulation at one grid point
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _centralized(kappa):
    """Per process: the centralized problem at coupling κ and its t_0 solve (Assumption 4).

    Neither depends on δ. Returns (problem, initial SolveResult or the RuntimeError message,
    build and solve wall seconds).
    """
    t0 = time.perf_counter()
    prob = wo.centralized_problem(wr.PAPER, coupling=kappa)
    t1 = time.perf_counter()
    try:
        init = wo.initial_solve(wr.PAPER, kappa, problem=prob)
    except RuntimeError as exc:
        init = str(exc)
    return prob, init, t1 - t0, time.perf_counter() - t1


@functools.lru_cache(maxsize=8)
def _agents(kappa):
    """Per process: the three agents at coupling κ (their Problem 1 built once: the agent
    models ignore δ, so the δ-independent ``wr.PAPER`` setup keys the per-process cache of
    :mod:`ntgpy.distributed` and one build serves every δ)."""
    t0 = time.perf_counter()
    agents = wo.coupled_agents(wr.PAPER, kappa)
    agents.models()
    return agents, time.perf_counter() - t0


def _cost(res, t_final):
    keep = res.time <= t_final + 1e-9
    c = closed_loop_cost(res.time[keep], wo.stage_costs(res.states[:, keep],
                                                        res.inputs[:, keep]))
    return c


def _status_counts(statuses):
    vals, counts = np.unique(np.asarray(statuses, dtype=int), return_counts=True)
    return {str(v): int(n) for v, n in zip(vals, counts)}


def simulate_point(kappa, delta, t_final):
    """Centralized and distributed RHC at (κ, δ) over [0, t_final]; JSON-ready dict.

    Both runs use ``n = ceil(t_final/δ)`` updates, the same fine grid (0.01 s) and the same
    initial state; the distributed run does what
    :func:`ntgpy.models.walking_robot_ocp.run_distributed` does (a = b = 0.1), with the agents
    and the t_0 solve built once per κ (see :func:`_agents`).
    """
    w0, p0 = time.perf_counter(), time.process_time()
    setup = dataclasses.replace(wr.PAPER, delta=float(delta))
    n = int(math.ceil(t_final / delta - 1e-9))
    prob, init, build_s, init_s = _centralized(kappa)
    out = {"n_updates": n, "centralized_build_s": build_s, "initial_solve_s": init_s}
    if isinstance(init, str):
        out.update(status="initial solve failed", error=init)
        return out
    c0 = time.perf_counter()
    cen = wo.run_centralized(setup, n, coupling=kappa, problem=prob, progress=False)
    c1 = time.perf_counter()
    agents, agents_s = _agents(kappa)
    z0 = wr.to_z(setup.x0(), setup.params)
    d0 = time.perf_counter()
    dis = simulate_distributed(agents, z0, init, delta=setup.delta, n_updates=n, a=0.1, b=0.1,
                               progress=False)
    d1 = time.perf_counter()
    if cen.states.shape != dis.states.shape or not np.allclose(cen.time, dis.time):
        raise RuntimeError("centralized and distributed runs are on different time grids")
    C, D = _cost(cen, t_final), _cost(dis, t_final)
    keep = cen.time <= t_final + 1e-9
    dtheta = np.abs(dis.states[0::2, keep] - cen.states[0::2, keep]).max(axis=1)
    recs = [r for up in dis.updates for r in up]
    out.update(
        status="ran",
        cost_C=float(C.sum()), cost_D=float(D.sum()),
        cost_C_per_agent=C, cost_D_per_agent=D,
        cost_gap=float((D.sum() - C.sum()) / C.sum()),
        max_abs_theta_D_minus_C=dtheta, max_abs_theta_D_minus_C_all=float(dtheta.max()),
        centralized={"n_failed_solves": sum(not u.success for u in cen.updates),
                     "n_fallbacks": cen.n_fallbacks, "n_solves": len(cen.updates),
                     "status_counts": _status_counts([u.status for u in cen.updates]),
                     "max_abs_u_between_timepts": cen.max_abs_input_between_timepts,
                     "run_wall_s": c1 - c0},
        distributed={"n_fallbacks": dis.n_fallbacks, "n_agent_solves": len(recs),
                     "fallbacks_by_agent": [sum(up[i].fallback for up in dis.updates)
                                            for i in range(wr.N_AGENTS)],
                     "status_counts": _status_counts([r.status for r in recs]),
                     "max_feasible_violation": dis.max_feasible_violation,
                     "agent_solve_wall_s_median": float(np.median(
                         [r.solve_wall_s for r in recs])) if recs else None,
                     "max_abs_u_between_timepts": dis.max_abs_input_between_timepts,
                     "run_wall_s": d1 - d0, "agents_build_s": agents_s},
        final_theta_error_C=np.abs(cen.states[0::2, -1]),
        final_theta_error_D=np.abs(dis.states[0::2, -1]),
    )
    out["failed"] = bool(out["centralized"]["n_fallbacks"] or dis.n_fallbacks)
    out["wall_s"] = time.perf_counter() - w0
    out["cpu_s"] = time.process_time() - p0
    return out


def run_point(kappa, delta, t_final, simulate=True):
    """One grid point: theory, then (if the terminal gains stabilise) both runs.

    Errors of a run are recorded in the point (``"status": "error"``), never raised, so one
    bad point does not lose the grid.
    """
    point = {"kappa": float(kappa), "delta": float(delta), "t_final": float(t_final)}
    point["theory"] = theory_point(kappa, delta)
    if not point["theory"]["terminal_gains_stabilise"]:
        point["status"] = "not run: A_c not Hurwitz (terminal gains do not stabilise)"
        point["marked_unstable"] = True
        return point
    point["marked_unstable"] = False
    if not simulate:
        point["status"] = "not run (theory only)"
        return point
    try:
        point.update(simulate_point(kappa, delta, t_final))
    except Exception as exc:  # noqa: BLE001 - recorded in the JSON
        point.update(status="error", error=f"{type(exc).__name__}: {exc}")
    return point


def _worker_init():
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)   # one BLAS thread per worker: 2 workers on 2 cores
    except ImportError:  # pragma: no cover
        pass


def _expected_cost(kappa, delta, t_final):
    """Rough relative cost of a point, for scheduling the longest first (LPT)."""
    return (t_final / delta) * (1.0 + kappa)


def _print(line):
    print(line, flush=True)


def run_grid(kappas, deltas, t_final, workers=DEFAULT_WORKERS, executor=None, progress=_print):
    """All grid points (independent) on a process pool; returns the list of point dicts."""
    tasks = [(float(k), float(d)) for k in kappas for d in deltas]
    # theory first (cheap, in-process); only stabilising points go to the pool
    points = {}
    to_run = []
    for k, d in tasks:
        p = run_point(k, d, t_final, simulate=False)
        points[(k, d)] = p
        if not p["marked_unstable"]:
            to_run.append((k, d))
    to_run.sort(key=lambda kd: -_expected_cost(kd[0], kd[1], t_final))
    own = executor is None and workers > 1 and len(to_run) > 1
    if executor is None and not own:
        for k, d in to_run:
            points[(k, d)] = run_point(k, d, t_final)
            if progress:
                progress(_summary_line(points[(k, d)]))
    else:
        ex = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) if own \
            else executor
        try:
            futs = {ex.submit(run_point, k, d, t_final): (k, d) for k, d in to_run}
            for f in as_completed(futs):
                k, d = futs[f]
                try:
                    points[(k, d)] = f.result()
                except Exception as exc:  # noqa: BLE001 - a crashed worker loses one point
                    points[(k, d)].update(status="error", error=f"{type(exc).__name__}: {exc}")
                if progress:
                    progress(_summary_line(points[(k, d)]))
        finally:
            if own:
                ex.shutdown()
    return [points[t] for t in tasks]


def _summary_line(p):
    head = f"kappa={p['kappa']:g} delta={p['delta']:g}: "
    if p.get("status") != "ran":
        return head + p.get("status", "?") + (f" ({p['error']})" if "error" in p else "")
    return (head + f"gap {100 * p['cost_gap']:+.3f} % (C {p['cost_C']:.4g}, D {p['cost_D']:.4g}),"
            f" max|thD-thC| {p['max_abs_theta_D_minus_C_all']:.3g} rad, fallbacks C "
            f"{p['centralized']['n_fallbacks']} D {p['distributed']['n_fallbacks']}/"
            f"{p['distributed']['n_agent_solves']}, {p['wall_s']:.0f} s")


# --------------------------------------------------------------------------------------------
# findings, JSON, figure
# --------------------------------------------------------------------------------------------
def findings(points, kappas, deltas):
    """Per κ: how the gap and the failures move as δ shrinks (the hypothesis), from the points."""
    by = {(p["kappa"], p["delta"]): p for p in points}
    rows = []
    for k in kappas:
        ran = [by[(k, d)] for d in sorted(deltas, reverse=True)
               if by[(k, d)].get("status") == "ran"]
        row = {"kappa": k, "deltas_run": [p["delta"] for p in ran],
               "cost_gap": [p["cost_gap"] for p in ran],
               "max_abs_theta_D_minus_C": [p["max_abs_theta_D_minus_C_all"] for p in ran],
               "distributed_fallback_fraction": [
                   p["distributed"]["n_fallbacks"] / max(1, p["distributed"]["n_agent_solves"])
                   for p in ran],
               "terminal_gains_stabilise": by[(k, deltas[0])]["theory"]
               ["terminal_gains_stabilise"],
               "close": [bool(abs(p["cost_gap"]) <= CLOSE_GAP
                              and p["max_abs_theta_D_minus_C_all"] <= CLOSE_THETA
                              and not p["failed"]) for p in ran]}
        if len(ran) >= 2:
            g = np.asarray(row["cost_gap"])
            row["gap_largest_delta"] = float(g[0])
            row["gap_smallest_delta"] = float(g[-1])
            row["gap_decreases_as_delta_shrinks"] = bool(np.all(np.diff(np.abs(g)) <= 0))
            row["gap_smaller_at_smallest_delta"] = bool(abs(g[-1]) < abs(g[0]))
        rows.append(row)
    return rows


def study_json(points, kappas, deltas, t_final, workers, wall_s):
    return {
        "description": ("coupling strength kappa (both coupling terms of Section V scaled) x "
                        "update period delta: centralized vs distributed RHC (Algorithm 1, "
                        "a = b = 0.1) from theta(0) = (40, 3, -3) deg, T = 6 s, IPOPT"),
        "hypothesis": ("Section V: for stronger coupling than beta = 0.025, the distributed "
                       "response stays close to the centralized one if delta is small enough"),
        "kappa": list(kappas), "delta_s": list(deltas), "t_final_s": t_final,
        "horizon_note": (f"every grid point runs ceil(t_final/delta) updates; costs and "
                         f"max|theta_D - theta_C| over [0, {t_final:g}] s"),
        "cost": ("closed-loop cost: trapezoid integral of sum_i ||z_i||^2_Q + R u_i^2 over the "
                 "simulated closed loop; gap = (D - C)/C"),
        "failure": ("centralized: failed IPOPT solves (each applies the last prediction's "
                    "remainder); distributed: agent fallbacks (a failed Problem 1 solve applies "
                    "the feasible control u_bar of eq. (7)); 'failed' = any of them"),
        "theory_reading": READING,
        "certifying_design_note": (f"a design (q, r), q <= {Q_MAX}, r <= {R_MAX}, with (11)-(13) "
                                   "in the same reading at this delta (smallest r, then smallest "
                                   "q), or null if none exists"),
        "marks": ("not run where A_c (or A_di) is not Hurwitz under u = -Kz: 'marked_unstable'"),
        "close_criterion": (f"|gap| <= {CLOSE_GAP:g}, max|theta_D - theta_C| <= {CLOSE_THETA:g} "
                            "rad and no fallback in either run (findings[].close)"),
        "points": points,
        "findings": findings(points, kappas, deltas),
        "timing": {"wall_s": wall_s, "workers": workers, "n_points": len(points),
                   "n_points_run": sum(p.get("status") == "ran" for p in points),
                   "machine": f"{platform.machine()}, {os.cpu_count()} CPUs (shared)",
                   "default_grid_budget": (
                       "the default grid (kappa " + ", ".join(f"{k:g}" for k in DEFAULT_KAPPA)
                       + "; delta " + ", ".join(f"{d:g}" for d in DEFAULT_DELTA)
                       + f" s; t_final {DEFAULT_T_FINAL:g} s for every delta; {DEFAULT_WORKERS} "
                       "workers) is chosen so that `make study` stays under 20 min on the "
                       "project's 2-core machine; wall_s is this run's wall time (shared with "
                       "other sessions' jobs), cpu_s_sum / workers what an idle machine needs"),
                   "cpu_s_sum": sum(p.get("cpu_s") or 0.0 for p in points),
                   "cpu_note": ("cpu_s: process CPU seconds of each point's worker (build, t_0 "
                                "solve when first at that kappa in the worker, both runs); "
                                "cpu_s_sum / workers estimates the wall time on an idle "
                                "machine"),
                   "point_wall_s": {f"{p['kappa']:g},{p['delta']:g}": p.get("wall_s")
                                    for p in points},
                   "point_cpu_s": {f"{p['kappa']:g},{p['delta']:g}": p.get("cpu_s")
                                   for p in points}},
    }


def plot(data, path):
    """Heat map κ × δ of the cost gap with marks; |gap| and max |θ_D − θ_C| against δ per κ."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    kappas, deltas = data["kappa"], data["delta_s"]
    by = {(p["kappa"], p["delta"]): p for p in data["points"]}
    G = np.full((len(kappas), len(deltas)), np.nan)
    for a, k in enumerate(kappas):
        for b, d in enumerate(deltas):
            p = by[(k, d)]
            if p.get("status") == "ran":
                G[a, b] = abs(p["cost_gap"])
    fig = plt.figure(figsize=(15, 6.2), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.5, 1])
    ax = fig.add_subplot(grid[:, 0])
    ax2, ax3 = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    finite = G[np.isfinite(G)]
    vmin = max(float(finite.min()) if finite.size else 1e-6, 1e-7)
    vmax = max(float(finite.max()) if finite.size else 1.0, vmin * 10)
    im = ax.imshow(G, origin="lower", cmap="viridis", norm=LogNorm(vmin=vmin, vmax=vmax),
                   aspect="auto")
    fig.colorbar(im, ax=ax, label="|cost gap| = |D − C| / C")
    for a, k in enumerate(kappas):
        for b, d in enumerate(deltas):
            p = by[(k, d)]
            th = p["theory"]
            if p.get("marked_unstable"):
                ax.add_patch(plt.Rectangle((b - 0.5, a - 0.5), 1, 1, facecolor="0.85",
                                           edgecolor="0.5", hatch="//"))
                what = "A_c, A_d" if th.get("assumption3") is None else "A_c"
                ax.text(b, a, f"{what} not\nHurwitz\n(not run)", ha="center", va="center",
                        fontsize=7)
                continue
            if p.get("status") != "ran":
                ax.text(b, a, p.get("status", "?")[:18], ha="center", va="center", fontsize=6,
                        color="red")
                continue
            lines = [f"{100 * p['cost_gap']:+.2g} %",
                     f"Δθ {p['max_abs_theta_D_minus_C_all']:.2g} rad"]
            nf, ns = p["distributed"]["n_fallbacks"], p["distributed"]["n_agent_solves"]
            ncf = p["centralized"]["n_fallbacks"]
            if nf:
                lines.append(f"D fallbacks {nf}/{ns}")
            if ncf:
                lines.append(f"C failed {ncf}")
            marks = []
            if th.get("conditions_hold_paper_design"):
                marks.append("✓")
            elif th.get("certifying_design"):
                marks.append("○")
            if th.get("assumption3") and not th["assumption3"]["holds"]:
                marks.append("A3 ✗")
            if marks:
                lines.append(" ".join(marks))
            light = np.log(G[a, b] / vmin) > 0.6 * np.log(vmax / vmin)
            ax.text(b, a, "\n".join(lines), ha="center", va="center", fontsize=7,
                    color="black" if light else "white")
            if nf or ncf:
                ax.add_patch(plt.Rectangle((b - 0.5, a - 0.5), 1, 1, fill=False,
                                           edgecolor="red", lw=2))
    ax.set_xticks(range(len(deltas)), [f"{d:g}" for d in deltas])
    ax.set_yticks(range(len(kappas)), [f"{k:g}" for k in kappas])
    ax.set(xlabel="update period δ (s)", ylabel="coupling scale κ (1 = paper)",
           title=f"cost gap (D − C)/C over {data['t_final_s']:g} s")
    for key, axis, label in (("cost_gap", ax2, "|cost gap|"),
                             ("max_abs_theta_D_minus_C_all", ax3, "max |θ_D − θ_C| (rad)")):
        for k in kappas:
            xs, ys, fb = [], [], []
            for d in deltas:
                p = by[(k, d)]
                if p.get("status") == "ran":
                    xs.append(d)
                    ys.append(max(abs(p[key]), 1e-9))
                    fb.append(bool(p["failed"]))
            if not xs:
                continue
            line, = axis.plot(xs, ys, "-", label=f"κ = {k:g}")
            for x, y, f in zip(xs, ys, fb):
                axis.plot(x, y, "o", color=line.get_color(),
                          mfc="white" if f else line.get_color())
        axis.set(xscale="log", yscale="log", ylabel=label)
        axis.set_xticks(deltas, [f"{d:g}" for d in deltas])
        axis.minorticks_off()
        axis.set_xlim(max(deltas) * 1.25, min(deltas) / 1.25)   # δ shrinks to the right
        axis.grid(True, which="major", alpha=0.3)
    ax2.set_title("against δ (hollow: runs with fallbacks or failed solves)")
    ax3.set_xlabel("update period δ (s)")
    if ax2.lines:
        ax2.legend(fontsize=8)
    fig.suptitle("Distributed (Algorithm 1, a = b = 0.1) vs centralized RHC with the coupling "
                 "terms scaled by κ")
    fig.supxlabel("red frame: fallbacks (D) or failed solves (C); ✓: (11)–(13) hold for the "
                  "paper's design q = 90, r = 6; ○: some (q, r) satisfies them; A3 ✗: "
                  "Assumption 3 fails; hatched: not Hurwitz under u = −Kz (not run)",
                  fontsize=8, x=0.01, ha="left")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kappa", type=float, nargs="+", default=list(DEFAULT_KAPPA),
                   help="coupling scales (1 = the paper)")
    p.add_argument("--delta", type=float, nargs="+", default=list(DEFAULT_DELTA),
                   help="update periods in seconds")
    p.add_argument("--t-final", type=float, default=DEFAULT_T_FINAL,
                   help="simulated seconds per run")
    p.add_argument("--workers", type=int, default=DEFAULT_WORKERS,
                   help="processes for the grid (1: in-process)")
    p.add_argument("--from-json", type=pathlib.Path, default=None,
                   help="re-arrange the points of an earlier run's JSON (no simulation)")
    p.add_argument("--replot", action="store_true",
                   help="only redraw the PNG from the existing coupling_study.json")
    a = p.parse_args(argv)
    if a.workers < 1:
        p.error(f"--workers must be >= 1, got {a.workers}")
    if not a.t_final > 0:
        p.error(f"--t-final must be > 0, got {a.t_final}")
    for d in a.delta:
        if not 0 < d <= wr.PAPER.T:
            p.error(f"--delta values must be in (0, T = {wr.PAPER.T}], got {d}")
    return a


def main(argv=None):
    """Run the grid, write the JSON and the heat map; returns the JSON dict.

    With ``--from-json PATH`` nothing is simulated: the points (and the timing) of an earlier
    run are re-arranged into the JSON and figure of this version of the script.
    """
    import json

    args = parse_args(argv)
    if args.replot:
        data = json.loads((figures_dir() / f"{NAME}.json").read_text())
        plot(data, figures_dir() / f"{NAME}.png")
        return data
    if args.from_json is not None:
        old = json.loads(pathlib.Path(args.from_json).read_text())
        kappas, deltas, points = old["kappa"], old["delta_s"], old["points"]
        tm = old["timing"]
        data = study_json(points, kappas, deltas, old["t_final_s"], tm["workers"], tm["wall_s"])
        data["timing"]["rearranged_from"] = str(args.from_json)
        args.workers, wall = tm["workers"], tm["wall_s"]
    else:
        kappas, deltas = list(dict.fromkeys(args.kappa)), list(dict.fromkeys(args.delta))
        w0 = time.perf_counter()
        points = run_grid(kappas, deltas, args.t_final, workers=args.workers)
        wall = time.perf_counter() - w0
        data = study_json(points, kappas, deltas, args.t_final, args.workers, wall)
    out = figures_dir()
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{NAME}.json").write_text(json.dumps(_common._clean(data), indent=1) + "\n")
    plot(data, out / f"{NAME}.png")
    print(f"{NAME}: {len(points)} points ({data['timing']['n_points_run']} run) in {wall:.0f} s "
          f"with {args.workers} worker(s) -> {out / (NAME + '.json')}")
    for row in data["findings"]:
        if row["deltas_run"]:
            print(f"  kappa={row['kappa']:g}: gap " + ", ".join(
                f"{100 * g:+.3g}% @ {d:g}s" for d, g in zip(row["deltas_run"], row["cost_gap"])))
    return data


if __name__ == "__main__":
    main()
