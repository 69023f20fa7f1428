r"""Plots of solutions and closed-loop runs (matplotlib, imported only when a function is called).

* :func:`plot_solution`: one optimal control solve, states and inputs over the horizon, the
  range constraints ``lb <= x_k <= ub`` and ``lb <= u_j <= ub`` of the problem drawn as bounds,
  the collocation timepts marked;
* :func:`plot_closed_loop`: a receding horizon run (:class:`ntgpy.results.ClosedLoopResult`,
  centralized or distributed), closed-loop states and inputs with the input bounds, optionally
  the prediction of each update, and the per-update solve statistics of :func:`plot_updates`;
* :func:`plot_updates`: solve time and iterations at every update (per agent for Algorithm 1),
  fallbacks marked by their reason (:data:`ntgpy.results.FALLBACK_REASONS`);
* :func:`plot_assumed`: one agent of Algorithm 1 (Dunbar, CDC 2006): the assumed trajectory
  :math:`\hat z_i(\cdot; t_k)` its neighbours use (eq. (4)), its own prediction
  :math:`z_i^p(\cdot; t_k)` and the closed loop :math:`z_i(t)`, with the gaps per update.

A distributed run's result keeps no plans (they are large for many agents): wrap the
controller in a :class:`PlanRecorder` to keep them for :func:`plot_assumed` and for the
predictions of :func:`plot_closed_loop`.

Every function returns ``(figure, axes)``, ``axes`` a dict of the panels by name, so that the
figure can be restyled; given ``axes=`` (a dict of existing ``Axes`` by panel name), it draws
only those panels into them. The artists carry a ``gid`` saying what they show (``"state"``,
``"input"``, ``"bound"``, ``"timepts"``, ``"prediction"``, ``"fallback"``, ``"solve time"``,
``"iterations"``, ``"actual"``, ``"assumed"``, ``"predicted"``, ``"gap"``).

matplotlib is an optional dependency: ``pip install ntgpy[plot]``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from .distributed import CoupledAgents, assumed_trajectory
from .ocp import OptimalControlProblem
from .results import FALLBACK_REASONS, ClosedLoopResult, UpdateRecord
from .solvers import SolveResult
from .trajectory import Trajectory

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_solution", "plot_closed_loop", "plot_updates", "plot_assumed", "PlanRecorder",
           "range_bounds"]

#: Marker and colour of a fallback, by reason.
FALLBACK_STYLE = dict(zip(FALLBACK_REASONS, (("X", "tab:red"), ("v", "tab:purple"),
                                             ("s", "tab:orange"), ("D", "tab:brown"),
                                             ("^", "tab:pink"))))


def _pyplot():
    try:
        import matplotlib.pyplot as plt
    except ImportError as exc:  # the `plot` extra
        raise ImportError("ntgpy.plot needs matplotlib: pip install ntgpy[plot]") from exc
    return plt


def _panels(names, axes, figsize):
    """``(figure, {name: Axes})``: the given axes, or a new figure with one row per panel."""
    if axes is not None:
        if not isinstance(axes, Mapping) or not axes:
            raise TypeError(f"axes must be a non-empty dict {{panel name: Axes}}, got {axes!r}")
        unknown = set(axes) - set(names)
        if unknown:
            raise ValueError(f"axes has unknown panel name(s) {sorted(unknown)}; known: "
                             f"{list(names)}")
        axd = dict(axes)
        return next(iter(axd.values())).figure, axd
    plt = _pyplot()
    fig = plt.figure(figsize=figsize or (8.0, 2.4 * len(names) + 0.4), layout="constrained")
    ax = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for a in ax[:-1]:
        a.tick_params(labelbottom=False)
    ax[-1].set_xlabel("time (s)")
    return fig, dict(zip(names, ax))


def _rows(name, rows, n):
    if rows is None:
        return list(range(n))
    rows = [int(r) for r in np.atleast_1d(rows)]
    if any(not 0 <= r < n for r in rows):
        raise ValueError(f"{name} must be indices in [0, {n}), got {rows}")
    return rows


def _labels(name, labels, rows, default):
    if labels is None:
        return [f"${default}_{{{r}}}$" for r in rows]
    labels = list(labels)
    if len(labels) != len(rows):
        raise ValueError(f"{name} must have one label per drawn row ({len(rows)}), got "
                         f"{len(labels)}")
    return labels


def range_bounds(problem: OptimalControlProblem) -> tuple[dict, dict]:
    """The range constraints of a problem: ``(state_bounds, input_bounds)``.

    Every row of a trajectory constraint whose function is exactly one state ``x_k`` or one
    input ``u_j`` bounds it at the timepts; several such rows combine (largest lower bound,
    smallest upper bound). The bounds are those given at construction (not a solve's
    ``bounds=``).

    Returns
    -------
    state_bounds, input_bounds : dict
        ``{index: (lb, ub)}``, ``lb`` and ``ub`` arrays over the timepts (±inf where unbounded).
    """
    if not isinstance(problem, OptimalControlProblem):
        raise TypeError(f"problem must be an OptimalControlProblem, got "
                        f"{type(problem).__name__}")
    which = {s: ("x", k) for k, s in enumerate(problem.state_symbols)}
    which.update({s: ("u", k) for k, s in enumerate(problem.input_symbols)})
    funcs = next(f for f in problem.functions if f.location == "trajectory").constraints
    out = {"x": {}, "u": {}}
    row = 0
    for c in problem.constraints:
        if c.location != "trajectory":
            continue
        for f in range(c.nfun):
            hit = which.get(funcs[row + f])
            if hit is not None:
                kind, k = hit
                lb, ub = out[kind].get(k, (np.full(c.npoints, -np.inf), np.full(c.npoints,
                                                                                 np.inf)))
                out[kind][k] = (np.maximum(lb, c.lb[f]), np.minimum(ub, c.ub[f]))
        row += c.nfun
    return out["x"], out["u"]


def _draw_bounds(ax, t, bounds, rows, colors):
    """Dashed bound lines; one black line for a constant value several rows share."""
    shared = {}
    for r, col in zip(rows, colors):
        if r not in bounds:
            continue
        for b in bounds[r]:
            b = np.broadcast_to(np.asarray(b, dtype=float), np.shape(t))
            if not np.any(np.isfinite(b)):
                continue
            key = float(b[0]) if np.all(b == b[0]) else None
            if key is not None:
                shared.setdefault(key, []).append(col)
                continue
            ax.plot(t, np.where(np.isfinite(b), b, np.nan), ls="--", lw=0.8, color=col,
                    gid="bound")
    for value, cols in shared.items():
        ax.axhline(value, ls=":" if len(cols) > 1 else "--", lw=0.8,
                   color="k" if len(cols) > 1 else cols[0], gid="bound")


def plot_solution(solution: SolveResult | Trajectory, problem: OptimalControlProblem | None = None,
                  *, states: Sequence[int] | None = None, inputs: Sequence[int] | None = None,
                  state_labels: Sequence[str] | None = None,
                  input_labels: Sequence[str] | None = None, n_points: int = 301,
                  axes: Mapping[str, Axes] | None = None,
                  figsize: tuple[float, float] | None = None) -> tuple[Figure, dict]:
    """Plot one optimal control solution: states and inputs over the horizon.

    The trajectory is drawn through the flat maps on a fine grid; the collocation timepts
    (where the NLP enforces the constraints) are marked on each curve, and the problem's range
    constraints (:func:`range_bounds`) are drawn as dashed lines.

    Parameters
    ----------
    solution : SolveResult or Trajectory
        A solve's result (its problem gives the timepts and bounds), or a trajectory such as
        ``result.trajectory()``.
    problem : OptimalControlProblem, optional
        For a trajectory: the problem whose timepts and bounds to draw (local time of the
        problem's basis maps to the trajectory's window).
    states, inputs : sequence of int, optional
        Rows to draw (default all).
    state_labels, input_labels : sequence of str, optional
        One per drawn row (default ``$x_k$``, ``$u_j$``).
    n_points : int
        Points of the fine grid.
    axes : dict, optional
        ``{"states": Axes, "inputs": Axes}`` (either) to draw into.
    figsize : (float, float), optional

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : dict
        ``{"states": Axes, "inputs": Axes}``.
    """
    if isinstance(solution, SolveResult):
        traj = solution.trajectory()
        problem = solution.problem if problem is None else problem
    elif isinstance(solution, Trajectory):
        traj = solution
    else:
        raise TypeError(f"solution must be a SolveResult or a Trajectory, got "
                        f"{type(solution).__name__}")
    if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {n_points!r}")
    t = np.linspace(traj.t_start, traj.t_end, n_points)
    X, U = traj.states(t), traj.inputs(t)
    tp, xb, ub = None, {}, {}
    if problem is not None:
        tp = problem.timepts - problem.basis.interval[0] + traj.t_start
        xb, ub = range_bounds(problem)
    fig, axd = _panels(("states", "inputs"), axes, figsize)
    for key, V, rows, labels, bnds, sym in (
            ("states", X, states, state_labels, xb, "x"),
            ("inputs", U, inputs, input_labels, ub, "u")):
        if key not in axd:
            continue
        ax = axd[key]
        rows = _rows(key, rows, V.shape[0])
        labels = _labels(f"{key[:-1]}_labels", labels, rows, sym)
        Vtp = None if tp is None else (traj.states(tp) if key == "states" else traj.inputs(tp))
        colors = []
        for n, (r, lab) in enumerate(zip(rows, labels)):
            (line,) = ax.plot(t, V[r], label=lab, gid=key[:-1], color=f"C{n % 10}")
            colors.append(line.get_color())
            if Vtp is not None:
                ax.plot(tp, Vtp[r], ls="none", marker="o", ms=2.5, color=line.get_color(),
                        gid="timepts")
        if tp is not None:
            _draw_bounds(ax, tp, bnds, rows, colors)
        ax.set_ylabel(key)
        ax.legend(fontsize=8)
    return fig, axd


def _stacked_states(plan, t):
    if isinstance(plan, (tuple, list)):
        return np.vstack([p.states(t) for p in plan])
    return plan.states(t)


def _stacked_inputs(plan, t):
    parts = plan if isinstance(plan, (tuple, list)) else (plan,)
    if any(getattr(p, "u", 0) is None for p in parts):
        return None  # a state-only trajectory
    return np.vstack([p.inputs(t) for p in parts])


def _fallback_line(ax, t, reason):
    ax.axvline(t, color=FALLBACK_STYLE.get(reason, ("", "k"))[1], lw=0.8, alpha=0.5,
               gid="fallback")


def _mark_fallbacks(ax, updates):
    """A vertical line at every update where the controller (or an agent) fell back."""
    for u in updates:
        reasons = ({a.fallback_reason for a in u.agents if a.fallback} if u.agents
                   else {u.fallback_reason} if u.fallback else set())
        for reason in sorted(reasons, key=str):
            _fallback_line(ax, u.t, reason)


def plot_closed_loop(result: ClosedLoopResult, *, states: Sequence[int] | None = None,
                     inputs: Sequence[int] | None = None,
                     state_map: Callable[[np.ndarray], np.ndarray] | None = None,
                     state_labels: Sequence[str] | None = None,
                     input_labels: Sequence[str] | None = None,
                     predictions: bool | int = False, plans: Sequence | None = None,
                     updates: bool = True, clock: str = "wall",
                     line_kw: Mapping[str, Any] | None = None,
                     axes: Mapping[str, Axes] | None = None,
                     figsize: tuple[float, float] | None = None) -> tuple[Figure, dict]:
    """Plot a receding horizon run: closed-loop states and inputs, and the updates.

    Parameters
    ----------
    result : ClosedLoopResult
        Of :func:`ntgpy.closed_loop.run` (centralized or distributed).
    states, inputs : sequence of int, optional
        Rows to draw (of ``state_map``'s output when given; default all).
    state_map : callable, optional
        ``state_map(states) -> values`` applied to the ``(nstates, N)`` states (and
        predictions) before drawing, e.g. to other coordinates or units.
    state_labels, input_labels : sequence of str, optional
    predictions : bool or int
        Also draw the prediction planned at each update over its window (thin lines);
        an integer ``n`` draws every ``n``-th update's.
    plans : sequence, optional
        The plans per update (a trajectory, or a tuple of the agents' trajectories), default
        ``result.plans``; a distributed run's come from a :class:`PlanRecorder`.
    updates : bool
        Add the panels of :func:`plot_updates` (solve time, iterations).
    clock : {"wall", "cpu"}
        Solve time shown.
    line_kw : dict, optional
        Keyword arguments of the closed-loop state and input lines (e.g. ``ls="--"``), over
        the defaults (``label``, ``gid``, ``color``: ``"Cn"`` for the n-th drawn row, so that
        two runs drawn on the same axes match).
    axes : dict, optional
        Existing axes by panel name (``"states"``, ``"inputs"``, ``"solve time"``,
        ``"iterations"``): only those panels are drawn.
    figsize : (float, float), optional

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : dict
        The panels by name. Fallback updates are marked by a vertical line coloured by reason
        (:data:`FALLBACK_STYLE`).
    """
    if not isinstance(result, ClosedLoopResult):
        raise TypeError(f"result must be a ClosedLoopResult, got {type(result).__name__}")
    if not isinstance(predictions, (bool, int)) or predictions < 0:
        raise ValueError(f"predictions must be a bool or a positive integer, got "
                         f"{predictions!r}")
    if state_map is not None and not callable(state_map):
        raise TypeError(f"state_map must be callable, got {type(state_map).__name__}")
    smap = state_map or (lambda z: z)
    names = ("states", "inputs") + (("solve time", "iterations") if updates else ())
    fig, axd = _panels(names, axes, figsize)
    t = result.time
    plans = result.plans if plans is None else tuple(plans)
    stride = int(predictions)
    if stride and not any(p is not None for p in plans):
        raise ValueError("predictions=True but the result holds no plans (a distributed "
                         "run keeps none): run the controller wrapped in PlanRecorder and pass "
                         "plans=recorder.history")
    kw = dict(line_kw or {})
    for key in ("states", "inputs"):
        if key not in axd:
            continue
        ax = axd[key]
        V = np.asarray(smap(result.states), dtype=float) if key == "states" else result.inputs
        rows = _rows(key, states if key == "states" else inputs, V.shape[0])
        labels = _labels(f"{key[:-1]}_labels", state_labels if key == "states"
                         else input_labels, rows, "x" if key == "states" else "u")
        colors = []
        for n, (r, lab) in enumerate(zip(rows, labels)):  # colours by row: runs overlay
            (line,) = ax.plot(t, V[r], **{"label": lab, "gid": key[:-1],
                                          "color": f"C{n % 10}", **kw})
            colors.append(line.get_color())
        for p in (plans[::stride] if stride else ()):
            if p is None:
                continue
            p0 = p[0] if isinstance(p, (tuple, list)) else p
            tw = np.linspace(p0.t_start, min(p0.t_end, t[-1]), 60)
            P = (np.asarray(smap(_stacked_states(p, tw)), dtype=float) if key == "states"
                 else _stacked_inputs(p, tw))
            if P is None:
                continue
            for r, col in zip(rows, colors):
                ax.plot(tw, P[r], color=col, lw=0.6, alpha=0.35, gid="prediction")
        if key == "inputs" and result.input_bounds is not None:
            lb, ub = result.input_bounds
            _draw_bounds(ax, t, {j: (lb[j], ub[j]) for j in rows}, rows, colors)
        _mark_fallbacks(ax, result.updates)
        ax.set_ylabel(key)
        ax.legend(fontsize=8, ncol=max(1, len(rows) // 4))
    if updates and ({"solve time", "iterations"} & set(axd)):
        plot_updates(result, clock=clock, axes={k: axd[k] for k in ("solve time", "iterations")
                                                if k in axd})
    if t.size:
        for ax in axd.values():
            ax.set_xlim(t[0], t[-1])
    return fig, axd


def _update_series(updates, clock):
    """Per series (centralized: one; distributed: one per agent): times, solve s, iterations,
    and the fallbacks ``(t, solve s, iterations or 0, reason)``."""
    attr = {"wall": "solve_wall_s", "cpu": "solve_cpu_s"}[clock]
    solved = [u for u in updates if u.kind == "solve"]
    if any(u.agents for u in solved):
        solved = [u for u in solved if u.agents]
        n = max(len(u.agents) for u in solved)
        recs = [[(u.t, u.agents[i]) for u in solved if i < len(u.agents)] for i in range(n)]
        labels = [f"agent {i}" for i in range(n)]
    else:
        recs, labels = [[(u.t, u) for u in solved]], [None]
    out = []
    for lab, rr in zip(labels, recs):
        tt = np.array([t for t, _ in rr])
        s = np.array([float(getattr(r, attr)) for _, r in rr])
        it = np.array([r.iterations if r.iterations >= 0 else np.nan for _, r in rr], float)
        fb = [(t, float(getattr(r, attr)), max(r.iterations, 0), r.fallback_reason)
              for t, r in rr if r.fallback]
        out.append((lab, tt, s, it, fb))
    return out


def plot_updates(updates: ClosedLoopResult | Sequence[UpdateRecord], *, clock: str = "wall",
                 line_kw: Mapping[str, Any] | None = None,
                 axes: Mapping[str, Axes] | None = None,
                 figsize: tuple[float, float] | None = None) -> tuple[Figure, dict]:
    """Plot the solve time and iterations of every update, fallbacks marked by reason.

    Updates that solved nothing (Algorithm 1's initial plan, dual mode) are left out. For a
    distributed run each agent is one line (its :class:`~ntgpy.distributed.AgentUpdate`); a
    fallback is a marker at that update's solve time and iterations (0 when nothing was
    solved), its shape and colour by reason (:data:`FALLBACK_STYLE`), one legend entry per
    reason.

    Parameters
    ----------
    updates : ClosedLoopResult or sequence of UpdateRecord
    clock : {"wall", "cpu"}
        ``solve_wall_s`` or ``solve_cpu_s``, drawn in milliseconds.
    line_kw : dict, optional
        Keyword arguments of the solve-time and iteration lines, over the defaults
        (``marker="."``, ``ls="-"``, ``lw``, ``ms``, ``label``, ``gid``).
    axes : dict, optional
        ``{"solve time": Axes, "iterations": Axes}`` (either) to draw into.
    figsize : (float, float), optional

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : dict
        ``{"solve time": Axes, "iterations": Axes}``.
    """
    if clock not in ("wall", "cpu"):
        raise ValueError(f"clock must be 'wall' or 'cpu', got {clock!r}")
    recs = updates.updates if isinstance(updates, ClosedLoopResult) else tuple(updates)
    if not all(isinstance(u, UpdateRecord) for u in recs):
        raise TypeError("updates must be a ClosedLoopResult or a sequence of UpdateRecord")
    fig, axd = _panels(("solve time", "iterations"), axes, figsize)
    kw = dict(line_kw or {})
    seen = set()
    for lab, tt, s, it, fb in _update_series(recs, clock):
        style = {"marker": ".", "ls": "-", "lw": 0.9, "ms": 3, "label": lab}
        if "solve time" in axd:
            axd["solve time"].plot(tt, 1e3 * s, **{**style, "gid": "solve time", **kw})
        if "iterations" in axd:
            axd["iterations"].plot(tt, it, **{**style, "gid": "iterations", **kw})
        for t_fb, s_fb, it_fb, reason in fb:
            marker, color = FALLBACK_STYLE.get(reason, ("o", "k"))
            label = f"fallback: {reason}" if reason not in seen else None
            seen.add(reason)
            for key, y in (("solve time", 1e3 * s_fb), ("iterations", it_fb)):
                if key in axd:
                    axd[key].plot([t_fb], [y], ls="none", marker=marker, color=color, ms=7,
                                  label=label, gid="fallback")
    if "solve time" in axd:
        axd["solve time"].set_ylabel(f"solve time, {clock} (ms)")
    if "iterations" in axd:
        axd["iterations"].set_ylabel("iterations")
    for ax in axd.values():
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=8, ncol=2)
    return fig, axd


class PlanRecorder:
    """A controller that keeps the plans of the one it wraps after every update.

    :func:`ntgpy.closed_loop.run` records no plan of :class:`ntgpy.distributed.DistributedRHC`
    (its result's ``plans`` are None); run ``PlanRecorder(controller)`` instead of
    ``controller`` to keep, per update, the tuple of every agent's plan (``controller.plans``
    after the update was applied) in :attr:`history`. Everything else is the wrapped
    controller's.

    Parameters
    ----------
    controller : controller with a ``plans`` attribute (e.g. DistributedRHC)

    Attributes
    ----------
    controller
    history : list of tuple
        One tuple of trajectories per applied update.
    """

    def __init__(self, controller):
        if not hasattr(type(controller), "plans") or not callable(getattr(controller, "accept",
                                                                          None)):
            raise TypeError(f"controller must be a controller with plans (DistributedRHC), got "
                            f"{type(controller).__name__}")
        self.controller = controller
        self.history: list[tuple] = []

    def __getattr__(self, name):
        if name == "controller":  # not yet set (unpickling)
            raise AttributeError(name)
        return getattr(self.controller, name)

    def start(self, t0: float, x0: np.ndarray) -> None:
        """Start the wrapped controller; forget the previous run's plans."""
        self.history = []
        self.controller.start(t0, x0)

    def accept(self, decision) -> None:
        """Apply ``decision`` to the wrapped controller and keep its plans."""
        self.controller.accept(decision)
        self.history.append(tuple(self.controller.plans))


def _pnorm(P, Z):
    return np.sqrt(np.maximum(np.einsum("in,ij,jn->n", Z, P, Z), 0.0))


def plot_assumed(result: ClosedLoopResult, coupled: CoupledAgents, agent: int,
                 plans: Sequence[Sequence[Trajectory]], *, updates: Sequence[int] | None = None,
                 state_labels: Sequence[str] | None = None, n_points: int = 121,
                 axes: Mapping[str, Axes] | None = None,
                 figsize: tuple[float, float] | None = None) -> tuple[Figure, dict]:
    r"""Plot one agent of Algorithm 1: assumed, predicted and actual trajectories.

    At each update :math:`t_k` (k ≥ 1) the agent's neighbours use its assumed trajectory
    :math:`\hat z_i(\cdot; t_k)` of eq. (4) (the remainder of the plan of :math:`t_{k-1}`, then
    :math:`\dot z = A_{di} z`; :func:`ntgpy.distributed.assumed_trajectory`), and the agent
    plans :math:`z_i^p(\cdot; t_k)`, held near it by the consistency constraint (10). One
    panel per state shows the closed loop :math:`z_i(t)` (``"actual"``) and, for the chosen
    updates, :math:`\hat z_i` (dashed, ``"assumed"``) and :math:`z_i^p` (thin, ``"predicted"``)
    over their windows. The ``"gap"`` panel shows per update, in the agent's
    :math:`\|\cdot\|_{P_i}`: :math:`\max_t \|z_i^p - \hat z_i\|` over the window (what (10)
    limits) and :math:`\max_t \|z_i - \hat z_i\|` over :math:`[t_k, t_{k+1}]` (how well the
    neighbours' assumption matched what happened).

    Parameters
    ----------
    result : ClosedLoopResult
        The run (its states give :math:`z_i(t)`).
    coupled : CoupledAgents
        The agents (state offsets, :math:`A_{di}` and :math:`P_i` of each terminal set).
    agent : int
        0-based agent index.
    plans : sequence of tuple of Trajectory
        Every agent's plan after each update (:attr:`PlanRecorder.history`), aligned with
        ``result.updates``.
    updates : sequence of int, optional
        Update indices k ≥ 1 whose trajectories to draw (default: up to 5, evenly spread).
    state_labels : sequence of str, optional
    n_points : int
        Points per window.
    axes : dict, optional
        ``{"state 0": Axes, ..., "gap": Axes}`` to draw into.
    figsize : (float, float), optional

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : dict
        ``{"state 0": Axes, ..., "gap": Axes}``.
    """
    if not isinstance(result, ClosedLoopResult):
        raise TypeError(f"result must be a ClosedLoopResult, got {type(result).__name__}")
    if not isinstance(coupled, CoupledAgents):
        raise TypeError(f"coupled must be CoupledAgents, got {type(coupled).__name__}")
    if isinstance(agent, bool) or not isinstance(agent, (int, np.integer)) or not (
            0 <= agent < coupled.n_agents):
        raise ValueError(f"agent must be an index in [0, {coupled.n_agents}), got {agent!r}")
    plans = [tuple(p) for p in plans]
    n = min(len(plans), len(result.updates))
    if n < 2 or any(len(p) != coupled.n_agents for p in plans[:n]):
        raise ValueError(f"plans must hold, for at least 2 updates, a tuple of the "
                         f"{coupled.n_agents} agents' plans (PlanRecorder.history), got "
                         f"{len(plans)} entries")
    ts = [u.t for u in result.updates[:n]]
    if updates is None:
        updates = sorted({int(k) for k in np.linspace(1, n - 1, min(5, n - 1))})
    updates = [int(k) for k in updates]
    if any(not 1 <= k < n for k in updates):
        raise ValueError(f"updates must be indices in [1, {n}) (k = 0 has no assumed "
                         f"trajectory), got {updates}")
    term = coupled.agents[agent].terminal
    o0, o1 = coupled.state_offsets[agent], coupled.state_offsets[agent + 1]
    nz = int(o1 - o0)
    labels = _labels("state_labels", state_labels, list(range(nz)), "z")
    names = tuple(f"state {j}" for j in range(nz)) + ("gap",)
    fig, axd = _panels(names, axes, figsize or (8.0, 2.3 * len(names) + 0.4))
    t, Z = result.time, result.states[o0:o1]
    gap_pred, gap_actual = [], []
    shown = {}
    for k in range(1, n):
        zhat = assumed_trajectory(plans[k - 1][agent], term.A_d, ts[k])
        pred = plans[k][agent]
        tw = np.linspace(ts[k], ts[k] + (pred.t_end - pred.t_start), n_points)
        Zh, Zp = zhat.states(tw), pred.states(tw)
        gap_pred.append(float(np.max(_pnorm(term.P, Zp - Zh))))
        t_next = ts[k + 1] if k + 1 < n else t[-1]
        sel = (t >= ts[k]) & (t <= t_next)
        gap_actual.append(float(np.max(_pnorm(term.P, Z[:, sel] - zhat.states(t[sel]))))
                          if sel.any() else np.nan)
        if k in updates:
            shown[k] = (tw, Zh, Zp)
    for j in range(nz):
        key = f"state {j}"
        if key not in axd:
            continue
        ax = axd[key]
        ax.plot(t, Z[j], color="k", lw=1.8, label="closed loop", gid="actual", zorder=3)
        for c, (k, (tw, Zh, Zp)) in enumerate(shown.items()):
            col = f"C{c % 10}"
            ax.plot(tw, Zh[j], color=col, ls="--", lw=1.0, gid="assumed",
                    label=rf"assumed $\hat z(\cdot; t_{{{k}}})$, $t_{{{k}}}$ = {ts[k]:.2f} s")
            ax.plot(tw, Zp[j], color=col, lw=0.8, gid="predicted")
        ax.set_ylabel(labels[j])
        if j == 0:
            ax.legend(fontsize=7, ncol=2, title=r"thin solid: predicted $z^p(\cdot; t_k)$",
                      title_fontsize=7)
    if "gap" in axd:
        ax = axd["gap"]
        tk = np.array(ts[1:n])
        ax.plot(tk, gap_pred, ".-", ms=3, gid="gap",
                label=r"$\max_t \|z^p_i - \hat z_i\|_{P_i}$ over the window")
        ax.plot(tk, gap_actual, ".-", ms=3, gid="gap",
                label=r"$\max_t \|z_i - \hat z_i\|_{P_i}$ over $[t_k, t_{k+1}]$")
        ax.set_ylabel("gap")
        ax.legend(fontsize=8)
    return fig, axd
