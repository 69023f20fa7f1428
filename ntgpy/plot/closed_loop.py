"""Plots of a receding horizon run: :func:`plot_closed_loop` and :func:`plot_updates`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from ..results import ClosedLoopResult, UpdateRecord
from .base import (FALLBACK_STYLE, draw_bounds, mark_fallbacks, panels, row_labels,
                   rows_to_draw)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_closed_loop", "plot_updates"]


def _stacked_states(plan, t):
    if isinstance(plan, (tuple, list)):
        return np.vstack([p.states(t) for p in plan])
    return plan.states(t)


def _stacked_inputs(plan, t):
    parts = plan if isinstance(plan, (tuple, list)) else (plan,)
    if any(getattr(p, "u", 0) is None for p in parts):
        return None  # a state-only trajectory
    return np.vstack([p.inputs(t) for p in parts])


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
        (``ntgpy.plot.FALLBACK_STYLE``).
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
    fig, axd = panels(names, axes, figsize)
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
        rows = rows_to_draw(key, states if key == "states" else inputs, V.shape[0])
        labels = row_labels(f"{key[:-1]}_labels", state_labels if key == "states"
                         else input_labels, rows, "x" if key == "states" else "u")
        colors = []
        for n, (r, lab) in enumerate(zip(rows, labels)):  # colours by row: runs overlay
            (line,) = ax.plot(t, V[r], **{"label": lab, "gid": key[:-1],
                                          "color": f"C{n % 10}", **kw})
            colors.append(line.get_color())
        for p in (plans[::stride] if stride and t.size else ()):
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
            draw_bounds(ax, t, {j: (lb[j], ub[j]) for j in rows}, rows, colors)
        mark_fallbacks(ax, result.updates)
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
    solved), its shape and colour by reason (``ntgpy.plot.FALLBACK_STYLE``), one legend entry per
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
    fig, axd = panels(("solve time", "iterations"), axes, figsize)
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
