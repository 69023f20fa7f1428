"""Integration of the plant between updates, guarded so that it never hangs (eq. (5)).

``scipy.integrate.solve_ivp`` with a check of every state and derivative for finiteness and a
cap on the right-hand-side evaluations: a NaN plant or a collapsing step size is an error,
never an endless step loop. The default ``RK23`` with ``t_eval`` runs :func:`_rk23`: scipy's
own arithmetic, operation for operation (the same numbers bit for bit), without its per-step
layers.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from scipy.integrate import RK23, solve_ivp
from scipy.optimize import OptimizeResult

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
    """Whether every entry of the 1-D float array ``a`` is finite: ``a·a`` is finite iff every
    entry is, unless it overflows (|a_i| > ~1e154: then the entries are checked one by one).
    One BLAS dot (~0.4 µs) instead of a reduction (~1 µs), twice per right-hand-side call."""
    return math.isfinite(a.dot(a)) or bool(np.all(np.isfinite(a)))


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

    x0 = np.asarray(x0, dtype=float)
    try:
        sol = None
        if options.method == "RK23" and t_eval is not None:
            sol = _rk23(fun, t_span, x0, options.rtol, options.atol, options.max_step, t_eval)
        if sol is None:  # (also every case _rk23 leaves to scipy, and scipy's errors)
            sol = solve_ivp(fun, t_span, x0, method=options.method, rtol=options.rtol,
                            atol=options.atol, max_step=options.max_step, t_eval=t_eval)
    except _IntegrationAbort as exc:
        raise RuntimeError(f"integration stopped: {exc}") from None
    if sol.status < 0 or not np.all(np.isfinite(sol.y)):
        raise RuntimeError(f"integration failed on {t_span}: {sol.message}")
    return sol


def _rms(x):
    """scipy.integrate._ivp.common.norm: ``np.linalg.norm(x) / x.size ** 0.5``, whose 1-D real
    case is ``sqrt(x.dot(x))`` (numpy 2's code), without its dispatch."""
    return np.sqrt(x.dot(x)) / x.size ** 0.5


def _rk23(fun, t_span, y, rtol, atol, max_step, t_eval):
    """``solve_ivp(fun, t_span, y, method="RK23", t_eval=t_eval, rtol=rtol, atol=atol,
    max_step=max_step)`` for a forward span, a finite real 1-D state and valid ``t_eval``
    (else None: the caller runs scipy, which also raises scipy's errors), the same numbers.

    The statements are scipy 1.17's (``RK23``'s tableau, ``select_initial_step``,
    ``RungeKutta._step_impl``, ``rk_step``, ``RkDenseOutput`` at the ``t_eval`` points in each
    step), in the same order on the same types, without the solver object, its two wrappers
    around every right-hand-side call and ``solve_ivp``'s per-step bookkeeping: ~35 µs of
    Python per step, more than the paper's plant and its control cost (test:
    ``tests/test_integration.py`` compares both bit for bit, closed loops included). Written by
    hand because scipy offers no leaner entry to its own integrator.
    """
    t0, tf = map(float, t_span)
    t_eval = np.asarray(t_eval)
    if not (tf > t0 and y.ndim == 1 and y.size and np.isfinite(y).all()
            and t_eval.ndim == 1 and t_eval.size and t_eval[0] >= t0 and t_eval[-1] <= tf
            and np.all(np.diff(t_eval) > 0) and rtol >= 100 * np.finfo(float).eps
            and max_step > 0):
        return None
    A, B, C, E, P = RK23.A, RK23.B, RK23.C, RK23.E, RK23.P
    atol = np.asarray(atol)
    direction = np.sign(tf - t0)
    t, f = t0, fun(t0, y)
    # select_initial_step (error estimator order 2)
    scale = atol + np.abs(y) * rtol
    d0, d1 = _rms(y / scale), _rms(f / scale)
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, abs(tf - t0))
    f1 = fun(t0 + h0 * direction, y + h0 * direction * f)
    d2 = _rms((f1 - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1 / 3)
    h_abs = min(100 * h0, h1, abs(tf - t0), max_step)
    K = np.empty((4, y.size))
    exponent = -1 / 3
    ts, ys, i_eval, status, nfev = [], [], 0, 0, 2
    a1, a2 = A[1][:1], A[2][:2]
    ay = np.abs(y)
    while True:
        min_step = 10 * np.abs(np.nextafter(t, direction * np.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        accepted = rejected = False
        while not accepted:
            if h_abs < min_step:
                status = -1
                break
            h = h_abs * direction
            t_new = t + h
            if direction * (t_new - tf) > 0:
                t_new = tf
            h = t_new - t
            h_abs = np.abs(h)
            K[0] = f  # rk_step
            K[1] = fun(t + C[1] * h, y + np.dot(K[:1].T, a1) * h)
            K[2] = fun(t + C[2] * h, y + np.dot(K[:2].T, a2) * h)
            y_new = y + h * np.dot(K[:-1].T, B)
            f_new = fun(t + h, y_new)
            K[-1] = f_new
            nfev += 3
            ay_new = np.abs(y_new)
            scale = atol + np.maximum(ay, ay_new) * rtol
            error_norm = _rms(np.dot(K.T, E) * h / scale)
            if error_norm < 1:
                factor = 10 if error_norm == 0 else min(10, 0.9 * error_norm ** exponent)
                if rejected:
                    factor = min(1, factor)
                h_abs *= factor
                accepted = True
            else:
                h_abs *= max(0.2, 0.9 * error_norm ** exponent)
                rejected = True
        if status:
            break
        t_old, y_old, t, y, f, ay = t, y, t_new, y_new, f_new, ay_new
        i_new = np.searchsorted(t_eval, t, side="right")
        if i_new > i_eval:  # RkDenseOutput(t_old, t, y_old, K.T @ P) at these points
            te = t_eval[i_eval:i_new]
            hd = t - t_old
            p = np.cumprod(np.tile((te - t_old) / hd, (3, 1)), axis=0)
            yd = hd * np.dot(K.T.dot(P), p)
            yd += y_old[:, None]
            ts.append(te)
            ys.append(yd)
            i_eval = i_new
        if direction * (t - tf) >= 0:
            break
    message = ("Required step size is less than spacing between numbers." if status else
               "The solver successfully reached the end of the integration interval.")
    return OptimizeResult(t=np.hstack(ts) if ts else np.zeros(0),
                          y=np.hstack(ys) if ys else np.zeros((y.size, 0)), sol=None,
                          t_events=None, y_events=None, status=status, message=message,
                          success=status >= 0, nfev=nfev, njev=0, nlu=0)
