"""IPOPT back end through cyipopt: exact sparse gradient, Jacobian and Hessian of the
Lagrangian; warm start from coefficients and, optionally, multipliers (layer 4)."""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..nlp import NLP
from .result import BackendOutput, time_budget_message

__all__ = ["DEFAULT_IPOPT_OPTIONS", "IPOPT_STATUS", "IPOPT_INSTALL_HINT", "solve_ipopt"]

#: How to add IPOPT: the two distributions of the ``cyipopt`` module (pyproject.toml's extras
#: ``ipopt-wheels`` and ``ipopt``); install exactly one of them.
IPOPT_INSTALL_HINT = ("add IPOPT with `pip install cyipopt-wheels` (Linux x86_64 wheel, bundles "
                      "Ipopt; from a checkout: pip install '.[ipopt-wheels]') or "
                      "`pip install cyipopt` (builds against a system Ipopt found by pkg-config, "
                      "e.g. Debian's coinor-libipopt-dev; from a checkout: pip install '.[ipopt]')")

#: IPOPT options applied unless overridden (quiet, exact Hessian).
DEFAULT_IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "hessian_approximation": "exact",
}

#: IPOPT's ApplicationReturnStatus names (IpReturnCodes_inc.h, Ipopt 3.14); cyipopt reports
#: codes it does not know, such as the wall-time stop, as "Unknown status".
IPOPT_STATUS = {
    0: "Solve_Succeeded", 1: "Solved_To_Acceptable_Level", 2: "Infeasible_Problem_Detected",
    3: "Search_Direction_Becomes_Too_Small", 4: "Diverging_Iterates", 5: "User_Requested_Stop",
    6: "Feasible_Point_Found", -1: "Maximum_Iterations_Exceeded", -2: "Restoration_Failed",
    -3: "Error_In_Step_Computation", -4: "Maximum_CpuTime_Exceeded",
    -5: "Maximum_WallTime_Exceeded", -10: "Not_Enough_Degrees_Of_Freedom",
    -11: "Invalid_Problem_Definition", -12: "Invalid_Option", -13: "Invalid_Number_Detected",
    -100: "Unrecoverable_Exception", -101: "NonIpopt_Exception_Thrown",
    -102: "Insufficient_Memory", -199: "Internal_Error"}
_WALL_TIME_STOP = -5


class _IpoptProblem:
    """cyipopt problem object: the NLP callbacks plus an iteration counter."""

    def __init__(self, nlp: NLP) -> None:
        self.iterations = 0
        self.objective = nlp.objective
        self.gradient = nlp.gradient
        self.constraints = nlp.constraints
        self.jacobian = nlp.jacobian
        self.jacobianstructure = nlp.jacobianstructure
        self.hessian = nlp.hessian
        self.hessianstructure = nlp.hessianstructure

    def intermediate(self, alg_mod: int, iter_count: int, *args: object) -> bool:
        self.iterations = int(iter_count)
        return True


def solve_ipopt(nlp: NLP, x0: np.ndarray, options: dict, multipliers: np.ndarray | None,
                time_budget: float | None = None) -> BackendOutput:
    """One IPOPT solve of ``nlp`` from ``x0``; ``time_budget`` becomes ``max_wall_time``."""
    try:
        import cyipopt
    except ImportError as exc:
        raise ImportError(f"solver='ipopt' needs cyipopt: {IPOPT_INSTALL_HINT}") from exc
    opts = dict(DEFAULT_IPOPT_OPTIONS)
    if time_budget is not None:
        opts["max_wall_time"] = float(time_budget)
    opts.update(options)
    if multipliers is not None and "warm_start_init_point" not in options:
        opts.update(warm_start_init_point="yes", warm_start_bound_push=1e-9,
                    warm_start_bound_frac=1e-9, warm_start_slack_bound_frac=1e-9,
                    warm_start_slack_bound_push=1e-9, warm_start_mult_bound_push=1e-9)
    pobj = _IpoptProblem(nlp)
    prob = cyipopt.Problem(n=nlp.n, m=nlp.m, problem_obj=pobj,
                           lb=np.full(nlp.n, -np.inf), ub=np.full(nlp.n, np.inf),
                           cl=nlp.cl, cu=nlp.cu)
    for key, value in opts.items():
        if isinstance(value, bool):
            value = "yes" if value else "no"
        try:
            prob.add_option(key, value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"IPOPT rejected option {key!r}={value!r}: unknown option or "
                             f"invalid value ({exc})") from None
    lam: list | np.ndarray = [] if multipliers is None else np.asarray(multipliers, dtype=float)
    w0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x, info = prob.solve(np.array(x0, dtype=float), lagrange=lam)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    status = int(info["status"])
    msg = info["status_msg"]
    if isinstance(msg, bytes):
        msg = msg.decode(errors="replace")
    msg = str(msg)
    name = IPOPT_STATUS.get(status, f"status {status}")
    if status == _WALL_TIME_STOP and time_budget is not None and "max_wall_time" not in options:
        msg = time_budget_message(wall, time_budget, f"IPOPT: {name}")
    elif msg.startswith("Unknown status") or not msg:
        msg = f"IPOPT: {name}"
    return BackendOutput(x=np.asarray(x), status=status, ok=status in (0, 1), message=msg,
                         iterations=pobj.iterations, wall=wall, cpu=cpu,
                         multipliers=np.asarray(info["mult_g"], dtype=float))
