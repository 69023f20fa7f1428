"""Results of :mod:`ntgpy.interop.control` as python-control's ``SystemTrajectory`` and
``TimeResponseData``."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..ocp import OptimalControlProblem
from ..solvers import SolveResult

__all__ = ["SystemTrajectory", "time_response"]


def _import_control():
    try:
        import control
    except ImportError as exc:
        raise ImportError("this needs python-control: pip install 'ntgpy[control]' (or "
                          "pip install 'control>=0.10')") from exc
    return control


class SystemTrajectory:
    """python-control's ``SystemTrajectory`` of an ntgpy solve: ``eval(t)``, ``response(t)``.

    Attributes
    ----------
    problem : OptimalControlProblem
    result : SolveResult
    system : control.flatsys.FlatSystem or ntgpy.FlatSystem
    control_system : control.flatsys.FlatSystem or None
        The python-control system solved for, if any (its ``output`` gives the outputs).
    coeffs : list of ndarray
        Per flat output, its spline coefficients (python-control's layout).
    flaglen : list of int
    cost : float
        The NLP's objective (the chosen ``cost_sum``).
    success : bool
    message : str
    params : dict or None
    """

    def __init__(self, problem: OptimalControlProblem, result: SolveResult,
                 control_system: Any = None, params: dict | None = None):
        if problem.system.nparams:
            raise ValueError(f"problem reads nparams={problem.system.nparams} parameter "
                             "trajectories; a SystemTrajectory evaluates problems without them")
        self.problem, self.result = problem, result
        self.system = problem.system if control_system is None else control_system
        self.control_system = control_system
        self.params = params
        self.coeffs = [result.coefs[s] for s in problem.coef_slices]
        self.flaglen = [r + 1 for r in problem.system.nderivs]
        self.nstates, self.ninputs = problem.system.nstates, problem.system.ninputs
        self.cost, self.success, self.message = result.cost, result.success, result.message

    def eval(self, tlist: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """States ``(nstates, T)`` and inputs ``(ninputs, T)`` at times ``tlist``."""
        t = np.atleast_1d(np.asarray(tlist, dtype=float))
        F = self.problem.flag(self.result.coefs, t)
        s = self.problem.system
        return s.states_from_flag(F), s.inputs_from_flag(F)

    def response(self, timepts: ArrayLike, transpose: bool = False, return_x: bool = False,
                 squeeze: bool | None = None) -> Any:
        """The trajectory as a ``control.TimeResponseData`` (python-control's
        ``SystemTrajectory.response``)."""
        return time_response(self, timepts, transpose=transpose, return_x=return_x,
                             squeeze=squeeze)

    def __repr__(self):
        return (f"SystemTrajectory(success={self.success}, cost={self.cost:.6g}, "
                f"nvars={self.problem.nvars})")


def time_response(result: SystemTrajectory | SolveResult, timepts: ArrayLike,
                  **kwargs: Any) -> Any:
    """A :class:`SystemTrajectory` or an ntgpy :class:`~ntgpy.SolveResult` as a
    ``control.TimeResponseData`` at ``timepts``.

    Outputs are the python-control system's ``output(t, x, u)`` when there is one, else the
    flat outputs. ``kwargs`` go to ``TimeResponseData`` (``transpose``, ``return_x``,
    ``squeeze``).
    """
    control = _import_control()
    if isinstance(result, SolveResult):
        result = SystemTrajectory(result.problem, result)
    if not isinstance(result, SystemTrajectory):
        raise TypeError(f"result must be a SystemTrajectory or a SolveResult, got "
                        f"{type(result).__name__}")
    t = np.atleast_1d(np.asarray(timepts, dtype=float))
    x, u = result.eval(t)
    csys, s = result.control_system, result.problem.system
    if csys is not None:
        y = np.array([csys.output(ti, x[:, i], u[:, i]) for i, ti in enumerate(t)]).T
        labels = dict(input_labels=csys.input_labels, output_labels=csys.output_labels,
                      state_labels=csys.state_labels, sysname=csys.name, issiso=csys.issiso())
    else:
        y = result.problem.flag(result.result.coefs, t)[[sum(s.nderivs[:j]) + j
                                                         for j in range(s.noutputs)]]
        labels = dict(input_labels=list(s.input_names), output_labels=list(s.output_names),
                      state_labels=list(s.state_names), sysname=s.name,
                      issiso=s.ninputs == 1 and s.noutputs == 1)
    return control.TimeResponseData(t, y, x, u, success=result.success,
                                     message=result.message, **labels, **kwargs)
