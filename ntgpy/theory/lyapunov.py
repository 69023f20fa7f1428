r"""Lyapunov matrices ``P_i`` of Section III and the decay rates they give.

``P_i`` solves ``P_i A_di + A_di^T P_i = -Qhat_i`` with
``Qhat_i = Q_i + K_i^T R_i K_i`` (``lyapunov="paper"``) or the transposed
equation ``A_di P_i + P_i A_di^T = -Qhat_i`` (``lyapunov="transposed"``, the
reading that reproduces the published -11 and 0.997; NOTES.md).

Examples
--------
The two scalar agents of :mod:`ntgpy.theory` (``A_d = diag(-2, -1)``,
``Qhat = (10, 4)``, so ``p_i = Qhat_i / (2 |A_di|)``):

>>> from ntgpy.theory import CoupledLinearSpec
>>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
>>> lyapunov_matrices(spec)[:, 0, 0]
array([2.5, 2. ])
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .blocks import block_diag, spd_power, symmetric_part
from .specification import CoupledLinearSpec, require_spec

__all__ = [
    "closed_loop_decay_rate",
    "decay_rate",
    "lyapunov_matrices",
    "q_hat",
]


def q_hat(spec: CoupledLinearSpec) -> np.ndarray:
    """``Qhat_i = Q_i + K_i^T R_i K_i`` (Section III), shape (N, n, n).

    Parameters
    ----------
    spec : CoupledLinearSpec

    Returns
    -------
    ndarray, shape (N, n, n)

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[0.0]], B=[[1.0]], K=[[2.0]], Q=[[1.0]],
    ...                          R=0.5, n_agents=1)
    >>> q_hat(spec)
    array([[[3.]]])
    """
    spec = require_spec(spec)
    Kt = np.swapaxes(spec.K, 1, 2)
    return spec.Q + Kt @ spec.R @ spec.K


def lyapunov_matrices(spec: CoupledLinearSpec) -> np.ndarray:
    """``P_i`` of the Lyapunov equation in Section III, shape (N, n, n).

    ``lyapunov="paper"`` solves ``P_i A_di + A_di^T P_i = -Qhat_i``;
    ``lyapunov="transposed"`` solves ``A_di P_i + P_i A_di^T = -Qhat_i``
    (``scipy.linalg.solve_continuous_lyapunov``).

    Parameters
    ----------
    spec : CoupledLinearSpec

    Returns
    -------
    ndarray, shape (N, n, n)

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[0.0]], B=[[1.0]], K=[[2.0]], Q=[[1.0]],
    ...                          R=0.5, n_agents=1)
    >>> lyapunov_matrices(spec)    # 2 p (0 - 2) = -3
    array([[[0.75]]])
    """
    spec = require_spec(spec)
    Qh = q_hat(spec)
    P = np.empty_like(Qh)
    for i, Adi in enumerate(spec.A_d_blocks):
        a = Adi.T if spec.lyapunov == "paper" else Adi
        P[i] = symmetric_part(scipy.linalg.solve_continuous_lyapunov(a, -Qh[i]))
    return P


def decay_rate(spec: CoupledLinearSpec) -> float:
    """``lambda = min_i lambda_min(P_i^{-1/2} Qhat_i P_i^{-1/2})`` (Theorem 1).

    The rate in ``z^T Qhat z >= lambda ||z||_P^2``; it is the denominator of
    the lower bound of condition (11) and ``lambda/10`` is the first term of
    ``c`` in Theorem 1.

    Parameters
    ----------
    spec : CoupledLinearSpec

    Returns
    -------
    float

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(decay_rate(spec), 12)     # min(10 / 2.5, 4 / 2)
    2.0
    """
    spec = require_spec(spec)
    P, Qh = lyapunov_matrices(spec), q_hat(spec)
    return float(min(scipy.linalg.eigh(Qh[i], P[i], eigvals_only=True)[0]
                     for i in range(spec.n_agents)))


def closed_loop_decay_rate(spec: CoupledLinearSpec) -> float:
    """``mu_c = lambda_min(P^{-1/2} (-(P A_c + A_c^T P)) P^{-1/2})`` (Lemma 1, Assumption 2).

    The linear decay rate of ``||z||_P^2`` along ``zdot = A_c z``:
    ``d/dt ||z||_P^2 <= -mu_c ||z||_P^2``.  Hence ``-mu_c / 2`` (the
    logarithmic norm of ``A_c`` in the P inner product) bounds the real part
    of every eigenvalue of ``A_c``: ``mu_c > 0`` proves ``A_c`` Hurwitz
    (the second part of Assumption 2) without a nonsymmetric eigenvalue
    problem.  Under Assumption 3, ``mu_c >= lambda / 2``.

    ``P^{-1/2} = blkdiag(P_i^{-1/2})`` is formed per agent.

    Parameters
    ----------
    spec : CoupledLinearSpec

    Returns
    -------
    float

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(closed_loop_decay_rate(spec), 4)    # 3 - sqrt(1 + 0.3125)
    1.8544
    """
    spec = require_spec(spec)
    P_blocks = lyapunov_matrices(spec)
    P = block_diag(P_blocks)
    Pmh = block_diag(np.array([spd_power(Pi, -0.5) for Pi in P_blocks]))
    A_c = spec.A_c
    return float(np.linalg.eigvalsh(
        symmetric_part(-Pmh @ (P @ A_c + A_c.T @ P) @ Pmh))[0])
