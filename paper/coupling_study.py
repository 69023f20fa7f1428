"""Beyond the paper: coupling strength κ × update period δ (issue 7).

Section V of Dunbar (CDC 2006) closes with an untested hypothesis: for systems with stronger
dynamic coupling than the walking robot's (β = 0.025), the distributed response stays close to
the centralized one if the update period δ is small enough. This script tests it on the
paper's own model (:mod:`ntgpy.models.oscillator_chain` with N = 3, which is exactly Section
V's model) from the paper's initial state θ = (40°, 3°, −3°), T = 6 s, a = b = 0.1 (as the
paper ran), IPOPT, in two modes:

* ``"scaled"`` (the main grid, ``ChainSetup(coupling=κ)``): κ scales both coupling terms of
  the knees' equations, κ 0.1 (θ̇_2 − θ̇_3) and κ 0.057 θ_1 θ̇_1. The first contains the knee's
  **own** velocity, so κ also scales each knee's own damping: it is 0.01 + 0.1 κ (0.11 at
  κ = 1, 1.01 at κ = 10), the coefficient of θ̇_i in θ̈_i at the equilibrium, which is
  positive: like the Van der Pol term it feeds energy in (negative damping) rather than
  dissipating it. This mode therefore does not vary the coupling alone.
* ``"cross_only"`` (``ChainSetup(coupling=κ, cross_coupling_only=True)``): κ scales only the
  cross terms (−0.1 θ̇_j of the other knee and 0.057 θ_1 θ̇_1); the knee's own +0.1 θ̇_i keeps
  its κ = 1 value (own damping 0.11 for every κ). At κ = 1 both modes are the same model, bit
  for bit.

For every grid point (mode, κ, δ):

* theory (:mod:`ntgpy.theory`, linearisation of the mode's model with coupling κ, the knees'
  own damping read off it): Assumption 2 (A_di and A_c Hurwitz under u = −Kz), Assumption 3
  (λ_max(P A_o + A_o^T P − Q̂/2) ≤ 0), conditions (11)–(13) for the paper's design (q = 90,
  r = 6, ε = 0.2) with this δ, in the reading of ``paper/conditions.py``: the paper's Lyapunov
  equation and the paper's time scaling (T → 1, δ_scaled = δ/T = δ/6; P, Q̂, K, A_o in
  seconds; β = β̂/α̂, γ = γ̂/α̂ computed, Euclidean). Also: whether *some* design (q, r)
  satisfies (11)–(13) at this δ (:func:`ntgpy.theory.find_certifying_q_r`), and the
  consistent time scaling (σ = α̂ t, NOTES.md erratum 3), which certifies nothing;
* where the terminal gains stop stabilising (A_c, or A_di, not Hurwitz) nothing is run: the
  point is marked. (In the scaled mode, for κ ≳ 25 A_c is unstable; for κ ≳ 50 even
  A_d2 = A_d3 are, so the theory's P_i do not exist and the paper's problems cannot even be
  built.)
* otherwise the centralized RHC (81 variables, :func:`ntgpy.models.chain_rhc.run_centralized`)
  and the distributed RHC (Algorithm 1, 3 × 27 variables,
  :func:`ntgpy.models.chain_rhc.run_distributed`, initialised by the centralized solve at t_0:
  Assumption 4) over the same horizon; the closed-loop cost C and D (trapezoid integral of
  Σ_i ‖z_i‖²_{Q_i} + R_i u_i² over [0, t_final]), the gap (D − C)/C, max_t |θ_D − θ_C| per
  angle, the failed solves / fallbacks of both runs and the IPOPT statuses of the agents'
  solves. Each κ's finding is stated in words computed from these numbers
  (``findings[].summary``).

The grid points are independent and run in a ``concurrent.futures.ProcessPoolExecutor``
(2 workers by default; ``--workers 1`` runs in-process). Each worker builds the centralized
problem and its t_0 solve once per (mode, κ) (they do not depend on δ); the agents' Problem 1
is built once per worker by :mod:`ntgpy.distributed`'s cache.

Writes ``figures/coupling_study.json`` (the scaled grid under ``points``/``findings``, the
cross-only grid under ``cross_coupling_only``) and ``figures/coupling_study.png`` (heat maps
κ × δ of both modes, colour = cost gap, with marks). Not part of ``make figures``;
``make study`` runs the default grids: 50 points, 40 of them simulated, 10 s each; measured
1545 s wall with 2 workers on the project's shared 2-core machine (load average 3–8 from other
jobs) and 767 CPU s in the workers, i.e. about 6.5 min on an idle machine (the largest point,
scaled κ = 10 at δ = 0.0375 s, takes 160 CPU s). Each run's numbers are in the JSON under
``"timing"``. The runner's inter-sample input check is off (:data:`RUN_OPTIONS`), as in the
study's first version: the committed grid's numbers are unchanged by the port to
:mod:`ntgpy.closed_loop` (costs to 2e-12, gaps to 5e-11 relative, the same fallbacks).

Run ``python paper/coupling_study.py [--kappa 1 3 10] [--cross-kappa 1 3] [--delta 0.3 0.15]
[--t-final 10] [--workers 2]``; ``--cross-kappa`` with no value skips the cross-only mode;
``--replot`` redraws the PNG from the JSON, ``--from-json PATH`` re-arranges an earlier run's
points (no simulation).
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
import textwrap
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
from ntgpy.closed_loop import RunOptions, closed_loop_cost  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.models import chain_linear as cl  # noqa: E402
from ntgpy.models import walking_robot as wr  # noqa: E402
from ntgpy.models import walking_robot_linear as wl  # noqa: E402

MODES = {"scaled": False, "cross_only": True}   # mode -> ChainSetup.cross_coupling_only
MODE_TEXT = {
    "scaled": ("kappa scales both coupling terms, kappa 0.1 (dtheta_i - dtheta_j) and kappa "
               "0.057 theta_1 dtheta_1; the first contains the knee's own velocity, so kappa "
               "also scales each knee's own damping: 0.01 + 0.1 kappa (the coefficient of "
               "dtheta_i in the knee's equation at the equilibrium; positive, i.e. it feeds "
               "energy in), so the coupling is not varied alone"),
    "cross_only": ("ChainSetup(cross_coupling_only=True): kappa scales only the cross terms "
                   "(-0.1 dtheta_j of the other knee and 0.057 theta_1 dtheta_1); the knee's "
                   "own +0.1 dtheta_i keeps its kappa = 1 value (own damping 0.11 for every "
                   "kappa); at kappa = 1 the same model as 'scaled', bit for bit"),
}
DEFAULT_KAPPA = (1.0, 3.0, 5.0, 10.0, 30.0, 100.0)
DEFAULT_CROSS_KAPPA = (1.0, 3.0, 5.0, 10.0)
DEFAULT_DELTA = (0.6, 0.3, 0.15, 0.075, 0.0375)
DEFAULT_T_FINAL = 10.0
DEFAULT_WORKERS = 2
NAME = "coupling_study"
Q_MAX = 10**6
R_MAX = 50
# The runner's inter-sample input check (ntgpy.closed_loop.RunOptions.input_tolerance, default
# 2 % beyond |u| <= 1) is switched off here: plans are applied as solved, as in the loop that
# produced this study's grid (issue 7), and what was applied is recorded
# (max_abs_u_between_timepts; the JSON lists the points where it exceeds the runner's default).
RUN_OPTIONS = RunOptions(progress=False, input_tolerance=1e9)
INPUT_CHECK_NOTE = ("the runner's inter-sample input check is off (input_tolerance 1e9): every "
                    "plan is applied as solved, as in the study's first version; "
                    "max_abs_u_between_timepts records the applied inputs; "
                    "'points_above_default_input_tolerance' lists the runs in which they "
                    "exceed 1 + RunOptions().input_tolerance, where the default check would "
                    "have changed the run")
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


def chain_setup(kappa, mode="scaled", delta=wl.PAPER.delta):
    """The paper's set-up (N = 3) with coupling κ in ``mode`` (:data:`MODES`) and period δ."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {tuple(MODES)}, got {mode!r}")
    return oc.ChainSetup(coupling=float(kappa), delta=float(delta),
                         cross_coupling_only=MODES[mode])


def theory_point(kappa, delta, mode="scaled"):
    """Assumptions 2–3 and conditions (11)–(13) at (κ, δ) in ``mode``;
    ``"terminal_gains_stabilise"`` is False (and the point is not run) when A_c or some A_di
    is not Hurwitz. ``"knee_own_damping"``: ∂f_i/∂θ̇_i of the two knees, read off the
    linearisation (0.01 + 0.1 κ scaled, 0.11 cross-only).

    Returns a JSON-ready dict.
    """
    setup = chain_setup(kappa, mode, delta)
    lin = cl.linearization(3, setup.params, setup.coupling,
                           cross_coupling_only=setup.cross_coupling_only)
    a2 = theory.assumption2(lin.A, lin.B_blocks, cl.gains(setup), -1)
    out = {
        "knee_own_damping": [float(lin.A[3, 3]), float(lin.A[5, 5])],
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
    spec = cl.chain_spec(setup)
    a3 = theory.assumption3(spec, "Qhat")
    design = dataclasses.replace(wl.paper_design(), delta=float(delta))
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
def _centralized(kappa, mode):
    """Per process: the centralized problem at coupling κ and its t_0 solve (Assumption 4).

    Neither depends on δ. Returns (problem, initial SolveResult or the RuntimeError message,
    build and solve wall seconds).
    """
    setup = chain_setup(kappa, mode)
    t0 = time.perf_counter()
    prob = cr.centralized_problem(setup)
    t1 = time.perf_counter()
    try:
        init = cr.initial_solve(setup, problem=prob)
    except RuntimeError as exc:
        init = str(exc)
    return prob, init, t1 - t0, time.perf_counter() - t1


def _cost(res, t_final, data):
    keep = res.time <= t_final + 1e-9
    return closed_loop_cost(res.time[keep], cr.stage_costs(res.states[:, keep],
                                                           res.inputs[:, keep], data))


def _status_counts(statuses):
    vals, counts = np.unique(np.asarray(statuses, dtype=int), return_counts=True)
    return {str(v): int(n) for v, n in zip(vals, counts)}


def simulate_point(kappa, delta, t_final, mode="scaled"):
    """Centralized and distributed RHC at (κ, δ) in ``mode`` over [0, t_final]; JSON-ready.

    Both runs use ``n = ceil(t_final/δ)`` updates, the same recorded grid (0.01 s) and the
    same initial state; the distributed run is :func:`ntgpy.models.chain_rhc.run_distributed`
    (a = b = 0.1) from the centralized t_0 solve, which is built once per (mode, κ) and
    process (see :func:`_centralized`).
    """
    w0, p0 = time.perf_counter(), time.process_time()
    setup = chain_setup(kappa, mode, delta)
    n = int(math.ceil(t_final / delta - 1e-9))
    prob, init, build_s, init_s = _centralized(float(kappa), mode)
    out = {"n_updates": n, "centralized_build_s": build_s, "initial_solve_s": init_s}
    if isinstance(init, str):
        out.update(status="initial solve failed", error=init)
        return out
    quiet = RUN_OPTIONS
    cen = cr.run_centralized(setup, n, problem=prob, run_options=quiet)
    dis = cr.run_distributed(setup, n, options=DistributedOptions(deviation_bound=0.1,
                                                                  consistency_bound=0.1),
                             initial=init, run_options=quiet)
    if cen.states.shape != dis.states.shape or not np.allclose(cen.time, dis.time):
        raise RuntimeError("centralized and distributed runs are on different time grids")
    data = cl.chain_data(setup)
    C, D = _cost(cen, t_final, data), _cost(dis, t_final, data)
    keep = cen.time <= t_final + 1e-9
    dtheta = np.abs(dis.states[0::2, keep] - cen.states[0::2, keep]).max(axis=1)
    solved = [u for u in dis.updates if u.kind == "solve"]   # update 0 applies the t_0 plan
    recs = [a for u in solved for a in u.agents]
    out.update(
        status="ran",
        cost_C=float(C.sum()), cost_D=float(D.sum()),
        cost_C_per_agent=C, cost_D_per_agent=D,
        cost_gap=float((D.sum() - C.sum()) / C.sum()),
        max_abs_theta_D_minus_C=dtheta, max_abs_theta_D_minus_C_all=float(dtheta.max()),
        centralized={"n_failed_solves": sum(not u.success for u in cen.updates),
                     "n_fallbacks": cen.n_fallbacks, "n_solves": len(cen.updates),
                     "status_counts": _status_counts([u.status for u in cen.updates]),
                     "max_abs_u_between_timepts": float(cen.max_abs_input.max()),
                     "max_abs_u_between_timepts_per_input": cen.max_abs_input,
                     "run_wall_s": cen.wall_s},
        distributed={"n_fallbacks": dis.n_fallbacks, "n_agent_solves": len(recs),
                     "fallbacks_by_agent": [sum(bool(u.agents[i].fallback) for u in solved)
                                            for i in range(setup.n_agents)],
                     "status_counts": _status_counts([r.status for r in recs]),
                     "max_feasible_violation": max((r.feasible_violation for r in recs),
                                                   default=None),
                     "agent_solve_wall_s_median": float(np.median(
                         [r.solve_wall_s for r in recs])) if recs else None,
                     "max_abs_u_between_timepts": float(dis.max_abs_input.max()),
                     "max_abs_u_between_timepts_per_input": dis.max_abs_input,
                     "run_wall_s": dis.wall_s},
        final_theta_error_C=np.abs(cen.states[0::2, -1]),
        final_theta_error_D=np.abs(dis.states[0::2, -1]),
    )
    out["failed"] = bool(out["centralized"]["n_fallbacks"] or dis.n_fallbacks)
    out["wall_s"] = time.perf_counter() - w0
    out["cpu_s"] = time.process_time() - p0
    return out


def run_point(kappa, delta, t_final, simulate=True, mode="scaled"):
    """One grid point: theory, then (if the terminal gains stabilise) both runs.

    Errors of a run are recorded in the point (``"status": "error"``), never raised, so one
    bad point does not lose the grid.
    """
    point = {"mode": mode, "kappa": float(kappa), "delta": float(delta),
             "t_final": float(t_final)}
    point["theory"] = theory_point(kappa, delta, mode)
    if not point["theory"]["terminal_gains_stabilise"]:
        point["status"] = "not run: A_c not Hurwitz (terminal gains do not stabilise)"
        point["marked_unstable"] = True
        return point
    point["marked_unstable"] = False
    if not simulate:
        point["status"] = "not run (theory only)"
        return point
    try:
        point.update(simulate_point(kappa, delta, t_final, mode))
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


def run_grid(grids, t_final, workers=DEFAULT_WORKERS, executor=None, progress=_print):
    """All grid points (independent) on a process pool.

    ``grids``: ``{mode: (kappas, deltas)}``; returns ``{mode: [point dicts]}`` in grid order.
    """
    tasks = [(m, float(k), float(d)) for m, (ks, ds) in grids.items() for k in ks for d in ds]
    # theory first (cheap, in-process); only stabilising points go to the pool
    points = {}
    to_run = []
    for m, k, d in tasks:
        p = run_point(k, d, t_final, simulate=False, mode=m)
        points[(m, k, d)] = p
        if not p["marked_unstable"]:
            to_run.append((m, k, d))
    to_run.sort(key=lambda mkd: -_expected_cost(mkd[1], mkd[2], t_final))
    own = executor is None and workers > 1 and len(to_run) > 1
    if executor is None and not own:
        for m, k, d in to_run:
            points[(m, k, d)] = run_point(k, d, t_final, mode=m)
            if progress:
                progress(_summary_line(points[(m, k, d)]))
    else:
        ex = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) if own \
            else executor
        try:
            futs = {ex.submit(run_point, k, d, t_final, True, m): (m, k, d)
                    for m, k, d in to_run}
            for f in as_completed(futs):
                key = futs[f]
                try:
                    points[key] = f.result()
                except Exception as exc:  # noqa: BLE001 - a crashed worker loses one point
                    points[key].update(status="error", error=f"{type(exc).__name__}: {exc}")
                if progress:
                    progress(_summary_line(points[key]))
        finally:
            if own:
                ex.shutdown()
    return {m: [points[t] for t in tasks if t[0] == m] for m in grids}


def _summary_line(p):
    head = f"{p.get('mode', 'scaled')} kappa={p['kappa']:g} delta={p['delta']:g}: "
    if p.get("status") != "ran":
        return head + p.get("status", "?") + (f" ({p['error']})" if "error" in p else "")
    return (head + f"gap {100 * p['cost_gap']:+.3f} % (C {p['cost_C']:.4g}, D {p['cost_D']:.4g}),"
            f" max|thD-thC| {p['max_abs_theta_D_minus_C_all']:.3g} rad, fallbacks C "
            f"{p['centralized']['n_fallbacks']} D {p['distributed']['n_fallbacks']}/"
            f"{p['distributed']['n_agent_solves']}, {p['wall_s']:.0f} s")


# --------------------------------------------------------------------------------------------
# findings, JSON, figure
# --------------------------------------------------------------------------------------------
def _pct(x):
    return f"{100 * x:#.3g} %"


def finding_summary(row):
    """One sentence for one κ, every number read from the row (:func:`findings`)."""
    ds = row["deltas_run"]
    if not ds:
        return (f"kappa = {row['kappa']:g}: not run (the terminal gains do not stabilise)"
                if not row["terminal_gains_stabilise"] else f"kappa = {row['kappa']:g}: no run")
    g, th, fb = row["cost_gap"], row["max_abs_theta_D_minus_C"], \
        row["distributed_fallback_fraction"]
    n_close = sum(row["close"])

    def move(a, b, fa, fb):
        if fa == fb:
            return f"stays at {fa}"
        word = "shrinks" if abs(b) < abs(a) else "grows"
        return word + (" in magnitude" if min(a, b) < 0 else "") + f" from {fa} to {fb}"

    if len(ds) == 1:
        text = (f"kappa = {row['kappa']:g} at delta = {ds[0]:g} s: cost gap {_pct(g[0])}, "
                f"max|theta_D - theta_C| {th[0]:#.3g} rad")
    else:
        text = (f"kappa = {row['kappa']:g}: as delta goes {ds[0]:g} -> {ds[-1]:g} s the cost "
                f"gap {move(g[0], g[-1], _pct(g[0]), _pct(g[-1]))} while max|theta_D - "
                f"theta_C| {move(th[0], th[-1], f'{th[0]:#.3g}', f'{th[-1]:#.3g}')} rad")
    lo, hi = min(fb), max(fb)
    if hi > 0:
        span = f"{100 * lo:.0f} %" if round(100 * lo) == round(100 * hi) else \
            f"{100 * lo:.0f}-{100 * hi:.0f} %"
        text += f", with {span} of agent solves falling back"
    else:
        text += ", with no fallback"
    if n_close == len(ds):
        text += f"; 'close' holds at every delta run ({len(ds)})"
    elif n_close == 0:
        text += ("; 'close' holds at no delta, so the hypothesis (close if delta is small "
                 "enough) is not supported at this kappa")
    else:
        text += (f"; 'close' holds at {n_close} of {len(ds)} delta (" + ", ".join(
            f"{d:g}" for d, c in zip(ds, row["close"]) if c) + " s)")
    return text


def findings(points, kappas, deltas):
    """Per κ: how the gap and the failures move as δ shrinks (the hypothesis), from the points."""
    by = {(p["kappa"], p["delta"]): p for p in points}
    rows = []
    for k in kappas:
        ran = [by[(k, d)] for d in sorted(deltas, reverse=True)
               if by[(k, d)].get("status") == "ran"]
        row = {"kappa": k, "deltas_run": [p["delta"] for p in ran],
               "knee_own_damping": by[(k, deltas[0])]["theory"].get("knee_own_damping"),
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
        row["summary"] = finding_summary(row)
        rows.append(row)
    return rows


def mode_comparison(main, cross):
    """Per κ run in both modes: where 'close' holds, the largest |gap| and fallback fraction
    of each, in words (from the two grids' findings)."""
    by = {r["kappa"]: r for r in cross["findings"]}
    out = []
    for r in main["findings"]:
        c = by.get(r["kappa"])
        if not (c and r["deltas_run"] and c["deltas_run"]):
            continue

        def part(row):
            fb = max(row["distributed_fallback_fraction"])
            return (f"'close' at {sum(row['close'])} of {len(row['close'])} delta, |gap| up to "
                    f"{_pct(max(map(abs, row['cost_gap'])))}, max|theta_D - theta_C| up to "
                    f"{max(row['max_abs_theta_D_minus_C']):#.3g} rad, " +
                    (f"up to {100 * fb:.0f} % fallbacks" if fb else "no fallback"))

        out.append(f"kappa = {r['kappa']:g}: scaled (knee damping "
                   f"{r['knee_own_damping'][0]:.3g}) {part(r)}; cross-only (knee damping "
                   f"{c['knee_own_damping'][0]:.3g}) {part(c)}")
    return out


def _grid_json(points, kappas, deltas):
    return {"kappa": list(kappas), "delta_s": list(deltas), "points": points,
            "findings": findings(points, kappas, deltas)}


def study_json(points, kappas, deltas, t_final, workers, wall_s, cross=None):
    """The JSON: the scaled grid at the top level, ``cross`` = (points, kappas, deltas) of the
    cross-only mode (or None) under ``"cross_coupling_only"``."""
    main = _grid_json(points, kappas, deltas)
    everything = list(points)
    if cross is not None:
        cross_json = {"mode": MODE_TEXT["cross_only"], **_grid_json(*cross)}
        everything += list(cross[0])
    else:
        cross_json = None

    def key(p):
        return f"{p.get('mode', 'scaled')},{p['kappa']:g},{p['delta']:g}"

    return {
        "description": ("coupling strength kappa x update period delta: centralized vs "
                        "distributed RHC (Algorithm 1, a = b = 0.1) from theta(0) = (40, 3, -3) "
                        "deg, T = 6 s, IPOPT. Main grid ('points', 'findings'): " +
                        MODE_TEXT["scaled"] + ". 'cross_coupling_only': the same study with "
                        "only the cross terms scaled"),
        "hypothesis": ("Section V: for stronger coupling than beta = 0.025, the distributed "
                       "response stays close to the centralized one if delta is small enough"),
        "mode": MODE_TEXT["scaled"],
        "kappa": main["kappa"], "delta_s": main["delta_s"], "t_final_s": t_final,
        "horizon_note": (f"every grid point runs ceil(t_final/delta) updates; costs and "
                         f"max|theta_D - theta_C| over [0, {t_final:g}] s"),
        "cost": ("closed-loop cost: trapezoid integral of sum_i ||z_i||^2_Q + R u_i^2 over the "
                 "simulated closed loop; gap = (D - C)/C"),
        "failure": ("centralized: failed IPOPT solves (each applies the last prediction's "
                    "remainder); distributed: agent fallbacks (a failed Problem 1 solve applies "
                    "the feasible control u_bar of eq. (7)); 'failed' = any of them"),
        "input_check": INPUT_CHECK_NOTE,
        "points_above_default_input_tolerance": [
            key(p) for p in everything if p.get("status") == "ran" and max(
                p["centralized"]["max_abs_u_between_timepts"],
                p["distributed"]["max_abs_u_between_timepts"])
            > 1.0 + RunOptions().input_tolerance],
        "theory_reading": READING,
        "certifying_design_note": (f"a design (q, r), q <= {Q_MAX}, r <= {R_MAX}, with (11)-(13) "
                                   "in the same reading at this delta (smallest r, then smallest "
                                   "q), or null if none exists"),
        "marks": ("not run where A_c (or A_di) is not Hurwitz under u = -Kz: 'marked_unstable'"),
        "close_criterion": (f"|gap| <= {CLOSE_GAP:g}, max|theta_D - theta_C| <= {CLOSE_THETA:g} "
                            "rad and no fallback in either run (findings[].close)"),
        "points": main["points"],
        "findings": main["findings"],
        "conclusions": [r["summary"] for r in main["findings"]],
        "cross_coupling_only": cross_json,
        "mode_comparison": [] if cross_json is None else mode_comparison(main, cross_json),
        "timing": {"wall_s": wall_s, "workers": workers, "n_points": len(everything),
                   "n_points_run": sum(p.get("status") == "ran" for p in everything),
                   "machine": f"{platform.machine()}, {os.cpu_count()} CPUs (shared)",
                   "default_grid_budget": (
                       "the default grids (scaled: kappa " + ", ".join(
                           f"{k:g}" for k in DEFAULT_KAPPA) + "; cross-only: kappa " +
                       ", ".join(f"{k:g}" for k in DEFAULT_CROSS_KAPPA)
                       + "; delta " + ", ".join(f"{d:g}" for d in DEFAULT_DELTA)
                       + f" s; t_final {DEFAULT_T_FINAL:g} s for every delta; {DEFAULT_WORKERS} "
                       "workers); wall_s is this run's wall time (shared with other sessions' "
                       "jobs), cpu_s_sum / workers what an idle machine needs"),
                   "cpu_s_sum": sum(p.get("cpu_s") or 0.0 for p in everything),
                   "cpu_note": ("cpu_s: process CPU seconds of each point's worker (build, t_0 "
                                "solve when first at that (mode, kappa) in the worker, both "
                                "runs); cpu_s_sum / workers estimates the wall time on an idle "
                                "machine"),
                   "point_wall_s": {key(p): p.get("wall_s") for p in everything},
                   "point_cpu_s": {key(p): p.get("cpu_s") for p in everything}},
    }


def _gap_range(grids):
    """(vmin, vmax) of |cost gap| over the grids' run points, for one colour scale."""
    g = [abs(p["cost_gap"]) for grid in grids for p in grid["points"]
         if p.get("status") == "ran"]
    vmin = max(min(g) if g else 1e-6, 1e-7)
    return vmin, max(max(g) if g else 1.0, vmin * 10)


def _heat_map(fig, ax, grid, title, vrange):
    """Heat map κ × δ of |cost gap| of one mode's grid (a dict with kappa, delta_s, points)
    on the colour scale ``vrange``."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    kappas, deltas = grid["kappa"], grid["delta_s"]
    by = {(p["kappa"], p["delta"]): p for p in grid["points"]}
    G = np.full((len(kappas), len(deltas)), np.nan)
    for a, k in enumerate(kappas):
        for b, d in enumerate(deltas):
            p = by[(k, d)]
            if p.get("status") == "ran":
                G[a, b] = abs(p["cost_gap"])
    vmin, vmax = vrange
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
    damping = [by[(k, deltas[0])]["theory"].get("knee_own_damping") for k in kappas]
    ax.set_xticks(range(len(deltas)), [f"{d:g}" for d in deltas])
    ax.set_yticks(range(len(kappas)), [
        f"{k:g}" + (f"\n(knee damping {dm[0]:.3g})" if dm else "")
        for k, dm in zip(kappas, damping)], fontsize=8)
    ax.set(xlabel="update period δ (s)", ylabel="coupling scale κ (1 = paper)", title=title)


def plot(data, path):
    """Heat maps κ × δ of the cost gap (both modes) with marks; |gap| and max |θ_D − θ_C|
    against δ per κ (solid: scaled, dashed: cross-only); each κ's finding as text."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cross = data.get("cross_coupling_only")
    grids = [("scaled", data, "-")] + ([("cross-only", cross, "--")] if cross else [])
    fig = plt.figure(figsize=(21 if cross else 15, 8.2), constrained_layout=True)
    gs = fig.add_gridspec(2, len(grids) + 1, width_ratios=[1.4] * len(grids) + [1])
    titles = {"scaled": (f"κ scales both terms; knee's own damping 0.01 + 0.1κ\ncost gap "
                         f"(D − C)/C over {data['t_final_s']:g} s"),
              "cross-only": (f"κ scales the cross terms only; knee's own damping 0.11\ncost "
                             f"gap (D − C)/C over {data['t_final_s']:g} s")}
    vrange = _gap_range([grid for _, grid, _ in grids])
    for c, (name, grid, _) in enumerate(grids):
        _heat_map(fig, fig.add_subplot(gs[:, c]), grid, titles[name], vrange)
    ax2, ax3 = fig.add_subplot(gs[0, -1]), fig.add_subplot(gs[1, -1])
    deltas = data["delta_s"]
    for key, axis, label in (("cost_gap", ax2, "|cost gap|"),
                             ("max_abs_theta_D_minus_C_all", ax3, "max |θ_D − θ_C| (rad)")):
        for name, grid, ls in grids:
            by = {(p["kappa"], p["delta"]): p for p in grid["points"]}
            for n, k in enumerate(grid["kappa"]):
                xs, ys, fb = [], [], []
                for d in grid["delta_s"]:
                    p = by[(k, d)]
                    if p.get("status") == "ran":
                        xs.append(d)
                        ys.append(max(abs(p[key]), 1e-9))
                        fb.append(bool(p["failed"]))
                if not xs:
                    continue
                line, = axis.plot(xs, ys, ls, color=f"C{n}", label=f"κ = {k:g} ({name})")
                for x, y, f in zip(xs, ys, fb):
                    axis.plot(x, y, "o", color=line.get_color(),
                              mfc="white" if f else line.get_color())
        axis.set(xscale="log", yscale="log", ylabel=label)
        axis.set_xticks(deltas, [f"{d:g}" for d in deltas])
        axis.minorticks_off()
        axis.set_xlim(max(deltas) * 1.25, min(deltas) / 1.25)   # δ shrinks to the right
        axis.grid(True, which="major", alpha=0.3)
    ax2.set_title("against δ (solid: scaled, dashed: cross-only;\nhollow: fallbacks or failed "
                  "solves)", fontsize=9)
    ax3.set_xlabel("update period δ (s)")
    if ax2.lines:
        ax2.legend(fontsize=7, ncol=2)
    fig.suptitle("Distributed (Algorithm 1, a = b = 0.1) vs centralized RHC with the coupling "
                 "scaled by κ")
    notes = [r["summary"] for r in data["findings"]
             if r["deltas_run"] and not all(r["close"])] + list(data.get("mode_comparison", []))
    width = 118 * (len(grids) + 1)     # characters per line of the notes at fontsize 8
    fig.supxlabel("\n".join(textwrap.fill(line, width) for line in [
        "red frame: fallbacks (D) or failed solves (C); ✓: (11)–(13) hold for the paper's "
        "design q = 90, r = 6; ○: some (q, r) satisfies them; A3 ✗: Assumption 3 fails; "
        "hatched: not Hurwitz under u = −Kz (not run); 'close': " + data["close_criterion"]]
        + notes), fontsize=8, x=0.01, ha="left")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kappa", type=float, nargs="+", default=list(DEFAULT_KAPPA),
                   help="coupling scales of the scaled mode (1 = the paper)")
    p.add_argument("--cross-kappa", type=float, nargs="*", default=list(DEFAULT_CROSS_KAPPA),
                   help="coupling scales of the cross-only mode (none: skip that mode)")
    p.add_argument("--delta", type=float, nargs="+", default=list(DEFAULT_DELTA),
                   help="update periods in seconds (both modes)")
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
        if not 0 < d <= wl.PAPER.T / 2:
            p.error(f"--delta values must be in (0, T/2 = {wl.PAPER.T / 2:g}], got {d}")
    if any(k == 0 for k in a.cross_kappa):
        p.error("--cross-kappa values must be != 0 (the cross-only mode needs coupling)")
    return a


def main(argv=None):
    """Run the grids, write the JSON and the heat maps; returns the JSON dict.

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
        tm = old["timing"]
        oc_ = old.get("cross_coupling_only")
        cross = None if not oc_ else (oc_["points"], oc_["kappa"], oc_["delta_s"])
        data = study_json(old["points"], old["kappa"], old["delta_s"], old["t_final_s"],
                          tm["workers"], tm["wall_s"], cross)
        data["timing"]["rearranged_from"] = str(args.from_json)
        args.workers, wall = tm["workers"], tm["wall_s"]
    else:
        kappas, deltas = list(dict.fromkeys(args.kappa)), list(dict.fromkeys(args.delta))
        grids = {"scaled": (kappas, deltas)}
        ckappas = list(dict.fromkeys(args.cross_kappa))
        if ckappas:
            grids["cross_only"] = (ckappas, deltas)
        w0 = time.perf_counter()
        points = run_grid(grids, args.t_final, workers=args.workers)
        wall = time.perf_counter() - w0
        cross = (points["cross_only"], ckappas, deltas) if ckappas else None
        data = study_json(points["scaled"], kappas, deltas, args.t_final, args.workers, wall,
                          cross)
    out = figures_dir()
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{NAME}.json").write_text(json.dumps(_common._clean(data), indent=1) + "\n")
    plot(data, out / f"{NAME}.png")
    print(f"{NAME}: {data['timing']['n_points']} points ({data['timing']['n_points_run']} run) "
          f"in {wall:.0f} s with {args.workers} worker(s) -> {out / (NAME + '.json')}")
    for row in data["conclusions"] + [
            "cross-only " + r["summary"] for r in (data["cross_coupling_only"] or {}).get(
                "findings", [])]:
        print("  " + row)
    return data


if __name__ == "__main__":
    main()
