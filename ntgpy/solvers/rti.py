"""Real-time iteration split into preparation and feedback (layer 4).

In the real-time iteration of Diehl, Bock & Schlöder (SIAM J. Control Optim. 43(5), 2005)
each update takes one SQP step from the shifted previous solution, in two phases:

* **preparation** (before the state is measured): linearise the NLP at the guess, form the
  exact Hessian of the Lagrangian and set the QP up in DAQP (its factorisation, the costly
  part);
* **feedback** (once the state is measured): the measured state enters only the bounds of the
  initial-condition constraint, which is linear in the coefficients, so its rows of the QP do
  not change; the prepared QP is re-solved with the new bounds. The latency after the
  measurement is this QP alone.

The step is the one of ``solve(..., solver="sqp", options=SQPOptions(fixed_iterations=1))`` at
the same data (the tests check it).
"""

from __future__ import annotations

import time

import numpy as np

from ..ocp import OptimalControlProblem
from .qp import DAQP_EXIT, DaqpQP, convexify
from .result import SolveResult, constraint_violation, kkt_residuals

__all__ = ["RealTimeIteration"]


class RealTimeIteration:
    """One SQP step prepared at ``guess``, fed back with the measured initial condition.

    Parameters
    ----------
    problem : OptimalControlProblem
    guess : array_like (nvars,)
        The linearisation point (e.g. the previous solution shifted by one update).
    measured : str
        Name of the linear constraint whose bounds the measurement sets (``"x0"``).
    params, bounds : optional
        As for :func:`ntgpy.solvers.solve`; ``bounds[measured]`` is ignored.
    multipliers : array_like (ncons,), optional
        The Hessian's multipliers and DAQP's initial active set (e.g. the previous solve's).
    feasibility_tol : float
        ``success`` requires the constraint violation after the step to be below this.

    Examples
    --------
    >>> rti = RealTimeIteration(problem, shifted, measured="x0", params=p,  # doctest: +SKIP
    ...                         multipliers=previous.multipliers)
    >>> res = rti.feedback(x_measured)  # doctest: +SKIP
    """

    def __init__(self, problem, guess, *, measured="x0", params=None, bounds=None,
                 multipliers=None, feasibility_tol=1e-6):
        t0 = time.perf_counter()
        if not isinstance(problem, OptimalControlProblem):
            raise TypeError(f"problem must be an OptimalControlProblem, got "
                            f"{type(problem).__name__}")
        spec = [c for c in problem.constraints if c.name == measured]
        if not spec:
            raise ValueError(f"measured must name a constraint of the problem, got "
                             f"{measured!r}; known: {problem.constraint_names}")
        if not spec[0].linear:
            raise ValueError(f"measured={measured!r} must be a constraint linear in the "
                             "coefficients (the feedback changes its bounds only)")
        x = np.asarray(guess, dtype=float)
        if x.shape != (problem.nvars,) or not np.all(np.isfinite(x)):
            raise ValueError(f"guess must be a finite array of shape ({problem.nvars},), got "
                             f"shape {x.shape}")
        bounds = {k: v for k, v in (bounds or {}).items() if k != measured}
        nlp = problem.nlp(params=params, bounds=bounds)
        lam = np.zeros(nlp.m) if multipliers is None else np.asarray(multipliers, dtype=float)
        if lam.shape != (nlp.m,) or not np.all(np.isfinite(lam)):
            raise ValueError(f"multipliers must be a finite array of shape ({nlp.m},), got "
                             f"shape {lam.shape}")
        self.problem, self.params, self.nlp, self.x = problem, params, nlp, x
        self.feasibility_tol = float(feasibility_tol)
        self.rows = np.arange(nlp.m)[problem.constraint_slice(measured)]
        self.g, self.grad = nlp.constraints(x), nlp.gradient(x)
        self.J = nlp.jacobian_dense(x)
        H = nlp.hessian_dense(x, lam, 1.0)
        self.qp = DaqpQP(nlp.cl, nlp.cu, 2000)
        keep = self.qp.keep
        self.kept_rows = (np.cumsum(keep) - 1)[self.rows]
        A = np.ascontiguousarray(self.J[keep])
        gk = self.g[keep]
        self.bu, self.bl = self.qp.cu - gk, self.qp.cl - gk
        dual = lam[keep]
        self.sigma, self.convexified, self.work, self.C = 0.0, False, None, None
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            self.work = np.flatnonzero(keep)[self.qp.eq | (dual != 0)]
            H, self.sigma, self.C, _ = convexify(H, self.J[self.work], 1e-8)
            self.convexified = True
        self.H = H
        self.model = self.qp.daqp.Model()
        self.model.settings = {"primal_tol": 1e-10, "eps_prox": 0.0, "iter_limit": 2000}
        self.model.setup(H, self.grad, A, self.bu, self.bl, self.qp.sense, dual_start=dual)
        self.preparation_s = time.perf_counter() - t0

    def feedback(self, value) -> SolveResult:
        """The step with ``measured`` fixed to ``value`` (the measured state): a
        :class:`SolveResult` with status 1; ``solve_wall_s`` is the feedback QP alone."""
        v = np.broadcast_to(np.asarray(value, dtype=float), self.rows.shape)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"value must be finite, got {value!r}")
        w0, c0 = time.perf_counter(), time.process_time()
        k = self.kept_rows
        self.bu[k] = self.bl[k] = v - self.g[self.rows]
        self.model.update(bupper=self.bu, blower=self.bl)
        d, _, flag, info = self.model.solve()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        nlp = self.nlp
        cl, cu = nlp.cl.copy(), nlp.cu.copy()
        cl[self.rows] = cu[self.rows] = v
        lam = np.zeros(nlp.m)
        if flag > 0:
            lam[self.qp.keep] = info["lam"]
            if self.sigma:
                lam[self.work] += self.sigma * (self.C @ (self.J[self.work] @ d))
            x = self.x + np.asarray(d)
            message = "real-time iteration: one SQP step (prepared QP, feedback solve)"
        else:
            x = self.x.copy()
            message = f"real-time iteration: feedback QP failed (DAQP: {DAQP_EXIT.get(flag, flag)})"
        g = nlp.constraints(x)
        cost = nlp.objective(x)
        viol = constraint_violation(cl, cu, g)
        kkt = kkt_residuals(nlp.gradient(x), nlp.jacobian_transpose(x, lam), g, lam, cl, cu)
        ok = bool(flag > 0 and np.isfinite(cost) and viol <= self.feasibility_tol)
        return SolveResult(
            success=ok, status=1 if flag > 0 else -5, message=message, cost=float(cost),
            iterations=1, solve_wall_s=wall, solve_cpu_s=cpu, coefs=x, max_violation=viol,
            multipliers=lam, solver="sqp", method=None, problem=self.problem,
            params=self.params, kkt=kkt,
            info={"preparation_s": self.preparation_s, "feedback_s": wall,
                  "qp_iterations": int(info["iterations"]), "daqp_exit": int(flag),
                  "convexified": self.convexified, "range_shift": self.sigma})
