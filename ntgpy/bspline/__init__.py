"""B-spline spaces for flat outputs (layer 1).

A flat output is a spline of given ``degree`` on increasing ``breakpoints`` with continuity
:math:`C^s` (``smoothness`` s) at the interior breakpoints. This is the parameterisation of
Section V of Dunbar (CDC 2006): each angle θ_i is a "C² 6-th order B-spline" on 8 equal
intervals of the 6 s window, which has 27 coefficients.

Vocabulary (python-control's ``flatsys`` beside NTG's):

================  ==========================  =====================================
ntgpy             NTG (Milam et al.)          relation
================  ==========================  =====================================
``degree``        order                       order = degree + 1
``smoothness``    mult                        mult = smoothness + 1
``breakpoints``   knot points / ninterv       ninterv = len(breakpoints) - 1
``timepts``       breakpoints (collocation)   NTG's "breakpoints" are our timepts
``ncoef``         ncoef                       ninterv·(order − mult) + mult
================  ==========================  =====================================

One :class:`BSplineBasis` may be shared by every flat output (the paper's problems), or each
output may have its own space (a degree, smoothness and breakpoints per output, as NTG and
python-control's ``BSplineFamily(breakpoints, degree, smoothness, vars)`` allow):
:class:`BSplineProduct` holds one :class:`BSplineBasis` per output. Both answer
:meth:`~BSplineBasis.output_bases`, the per-output spaces that an optimal control problem
reads.

The basis functions and their derivatives are evaluated by :class:`scipy.interpolate.BSpline`
(``design_matrix`` for values); nothing here re-implements de Boor's recursion.

Modules: ``ntgpy.bspline.basis`` (one space), ``ntgpy.bspline.product`` (a space per
output, and the stacked coefficients' maps); everything is imported from ``ntgpy.bspline``.
"""

from .basis import BSplineBasis, uniform_breakpoints
from .product import BSplineProduct, fit_outputs, flag_collocation, output_slices

__all__ = ["BSplineBasis", "BSplineProduct", "uniform_breakpoints", "output_slices",
           "flag_collocation", "fit_outputs"]
