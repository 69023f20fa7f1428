r"""A design ``(q, r)`` that satisfies conditions (11)-(13) of Theorems 1-2.

For fixed constants ``lambda``, ``c``, ``gamma_K``, ``beta`` (they depend on
the linear data and the time scaling, not on ``q``, ``r`` or ``delta``) and
fixed ``T``, ``delta``, the three conditions are monotone in ``q`` and ``r``:

* (11), lower: ``ln[(q+1)^2/q^2] / lambda <= delta`` holds from some ``q``
  on and does not involve ``r``;
* (13): ``T >= 8 delta`` (no ``q``) and ``q + 1 >= 2 (T - delta)/delta``
  holds from some ``q`` on;
* (11), upper: ``delta exp(delta (1 + gamma_K)) <= (r/(r+1)) / (c (q+1)
  sqrt(N_a))`` holds up to some ``q``, and for more ``q`` as ``r`` grows;
* (12): ``beta 2T(r+1) exp[T + delta(1+beta+gamma_K)] <= 1`` does not
  involve ``q`` and holds up to some ``r``.

So the smallest admissible ``q`` is the smallest one meeting (11)-lower and
(13), found by bisection on the conditions themselves
(:func:`~ntgpy.theory.conditions.condition11`,
:func:`~ntgpy.theory.conditions.condition13`); a design exists iff, for some
``r`` up to the last one meeting (12), that ``q`` meets (11)-upper.  The
search returns the smallest such ``r`` with that ``q``.

Examples
--------
``T = 1``, ``delta = 0.1``: (13) needs ``q + 1 >= 18``; with ``lambda = 2``
(11)-lower needs ``ln(1 + 1/q) <= 0.1``, ``q >= 10``; so ``q = 17``.  With
``gamma_K = 0``, ``N_a = 1``, ``c = 0.3``, (11)-upper at ``q = 17`` reads
``0.1 e^0.1 = 0.1105 <= (r/(r+1)) / 5.4``: false for ``r = 1`` (0.0926),
true for ``r = 2`` (0.1235); (12) with ``beta = 0.05`` at ``r = 2`` is
``0.3 e^1.105 = 0.906 <= 1``:

>>> find_certifying_q_r(decay_rate=2.0, c=0.3, gamma_k=0.0, beta=0.05,
...                     T=1.0, delta=0.1, n_agents=1)
(17, 2)

With ``c = 0.35`` the upper side needs ``r >= 3``, where (12) is 1.21:

>>> find_certifying_q_r(decay_rate=2.0, c=0.35, gamma_k=0.0, beta=0.05,
...                     T=1.0, delta=0.1, n_agents=1) is None
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from .conditions import (Condition11, condition11, condition12, condition13,
                         evaluate_conditions)
from .specification import CoupledLinearSpec, DesignParameters, require_spec
from .validation import (as_nonnegative_float, as_positive_float,
                         as_positive_int)

__all__ = [
    "DEFAULT_Q_MAX",
    "DEFAULT_R_MAX",
    "find_certifying_design",
    "find_certifying_q_r",
]

DEFAULT_Q_MAX = 10**6
"""Largest ``q`` searched by default."""

DEFAULT_R_MAX = 50
"""Largest ``r`` searched by default."""


def _smallest_true(predicate: Callable[[int], bool], lo: int, hi: int) -> int | None:
    """Smallest integer in ``[lo, hi]`` where the monotone ``predicate`` is true, or None."""
    if not predicate(hi):
        return None
    while lo < hi:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if predicate(mid) else (mid + 1, hi)
    return lo


def find_certifying_q_r(decay_rate: float, c: float, gamma_k: float,
                        beta: float, T: float, delta: float, n_agents: int,
                        q_max: int = DEFAULT_Q_MAX,
                        r_max: int = DEFAULT_R_MAX) -> tuple[int, int] | None:
    """Smallest ``r``, then smallest ``q``, satisfying conditions (11), (12) and (13).

    Theorem 1's conditions (11)-(12) and Theorem 2's condition (13) for
    given constants; the monotonicity that makes the search exact is in
    :mod:`ntgpy.theory.design`.

    Parameters
    ----------
    decay_rate : float
        ``lambda`` of (11) (:func:`~ntgpy.theory.lyapunov.decay_rate`).
    c, gamma_k : float
        Constants of Theorem 1 (:func:`~ntgpy.theory.conditions.constant_c`,
        :func:`~ntgpy.theory.conditions.gamma_k`).
    beta : float
        Normalised coupling Lipschitz constant of Assumption 5.
    T, delta : float
        Horizon and update period, ``0 < delta <= T``, in the time the
        constants are expressed in (``T = 1`` in the paper's time scaling).
    n_agents : int
    q_max, r_max : int
        Search bounds.

    Returns
    -------
    (q, r) : tuple of int, or None
        None when no ``q <= q_max``, ``r <= r_max`` satisfies all three.

    Examples
    --------
    See :mod:`ntgpy.theory.design`.
    """
    lam = as_positive_float(decay_rate, "decay_rate")
    c = as_positive_float(c, "c")
    gamma_k = as_nonnegative_float(gamma_k, "gamma_k")
    beta = as_positive_float(beta, "beta")
    T = as_positive_float(T, "T")
    delta = as_positive_float(delta, "delta")
    if delta > T:
        raise ValueError(f"delta must satisfy delta <= T={T}, got {delta}")
    n_agents = as_positive_int(n_agents, "n_agents")
    q_max = as_positive_int(q_max, "q_max")
    r_max = as_positive_int(r_max, "r_max")
    if 8.0 * delta > T:
        return None                           # (13): T >= 8 delta fails for every q

    def c11(q: int, r: int) -> Condition11:
        return condition11(lam, c, gamma_k, q, r, delta, n_agents)

    q_lower = _smallest_true(lambda q: c11(q, 1).lower_holds, 1, q_max)
    q_13 = _smallest_true(lambda q: condition13(T, delta, q).holds, 1, q_max)
    if q_lower is None or q_13 is None:
        return None
    q = max(q_lower, q_13)
    for r in range(1, r_max + 1):
        if not condition12(beta, gamma_k, T, delta, r).holds:
            return None                       # (12) only gets worse as r grows
        if c11(q, r).upper_holds:
            return q, r
    return None


def find_certifying_design(spec: CoupledLinearSpec, design: DesignParameters,
                           time_scaling: str = "paper",
                           lipschitz_norm: str = "euclidean",
                           beta: float | None = None,
                           gamma: float | None = None,
                           q_max: int = DEFAULT_Q_MAX,
                           r_max: int = DEFAULT_R_MAX
                           ) -> DesignParameters | None:
    """``design`` with the smallest ``(q, r)`` that satisfies conditions (11)-(13), or None.

    Keeps ``T``, ``delta``, ``epsilon`` and ``u_max`` of ``design``; the
    constants are those of
    :func:`~ntgpy.theory.conditions.evaluate_conditions` with the same
    reading (``time_scaling``, ``lipschitz_norm``, ``beta``, ``gamma``), and
    the search is :func:`find_certifying_q_r`.  ``evaluate_conditions(spec,
    result, ...).holds`` is then True.

    Parameters
    ----------
    spec : CoupledLinearSpec
    design : DesignParameters
        Its ``q`` and ``r`` are ignored.
    time_scaling, lipschitz_norm, beta, gamma
        As in :func:`~ntgpy.theory.conditions.evaluate_conditions`.
    q_max, r_max : int
        Search bounds.

    Returns
    -------
    DesignParameters or None

    Examples
    --------
    Two scalar agents, ``A_ii = -0.05``, ``A_12 = A_21 = 0.001``,
    ``K_i = 0.2``, ``Q_i = R_i = 1``: ``A_di = -0.25``, so ``lambda = 0.5``
    and (11)-lower needs ``ln(1 + 1/q) <= 0.025``, ``q >= 39.5``; (13) needs
    only ``q >= 17``.  At ``q = 40``, ``r = 1``: ``c = 0.05 + 0.001``,
    ``gamma_K = 20 * 0.2 / sqrt(2.08)``, and (11)-upper reads
    ``0.146 <= 0.5 / (0.051 * 41 * sqrt 2) = 0.169``:

    >>> from ntgpy.theory import CoupledLinearSpec, DesignParameters
    >>> spec = CoupledLinearSpec(A=[[-0.05, 0.001], [0.001, -0.05]],
    ...     B=[[1.0]], K=[[0.2]], Q=[[1.0]], R=1.0, n_agents=2)
    >>> d = DesignParameters(q=1, r=1, T=1.0, delta=0.1, epsilon=0.1)
    >>> found = find_certifying_design(spec, d)
    >>> found.q, found.r, evaluate_conditions(spec, found).holds
    (40, 1, True)
    """
    spec = require_spec(spec)
    ev = evaluate_conditions(spec, design, time_scaling, lipschitz_norm, beta,
                             gamma)
    found = find_certifying_q_r(ev.decay_rate, ev.c.value, ev.gamma_k, ev.beta,
                                ev.T, ev.delta, spec.n_agents, q_max, r_max)
    if found is None:
        return None
    return replace(design, q=found[0], r=found[1])
