"""Plot of one optimal control solution (:func:`plot_solution`) and its range constraints."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from ..ocp import OptimalControlProblem
from ..solvers import SolveResult
from ..trajectory import Trajectory
from .base import draw_bounds, panels, row_labels, rows_to_draw

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_solution", "range_bounds"]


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
    fig, axd = panels(("states", "inputs"), axes, figsize)
    for key, V, rows, labels, bnds, sym in (
            ("states", X, states, state_labels, xb, "x"),
            ("inputs", U, inputs, input_labels, ub, "u")):
        if key not in axd:
            continue
        ax = axd[key]
        rows = rows_to_draw(key, rows, V.shape[0])
        labels = row_labels(f"{key[:-1]}_labels", labels, rows, sym)
        Vtp = None if tp is None else (traj.states(tp) if key == "states" else traj.inputs(tp))
        colors = []
        for n, (r, lab) in enumerate(zip(rows, labels)):
            (line,) = ax.plot(t, V[r], label=lab, gid=key[:-1], color=f"C{n % 10}")
            colors.append(line.get_color())
            if Vtp is not None:
                ax.plot(tp, Vtp[r], ls="none", marker="o", ms=2.5, color=line.get_color(),
                        gid="timepts")
        if tp is not None:
            draw_bounds(ax, tp, bnds, rows, colors)
        ax.set_ylabel(key)
        ax.legend(fontsize=8)
    return fig, axd
