"""Algorithm 1's assumed trajectories against predictions and the closed loop
(:func:`plot_assumed`), and the :class:`PlanRecorder` that keeps the plans they need."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from ..distributed import CoupledAgents, assumed_trajectory
from ..results import ClosedLoopResult
from ..trajectory import Trajectory
from .base import panels, row_labels

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["PlanRecorder", "plot_assumed"]


class PlanRecorder:
    """A controller that keeps the plans of the one it wraps after every update.

    :func:`ntgpy.closed_loop.run` records no plan of :class:`ntgpy.distributed.DistributedRHC`
    (its result's ``plans`` are None); run ``PlanRecorder(controller)`` instead of
    ``controller`` to keep, per update, the tuple of every agent's plan (``controller.plans``
    after the update was applied) in ``history``. Everything else is the wrapped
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
        Every agent's plan after each update (``PlanRecorder.history``), aligned with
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
    labels = row_labels("state_labels", state_labels, list(range(nz)), "z")
    names = tuple(f"state {j}" for j in range(nz)) + ("gap",)
    fig, axd = panels(names, axes, figsize or (8.0, 2.3 * len(names) + 0.4))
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
