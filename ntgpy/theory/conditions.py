r"""Conditions (11)-(13) of Theorems 1-2 and their evaluation for one reading.

Also the change of time of Section V (:func:`time_scaled`) and
:func:`evaluate_conditions`, which puts the constants of
:mod:`ntgpy.theory.constants` and the conditions together.
The search for a design ``(q, r)`` that satisfies (11)-(13) is in
:mod:`ntgpy.theory.design`.

Examples
--------
>>> condition13(1.0, 0.025, 90).holds
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import scipy.special

from .assumptions import LipschitzConstants, lipschitz_constants
from .constants import ConstantC, constant_c, constraint_constants, gamma_k
from .lyapunov import decay_rate
from .specification import CoupledLinearSpec, DesignParameters, require_spec
from .validation import (as_nonnegative_float, as_positive_float,
                         as_positive_int, check_choice)

__all__ = [
    "TIME_SCALINGS",
    "Condition11",
    "Condition12",
    "Condition13",
    "TheoremConditions",
    "condition11",
    "condition12",
    "condition13",
    "evaluate_conditions",
    "largest_delta_upper",
    "time_scaled",
]

TIME_SCALINGS = ("paper", "consistent")
"""``time_scaling`` readings of :func:`evaluate_conditions`."""


@dataclass(frozen=True)
class Condition11:
    """Both sides of condition (11) (Theorem 1).

    Attributes
    ----------
    lower : float
        ``ln[(q+1)^2/q^2] / lambda``; requires ``lower <= delta``.
    upper_lhs : float
        ``delta exp(delta (1 + gamma_K))``.
    upper_rhs : float
        ``R = (r/(r+1)) / (c (q+1) sqrt(N_a))``; requires
        ``upper_lhs <= upper_rhs``.
    delta_max : float
        Largest ``delta`` with ``delta exp(delta (1+gamma_K)) <= R``.
    lower_holds, upper_holds : bool
    feasible : bool
        Some ``delta`` satisfies both (``lower <= delta_max``).
    holds : bool
        The given ``delta`` satisfies both.
    """

    lower: float
    upper_lhs: float
    upper_rhs: float
    delta_max: float
    lower_holds: bool
    upper_holds: bool
    feasible: bool
    holds: bool


def largest_delta_upper(R: float, gamma_k: float) -> float:
    """Largest ``delta`` with ``delta exp(delta (1 + gamma_K)) <= R`` (upper side of (11)).

    ``delta = W(R (1 + gamma_K)) / (1 + gamma_K)`` with ``W`` the principal
    Lambert function.

    Parameters
    ----------
    R : float
        Right-hand side ``(r/(r+1)) / (c (q+1) sqrt(N_a))`` of (11), > 0.
    gamma_k : float
        ``gamma_K >= 0`` of Theorem 1.

    Returns
    -------
    float

    Examples
    --------
    >>> d = largest_delta_upper(0.1, 1.0)
    >>> round(d * math.exp(2 * d), 12)
    0.1
    """
    R = as_positive_float(R, "R")
    k = 1.0 + as_nonnegative_float(gamma_k, "gamma_k")
    return float(scipy.special.lambertw(R * k).real / k)


def condition11(decay_rate: float, c: float, gamma_k: float, q: int, r: int,
                delta: float, n_agents: int) -> Condition11:
    """Condition (11) of Theorem 1, both sides.

    Lower: ``ln[(q+1)^2/q^2] / lambda <= delta``; upper:
    ``delta exp(delta (1 + gamma_K)) <= (r/(r+1)) / (c (q+1) sqrt(N_a))``.

    Parameters
    ----------
    decay_rate : float
        ``lambda = min_i lambda_min(P_i^{-1/2} Qhat_i P_i^{-1/2})``.
    c, gamma_k : float
        Constants of Theorem 1.
    q, r : int
    delta : float
        Update period (in the time units the constants are expressed in).
    n_agents : int

    Returns
    -------
    Condition11

    Examples
    --------
    >>> res = condition11(2.0, 0.75902, 1.8974, 1, 1, 0.5, 2)
    >>> round(res.lower, 4), round(res.upper_rhs, 4)    # ln 4 / 2, 0.5/(0.759 * 2 sqrt 2)
    (0.6931, 0.2329)
    """
    lam = as_positive_float(decay_rate, "decay_rate")
    c = as_positive_float(c, "c")
    q = as_positive_int(q, "q")
    r = as_positive_int(r, "r")
    delta = as_positive_float(delta, "delta")
    n_agents = as_positive_int(n_agents, "n_agents")
    lower = math.log((q + 1) ** 2 / q**2) / lam
    upper_lhs = delta * math.exp(delta * (1.0 + gamma_k))
    R = (r / (r + 1)) / (c * (q + 1) * math.sqrt(n_agents))
    dmax = largest_delta_upper(R, gamma_k)
    return Condition11(lower, upper_lhs, R, dmax, lower <= delta,
                       upper_lhs <= R, lower <= dmax,
                       lower <= delta and upper_lhs <= R)


@dataclass(frozen=True)
class Condition12:
    """Condition (12): ``lhs = beta 2T(r+1) exp[T + delta(1+beta+gamma_K)] <= 1``.

    Attributes
    ----------
    lhs : float
    holds : bool
    """

    lhs: float
    holds: bool


def condition12(beta: float, gamma_k: float, T: float, delta: float,
                r: int) -> Condition12:
    """Condition (12): ``beta 2T(r+1) exp[T + delta(1 + beta + gamma_K)] <= 1`` (Theorem 1).

    Parameters
    ----------
    beta, gamma_k : float
        Normalised coupling Lipschitz constant (Assumption 5) and ``gamma_K``.
    T, delta : float
        Horizon and update period, ``0 < delta <= T`` (scaled time).
    r : int

    Returns
    -------
    Condition12

    Examples
    --------
    >>> round(condition12(0.025, 0.6809, 1.0, 0.025, 6).lhs, 4)
    0.9929
    """
    beta = as_positive_float(beta, "beta")
    T = as_positive_float(T, "T")
    delta = as_positive_float(delta, "delta")
    r = as_positive_int(r, "r")
    if delta > T:
        raise ValueError(f"delta must satisfy delta <= T={T}, got {delta}")
    lhs = beta * 2.0 * T * (r + 1) * math.exp(T + delta * (1.0 + beta + gamma_k))
    return Condition12(lhs, lhs <= 1.0)


@dataclass(frozen=True)
class Condition13:
    """Condition (13): ``T >= 8 delta`` and ``(q+1) >= 2 (T - delta)/delta``.

    Attributes
    ----------
    T, eight_delta : float
        Both sides of ``T >= 8 delta``.
    q_plus_1 : int
    q_bound : float
        ``2 (T - delta)/delta``; requires ``q_plus_1 >= q_bound``.
    holds : bool
    """

    T: float
    eight_delta: float
    q_plus_1: int
    q_bound: float
    holds: bool


def condition13(T: float, delta: float, q: int) -> Condition13:
    """Condition (13) of Theorem 2: ``T >= 8 delta`` and ``q + 1 >= 2(T - delta)/delta``.

    Parameters
    ----------
    T, delta : float
        Horizon and update period, ``0 < delta <= T``.
    q : int

    Returns
    -------
    Condition13
        ``eight_delta = 8 delta``, ``q_plus_1``, ``q_bound = 2(T - delta)/delta``.

    Examples
    --------
    >>> r = condition13(1.0, 0.025, 90)
    >>> r.eight_delta, round(r.q_bound, 6), r.holds
    (0.2, 78.0, True)
    """
    T = as_positive_float(T, "T")
    delta = as_positive_float(delta, "delta")
    q = as_positive_int(q, "q")
    if delta > T:
        raise ValueError(f"delta must satisfy delta <= T={T}, got {delta}")
    qb = 2.0 * (T - delta) / delta
    return Condition13(T, 8.0 * delta, q + 1, qb, T >= 8.0 * delta and q + 1 >= qb)


def time_scaled(spec: CoupledLinearSpec, factor: float) -> CoupledLinearSpec:
    """The spec in the time ``sigma = factor * t``.

    ``dz/dsigma = f(z, u)/factor``, so ``A``, ``B`` and the cost weights
    ``Q``, ``R`` (``dt = dsigma/factor``) are divided by ``factor``; ``K`` is
    unchanged and so is every ``P_i`` (both Lyapunov readings are
    homogeneous in ``(A_d, Qhat)``).  With ``factor = alpha_hat`` the scaled
    linear part has ``alpha_hat = 1`` (the normalised form of Assumption 5)
    and horizon and update period become ``factor*T`` and ``factor*delta``.

    Parameters
    ----------
    spec : CoupledLinearSpec
    factor : float
        ``sigma = factor * t``, > 0.

    Returns
    -------
    CoupledLinearSpec

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(decay_rate(time_scaled(spec, 4.0)), 12)
    0.5
    """
    spec = require_spec(spec)
    factor = as_positive_float(factor, "factor")
    return replace(spec, A=spec.A / factor, B=spec.B / factor,
                   Q=spec.Q / factor, R=spec.R / factor)


@dataclass(frozen=True)
class TheoremConditions:
    """Everything conditions (11)-(13) and constraints (9)-(10) need, for one reading.

    Attributes
    ----------
    time_scaling : str
        ``"paper"`` or ``"consistent"`` (see :func:`evaluate_conditions`).
    T, delta : float
        Horizon and update period in the scaled time.
    lipschitz : LipschitzConstants
        Of the unscaled spec (``beta``, ``gamma`` are scale invariant).
    beta, gamma : float
    decay_rate : float
    c : ConstantC
    gamma_k : float
    condition11 : Condition11
    condition12 : Condition12
    condition13 : Condition13
    a, b : float
    holds : bool
        (11), (12) and (13) all hold.
    """

    time_scaling: str
    T: float
    delta: float
    lipschitz: LipschitzConstants
    beta: float
    gamma: float
    decay_rate: float
    c: ConstantC
    gamma_k: float
    condition11: Condition11
    condition12: Condition12
    condition13: Condition13
    a: float
    b: float
    holds: bool


def evaluate_conditions(spec: CoupledLinearSpec, design: DesignParameters,
                        time_scaling: str = "paper",
                        lipschitz_norm: str = "euclidean",
                        beta: float | None = None,
                        gamma: float | None = None) -> TheoremConditions:
    """Theorem 1 conditions (11)-(12), Theorem 2 condition (13), constants (9)-(10).

    Parameters
    ----------
    spec : CoupledLinearSpec
        Linear data in the original time ``t``.
    design : DesignParameters
        ``T`` and ``delta`` in the original time.
    time_scaling : {"paper", "consistent"}
        ``"paper"`` (Section V): the horizon is normalised to 1
        (``T -> 1``, ``delta -> delta/T``), ``beta = beta_hat/alpha_hat`` and
        ``gamma = gamma_hat/alpha_hat`` are normalised, while ``P``,
        ``Qhat``, ``K`` and ``A_o`` (hence ``lambda``, ``c``, ``gamma_K``)
        stay in original seconds -- the reading that reproduces the printed
        0.025/0.028 ("F = (T Fhat)/(4T)").  ``"consistent"``: one change of
        time ``sigma = alpha_hat t`` that makes ``alpha_hat = 1``, applied to
        everything (:func:`time_scaled`): ``T -> alpha_hat T``,
        ``delta -> alpha_hat delta``, ``lambda`` and ``c`` divided by
        ``alpha_hat`` (NOTES.md erratum 3).
    lipschitz_norm : {"euclidean", "P"}
        Norm of the Assumption 5 constants (the paper's 4, 0.1, 1 are
        Euclidean).
    beta, gamma : float, optional
        Normalised Lipschitz constants to use instead of the computed
        ``beta_hat/alpha_hat`` and ``gamma_hat/alpha_hat`` (for example the
        paper's printed 0.1/4 = 0.025 and 1/4 = 0.25, which use the rounded
        ``alpha_hat = 4``).  Both readings of the time scaling leave them
        unchanged.

    Returns
    -------
    TheoremConditions

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> d = DesignParameters(q=1, r=1, T=2.0, delta=0.5, epsilon=0.1)
    >>> res = evaluate_conditions(spec, d)
    >>> res.T, res.delta, round(res.condition11.lower, 4)
    (1.0, 0.25, 0.6931)
    """
    spec = require_spec(spec)
    if not isinstance(design, DesignParameters):
        raise TypeError(
            f"design must be a DesignParameters, got {type(design).__name__}")
    check_choice(time_scaling, "time_scaling", TIME_SCALINGS)
    lip = lipschitz_constants(spec, lipschitz_norm)
    if time_scaling == "paper":
        working, T, delta = spec, 1.0, design.delta / design.T
    else:
        factor = lip.alpha_hat
        working = time_scaled(spec, factor)
        T, delta = factor * design.T, factor * design.delta
    wlip = lipschitz_constants(working, lipschitz_norm)
    beta = wlip.beta if beta is None else as_positive_float(beta, "beta")
    gamma = wlip.gamma if gamma is None else as_positive_float(gamma, "gamma")
    lam = decay_rate(working)
    c = constant_c(working)
    gk = gamma_k(working, gamma)
    c11 = condition11(lam, c.value, gk, design.q, design.r, delta,
                      spec.n_agents)
    c12 = condition12(beta, gk, T, delta, design.r)
    c13 = condition13(T, delta, design.q)
    a, b = constraint_constants(delta, design.epsilon, T, design.q,
                                spec.n_agents)
    return TheoremConditions(time_scaling, T, delta, lip, beta, gamma, lam, c,
                             gk, c11, c12, c13, a, b,
                             c11.holds and c12.holds and c13.holds)


