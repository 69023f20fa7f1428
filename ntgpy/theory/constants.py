r"""Constants of Theorem 1 (``c``, ``gamma_K``) and of Problem 1 (``a``, ``b``, radius).

``c`` and ``gamma_K`` enter conditions (11)-(12); ``a`` and ``b`` are the
constants of constraints (9)-(10); the terminal set ``Omega_i(epsilon/2)``
of Problem 1 has the radius of eq. (8).

Examples
--------
>>> a, b = constraint_constants(0.025, 0.2, 1.0, 90, 3)
>>> f"{a:.2e}", round(terminal_radius(0.2, 3), 5)
('1.30e-07', 0.05774)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .blocks import block_diag, spd_power, symmetric_part
from .lyapunov import lyapunov_matrices, q_hat
from .specification import CoupledLinearSpec, require_spec
from .validation import as_positive_float, as_positive_int

__all__ = [
    "ConstantC",
    "constant_c",
    "constraint_constants",
    "gamma_k",
    "terminal_radius",
]


@dataclass(frozen=True)
class ConstantC:
    """``c`` of Theorem 1 (condition (11)) and its two terms.

    Attributes
    ----------
    value : float
        ``decay_term + coupling_term``.
    decay_term : float
        ``1/(10 lambda_max(Qhat^{-1/2} P Qhat^{-1/2}))``.
    coupling_term : float
        ``lambda_max^{1/2}(P^{-1/2} A_o^T P A_o P^{-1/2})``.
    """

    value: float
    decay_term: float
    coupling_term: float


def constant_c(spec: CoupledLinearSpec) -> ConstantC:
    """Constant ``c`` of Theorem 1, condition (11).

    ``c = 1/(10 lambda_max(Qhat^{-1/2} P Qhat^{-1/2}))
    + lambda_max^{1/2}(P^{-1/2} A_o^T P A_o P^{-1/2})``.

    Evaluated literally on the full
    ``blkdiag`` matrices; the first term equals ``decay_rate(spec)/10`` and
    the second is the induced P-norm ``||A_o||_P``.

    Parameters
    ----------
    spec : CoupledLinearSpec

    Returns
    -------
    ConstantC
        ``value`` and its two terms (``decay_term``, ``coupling_term``).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(constant_c(spec).value, 5)     # 0.2 + 0.5 sqrt(2.5/2)
    0.75902
    """
    spec = require_spec(spec)
    P = block_diag(lyapunov_matrices(spec))
    Qh = block_diag(q_hat(spec))
    Qmh = spd_power(Qh, -0.5)
    Pmh = spd_power(P, -0.5)
    first = 1.0 / (10.0 * np.linalg.eigvalsh(symmetric_part(Qmh @ P @ Qmh))[-1])
    A_o = spec.A_o
    second = math.sqrt(max(0.0, np.linalg.eigvalsh(
        symmetric_part(Pmh @ A_o.T @ P @ A_o @ Pmh))[-1]))
    return ConstantC(float(first + second), float(first), float(second))


def gamma_k(spec: CoupledLinearSpec, gamma: float) -> float:
    """``gamma_K = gamma lambda_max^{1/2}(P^{-1/2} K^T K P^{-1/2})`` (Theorem 1).

    Parameters
    ----------
    spec : CoupledLinearSpec
    gamma : float
        Normalised input Lipschitz constant of Assumption 5.

    Returns
    -------
    float

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(gamma_k(spec, 1.0), 4)     # max(3/sqrt(2.5), 1/sqrt(2))
    1.8974
    """
    spec = require_spec(spec)
    gamma = as_positive_float(gamma, "gamma")
    P = block_diag(lyapunov_matrices(spec))
    Pmh = spd_power(P, -0.5)
    K = spec.K_full
    lam = np.linalg.eigvalsh(symmetric_part(Pmh @ K.T @ K @ Pmh))[-1]
    return float(gamma * math.sqrt(max(0.0, lam)))


def constraint_constants(delta: float, epsilon: float, T: float, q: int,
                         n_agents: int) -> tuple[float, float]:
    """Constants of constraints (9) and (10) of Problem 1.

    ``a = [delta epsilon / (8 T sqrt(N_a))]^2``,
    ``b = [epsilon / (2 (q+1) N_a)]^2``.

    Parameters
    ----------
    delta, epsilon, T : float
        Update period, Lemma 1 level and horizon (scaled time).
    q, n_agents : int

    Returns
    -------
    a, b : float

    Examples
    --------
    >>> a, b = constraint_constants(0.025, 0.2, 1.0, 90, 3)
    >>> f"{a:.3e} {b:.3e}"
    '1.302e-07 1.342e-07'
    """
    delta = as_positive_float(delta, "delta")
    epsilon = as_positive_float(epsilon, "epsilon")
    T = as_positive_float(T, "T")
    q = as_positive_int(q, "q")
    n_agents = as_positive_int(n_agents, "n_agents")
    a = (delta * epsilon / (8.0 * T * math.sqrt(n_agents))) ** 2
    b = (epsilon / (2.0 * (q + 1) * n_agents)) ** 2
    return a, b


def terminal_radius(epsilon: float, n_agents: int,
                    fraction: float = 0.5) -> float:
    """Radius ``fraction * epsilon / sqrt(N_a)`` of ``Omega_i(fraction * epsilon)``, eq. (8).

    The terminal constraint of Problem 1 is ``Omega_i(epsilon/2)``
    (``fraction=0.5``): ``||z_i||_{P_i} <= epsilon / (2 sqrt(N_a))``.

    Parameters
    ----------
    epsilon : float
        Lemma 1 level.
    n_agents : int
    fraction : float, default 0.5

    Returns
    -------
    float

    Examples
    --------
    >>> round(terminal_radius(0.2, 3), 5)
    0.05774
    """
    epsilon = as_positive_float(epsilon, "epsilon")
    n_agents = as_positive_int(n_agents, "n_agents")
    fraction = as_positive_float(fraction, "fraction")
    return fraction * epsilon / math.sqrt(n_agents)
