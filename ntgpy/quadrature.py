"""Quadrature weights on collocation timepts (layer 1.2): the integral cost ∫ L dt of a
problem (:class:`ntgpy.ocp.OptimalControlProblem`, the trapezoid rule of NTG and the paper)
and the closed loop's cost (:mod:`ntgpy.closed_loop`) as ``w @ L(timepts)``."""

from __future__ import annotations

import numpy as np

__all__ = ["trapezoid_weights", "quadrature_weights"]


def trapezoid_weights(timepts):
    """Weights ``w`` with ``sum(w * y(timepts)) ≈ ∫ y dt`` by the trapezoid rule.

    Examples
    --------
    >>> trapezoid_weights([0.0, 0.5, 1.0])
    array([0.25, 0.5 , 0.25])
    """
    t = np.asarray(timepts, dtype=float)
    dt = np.diff(t)
    w = np.zeros_like(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def quadrature_weights(timepts, rule="trapezoid"):
    """Weights of a quadrature rule on ``timepts``: ``"trapezoid"``, ``"simpson"`` or given.

    The trapezoid rule is NTG's and the paper's. Simpson's rule (``scipy.integrate.simpson``,
    which is linear in the integrand, applied to unit vectors) is exact for cubics on pairs
    of intervals; it is offered for problems whose integrand the trapezoid rule would bias.
    An array of ``len(timepts)`` weights is used as given (:mod:`ntgpy.interop.control`).

    Examples
    --------
    >>> quadrature_weights([0.0, 0.5, 1.0], "simpson")
    array([0.16666667, 0.66666667, 0.16666667])
    """
    if not isinstance(rule, str):
        w = np.array(rule, dtype=float)
        if w.shape != np.shape(timepts) or not np.all(np.isfinite(w)):
            raise ValueError(f"quadrature weights must be {np.size(timepts)} finite numbers "
                             f"(one per timept), got {np.array2string(w, threshold=8)}")
        return w
    if rule == "trapezoid":
        return trapezoid_weights(timepts)
    if rule == "simpson":
        from scipy.integrate import simpson

        t = np.asarray(timepts, dtype=float)
        return simpson(np.eye(t.size), x=t, axis=1)
    raise ValueError(f"quadrature must be 'trapezoid' or 'simpson', got {rule!r}")
