"""Agents' updates, Algorithm 1 step 2 (runs on a worker): measure, feasible pair, Problem 1.

:func:`agents_step` updates a group of agents (a block of the engine, or all agents of the
in-process controller): the feasible pairs of eqs. (6)–(7), the bounds (9)–(10), Theorem 1's
checks, the warm starts, one Problem 1 solve per agent, and the candidates sampled on the
exchange grid, with the work around the solves done once for the group on stacked arrays
(:mod:`ntgpy.distributed.batch`; per agent type, :mod:`ntgpy.distributed.step_prep`).
:func:`agent_step` takes one :class:`AgentTask` (plain, picklable data: the agent's state, its
previous plan and the assumed trajectories of its upstream neighbours), for the per-agent
executors: a group of one, hence the same arithmetic.
A failed, late or non-finite solve returns the feasible pair (ū_i, z̄_i) instead (Theorem 1),
and the record (:class:`AgentUpdate`) says why.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import make_interp_spline

from ..bspline import BSplineBasis
from ..codegen import compile_rk4
from ..rhc import BUILTIN_SOLVERS, WARM_START_IPOPT_OPTIONS
from ..results import verdict
from ..solvers import SQPOptions, solve
from ..trajectory import CubicSplineFit, SampledTrajectory, SplineTrajectory
from .batch import TrajectoryStack, rows_of, spline_samples
from .exchange import rk4_fixed_grid
from .executors import WORKER_CACHE, LocalProblemCache
from .problem import CONSISTENCY, DEVIATION, local_problem
from .step_prep import bound_rows, pnorm2, prepare_group
from .records import AgentTask, AgentUpdate, DistributedOptions, error_location

__all__ = ["DistributedOptions", "AgentTask", "AgentUpdate", "StepMember", "agent_step",
           "agents_step", "built_problem", "error_location"]

def _build(agent):
    """Problem 1 and the compiled RK4 of eq. (6) for one agent (once per process)."""
    prob = local_problem(agent)
    z, zo, u = agent.symbols
    rk4 = compile_rk4(agent.dynamics, z, zo, u, agent.terminal.K)
    return agent, prob, rk4


def _fits(_):
    return {}


def _nlp_pool(prob):
    """The NLPs of Problem 1 no solve of this agent is using (:func:`agent_step`), and the
    rows whose bounds each update sets (:func:`~ntgpy.distributed.step_prep.bound_rows`):
    ``(pool, rows)``, one cache entry (the engine sizes its cache for three per agent)."""
    return [], bound_rows(prob)


def _fit_operator(prob):
    """The least-squares (pseudo-inverse) map from flat outputs at the timepts to spline
    coefficients (the warm start's fit, :meth:`OptimalControlProblem.coefs_from_flat_outputs`
    with one matrix product instead of a least-squares solve per update)."""
    return np.linalg.pinv(prob.basis.collocation(prob.timepts).toarray())


def built_problem(key: str, payload, cache: LocalProblemCache = WORKER_CACHE) -> tuple:
    """``(agent, Problem 1, compiled RK4 of eq. (6))`` of the agent ``payload`` (the agent or
    its pickle), built once per ``key`` in ``cache`` (default: this process's)."""
    return cache.get(key, payload, _build)



@dataclass(frozen=True, eq=False)
class StepMember:
    """One agent of a group stepped together (:func:`agents_step`): its key and payload (as
    :class:`AgentTask`), index, neighbours N_i^u \\ {i} (parameter order), measured state and
    previous multipliers."""

    key: str
    payload: object
    index: int
    neighbours: tuple
    z_now: np.ndarray
    multipliers: np.ndarray | None = None


def _per_key(fn, groups):
    """``fn(items)`` for each list of items of one agent key; when a batched call raises, the
    items one by one (so an error is the agent's own): ``{item id: output or exception}``."""
    out = {}
    for items in groups.values():
        try:
            for it, o in zip(items, fn(items)):
                out[id(it)] = o
        except Exception:  # noqa: BLE001 - find whose: one by one
            for it in items:
                try:
                    out[id(it)] = fn([it])[0]
                except Exception as exc:  # noqa: BLE001 - recorded for this agent
                    out[id(it)] = exc
    return out


def _dynamics(items):
    """ż = f_i(z, ẑ_{−i}, u) for items ``(agent, Z, O, U)`` of one agent type, in one call
    along the concatenated time axis (eq. (1); pointwise, so the same numbers)."""
    a = items[0][0]
    ends = np.cumsum([0] + [it[1].shape[1] for it in items]).tolist()
    D = a.dynamics_value(*(np.concatenate([it[k] for it in items], axis=1) for k in (1, 2, 3)))
    return [D[:, ends[k]:ends[k + 1]] for k in range(len(items))]


def _input_values(prev, tg, tm, heads, cache, fitted=None):
    """The previous plans' input splines (eq. (7)'s ū = u^p(·; t_{k−1})) at ``tg``, ``tm``
    where ``heads`` say, all rows, zero elsewhere, ``(Ug, Um)``: ``plan.input_interpolant``
    (``make_interp_spline``) for all rows at once; on a grid of 8 or more points, ``fitted``
    (the caller's :func:`~ntgpy.distributed.exchange.input_spline` of ``prev.u``) when given,
    else a fit, factored (:class:`CubicSplineFit`) when a second group of this process steps
    on the grid: the same numbers (the spline is pointwise: at ``tg``, ``tm`` apart too)."""
    time = prev.time
    spl = None
    if (fitted is not None and time.size >= 8 and fitted.k == 3
            and fitted.c.shape == (time.size, prev.u.shape[0])
            and np.array_equal(fitted.t, np.r_[[time[0]] * 4, time[2:-2], [time[-1]] * 4])):
        spl = fitted
    elif time.size >= 8:
        fits = cache.get("/cubic-spline-fits", None, _fits)
        key = time.tobytes()
        if key not in fits:  # a grid seen first: scipy's fit costs less than factoring it
            # (0.35 ms against 0.43 + 0.08 ms at 601 points)
            fits[key] = None
            while len(fits) > 2:  # this update's grid and the last one's
                fits.pop(next(iter(fits)), None)
            spl = make_interp_spline(time, prev.u, k=3, axis=1)
        else:
            fit = fits[key]
            if fit is None:
                fit = fits[key] = CubicSplineFit(time)
            spl = fit(prev.u)
    out = []
    for t, head in zip((tg, tm), heads):
        V = np.zeros((prev.u.shape[0], t.size))
        if spl is not None:
            V[:, head] = spl(t[head])
        else:
            for r in prev.urows.values():
                V[r, head] = make_interp_spline(time, prev.u[r], k=3, axis=1)(t[head])
        out.append(V)
    return out


def _feasible(members, built, t_now, prev, assumed, cache, fitted=None):
    """Step 2(b) for every member: z̄_i, ū_i of eqs. (6)–(7) on the previous plans' grid
    (:func:`~ntgpy.distributed.feasible_trajectory`'s arithmetic, the interpolants evaluated
    once for the group). ``{member id: (Z, Zdot, U, O_grid) or exception}``."""
    tau = prev.tau
    tg = t_now + tau
    N = tg.size
    tm = 0.5 * (tg[:-1] + tg[1:])
    head_g, head_m = tg <= prev.t_end + 1e-9, tm <= prev.t_end + 1e-9
    if assumed.t_start == t_now and (assumed.tau is tau or np.array_equal(assumed.tau, tau)):
        Og_all, Om_all = assumed.grid, assumed.mid  # the interpolants' values at tg, tm
    else:
        V = assumed.hermite(np.concatenate((tg, tm)))
        Og_all, Om_all = V[:, :N], V[:, N:]
    Ug_all, Um_all = _input_values(prev, tg, tm, (head_g, head_m), cache, fitted)
    # every member's forcing gathered once, contiguous; each member's rows are views of it
    big, ends = rows_of(assumed.rows, [mb.neighbours for mb in members])
    Og_big, Om_big = Og_all[big], Om_all[big]
    out, groups = {}, {}
    for k, mb in enumerate(members):
        agent, prob, rk4 = built[mb.key]
        try:
            Og, Om = Og_big[ends[k]:ends[k + 1]], Om_big[ends[k]:ends[k + 1]]
            ur = prev.urows[mb.index]
            Ug, Um = Ug_all[ur], Um_all[ur]
            z0 = np.asarray(mb.z_now, dtype=float)
            K = agent.terminal.K
            if rk4 is not None:
                Z = rk4(z0, tg, Og, Om, Ug, Um, head_m)
            else:
                Z = rk4_fixed_grid(agent.dynamics_value, K, z0, tg, Og, Om, Ug, Um, head_m)
            U = np.where(head_g, Ug, -K @ Z)
        except Exception as exc:  # noqa: BLE001 - this agent's step raised
            out[id(mb)] = exc
            continue
        groups.setdefault(mb.key, []).append((agent, Z, Og, U, mb))
    dyn = _per_key(_dynamics, groups)
    for items in groups.values():
        for it in items:
            d = dyn[id(it)]
            out[id(it[4])] = d if isinstance(d, Exception) else (it[1], d, it[3], it[2])
    return out


def _candidates(items, built, tau):
    """States and inputs of solved plans (items ``(member, coefs, params)``) of one agent
    type on the exchange grid: ``SplineTrajectory(...).sample(tau)`` for each, in one spline
    evaluation and one call of the maps; ``(X, U, finite)`` per item."""
    agent, prob, _ = built[items[0][0].key]
    groups = {id(p.group[0]) if p.group is not None else None for _, _, p in items}
    if len(items) > 1 and len(groups) == 1 and None not in groups:  # one ParamsGroup's
        # members: their values at tau stacked trajectory-major along time in one copy
        g = items[0][2].group[0]
        P3 = g.values(tau)[[p.group[1] for _, _, p in items]]
        if not np.isfinite(P3).all():
            raise ValueError("params(tau) returned non-finite values")  # (found one by one)
        P = list(P3)
        stacked = np.ascontiguousarray(P3.transpose(1, 0, 2)).reshape(P3.shape[1], -1)
    else:
        P = [p(tau) for _, _, p in items]
        for p in P:
            if not np.isfinite(p).all():
                raise ValueError("params(tau) returned non-finite values")
        stacked = [p if p.shape[0] else None for p in P]
    if isinstance(prob.basis, BSplineBasis):
        V = spline_samples(prob.system, prob.basis, [c for _, c, _ in items], tau, stacked)
        fin = np.isfinite(np.stack(V)).all(axis=(1, 2)).tolist()
    else:  # per-output spaces: one trajectory at a time
        V = []
        for (_, c, p), Pk in zip(items, P):
            tr = SplineTrajectory(prob.system, prob.basis, c, 0.0, p).sample(tau)
            V.append(np.vstack([tr.x, tr.u]))
        fin = [bool(np.isfinite(v).all()) for v in V]
    n = agent.n
    return [(v[:n], v[n:], f) for v, f in zip(V, fin)]


def agents_step(members, t_now: float, prev, assumed, options: DistributedOptions,
                cache: LocalProblemCache = WORKER_CACHE, input_fit=None) -> list:
    """Algorithm 1, step 2 at t_k for a group of agents: feasible pairs (2(b)), Problem 1
    (2(c)), for all of them at once where the arithmetic is shared.

    Parameters
    ----------
    members : sequence of StepMember
    t_now : float
    prev : TrajectoryStack
        The members' previous plans (states, derivatives, inputs, coefficients), all from one
        ``t_start`` on the exchange grid.
    assumed : TrajectoryStack
        The assumed trajectories ẑ_j(·; t_k) (eq. (4)) of the members and of every neighbour
        they read, from ``t_now``.
    options : DistributedOptions
    cache : LocalProblemCache
    input_fit : scipy.interpolate.BSpline, optional
        ``prev``'s inputs' interpolant on its grid, ``prev.u``'s rows
        (:func:`~ntgpy.distributed.exchange.input_spline`), when the caller has it (the
        controller's last control segment): not fitted again (the same numbers). Used only
        on grids of 8 or more points, when its knots and shape are those of ``prev``'s fit.

    Returns
    -------
    list
        Per member, ``(X, Xdot, U, coefs, AgentUpdate, multipliers)``: the new plan on the
        grid (the feasible pair, coefs None, when the solve failed) and the record; or the
        exception the agent's step raised (it keeps its previous plan).
    """
    opt = options
    tau = prev.tau
    if assumed.t_start != t_now:
        raise ValueError(f"assumed must start at t_now={t_now!r} (eq. (4) at t_k), got "
                         f"t_start={assumed.t_start!r}")
    built: dict = {}
    for mb in members:  # once per agent type
        if mb.key not in built:
            built[mb.key] = built_problem(mb.key, mb.payload, cache)
    feas = _feasible(members, built, t_now, prev, assumed, cache, input_fit)
    good = [mb for mb in members if not isinstance(feas[id(mb)], Exception)]
    fstack = TrajectoryStack(t_now, tau, *_stack_rows(
        [(mb.index, feas[id(mb)][0], feas[id(mb)][1]) for mb in good]))
    builtin = opt.solver in BUILTIN_SOLVERS
    sopts = dict(opt.solver_options or {})
    if opt.solver == "ipopt":
        sopts = {**WARM_START_IPOPT_OPTIONS, **sopts}
    elif opt.solver == "sqp":  # parsed once for the group
        sopts = SQPOptions.from_value(sopts)
    solve_fn = solve if builtin else opt.solver
    by_key = {}
    for mb in good:
        by_key.setdefault(mb.key, []).append((built[mb.key][0], feas[id(mb)][0],
                                              feas[id(mb)][2], mb))
    fe_of = _per_key(lambda items: _checks(items, tau, built[items[0][3].key][1].timepts),
                     by_key)
    item_of = {id(it[3]): it for items in by_key.values() for it in items}
    # per agent type: parameters, (9)-(10) and the NLP's bounds of every member at once
    prep_in = {key: [(it[3], np.asarray(it[3].z_now, dtype=float)) for it in items]
               for key, items in by_key.items()}
    prep_of = _per_key(lambda items: _prepare(items, built, fstack, assumed, opt, cache),
                       prep_in)
    prep_of = {id(it[0]): prep_of[id(it)] for items in prep_in.values() for it in items}
    res_of, solved = {}, {}
    for mb in good:
        agent, prob, _ = built[mb.key]
        try:
            fe, prep = fe_of[id(item_of[id(mb)])], prep_of[id(mb)]
            for x in (fe, prep):
                if isinstance(x, Exception):
                    raise x
            res_of[id(mb)] = _solve_one(mb, agent, prob, prep, fe, prev, t_now, opt, sopts,
                                        builtin, solve_fn, cache)
        except Exception as exc:  # noqa: BLE001 - this agent's step raised
            res_of[id(mb)] = exc
            continue
        out = res_of[id(mb)]
        if out[0]:  # accepted: its candidate is sampled with the others of its type
            solved.setdefault(mb.key, []).append((mb, out[1], out[2]))
    cands = _per_key(lambda items: _candidates(items, built, tau), solved)
    dyn_items = {}
    for key, items in solved.items():
        agent = built[key][0]
        for it in items:
            c = cands[id(it)]
            if isinstance(c, Exception) or not c[2]:  # (c[2]: states and inputs finite)
                continue
            dyn_items.setdefault(key, []).append(
                (agent, c[0], it[2](tau)[:-agent.n], c[1], it))
    dyn = _per_key(_dynamics, dyn_items)
    cand_of = {}
    for key, items in solved.items():
        for it in items:
            cand_of[id(it[0])] = cands[id(it)]
    dyn_of = {id(it[4][0]): (it[1], dyn[id(it)], it[3])
              for items in dyn_items.values() for it in items}
    results = []
    for mb in members:
        f = feas[id(mb)]
        if isinstance(f, Exception):
            results.append(f)
            continue
        r = res_of[id(mb)]
        if isinstance(r, Exception):
            results.append(r)
            continue
        ok, coefs, params, res, reason, msg, fe = r
        Z, Zd, U, _ = f
        plan = (Z, Zd, U, None)
        if ok:
            c = cand_of[id(mb)]
            if isinstance(c, Exception):
                results.append(c)
                continue
            d = dyn_of.get(id(mb))
            if d is None:
                ok, reason, msg = False, "not finite", "the predicted trajectory is not finite"
            elif isinstance(d[1], Exception):
                results.append(d[1])
                continue
            else:
                plan = (d[0], d[1], d[2], coefs)
        if res is None:  # the solve raised: the feasible pair
            rec = AgentUpdate(cost=math.nan, iterations=-1, solve_wall_s=reason,
                              solve_cpu_s=math.nan, status=-1, success=False, fallback=True,
                              fallback_reason="exception", message=msg, error=msg, **fe)
            results.append((*plan, rec, None))
            continue
        rec = AgentUpdate(cost=float(res.cost) if ok else math.nan,
                          iterations=int(res.iterations), solve_wall_s=float(res.solve_wall_s),
                          solve_cpu_s=float(res.solve_cpu_s), status=int(res.status),
                          success=ok, fallback=not ok, fallback_reason=reason, message=msg,
                          **fe)
        results.append((*plan, rec, np.asarray(res.multipliers) if ok else None))
    return results


def _stack_rows(items):
    """``(x, xdot, rows)`` of items ``(index, X, Xdot)`` stacked in order."""
    rows, r = {}, 0
    for i, X, _ in items:
        rows[i] = slice(r, r + X.shape[0])
        r += X.shape[0]
    if not items:
        return np.zeros((0, 0)), np.zeros((0, 0)), rows
    return np.vstack([it[1] for it in items]), np.vstack([it[2] for it in items]), rows


def _checks(items, tau, tp):
    """Theorem 1, checked, for feasible pairs (items ``(agent, Z, U)``) of one agent type:
    the pair meets the input bounds and the terminal set on the exchange grid ((9) and (10)
    hold with equality by construction), and at the collocation timepts only (ū inherits
    u^p(·; t_{k−1}), which collocation bounds at the timepts but not between them). The
    record's ``feasible_*`` fields per item."""
    agent = items[0][0]
    lb, ub = (b.reshape(1, -1, 1) for b in agent.input_bounds)
    P, r = agent.terminal.P, agent.terminal.radius
    U3 = np.stack([it[2] for it in items])  # (k, m, T); maxima are exact in any order
    itp = np.clip(np.searchsorted(tau, tp - tp[0] - 1e-12), 0, tau.size - 1)
    fe_u = np.abs(U3).max(axis=(1, 2))
    fe_T = [float(np.sqrt(pnorm2(P, it[1][:, -1:])[0])) for it in items]

    def viol(U):
        a, b = (U - ub).max(axis=(1, 2)), (lb - U).max(axis=(1, 2))
        return [max(0.0, float(a[k]), float(b[k]), fe_T[k] - r) for k in range(len(items))]

    v, vt = viol(U3), viol(U3[:, :, itp])
    return [dict(feasible_violation=v[k], feasible_violation_timepts=vt[k],
                 feasible_max_abs_u=float(fe_u[k]), feasible_terminal_norm=fe_T[k])
            for k in range(len(items))]


def _prepare(items, built, fstack, assumed, opt, cache):
    """:func:`~ntgpy.distributed.step_prep.prepare_group` for items ``(member, z_now)`` of one
    agent type."""
    key = items[0][0].key
    agent, prob, _ = built[key]
    rows = cache.get(key + "/nlp", prob, _nlp_pool)[1]
    return prepare_group(items, prob, rows, fstack, assumed, agent.terminal.P,
                         opt.deviation_bound, opt.consistency_bound)


def _solve_one(mb, agent, prob, prep, fe, prev, t_now, opt, sopts, builtin, solve_fn, cache):
    """The warm start and the solve of one member (``prep``: its parameters and bounds
    (9)–(10), :class:`~ntgpy.distributed.step_prep.PreparedSolve`; ``fe``: its checks):
    ``(accepted, coefs, params, result or None, reason, message, checks)`` (a solve that
    raised: result None, ``reason`` its wall seconds, ``message`` the error)."""
    i = mb.index
    z_now = np.asarray(mb.z_now, dtype=float)
    tp = prob.timepts
    params, Zh = prep.params, prep.own
    # step 2(c): Problem 1, warm-started from the agent's own assumed trajectory
    guess = None
    if agent.output_map is not None:
        Y = np.asarray(agent.output_map(Zh), dtype=float).reshape(prob.system.noutputs, -1)
        guess = (cache.get(mb.key + "/fit", prob, _fit_operator) @ Y.T).T.ravel()
    elif prev.coefs is not None and prev.coefs.get(i) is not None:
        Y = SplineTrajectory(prob.system, prob.basis, prev.coefs[i], prev.t_start).outputs(
            t_now + tp)
        guess = prob.coefs_from_flat_outputs(tp, Y)
    bounds = {"x0": (z_now, z_now), DEVIATION: (-np.inf, prep.ub9),
              CONSISTENCY: (-np.inf, prep.ub10)}
    kw = dict(options=sopts, params=params)
    if builtin:  # the back end is told its budget (IPOPT max_wall_time, ...)
        kw.update(solver=opt.solver, method=opt.method, time_budget=opt.time_budget, warn=False)
    else:
        kw["bounds"] = bounds
    if opt.solver == "sqp" and mb.multipliers is not None:
        kw["multipliers"] = mb.multipliers  # the agent's previous solve's
    pool = free = None
    w0 = _time.perf_counter()
    try:
        if builtin:  # the agent's own NLPs, rebound per solve; one per solve in flight (a
            # late solve still running in another thread keeps its own), list.pop atomic
            pool = cache.get(mb.key + "/nlp", prob, _nlp_pool)[0]
            try:
                free = pool.pop()
            except IndexError:
                free = prob.nlp(params=params, bounds=bounds)
            else:  # the general ways where the group's checks did not pass: their errors
                blocks = prep.block_params
                if blocks is None:
                    blocks = [prob.params_at(params, b.times) for b in prob.transcription.blocks]
                free.rebind(blocks, *((prep.cl, prep.cu) if prep.cl is not None
                                      else prob.constraint_bounds(bounds)))
            kw["bound_nlp"] = free
        res = solve_fn(prob, guess, **kw)
        if opt.solver == "sqp" and not res.success and res.status == 1:
            res = _real_time_step(res, prob, guess, kw, opt, sopts, w0)
    except Exception as exc:  # noqa: BLE001 - a failed solve applies ū_i (Theorem 1)
        return False, None, params, None, _time.perf_counter() - w0, error_location(exc), fe
    finally:
        if free is not None and len(pool) < 2:
            pool.append(free)
    ok, reason, msg = verdict(res, opt.time_budget)
    coefs = np.asarray(res.coefs, dtype=float) if ok else None
    return ok, coefs, params, res, reason, msg, fe


def _real_time_step(res, prob, guess, kw, opt, sopts, w0):
    """A fixed number of SQP steps (``fixed_iterations``; 1: a real-time iteration) that did
    not converge: accepted on its KKT residual (∞-norm ≤ ``rti_kkt_threshold``; one step leaves
    the nonlinear constraints violated to second order), else converged fully from the same
    start within what is left of the time budget (as :class:`ntgpy.rhc.CentralizedRHC`); the
    full solve's result carries both solves' times and iterations."""
    kkt = None if res.kkt is None else float(res.kkt.max())
    if kkt is not None and kkt <= opt.rti_kkt_threshold:
        return replace(res, success=True, message=f"{res.message}; KKT residual {kkt:.2g}")
    if sopts.fixed_iterations is None:
        return res
    kw = {**kw, "options": replace(sopts, fixed_iterations=None)}
    if opt.time_budget is not None:
        left = opt.time_budget - (_time.perf_counter() - w0)
        if left <= 0:
            return res
        kw["time_budget"] = left
    full = solve(prob, guess, **kw)
    why = "no KKT residual" if kkt is None else f"KKT residual {kkt:.2g}"
    return replace(full, iterations=res.iterations + full.iterations,
                   solve_wall_s=res.solve_wall_s + full.solve_wall_s,
                   solve_cpu_s=res.solve_cpu_s + full.solve_cpu_s,
                   message=f"real-time iteration not accepted ({why}); full solve: "
                           f"{full.message}")


def agent_step(task: AgentTask, cache: LocalProblemCache = WORKER_CACHE):
    """Algorithm 1, step 2 for one agent at t_k: feasible pair (2(b)), Problem 1 (2(c)).

    Returns ``(plan, AgentUpdate, multipliers)``: the new prediction as a
    :class:`SampledTrajectory` on the exchange grid, or the feasible pair (ū_i, z̄_i) when the
    solve fails; the solve's constraint multipliers (None when it failed). The agent's built
    problem comes from ``cache`` (:func:`built_problem`). :func:`agents_step` for a group of
    one (the same arithmetic as a block's).
    """
    prev = TrajectoryStack.of({task.index: task.prev_plan})
    assumed = TrajectoryStack.of(task.assumed)
    mb = StepMember(task.key, task.payload, task.index, tuple(task.neighbours), task.z_now,
                    task.multipliers)
    out = agents_step([mb], task.t_now, prev, assumed, task.options, cache)[0]
    if isinstance(out, Exception):
        raise out
    X, Xd, U, coefs, rec, mult = out
    return SampledTrajectory(task.t_now, prev.tau, X, Xd, U, coefs=coefs), rec, mult
