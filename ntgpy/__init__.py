"""ntgpy: NTG-style optimal control and distributed receding horizon control.

Layers, bottom-up: :mod:`ntgpy.bspline` (spline spaces), :mod:`ntgpy.flat` (flat systems),
:mod:`ntgpy.ocp` (collocated optimal control problems), :mod:`ntgpy.solvers` (IPOPT and scipy),
:mod:`ntgpy.rhc` (receding horizon control), :mod:`ntgpy.distributed` (Dunbar's Algorithm 1).
Beside them: :mod:`ntgpy.theory` and :mod:`ntgpy.models`.
"""

from .bspline import BSplineBasis, uniform_breakpoints
from .flat import FlatSystem, PointwiseMap
from .nlp import NLP
from .ocp import Constraint, OptimalControlProblem, Trajectory, quadrature_weights, trapezoid_weights
from .solvers import SolveResult, solve

__version__ = "0.1.0"

__all__ = ["BSplineBasis", "uniform_breakpoints", "FlatSystem", "PointwiseMap", "Constraint",
           "OptimalControlProblem", "NLP", "Trajectory", "trapezoid_weights", "quadrature_weights", "SolveResult",
           "solve"]
