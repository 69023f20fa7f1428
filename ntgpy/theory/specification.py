"""Linear data of the coupled agents: :class:`CoupledLinearSpec`, :class:`DesignParameters`.

Also the closed-loop linearisation ``(A_d, A_o, A_c)`` of Assumption 2 on raw
arrays (:func:`closed_loop_matrices`), so that the paper's printed
``u = +Kz`` can be evaluated although it does not stabilise (NOTES.md,
erratum 1).  Conventions: see :mod:`ntgpy.theory`.

Examples
--------
>>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
>>> spec.A_c                            # A - B K
array([[-2. ,  0.5],
       [ 0. , -1. ]])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .blocks import block_diag, block_diagonal_part, split_blocks
from .validation import (FEEDBACK_SIGNS, LYAPUNOV_READINGS, as_float_array,
                         as_positive_float, as_positive_int, check_choice,
                         check_symmetric_positive_definite, per_agent_stack,
                         readonly_copy)

__all__ = [
    "CoupledLinearSpec",
    "DesignParameters",
    "closed_loop_matrices",
    "require_spec",
    "validated_linear_data",
]


def validated_linear_data(A: ArrayLike, B: ArrayLike, K: ArrayLike
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, K)`` as float arrays with consistent agent-block shapes.

    Parameters
    ----------
    A : array_like, shape (N n, N n)
    B : array_like, shape (N, n, m)
    K : array_like, shape (N, m, n) or (m, n)

    Returns
    -------
    A : ndarray, shape (N n, N n)
    B : ndarray, shape (N, n, m)
    K : ndarray, shape (N, m, n)
    """
    B = as_float_array(B, "B")
    if B.ndim != 3:
        raise ValueError(
            f"B must be a stack of input blocks B_i of shape (N_a, n, m), got "
            f"shape {B.shape}")
    n_agents, n, m = B.shape
    A = as_float_array(A, "A")
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square matrix, got shape {A.shape}")
    if A.shape != (n_agents * n, n_agents * n):
        raise ValueError(
            f"A must have shape {(n_agents * n, n_agents * n)} to match "
            f"B of shape {B.shape} (N_a={n_agents}, n={n}), got {A.shape}")
    K = per_agent_stack(K, "K", n_agents, (m, n))
    return A, B, K


def closed_loop_matrices(A: ArrayLike, B: ArrayLike, K: ArrayLike, feedback_sign: int = -1
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop linearisation ``(A_d, A_o, A_c)`` of Assumption 2.

    ``A_di = A_ii + s B_i K_i``, ``A_d = blkdiag(A_di)``,
    ``A_c = A + s blkdiag(B_i) blkdiag(K_i)`` and ``A_o = A_c - A_d``, with
    ``s = feedback_sign`` (``u_i = s K_i z_i``).  No stability is required,
    so this also evaluates the paper's printed ``u = +Kz`` (erratum 1).

    Parameters
    ----------
    A : array_like, shape (N n, N n)
        Full linearisation ``df/dz(0, 0)``.
    B : array_like, shape (N, n, m)
        Input blocks ``B_i = df_i/du_i(0, 0)``.
    K : array_like, shape (N, m, n) or (m, n)
        Terminal gains.
    feedback_sign : {-1, 1}

    Returns
    -------
    A_d, A_o, A_c : ndarray, shape (N n, N n)

    Examples
    --------
    >>> Ad, Ao, Ac = closed_loop_matrices([[0., 1.], [0., 0.]],
    ...                                   [[[1.0]], [[1.0]]], [[[2.0]], [[3.0]]])
    >>> Ad
    array([[-2.,  0.],
           [ 0., -3.]])
    >>> Ao
    array([[0., 1.],
           [0., 0.]])
    """
    A, B, K = validated_linear_data(A, B, K)
    s = check_choice(feedback_sign, "feedback_sign", FEEDBACK_SIGNS)
    A_c = A + s * block_diag(B @ K)
    A_d = block_diagonal_part(A_c, B.shape[0])
    return A_d, A_c - A_d, A_c


@dataclass(frozen=True, eq=False)
class CoupledLinearSpec:
    """Linear data of ``N_a`` coupled agents with terminal controllers.

    Validated on construction: shapes consistent, ``Q_i`` and ``R_i``
    symmetric positive definite, every ``A_di`` Hurwitz (Assumption 2, first
    part, which makes every ``P_i`` positive definite).  Arrays are stored
    read-only as stacks.

    Parameters
    ----------
    A : array_like, shape (N n, N n)
        Full linearisation ``df/dz(0, 0)``, blocks ``A_ij``.
    B : array_like, shape (N, n, m) or (n, m)
        Input blocks ``B_i``; a single block is shared by all agents.
    K : array_like, shape (N, m, n) or (m, n)
        Terminal gains ``K_i``.
    Q : array_like, shape (N, n, n) or (n, n)
        State weights ``Q_i`` of the cost ``J_i``.
    R : array_like, shape (N, m, m), (m, m) or scalar when m = 1
        Input weights ``R_i``.
    n_agents : int
    feedback_sign : {-1, 1}, default -1
        ``u_i = feedback_sign * K_i z_i``.
    lyapunov : {"paper", "transposed"}, default "paper"
        Which Lyapunov equation defines ``P_i`` (see :mod:`ntgpy.theory`).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=np.zeros((2, 2)), B=[[1.0]], K=[[1.0]],
    ...                          Q=[[1.0]], R=1.0, n_agents=2)
    >>> spec.n, spec.m, spec.B.shape
    (1, 1, (2, 1, 1))
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    n_agents: int
    feedback_sign: int = -1
    lyapunov: str = "paper"

    def __post_init__(self) -> None:
        n_agents = as_positive_int(self.n_agents, "n_agents")
        check_choice(self.feedback_sign, "feedback_sign", FEEDBACK_SIGNS)
        check_choice(self.lyapunov, "lyapunov", LYAPUNOV_READINGS)
        A = as_float_array(self.A, "A")
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square matrix, got shape {A.shape}")
        if A.shape[0] % n_agents:
            raise ValueError(
                f"A has size {A.shape[0]}, not divisible by "
                f"n_agents={n_agents}")
        n = A.shape[0] // n_agents
        B = as_float_array(self.B, "B")
        if B.ndim not in (2, 3) or B.shape[-2] != n:
            raise ValueError(
                f"B must have shape (N_a, n, m) or (n, m) with n={n} (from A "
                f"and n_agents), got shape {B.shape}")
        m = B.shape[-1]
        B = per_agent_stack(B, "B", n_agents, (n, m))
        K = per_agent_stack(self.K, "K", n_agents, (m, n))
        Q = per_agent_stack(self.Q, "Q", n_agents, (n, n))
        R = per_agent_stack(self.R, "R", n_agents, (m, m))
        check_symmetric_positive_definite(Q, "Q")
        check_symmetric_positive_definite(R, "R")
        for name, value in (("A", A), ("B", B), ("K", K), ("Q", Q), ("R", R)):
            object.__setattr__(self, name, readonly_copy(value))
        object.__setattr__(self, "n_agents", n_agents)
        for i, Adi in enumerate(self.A_d_blocks):
            eig = np.linalg.eigvals(Adi)
            if np.max(eig.real) >= 0.0:
                raise ValueError(
                    f"A_d[{i}] = A_ii + ({self.feedback_sign}) B_i K_i must be "
                    f"Hurwitz (Assumption 2), got eigenvalues {eig.tolist()}; "
                    f"check the sign convention feedback_sign")

    @property
    def n(self) -> int:
        """State dimension of one agent."""
        return self.B.shape[1]

    @property
    def m(self) -> int:
        """Input dimension of one agent."""
        return self.B.shape[2]

    @property
    def A_blocks(self) -> np.ndarray:
        """Blocks ``A_ij``, shape (N, N, n, n)."""
        return split_blocks(self.A, self.n_agents)

    @property
    def A_d(self) -> np.ndarray:
        """``blkdiag(A_ii + s B_i K_i)`` (Assumption 2)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[0]

    @property
    def A_d_blocks(self) -> np.ndarray:
        """The diagonal blocks ``A_di = A_ii + s B_i K_i``, shape (N, n, n).

        Computed per agent (no ``N n x N n`` product), so cheap for many agents.
        """
        n, N = self.n, self.n_agents
        A_ii = self.A.reshape(N, n, N, n)[np.arange(N), :, np.arange(N), :]
        return A_ii + self.feedback_sign * (self.B @ self.K)

    @property
    def A_o(self) -> np.ndarray:
        """``A_c - A_d``, the coupling part (Assumption 3)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[1]

    @property
    def A_c(self) -> np.ndarray:
        """``A + s B K``, the closed-loop linearisation (Assumption 2)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[2]

    @property
    def B_full(self) -> np.ndarray:
        """``blkdiag(B_i)``, shape (N n, N m)."""
        return block_diag(self.B)

    @property
    def K_full(self) -> np.ndarray:
        """``blkdiag(K_i)``, shape (N m, N n)."""
        return block_diag(self.K)


@dataclass(frozen=True)
class DesignParameters:
    """Design parameters of Problem 1 and Theorems 1-2.

    Parameters
    ----------
    q, r : int
        Positive integers of (10)-(13).
    T : float
        Prediction horizon, > 0.
    delta : float
        Update period, ``0 < delta <= T``.
    epsilon : float
        Lemma 1 level, > 0.
    u_max : float, default 1.0
        Input bound, ``U = {|u_ij| <= u_max}``.

    Examples
    --------
    >>> DesignParameters(q=90, r=6, T=6.0, delta=0.15, epsilon=0.2).q
    90
    """

    q: int
    r: int
    T: float
    delta: float
    epsilon: float
    u_max: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", as_positive_int(self.q, "q"))
        object.__setattr__(self, "r", as_positive_int(self.r, "r"))
        T = as_positive_float(self.T, "T")
        delta = as_positive_float(self.delta, "delta")
        if delta > T:
            raise ValueError(
                f"delta must satisfy 0 < delta <= T={T}, got delta={delta}")
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "delta", delta)
        object.__setattr__(self, "epsilon",
                           as_positive_float(self.epsilon, "epsilon"))
        object.__setattr__(self, "u_max",
                           as_positive_float(self.u_max, "u_max"))


def require_spec(spec: object) -> CoupledLinearSpec:
    """``spec`` if it is a :class:`CoupledLinearSpec`, else TypeError."""
    if not isinstance(spec, CoupledLinearSpec):
        raise TypeError(
            f"spec must be a CoupledLinearSpec, got {type(spec).__name__}")
    return spec
