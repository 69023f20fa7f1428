"""Assumptions 2, 3 and 5 on linear data.

Assumption 2: every ``A_di`` Hurwitz and ``A_c`` asymptotically stable;
Assumption 3: ``P A_o + A_o^T P <= Qhat / 2``; Assumption 5: Lipschitz
constants ``(alpha_hat, beta_hat, gamma_hat)`` of the linear part.
(Assumption 4, an initially feasible solution, is not a property of linear
data.)  For many agents see :mod:`ntgpy.theory.assumption_checks`.

Examples
--------
>>> from ntgpy.theory import CoupledLinearSpec
>>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
>>> assumption3(spec).holds, lipschitz_constants(spec).beta
(True, 0.5)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .blocks import (block_diag, block_diagonal_part, eigenvalues_by_real_part,
                     spd_power, split_blocks, symmetric_part)
from .lyapunov import lyapunov_matrices, q_hat
from .specification import (CoupledLinearSpec, closed_loop_matrices,
                            require_spec, validated_linear_data)
from .validation import check_choice

__all__ = [
    "ASSUMPTION3_WEIGHTS",
    "Assumption2Result",
    "Assumption3Result",
    "LipschitzConstants",
    "assumption2",
    "assumption3",
    "lipschitz_constants",
]

ASSUMPTION3_WEIGHTS = ("Qhat", "Q")
"""``weight`` of Assumption 3: ``W = Qhat`` (as stated) or ``W = Q`` (as Section V prints)."""

_LIPSCHITZ_NORMS = ("euclidean", "P")


@dataclass(frozen=True)
class Assumption2Result:
    """Eigenvalues behind Assumption 2 (sorted by decreasing real part).

    Attributes
    ----------
    eig_Ad : ndarray, shape (N, n), complex
        Eigenvalues of each ``A_di``.
    eig_Ac : ndarray, shape (N n,), complex
        Eigenvalues of ``A_c``.
    max_real_Ad : ndarray, shape (N,)
    max_real_Ac : float
    holds : bool
        Every ``A_di`` Hurwitz and ``A_c`` Hurwitz.
    """

    eig_Ad: np.ndarray
    eig_Ac: np.ndarray
    max_real_Ad: np.ndarray
    max_real_Ac: float
    holds: bool


def assumption2(A: ArrayLike, B: ArrayLike, K: ArrayLike,
                feedback_sign: int = -1) -> Assumption2Result:
    """Assumption 2: each ``A_di`` Hurwitz and ``A_c`` asymptotically stable.

    Works on raw arrays (see
    :func:`~ntgpy.theory.specification.closed_loop_matrices`) so the printed
    ``u = +Kz`` can be evaluated too.  Dense eigenvalues of ``A_c``; for
    many agents :func:`~ntgpy.theory.assumption_checks.check_assumptions`
    certifies ``A_c`` by a Lyapunov bound instead.

    Parameters
    ----------
    A : array_like, shape (N n, N n)
    B : array_like, shape (N, n, m)
    K : array_like, shape (N, m, n) or (m, n)
    feedback_sign : {-1, 1}

    Returns
    -------
    Assumption2Result

    Examples
    --------
    >>> r = assumption2([[0., 1.], [0., 0.]], [[[1.0]], [[1.0]]],
    ...                 [[[2.0]], [[3.0]]])
    >>> r.holds, r.max_real_Ac
    (True, -2.0)
    """
    A, B, K = validated_linear_data(A, B, K)
    A_d, _, A_c = closed_loop_matrices(A, B, K, feedback_sign)
    n_agents = B.shape[0]
    blocks = split_blocks(A_d, n_agents)
    eig_Ad = np.array([eigenvalues_by_real_part(np.linalg.eigvals(blocks[i, i]))
                       for i in range(n_agents)])
    eig_Ac = eigenvalues_by_real_part(np.linalg.eigvals(A_c))
    max_Ad = eig_Ad.real.max(axis=1)
    max_Ac = float(eig_Ac.real.max())
    return Assumption2Result(eig_Ad, eig_Ac, max_Ad, max_Ac,
                             bool(np.all(max_Ad < 0) and max_Ac < 0))


@dataclass(frozen=True)
class Assumption3Result:
    """Assumption 3: ``lambda_max(P A_o + A_o^T P - W/2) <= 0``.

    Attributes
    ----------
    max_eig : float
    matrix : ndarray
        ``P A_o + A_o^T P - W/2``.
    weight : str
        ``"Qhat"`` (as stated, ``W = Qhat``) or ``"Q"`` (as the example
        prints, ``W = blkdiag(Q_i)``).
    holds : bool
    """

    max_eig: float
    matrix: np.ndarray
    weight: str
    holds: bool


def assumption3(spec: CoupledLinearSpec, weight: str = "Qhat") -> Assumption3Result:
    """Assumption 3 with its number, ``lambda_max(P A_o + A_o^T P - W/2)``.

    Parameters
    ----------
    spec : CoupledLinearSpec
    weight : {"Qhat", "Q"}
        ``W = blkdiag(Qhat_i)`` as stated in Assumption 3, or
        ``W = blkdiag(Q_i)`` as printed in Section V.

    Returns
    -------
    Assumption3Result

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(assumption3(spec).max_eig, 4)   # (-7 + sqrt(15.25)) / 2
    -1.5474
    """
    spec = require_spec(spec)
    check_choice(weight, "weight", ASSUMPTION3_WEIGHTS)
    P = block_diag(lyapunov_matrices(spec))
    W = block_diag(q_hat(spec) if weight == "Qhat" else spec.Q)
    A_o = spec.A_o
    M = symmetric_part(P @ A_o + A_o.T @ P - 0.5 * W)
    max_eig = float(np.linalg.eigvalsh(M)[-1])
    return Assumption3Result(max_eig, M, weight, max_eig <= 0.0)


@dataclass(frozen=True)
class LipschitzConstants:
    """Lipschitz constants of the linear part (Assumption 5).

    ``||F(z, z', u)|| <= alpha_hat ||z|| + beta_hat ||z'|| + gamma_hat ||u||``
    for ``F = blkdiag(A_ii) z + A_o z' + blkdiag(B_i) u``; ``norm`` is the
    state norm (``"euclidean"`` or ``"P"``; ``u`` is always Euclidean).
    ``beta = beta_hat / alpha_hat`` and ``gamma = gamma_hat / alpha_hat`` are
    the normalised constants.
    """

    alpha_hat: float
    beta_hat: float
    gamma_hat: float
    norm: str

    @property
    def beta(self) -> float:
        """``beta_hat / alpha_hat`` (Assumption 5, normalised)."""
        return self.beta_hat / self.alpha_hat

    @property
    def gamma(self) -> float:
        """``gamma_hat / alpha_hat`` (Assumption 5, normalised)."""
        return self.gamma_hat / self.alpha_hat


def lipschitz_constants(spec: CoupledLinearSpec,
                        norm: str = "euclidean") -> LipschitzConstants:
    """Assumption 5 constants ``(alpha_hat, beta_hat, gamma_hat)`` of the linear part.

    ``norm="euclidean"``: ``alpha_hat = ||blkdiag(A_ii)||_2``,
    ``beta_hat = ||A_o||_2``, ``gamma_hat = ||blkdiag(B_i)||_2`` (spectral
    norms).  ``norm="P"``: the same in the induced P-norm,
    ``||P^{1/2} M P^{-1/2}||_2`` for the state maps and
    ``||P^{1/2} B||_2`` for the input map.  Valid near the origin only
    (NOTES.md erratum 4).

    Parameters
    ----------
    spec : CoupledLinearSpec
    norm : {"euclidean", "P"}

    Returns
    -------
    LipschitzConstants

    Examples
    --------
    >>> from ntgpy.theory import CoupledLinearSpec
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> L = lipschitz_constants(spec)
    >>> L.alpha_hat, L.beta_hat, L.gamma_hat, L.beta
    (1.0, 0.5, 1.0, 0.5)
    """
    spec = require_spec(spec)
    check_choice(norm, "norm", _LIPSCHITZ_NORMS)
    A_diag = block_diagonal_part(spec.A, spec.n_agents)
    A_o = spec.A_o
    B = spec.B_full
    if norm == "P":
        P = block_diag(lyapunov_matrices(spec))
        Ph, Pmh = spd_power(P, 0.5), spd_power(P, -0.5)
        A_diag, A_o, B = Ph @ A_diag @ Pmh, Ph @ A_o @ Pmh, Ph @ B
    return LipschitzConstants(float(np.linalg.norm(A_diag, 2)),
                              float(np.linalg.norm(A_o, 2)),
                              float(np.linalg.norm(B, 2)), norm)
