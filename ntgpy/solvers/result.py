r"""What every back end returns: :class:`SolveResult` and its KKT residuals (layer 4).

The residuals are those of the NLP of :class:`ntgpy.ocp.NLP`,

.. math::  \min_c f(c) \quad \text{s.t.} \quad c_l \le g(c) \le c_u,

with the Lagrangian :math:`L = f + \lambda^\top g` (IPOPT's sign convention: :math:`\lambda_i > 0`
where the upper bound is active, :math:`< 0` where the lower one is): stationarity
:math:`\|\nabla f + J^\top \lambda\|_\infty`, primal feasibility
:math:`\max_i \operatorname{dist}(g_i, [c_{l,i}, c_{u,i}])`, and complementarity
:math:`\max_i \max(\lambda_i^+ |c_{u,i} - g_i|, \lambda_i^- |g_i - c_{l,i}|)` where a multiplier on
an infinite bound counts as its own magnitude (dual infeasibility). Nocedal & Wright,
*Numerical Optimization* (2006), eq. (12.34).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..ocp import OptimalControlProblem
from ..trajectory import SplineTrajectory

__all__ = ["SolveResult", "KKTResiduals", "BackendOutput", "kkt_residuals",
           "constraint_violation", "time_budget_message", "SolveWarning", "FallbackWarning"]


class SolveWarning(UserWarning):
    """A solve that did not succeed (``SolveResult.success`` is False).

    Issued by :func:`ntgpy.solve` unless ``warn=False``, as python-control's
    ``solve_ocp`` warns "unable to solve optimal control problem"; silence it with
    ``warnings.filterwarnings("ignore", category=ntgpy.SolveWarning)``.
    """


class FallbackWarning(UserWarning):
    """Something fell back: ``solver="auto"`` used SQP for want of cyipopt, or updates of a
    receding horizon run applied a fallback control instead of a verified plan."""


@dataclass(frozen=True)
class KKTResiduals:
    """First-order optimality residuals at a returned point (all ∞-norms, unscaled).

    Attributes
    ----------
    stationarity : float
        ‖∇f + Jᵀλ‖∞.
    primal_feasibility : float
        Largest bound violation of g.
    complementarity : float
        Largest λ_i times the distance to the bound it acts on (see the module docstring).
    """

    stationarity: float
    primal_feasibility: float
    complementarity: float

    def max(self) -> float:
        """The largest of the three residuals."""
        return max(self.stationarity, self.primal_feasibility, self.complementarity)


#: ``a.max(initial=...)`` without ndarray.max's Python wrapper (the same reduction)
_max = np.maximum.reduce


def constraint_violation(cl: np.ndarray, cu: np.ndarray, g: np.ndarray) -> float:
    """Largest violation of ``cl <= g <= cu`` (0 if none, or if there are no constraints)."""
    if g.size == 0:
        return 0.0
    return float(max(_max(cl - g, initial=0.0), _max(g - cu, initial=0.0)))


def kkt_residuals(gradient: np.ndarray, jt_lam: np.ndarray, g: np.ndarray, lam: np.ndarray,
                  cl: np.ndarray, cu: np.ndarray) -> KKTResiduals:
    """KKT residuals of ``min f s.t. cl <= g <= cu`` at a point (see the module docstring).

    Parameters
    ----------
    gradient : ndarray (n,)
        ∇f.
    jt_lam : ndarray (n,)
        Jᵀλ, J = ∂g/∂c.
    g, lam, cl, cu : ndarray (m,)
        Constraint values, multipliers and bounds.
    """
    # only rows with a multiplier on an inequality contribute: the bound it acts on (upper
    # for λ > 0), its distance |bound − g|, or 1 for an infinite bound (dual infeasibility)
    act = lam.nonzero()[0]
    act = act[cl[act] != cu[act]]
    la = lam[act]
    bound = np.where(la > 0, cu[act], cl[act])
    dist = np.ones(act.size)
    np.subtract(bound, g[act], out=dist, where=np.isfinite(bound))
    np.abs(dist, out=dist)
    return KKTResiduals(stationarity=float(_max(np.abs(gradient + jt_lam), initial=0.0)),
                        primal_feasibility=constraint_violation(cl, cu, g),
                        complementarity=float(_max(np.abs(la) * dist, initial=0.0)))


def time_budget_message(wall_s: float, time_budget: float, detail: str = "") -> str:
    """The one message every back end gives for a solve stopped by ``time_budget``."""
    tail = f" ({detail})" if detail else ""
    return f"time budget exceeded after {wall_s:.3g} s (time_budget={time_budget:g} s){tail}"


@dataclass(frozen=True)
class BackendOutput:
    """A back end's raw answer, before :func:`ntgpy.solvers.solve` checks and packs it."""

    x: np.ndarray
    status: int
    ok: bool
    message: str
    iterations: int
    wall: float
    cpu: float
    multipliers: np.ndarray | None
    info: dict = field(default_factory=dict)
    kkt: KKTResiduals | None = None  # at x with these multipliers, when the back end has them
    #: ``(x, objective, constraints)`` the back end evaluated at the very array it returns as
    #: ``x`` (read-only), or None: :func:`ntgpy.solvers.solve` uses them only when ``values[0]
    #: is x`` and evaluates the NLP at ``x`` otherwise
    values: tuple | None = None


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of one solve (python-control ``flatsys`` style).

    Attributes
    ----------
    success : bool
        The back end reported convergence (IPOPT status 0 "solved" or 1 "solved to
        acceptable level"; scipy's ``success``; SQP status 0, or 1 after a fixed number of
        iterations) *and* the constraints hold within ``feasibility_tol`` at the collocation
        points.
    status : int
        The back end's status code.
    message : str
    cost : float
        Objective value at ``coefs``.
    iterations : int
    solve_wall_s, solve_cpu_s : float
        Wall and process CPU time of the back end's call alone.
    coefs : ndarray (nvars,)
        Stacked spline coefficients.
    max_violation : float
        Largest constraint violation at the collocation points.
    multipliers : ndarray (ncons,)
        Constraint multipliers (for warm starts), zeros where the back end gives none.
    kkt : KKTResiduals or None
        First-order residuals at ``coefs`` with ``multipliers``; ``None`` where the back end
        returns no multipliers (SLSQP with finite differences is still covered: scipy
        returns them).
    info : dict
        Back-end details (SQP: QP iterations, convexified Hessians, elastic QPs, penalty).
    solver, method : str
    problem : OptimalControlProblem
    params : array_like or callable
        The external parameters the problem was solved with.
    time, states, inputs, outputs : ndarray
        The trajectory at the collocation timepts (computed once, on first access);
        :meth:`trajectory` evaluates elsewhere.
    """

    success: bool
    status: int
    message: str
    cost: float
    iterations: int
    solve_wall_s: float
    solve_cpu_s: float
    coefs: np.ndarray
    max_violation: float
    multipliers: np.ndarray
    solver: str
    method: str | None
    problem: OptimalControlProblem = field(repr=False)
    params: object = field(default=None, repr=False)
    kkt: KKTResiduals | None = None
    info: dict = field(default_factory=dict, repr=False)

    def trajectory(self, t_start: float | None = None) -> SplineTrajectory:
        """The solution as a :class:`~ntgpy.trajectory.SplineTrajectory` (states, inputs and
        flat outputs at any time), its window starting at ``t_start`` (default: the basis
        interval's start). Array ``params`` are interpolated linearly between timepts."""
        p = self.problem
        t0 = p.basis.interval[0]
        params = None
        if p.system.nparams:
            params = (lambda tau, P=self.params: p.params_at(P, tau))
        return SplineTrajectory(p.system, p.basis, self.coefs, t0 if t_start is None else t_start,
                                params)

    @functools.cached_property
    def _at_timepts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tr = self.trajectory()
        tp = self.problem.timepts
        return tr.states(tp), tr.inputs(tp), tr.outputs(tp)

    @property
    def time(self) -> np.ndarray:
        return self.problem.timepts

    @property
    def states(self) -> np.ndarray:
        """States at the collocation timepts (cached)."""
        return self._at_timepts[0]

    @property
    def inputs(self) -> np.ndarray:
        """Inputs at the collocation timepts (cached)."""
        return self._at_timepts[1]

    @property
    def outputs(self) -> np.ndarray:
        """Flat outputs at the collocation timepts (cached)."""
        return self._at_timepts[2]

    def as_dict(self) -> dict:
        """Everything but the problem and its parameters, as lists, floats and strings
        (``json.dumps`` accepts it; non-finite floats become ``NaN``/``Infinity``)."""
        return {
            "success": bool(self.success), "status": int(self.status),
            "message": str(self.message), "cost": float(self.cost),
            "iterations": int(self.iterations), "solve_wall_s": float(self.solve_wall_s),
            "solve_cpu_s": float(self.solve_cpu_s), "coefs": np.asarray(self.coefs).tolist(),
            "max_violation": float(self.max_violation),
            "multipliers": np.asarray(self.multipliers).tolist(),
            "solver": self.solver, "method": self.method,
            "kkt": None if self.kkt is None else {
                "stationarity": self.kkt.stationarity,
                "primal_feasibility": self.kkt.primal_feasibility,
                "complementarity": self.kkt.complementarity},
            "info": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                     for k, v in self.info.items()},
            "time": np.asarray(self.time).tolist(), "states": self.states.tolist(),
            "inputs": self.inputs.tolist(), "outputs": self.outputs.tolist()}
