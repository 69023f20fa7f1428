"""What Algorithm 1's updates take and record: :class:`DistributedOptions` (the controller's
options), :class:`AgentTask` (one agent's update as plain picklable data) and
:class:`AgentUpdate` (its record)."""

from __future__ import annotations

import math
import numbers
import traceback
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping

import numpy as np

from ..rhc import check_solver, frozen_options
from ..trajectory import SampledTrajectory

__all__ = ["DistributedOptions", "AgentTask", "AgentUpdate", "error_location"]


def _nonneg(name, v):
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (0 <= v < math.inf):
        raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class DistributedOptions:
    """Options of :class:`~ntgpy.distributed.DistributedRHC` (Algorithm 1).

    Attributes
    ----------
    deviation_bound : float
        a in constraint (9). The paper ran a = 0.1; the theory's value (≈1e−7 for the paper's
        example) is :func:`ntgpy.theory.constraint_constants`.
    consistency_bound : float
        b in constraint (10) (the paper ran 0.1).
    solver : str or callable
        ``"ipopt"``, ``"scipy"``, ``"sqp"`` (warm-started from each agent's previous
        multipliers; ``solver_options={"fixed_iterations": 1}`` is one SQP step per update),
        or a callable with :func:`ntgpy.solve`'s signature.
    method : str, optional
    solver_options : mapping, optional
    time_budget : float, optional
        Wall seconds per agent solve; a slower solve is rejected (the agent applies ū_i).
    update_timeout : float, optional
        Wall seconds the controller waits for all agents of one update; a late agent applies
        its previous plan's remainder (ū_i's first part). Default: ``time_budget × N + 1`` when a
        budget is set, else no limit.
    dual_mode : bool
        Algorithm 1, step 1(a): switch every agent to u_i = −K_i z_i once
        ‖z‖_P ≤ ``dual_mode_radius`` (P = diag(P_i)). Off by default, as in the paper's figures.
    dual_mode_radius : float, optional
        ε of the dual-mode switch (required with ``dual_mode``).
    sample_step : float
        Step of the grid on which trajectories are exchanged and eq. (6) is integrated (it is
        refined to contain the collocation timepts and T − δ).
    rti_kkt_threshold : float
        With ``solver="sqp"`` and ``solver_options={"fixed_iterations": k}`` (k = 1: one
        real-time iteration per update): the largest KKT residual (∞-norm) at which such a
        step, which leaves the nonlinear constraints violated to second order, is used; after a
        step with a larger residual the agent's problem is solved to convergence from the same
        start (within what is left of ``time_budget``), and only a failure of that falls back
        (ū_i). As :attr:`ntgpy.rhc.RHCOptions.rti_kkt_threshold`.
    """

    deviation_bound: float = 0.1
    consistency_bound: float = 0.1
    solver: str | Callable = "ipopt"
    method: str | None = None
    solver_options: Mapping | None = None
    time_budget: float | None = None
    update_timeout: float | None = None
    dual_mode: bool = False
    dual_mode_radius: float | None = None
    sample_step: float = 0.01
    rti_kkt_threshold: float = 1e-2

    def __post_init__(self):
        object.__setattr__(self, "deviation_bound", _nonneg("deviation_bound",
                                                            self.deviation_bound))
        object.__setattr__(self, "consistency_bound", _nonneg("consistency_bound",
                                                              self.consistency_bound))
        check_solver(self.solver)
        object.__setattr__(self, "solver_options", frozen_options(self.solver_options))
        for name in ("time_budget", "update_timeout", "dual_mode_radius"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real)
                                  or not (0 < v < math.inf)):
                raise ValueError(f"{name} must be None or a positive finite number, got {v!r}")
        if self.dual_mode and self.dual_mode_radius is None:
            raise ValueError("dual_mode=True needs dual_mode_radius (the ε of step 1(a))")
        for name in ("sample_step", "rti_kkt_threshold"):
            h = getattr(self, name)
            if isinstance(h, bool) or not isinstance(h, numbers.Real) or not (0 < h < math.inf):
                raise ValueError(f"{name} must be a positive finite number, got {h!r}")


@dataclass(frozen=True)
class AgentUpdate:
    """Record of one agent at one update (JSON-ready through :meth:`as_dict`).

    ``feasible_violation`` is the largest violation of Problem 1's constraints (input bounds,
    terminal set; (9) and (10) hold by construction) by the feasible pair (ū_i, z̄_i) of
    eqs. (6)–(7) on the exchange grid, ``feasible_violation_timepts`` the same at the
    collocation timepts, where the solver enforced the bounds. Theorem 1 says both are 0.
    """

    cost: float
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    status: int
    success: bool
    fallback: bool
    feasible_violation: float = math.nan
    feasible_violation_timepts: float = math.nan
    feasible_max_abs_u: float = math.nan
    feasible_terminal_norm: float = math.nan
    fallback_reason: str | None = None
    message: str = ""
    error: str | None = field(default=None)

    @classmethod
    def no_solve(cls, reason: str, message: str, error: str | None = None) -> "AgentUpdate":
        """The record of an agent that did not solve and keeps its previous plan (its step
        raised, it was late, the update fell back): ``fallback_reason`` and ``message``."""
        return cls(cost=math.nan, iterations=-1, solve_wall_s=0.0, solve_cpu_s=0.0, status=-1,
                   success=False, fallback=True, fallback_reason=reason, message=message,
                   error=error)

    def as_dict(self) -> dict:
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            out[k] = v
        return out


@dataclass(frozen=True, eq=False)
class AgentTask:
    """What one agent's update needs, as plain picklable data (what a network carries)."""

    key: str
    payload: object
    index: int
    neighbours: tuple
    t_now: float
    z_now: np.ndarray
    prev_plan: SampledTrajectory
    assumed: dict
    options: DistributedOptions
    multipliers: np.ndarray | None = None


def error_location(exc: BaseException) -> str:
    """``"Type: message (file:line in function)"`` of an exception, for a record."""
    tb = traceback.extract_tb(exc.__traceback__)
    f = tb[-1] if tb else None
    loc = f" ({f.filename.rsplit('/', 1)[-1]}:{f.lineno} in {f.name})" if f else ""
    return f"{type(exc).__name__}: {exc}{loc}"
