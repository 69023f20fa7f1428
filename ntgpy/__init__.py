"""ntgpy: NTG-style optimal control and distributed receding horizon control.

Layers, bottom-up: :mod:`ntgpy.bspline` (spline spaces); :mod:`ntgpy.codegen`,
:mod:`ntgpy.flat` (flat systems) and :mod:`ntgpy.trajectory` (one trajectory type);
:mod:`ntgpy.nlp`, :mod:`ntgpy.ocp` (collocated optimal control problems);
:mod:`ntgpy.solvers` (IPOPT, scipy, SQP); :mod:`ntgpy.results`, :mod:`ntgpy.closed_loop` (one
runner) and :mod:`ntgpy.rhc` (centralized controller); :mod:`ntgpy.distributed` (Dunbar's
Algorithm 1). Beside them: :mod:`ntgpy.theory`, :mod:`ntgpy.interop`; on top
:mod:`ntgpy.models`.

Diagnostics go to the loggers under ``"ntgpy"`` (the package never prints; until the
application configures :mod:`logging`, records of level WARNING and above reach stderr
through logging's last-resort handler):

* ``ntgpy.build``: each C compilation and its time (INFO);
* ``ntgpy.codegen``: the back end of each generated routine (DEBUG), the on-disk cache, and
  a warning, once per reason, when ``codegen="auto"`` falls back from C to numpy;
* ``ntgpy.solve``: every solve's back end, status, iterations and time (DEBUG), failures (INFO);
* ``ntgpy.fallback``: ``solver="auto"`` using SQP, and every update of a receding horizon run
  that fell back, with the reason (INFO);
* ``ntgpy.closed_loop``, ``ntgpy.rhc``, ``ntgpy.distributed``: the runner and controllers
  (a failed checkpoint, a stopped run, a broken executor).

Warnings (:mod:`warnings`, as python-control's): :class:`SolveWarning` for a solve that did not
succeed (``solve(..., warn=False)`` switches it off) and :class:`FallbackWarning` for
``solver="auto"`` without cyipopt and for a run with fallbacks (one per run;
``RunOptions(warn=False)``).
"""

from .bspline import BSplineBasis, BSplineProduct, uniform_breakpoints
from .closed_loop import RunOptions, run
from .coupled import CoupledFlatSystem
from .flat import FlatSystem, PointwiseMap
from .nlp import NLP
from .ocp import Constraint, OptimalControlProblem
from .quadrature import quadrature_weights, trapezoid_weights
from .rhc import CentralizedRHC, RHCOptions
from .solvers import FallbackWarning, SolveResult, SolveWarning, solve
from .trajectory import SampledTrajectory, SplineTrajectory, Trajectory

__version__ = "0.1.0"

__all__ = ["BSplineBasis", "BSplineProduct", "uniform_breakpoints", "FlatSystem",
           "CoupledFlatSystem", "PointwiseMap", "Constraint",
           "OptimalControlProblem", "NLP", "Trajectory", "SplineTrajectory", "SampledTrajectory",
           "trapezoid_weights", "quadrature_weights", "SolveResult", "solve", "SolveWarning",
           "FallbackWarning", "run", "RunOptions", "CentralizedRHC", "RHCOptions"]
