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

A distributed run's result keeps no plans (:class:`ntgpy.distributed.DistributedRHC` hands none
to the runner; N agents' sampled plans per update would grow with N): wrap the controller in a
:class:`PlanRecorder` to keep them for :func:`plot_assumed` and for the predictions of
:func:`plot_closed_loop`.

Every function returns ``(figure, axes)``, ``axes`` a dict of the panels by name, so that the
figure can be restyled; given ``axes=`` (a dict of existing ``Axes`` by panel name), it draws
only those panels into them. The artists carry a ``gid`` saying what they show (``"state"``,
``"input"``, ``"bound"``, ``"timepts"``, ``"prediction"``, ``"fallback"``, ``"solve time"``,
``"iterations"``, ``"actual"``, ``"assumed"``, ``"predicted"``, ``"gap"``).

matplotlib is an optional dependency: ``pip install ntgpy[plot]``.
"""

from __future__ import annotations

from .algorithm1 import PlanRecorder, plot_assumed
from .base import FALLBACK_STYLE
from .closed_loop import plot_closed_loop, plot_updates
from .solution import plot_solution, range_bounds

__all__ = ["plot_solution", "plot_closed_loop", "plot_updates", "plot_assumed", "PlanRecorder",
           "range_bounds", "FALLBACK_STYLE"]
