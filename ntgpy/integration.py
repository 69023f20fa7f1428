"""Integration of the plant between updates, guarded so that it never hangs (eq. (5)).

``scipy.integrate.solve_ivp`` with a check of every state and derivative for finiteness and a
cap on the right-hand-side evaluations: a NaN plant or a collapsing step size is an error,
never an endless step loop.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["IntegratorOptions", "ODE23_DEFAULTS", "integrate", "positive_number"]


def positive_number(name, v, allow_inf=False):
    """``v`` as a float if it is a positive (finite unless ``allow_inf``) number, else a
    ``ValueError`` naming ``name``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not v > 0 or (
            not allow_inf and not math.isfinite(v)) or math.isnan(v):
        raise ValueError(f"{name} must be a positive {'' if allow_inf else 'finite '}number, "
                         f"got {v!r}")
    return float(v)


@dataclass(frozen=True)
class IntegratorOptions:
    """Options of ``scipy.integrate.solve_ivp`` for the closed loop, eq. (5).

    The defaults (``RK23``, rtol 1e-8, atol 1e-10) are our choice, tight enough that no figure
    depends on them. The paper names MATLAB's ``ode23`` and no tolerances; ``RK23`` is the
    same Bogacki–Shampine pair, and :data:`ODE23_DEFAULTS` holds MATLAB's default tolerances
    (an assumption about the paper's runs, not a statement of it).

    ``max_evaluations`` caps the right-hand-side evaluations of one update interval, so that a
    plant whose step size collapses cannot hang a run.
    """

    method: str = "RK23"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float = np.inf
    max_evaluations: int = 1_000_000

    def __post_init__(self):
        if self.method not in ("RK23", "RK45", "DOP853", "Radau", "BDF", "LSODA"):
            raise ValueError(f"method must be a solve_ivp method name, got {self.method!r}")
        positive_number("rtol", self.rtol)
        positive_number("atol", self.atol)
        positive_number("max_step", self.max_step, allow_inf=True)
        if (isinstance(self.max_evaluations, bool)
                or not isinstance(self.max_evaluations, numbers.Integral)
                or self.max_evaluations < 10):
            raise ValueError(f"max_evaluations must be an integer >= 10, got "
                             f"{self.max_evaluations!r}")


#: MATLAB ``ode23``'s default tolerances (RelTol 1e-3, AbsTol 1e-6). The paper names ode23 but
#: no tolerances: using these is an assumption.
ODE23_DEFAULTS = IntegratorOptions(method="RK23", rtol=1e-3, atol=1e-6)


class _IntegrationAbort(RuntimeError):
    pass


def _finite(a):
    """Whether every entry of ``a`` is finite: a sum is finite iff every term is, unless it
    overflows (numpy then warns, and the entries are checked one by one). One reduction
    instead of two, on every right-hand-side call."""
    return math.isfinite(a.sum()) or bool(np.all(np.isfinite(a)))


def integrate(plant, t_span, x0, control, options=IntegratorOptions(), t_eval=None):
    """Integrate ``ẋ = plant(t, x, control(t, x))`` over ``t_span`` (eq. (5)), guarded.

    Raises ``RuntimeError`` (never hangs) when the state or its derivative is not finite, the
    right-hand side is evaluated more than ``options.max_evaluations`` times, or the
    integrator fails.

    Returns
    -------
    scipy.integrate.OdeResult
    """
    count = [0]
    cap = options.max_evaluations

    def fun(t, x):
        count[0] += 1
        if count[0] > cap:
            raise _IntegrationAbort(f"more than max_evaluations={cap} right-hand-side "
                                    f"evaluations on {t_span}")
        if not _finite(x):
            raise _IntegrationAbort(f"the state became non-finite at t={t:.6g}")
        dx = np.asarray(plant(t, x, control(t, x)), dtype=float)
        if not _finite(dx):
            raise _IntegrationAbort(f"the plant returned non-finite values at t={t:.6g}")
        return dx

    try:
        sol = solve_ivp(fun, t_span, np.asarray(x0, dtype=float), method=options.method,
                        rtol=options.rtol, atol=options.atol, max_step=options.max_step,
                        t_eval=t_eval)
    except _IntegrationAbort as exc:
        raise RuntimeError(f"integration stopped: {exc}") from None
    if sol.status < 0 or not np.all(np.isfinite(sol.y)):
        raise RuntimeError(f"integration failed on {t_span}: {sol.message}")
    return sol
