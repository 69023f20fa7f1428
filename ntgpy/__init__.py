"""ntgpy: NTG-style optimal control and distributed receding horizon control.

Layers, bottom-up: :mod:`ntgpy.bspline` (spline spaces); :mod:`ntgpy.codegen`,
:mod:`ntgpy.flat` (flat systems) and :mod:`ntgpy.trajectory` (one trajectory type);
:mod:`ntgpy.nlp`, :mod:`ntgpy.ocp` (collocated optimal control problems);
:mod:`ntgpy.solvers` (IPOPT, scipy); :mod:`ntgpy.results`, :mod:`ntgpy.closed_loop` (one
runner) and :mod:`ntgpy.rhc` (centralized controller); :mod:`ntgpy.distributed` (Dunbar's
Algorithm 1). Beside them: :mod:`ntgpy.theory`, :mod:`ntgpy.interop`; on top
:mod:`ntgpy.models`.
"""

from .bspline import BSplineBasis, uniform_breakpoints
from .flat import FlatSystem, PointwiseMap
from .nlp import NLP
from .ocp import Constraint, OptimalControlProblem, quadrature_weights, trapezoid_weights
from .solvers import SolveResult, solve
from .trajectory import SampledTrajectory, SplineTrajectory, Trajectory

__version__ = "0.1.0"

__all__ = ["BSplineBasis", "uniform_breakpoints", "FlatSystem", "PointwiseMap", "Constraint",
           "OptimalControlProblem", "NLP", "Trajectory", "SplineTrajectory", "SampledTrajectory",
           "trapezoid_weights", "quadrature_weights", "SolveResult", "solve"]
