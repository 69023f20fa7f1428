"""What a closed-loop run records: one record per update and the run's result (layer 5).

:class:`UpdateRecord` is one receding horizon update (Dunbar, CDC 2006, Section III): the
measured state, whether the controller's plan was applied or a fallback (and why), the
solver's status and timing (acados-style per-solve statistics). :class:`ClosedLoopResult` is
the closed loop of a run in python-control's vocabulary (``time``, ``states``, ``inputs``) with
the records, the inter-sample input check per input, ``as_dict()`` for ``json.dumps`` and
``to_pandas()``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # for annotations only: results imports no solver, nor pandas
    import pandas

    from .solvers import SolveResult

__all__ = ["UpdateRecord", "ClosedLoopResult", "FALLBACK_REASONS", "jsonable", "verdict"]

#: Why a fallback happened (``UpdateRecord.fallback_reason``).
FALLBACK_REASONS = ("exception", "solver status", "time budget", "not finite",
                    "bound violated")


@dataclass(frozen=True)
class UpdateRecord:
    """What happened at one update (JSON-ready through :meth:`as_dict`).

    Attributes
    ----------
    t : float
        Update time t_k.
    state : ndarray
        Measured state x(t_k).
    success : bool
        The controller's plan was applied (its solve succeeded and passed the runner's check).
    fallback : bool
        A fallback control was applied instead.
    fallback_reason : str or None
        One of :data:`FALLBACK_REASONS`.
    message : str
        The solver's status text, or the error that caused the fallback.
    status, iterations : int
        The back end's status code and iterations (-1: no solve).
    cost : float
        Predicted cost (NaN when no plan was applied).
    solve_wall_s, solve_cpu_s : float
        Time of the solve(s) of this update.
    max_violation : float
        The solver's largest constraint violation at the timepts.
    error : str or None
        ``"Type: message (file:line in function)"`` of an exception caught at this update.
    coefs : ndarray or None
        The applied prediction's coefficients (centralized).
    predicted_state_next : ndarray or None
        The prediction's state at the next update time (centralized).
    agents : tuple
        Per-agent records of a distributed update (``ntgpy.distributed.AgentUpdate``).
    kind : str
        ``"solve"``, ``"initial"`` (Algorithm 1's initial plan) or ``"dual mode"``.
    preparation_s : float
        A real-time iteration's preparation (linearisation, QP set-up), done before the
        measurement; ``solve_wall_s`` is then the feedback QP after it.
    kkt_residual : float
        The solver's largest KKT residual (∞-norm) at the returned point, where it reports one.
    """

    t: float
    state: np.ndarray
    success: bool
    fallback: bool = False
    fallback_reason: str | None = None
    message: str = ""
    status: int = -1
    iterations: int = -1
    cost: float = math.nan
    solve_wall_s: float = 0.0
    solve_cpu_s: float = 0.0
    max_violation: float = math.nan
    error: str | None = None
    coefs: np.ndarray | None = field(default=None, repr=False)
    predicted_state_next: np.ndarray | None = field(default=None, repr=False)
    agents: tuple = field(default=(), repr=False)
    kind: str = "solve"
    preparation_s: float = 0.0
    kkt_residual: float = math.nan

    def __post_init__(self) -> None:
        if self.fallback_reason is not None and self.fallback_reason not in FALLBACK_REASONS:
            raise ValueError(f"fallback_reason must be None or one of {FALLBACK_REASONS}, got "
                             f"{self.fallback_reason!r}")

    @property
    def n_fallbacks(self) -> int:
        """Fallbacks at this update: agents that fell back, or 1 for a centralized one."""
        if self.agents:
            return sum(bool(a.fallback) for a in self.agents)
        return int(self.fallback)

    @property
    def fallback_cause(self) -> tuple[str | None, str]:
        """``(fallback_reason, message)`` of this update's fallback, or of the first agent's
        that fell back in a distributed update."""
        why = next((a for a in self.agents if a.fallback), self)
        return why.fallback_reason, why.message

    def as_dict(self) -> dict:
        """Numbers, strings and lists only (``json.dumps`` accepts it; NaN → None)."""
        d = {}
        for k, v in asdict(self).items():
            if k == "agents":
                d[k] = [a.as_dict() for a in self.agents]
            else:
                d[k] = jsonable(v)
        return d


def verdict(result: SolveResult, time_budget: float | None = None
            ) -> tuple[bool, str | None, str]:
    """Whether a controller may use a solve: ``(ok, fallback_reason, message)``.

    Not when the back end reports failure (``"solver status"``), took longer than
    ``time_budget`` wall seconds (``"time budget"``, with the solver's own status text), or
    returned non-finite coefficients (``"not finite"``).
    """
    msg = str(result.message)
    if not result.success:
        # a back end stopped by its budget says so in one message (ntgpy.solvers)
        stopped = msg.startswith("time budget exceeded")
        return False, "time budget" if stopped else "solver status", msg
    if time_budget is not None and result.solve_wall_s > time_budget:
        return False, "time budget", (f"solved in {result.solve_wall_s:.4g} s > time_budget "
                                      f"{time_budget:g} s (solver: {msg})")
    if not np.all(np.isfinite(result.coefs)):
        return False, "not finite", "the solver returned non-finite coefficients"
    return True, None, msg


def jsonable(v: Any) -> Any:
    """``v`` as JSON-ready numbers, strings and lists (arrays to lists, NaN/inf to None)."""
    if isinstance(v, np.ndarray):
        return [jsonable(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """The closed loop of a run (python-control's vocabulary).

    Attributes
    ----------
    time : ndarray (N,)
        Recorded grid (step ``dt``), update times included.
    states : ndarray (nstates, N)
    inputs : ndarray (ninputs, N)
        The applied control (right-continuous at the update times).
    updates : tuple of UpdateRecord
    plans : tuple
        The trajectory planned at each update (None where none was applied).
    input_bounds : (ndarray, ndarray) or None
    wall_s : float
        Wall time of the run (solves and simulation).
    status : {"completed", "interrupted", "plant failed"}
    message : str
    """

    time: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    updates: tuple
    plans: tuple = field(default=(), repr=False)
    input_bounds: tuple | None = None
    wall_s: float = math.nan
    status: str = "completed"
    message: str = ""

    @property
    def success(self) -> bool:
        """Every update applied its controller's verified plan."""
        return self.status == "completed" and all(u.success for u in self.updates)

    @property
    def n_fallbacks(self) -> int:
        return sum(u.n_fallbacks for u in self.updates)

    def fallback_summary(self) -> str | None:
        """How many updates fell back, when first and why, and how the run stopped if it did
        not complete; None for a run without either."""
        fell = [u for u in self.updates if u.n_fallbacks]
        parts = []
        if fell:
            parts.append(f"{self.n_fallbacks} fallback(s) in {len(fell)} of "
                         f"{len(self.updates)} updates; the first at t={fell[0].t:.6g} "
                         "({}: {})".format(*fell[0].fallback_cause))
        if self.status != "completed":
            parts.append(f"the run stopped ({self.status}) {self.message}")
        return "; ".join(parts) or None

    @property
    def update_times(self) -> np.ndarray:
        return np.array([u.t for u in self.updates])

    @property
    def max_abs_input(self) -> np.ndarray:
        """Largest ``|u_j|`` on the recorded grid, per input (between timepts too)."""
        return np.max(np.abs(self.inputs), axis=1) if self.inputs.size else np.zeros(0)

    @property
    def max_input_violation(self) -> np.ndarray:
        """Largest excursion of each applied input beyond its bounds on the recorded grid (≥ 0).

        Collocation enforces the bounds at the timepts; this measures them between.
        """
        if self.input_bounds is None or not self.inputs.size:
            return np.zeros(self.inputs.shape[0])
        lb, ub = self.input_bounds
        v = np.maximum(self.inputs - ub[:, None], lb[:, None] - self.inputs)
        return np.maximum(0.0, np.max(v, axis=1))

    def as_dict(self) -> dict:
        """The run as plain numbers, strings and lists (``json.dumps`` accepts it)."""
        return {"time": jsonable(self.time), "states": jsonable(self.states),
                "inputs": jsonable(self.inputs),
                "updates": [u.as_dict() for u in self.updates],
                "input_bounds": None if self.input_bounds is None else jsonable(
                    list(self.input_bounds)),
                "max_abs_input": jsonable(self.max_abs_input),
                "max_input_violation": jsonable(self.max_input_violation),
                "n_fallbacks": self.n_fallbacks, "success": self.success,
                "wall_s": jsonable(self.wall_s), "status": self.status,
                "message": self.message}

    def to_pandas(self) -> tuple[pandas.DataFrame, pandas.DataFrame]:
        """``(closed_loop, updates)`` as two ``pandas.DataFrame`` (pandas must be installed)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("to_pandas() needs pandas: pip install pandas") from exc
        cl = pd.DataFrame({"time": self.time,
                           **{f"x{i}": r for i, r in enumerate(self.states)},
                           **{f"u{i}": r for i, r in enumerate(self.inputs)}})
        rows = [{k: v for k, v in u.as_dict().items()
                 if k not in ("state", "coefs", "predicted_state_next", "agents")}
                for u in self.updates]
        return cl, pd.DataFrame(rows)
