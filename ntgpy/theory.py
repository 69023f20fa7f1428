r"""Linear-data theory of Dunbar (CDC 2006), Sections II-IV.

Lyapunov matrices, Assumptions 2, 3 and 5, Lemma 1, the constants ``c`` and
``gamma_K`` of Theorem 1, the parametric conditions (11)-(13), the constraint
constants ``a`` and ``b`` of (9)-(10) and the terminal-set radius of (8), for
any number ``N_a`` of dynamically coupled agents.

This module imports nothing else of ntgpy: it works on linear data (and, for
Lemma 1, on an optional callable for the nonlinear closed loop).

Conventions
-----------
* ``N_a`` agents, agent ``i`` with state ``z_i`` in R^n and input ``u_i`` in
  R^m; the stacked state is agent-major, ``z = (z_1, ..., z_Na)``.
* ``A`` is the full linearisation ``df/dz(0, 0)`` (``N_a n x N_a n``) with
  ``n x n`` blocks ``A_ij = df_i/dz_j``; ``B`` is the stack of the ``B_i``
  (decoupled inputs, so ``df/du`` is block diagonal).
* Terminal controllers are applied as ``u_i = s K_i z_i`` with
  ``s = feedback_sign``.  The default ``s = -1`` (``u = -K z``) is the only
  reading under which the paper's example gains stabilise (NOTES.md,
  erratum 1); the paper prints ``u = K z`` (``s = +1``).  Hence
  ``A_di = A_ii + s B_i K_i``, ``A_d = blkdiag(A_di)``,
  ``A_c = A + s B K`` and ``A_o = A_c - A_d`` (the off-diagonal blocks of A).
* ``P_i`` solves the Lyapunov equation of Section III,
  ``P_i A_di + A_di^T P_i = -Qhat_i`` with ``Qhat_i = Q_i + K_i^T R_i K_i``
  (``lyapunov="paper"``), or its transpose
  ``A_di P_i + P_i A_di^T = -Qhat_i`` (``lyapunov="transposed"``), the
  reading that reproduces the published -11 and 0.997 (NOTES.md).
* ``||x||_P = sqrt(x^T P x)`` with ``P = blkdiag(P_i)``; induced matrix
  P-norm ``||M||_P = ||P^{1/2} M P^{-1/2}||_2``.
* Functions that take a closed-loop vector field expect a callable
  ``g(z) -> zdot`` vectorised over points: ``z`` has shape
  ``(npoints, N_a n)`` and the result the same shape.

Examples
--------
Two scalar agents (hand-checkable, see ``tests/test_theory.py``):

>>> import numpy as np
>>> from ntgpy import theory
>>> spec = theory.CoupledLinearSpec(
...     A=[[1.0, 0.5], [0.0, 0.0]], B=[[[1.0]], [[1.0]]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=[[1.0]], n_agents=2)
>>> theory.lyapunov_matrices(spec)[:, 0, 0]
array([2.5, 2. ])
>>> round(theory.decay_rate(spec), 12)
2.0
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.special

__all__ = [
    "CoupledLinearSpec",
    "DesignParameters",
    "Assumption2Result",
    "Assumption3Result",
    "LipschitzConstants",
    "ConstantC",
    "Condition11",
    "Condition12",
    "Condition13",
    "TheoremConditions",
    "Lemma1Input",
    "SupEstimate",
    "Lemma1Invariance",
    "block_diag",
    "split_blocks",
    "closed_loop_matrices",
    "assumption2",
    "q_hat",
    "lyapunov_matrices",
    "assumption3",
    "lipschitz_constants",
    "decay_rate",
    "constant_c",
    "gamma_k",
    "condition11",
    "largest_delta_upper",
    "condition12",
    "condition13",
    "constraint_constants",
    "terminal_radius",
    "time_scaled",
    "evaluate_conditions",
    "input_bound",
    "largest_epsilon_input",
    "lemma1_input",
    "remainder_ratio",
    "lyapunov_rate",
    "lemma1_invariance",
    "largest_epsilon_invariant",
]

_FEEDBACK_SIGNS = (-1, 1)
_LYAPUNOV_READINGS = ("paper", "transposed")
_TIME_SCALINGS = ("paper", "consistent")
_LIPSCHITZ_NORMS = ("euclidean", "P")
_WEIGHTS = ("Qhat", "Q")


# --------------------------------------------------------------------------- #
# input validation helpers
# --------------------------------------------------------------------------- #
def _float_array(value, name):
    """Convert ``value`` to a finite float array or raise TypeError/ValueError."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name} must be a real numeric array, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr!r}")
    return arr


def _readonly(arr):
    arr = np.array(arr, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


def _positive_int(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(
            f"{name} must be a positive integer, got {value!r} "
            f"of type {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(
            f"{name} must be a positive real number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(
            f"{name} must be a positive finite number, got {value!r}")
    return value


def _choice(value, name, options):
    if value not in options:
        raise ValueError(f"{name} must be one of {options!r}, got {value!r}")
    return value


def _stack(value, name, n_agents, shape):
    """Per-agent stack of blocks of ``shape``; a single block is broadcast.

    A 2-D input (one block) is used for every agent; a 3-D input must have
    ``n_agents`` blocks; a scalar is accepted for ``1 x 1`` blocks.
    """
    arr = _float_array(value, name)
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.ndim == 2:
        arr = np.broadcast_to(arr, (n_agents,) + arr.shape)
    if arr.ndim != 3 or arr.shape != (n_agents,) + tuple(shape):
        raise ValueError(
            f"{name} must have shape {(n_agents,) + tuple(shape)} (one "
            f"{shape[0]}x{shape[1]} block per agent) or {tuple(shape)} "
            f"(shared), got shape {np.shape(value)}")
    return arr


def _check_spd(blocks, name):
    for i, M in enumerate(blocks):
        scale = max(1.0, float(np.max(np.abs(M))))
        if not np.allclose(M, M.T, rtol=0.0, atol=1e-12 * scale):
            raise ValueError(
                f"{name}[{i}] must be symmetric, got {M.tolist()}")
        eig = np.linalg.eigvalsh(M)
        if eig[0] <= 0.0:
            raise ValueError(
                f"{name}[{i}] must be positive definite, got {M.tolist()} "
                f"with eigenvalues {eig.tolist()}")


def _sym(M):
    return 0.5 * (M + M.T)


def _spd_power(M, power):
    """``M**power`` for a symmetric positive-definite ``M`` (eigh)."""
    w, V = np.linalg.eigh(_sym(M))
    return (V * w**power) @ V.T


def _sorted_eig(values):
    values = np.asarray(values, dtype=complex)
    order = np.lexsort((-values.imag, -values.real))
    return values[order]


# --------------------------------------------------------------------------- #
# block helpers
# --------------------------------------------------------------------------- #
def block_diag(blocks):
    """Block-diagonal matrix of a stack of blocks.

    Parameters
    ----------
    blocks : array_like, shape (N, p, q)

    Returns
    -------
    ndarray, shape (N p, N q)

    Examples
    --------
    >>> block_diag([[[1.0]], [[2.0]]])
    array([[1., 0.],
           [0., 2.]])
    """
    blocks = _float_array(blocks, "blocks")
    if blocks.ndim != 3:
        raise ValueError(
            f"blocks must be a 3-D stack (N, p, q), got shape {blocks.shape}")
    return scipy.linalg.block_diag(*blocks)


def split_blocks(M, n_agents):
    """Blocks ``M_ij`` of an ``(N n, N n)`` matrix, as an array ``(N, N, n, n)``.

    Examples
    --------
    >>> split_blocks(np.arange(16.0).reshape(4, 4), 2)[1, 0]
    array([[ 8.,  9.],
           [12., 13.]])
    """
    M = _float_array(M, "M")
    n_agents = _positive_int(n_agents, "n_agents")
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] % n_agents:
        raise ValueError(
            f"M must be square with size divisible by n_agents={n_agents}, "
            f"got shape {M.shape}")
    n = M.shape[0] // n_agents
    return M.reshape(n_agents, n, n_agents, n).transpose(0, 2, 1, 3).copy()


def _check_linear_data(A, B, K):
    B = _float_array(B, "B")
    if B.ndim != 3:
        raise ValueError(
            f"B must be a stack of input blocks B_i of shape (N_a, n, m), got "
            f"shape {B.shape}")
    n_agents, n, m = B.shape
    A = _float_array(A, "A")
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square matrix, got shape {A.shape}")
    if A.shape != (n_agents * n, n_agents * n):
        raise ValueError(
            f"A must have shape {(n_agents * n, n_agents * n)} to match "
            f"B of shape {B.shape} (N_a={n_agents}, n={n}), got {A.shape}")
    K = _stack(K, "K", n_agents, (m, n))
    return A, B, K


def closed_loop_matrices(A, B, K, feedback_sign=-1):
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
    A, B, K = _check_linear_data(A, B, K)
    s = _choice(feedback_sign, "feedback_sign", _FEEDBACK_SIGNS)
    n_agents = B.shape[0]
    BK = block_diag(B @ K)
    A_c = A + s * BK
    mask = block_diag(np.ones((n_agents, B.shape[1], B.shape[1]))).astype(bool)
    A_d = np.where(mask, A_c, 0.0)
    return A_d, A_c - A_d, A_c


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


def assumption2(A, B, K, feedback_sign=-1):
    """Assumption 2: each ``A_di`` Hurwitz and ``A_c`` asymptotically stable.

    Works on raw arrays (see :func:`closed_loop_matrices`) so the printed
    ``u = +Kz`` can be evaluated too.

    Examples
    --------
    >>> r = assumption2([[0., 1.], [0., 0.]], [[[1.0]], [[1.0]]],
    ...                 [[[2.0]], [[3.0]]])
    >>> r.holds, r.max_real_Ac
    (True, -2.0)
    """
    A, B, K = _check_linear_data(A, B, K)
    A_d, _, A_c = closed_loop_matrices(A, B, K, feedback_sign)
    n_agents = B.shape[0]
    blocks = split_blocks(A_d, n_agents)
    eig_Ad = np.array([_sorted_eig(np.linalg.eigvals(blocks[i, i]))
                       for i in range(n_agents)])
    eig_Ac = _sorted_eig(np.linalg.eigvals(A_c))
    max_Ad = eig_Ad.real.max(axis=1)
    max_Ac = float(eig_Ac.real.max())
    return Assumption2Result(eig_Ad, eig_Ac, max_Ad, max_Ac,
                             bool(np.all(max_Ad < 0) and max_Ac < 0))


# --------------------------------------------------------------------------- #
# specifications
# --------------------------------------------------------------------------- #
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
        Which Lyapunov equation defines ``P_i`` (see module docstring).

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

    def __post_init__(self):
        n_agents = _positive_int(self.n_agents, "n_agents")
        _choice(self.feedback_sign, "feedback_sign", _FEEDBACK_SIGNS)
        _choice(self.lyapunov, "lyapunov", _LYAPUNOV_READINGS)
        A = _float_array(self.A, "A")
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square matrix, got shape {A.shape}")
        if A.shape[0] % n_agents:
            raise ValueError(
                f"A has size {A.shape[0]}, not divisible by "
                f"n_agents={n_agents}")
        n = A.shape[0] // n_agents
        B = _float_array(self.B, "B")
        if B.ndim not in (2, 3) or B.shape[-2] != n:
            raise ValueError(
                f"B must have shape (N_a, n, m) or (n, m) with n={n} (from A "
                f"and n_agents), got shape {B.shape}")
        m = B.shape[-1]
        B = _stack(B, "B", n_agents, (n, m))
        K = _stack(self.K, "K", n_agents, (m, n))
        Q = _stack(self.Q, "Q", n_agents, (n, n))
        R = _stack(self.R, "R", n_agents, (m, m))
        _check_spd(Q, "Q")
        _check_spd(R, "R")
        for name, value in (("A", A), ("B", B), ("K", K), ("Q", Q), ("R", R)):
            object.__setattr__(self, name, _readonly(value))
        object.__setattr__(self, "n_agents", n_agents)
        A_d = self.A_d
        blocks = split_blocks(A_d, n_agents)
        for i in range(n_agents):
            eig = np.linalg.eigvals(blocks[i, i])
            if np.max(eig.real) >= 0.0:
                raise ValueError(
                    f"A_d[{i}] = A_ii + ({self.feedback_sign}) B_i K_i must be "
                    f"Hurwitz (Assumption 2), got eigenvalues {eig.tolist()}; "
                    f"check the sign convention feedback_sign")

    @property
    def n(self):
        """State dimension of one agent."""
        return self.B.shape[1]

    @property
    def m(self):
        """Input dimension of one agent."""
        return self.B.shape[2]

    @property
    def A_blocks(self):
        """Blocks ``A_ij``, shape (N, N, n, n)."""
        return split_blocks(self.A, self.n_agents)

    @property
    def A_d(self):
        """``blkdiag(A_ii + s B_i K_i)`` (Assumption 2)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[0]

    @property
    def A_o(self):
        """``A_c - A_d``, the coupling part (Assumption 3)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[1]

    @property
    def A_c(self):
        """``A + s B K``, the closed-loop linearisation (Assumption 2)."""
        return closed_loop_matrices(self.A, self.B, self.K,
                                    self.feedback_sign)[2]

    @property
    def B_full(self):
        """``blkdiag(B_i)``, shape (N n, N m)."""
        return block_diag(self.B)

    @property
    def K_full(self):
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

    def __post_init__(self):
        object.__setattr__(self, "q", _positive_int(self.q, "q"))
        object.__setattr__(self, "r", _positive_int(self.r, "r"))
        T = _positive_float(self.T, "T")
        delta = _positive_float(self.delta, "delta")
        if delta > T:
            raise ValueError(
                f"delta must satisfy 0 < delta <= T={T}, got delta={delta}")
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "delta", delta)
        object.__setattr__(self, "epsilon",
                           _positive_float(self.epsilon, "epsilon"))
        object.__setattr__(self, "u_max", _positive_float(self.u_max, "u_max"))


def _spec(spec):
    if not isinstance(spec, CoupledLinearSpec):
        raise TypeError(
            f"spec must be a CoupledLinearSpec, got {type(spec).__name__}")
    return spec


# --------------------------------------------------------------------------- #
# Lyapunov matrices, Assumptions 3 and 5
# --------------------------------------------------------------------------- #
def q_hat(spec):
    """``Qhat_i = Q_i + K_i^T R_i K_i`` (Section III), shape (N, n, n).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[0.0]], B=[[1.0]], K=[[2.0]], Q=[[1.0]],
    ...                          R=0.5, n_agents=1)
    >>> q_hat(spec)
    array([[[3.]]])
    """
    spec = _spec(spec)
    Kt = np.swapaxes(spec.K, 1, 2)
    return spec.Q + Kt @ spec.R @ spec.K


def lyapunov_matrices(spec):
    """``P_i`` of the Lyapunov equation in Section III, shape (N, n, n).

    ``lyapunov="paper"`` solves ``P_i A_di + A_di^T P_i = -Qhat_i``;
    ``lyapunov="transposed"`` solves ``A_di P_i + P_i A_di^T = -Qhat_i``
    (``scipy.linalg.solve_continuous_lyapunov``).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[0.0]], B=[[1.0]], K=[[2.0]], Q=[[1.0]],
    ...                          R=0.5, n_agents=1)
    >>> lyapunov_matrices(spec)    # 2 p (0 - 2) = -3
    array([[[0.75]]])
    """
    spec = _spec(spec)
    Qh = q_hat(spec)
    blocks = split_blocks(spec.A_d, spec.n_agents)
    P = np.empty_like(Qh)
    for i in range(spec.n_agents):
        Adi = blocks[i, i]
        a = Adi.T if spec.lyapunov == "paper" else Adi
        P[i] = _sym(scipy.linalg.solve_continuous_lyapunov(a, -Qh[i]))
    return P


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


def assumption3(spec, weight="Qhat"):
    """Assumption 3 with its number, ``lambda_max(P A_o + A_o^T P - W/2)``.

    Parameters
    ----------
    spec : CoupledLinearSpec
    weight : {"Qhat", "Q"}
        ``W = blkdiag(Qhat_i)`` as stated in Assumption 3, or
        ``W = blkdiag(Q_i)`` as printed in Section V.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(assumption3(spec).max_eig, 4)   # (-7 + sqrt(15.25)) / 2
    -1.5474
    """
    spec = _spec(spec)
    _choice(weight, "weight", _WEIGHTS)
    P = block_diag(lyapunov_matrices(spec))
    W = block_diag(q_hat(spec) if weight == "Qhat" else spec.Q)
    A_o = spec.A_o
    M = _sym(P @ A_o + A_o.T @ P - 0.5 * W)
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
    def beta(self):
        """``beta_hat / alpha_hat`` (Assumption 5, normalised)."""
        return self.beta_hat / self.alpha_hat

    @property
    def gamma(self):
        """``gamma_hat / alpha_hat`` (Assumption 5, normalised)."""
        return self.gamma_hat / self.alpha_hat


def lipschitz_constants(spec, norm="euclidean"):
    """Assumption 5 constants ``(alpha_hat, beta_hat, gamma_hat)`` of the linear part.

    ``norm="euclidean"``: ``alpha_hat = ||blkdiag(A_ii)||_2``,
    ``beta_hat = ||A_o||_2``, ``gamma_hat = ||blkdiag(B_i)||_2`` (spectral
    norms).  ``norm="P"``: the same in the induced P-norm,
    ``||P^{1/2} M P^{-1/2}||_2`` for the state maps and
    ``||P^{1/2} B||_2`` for the input map.  Valid near the origin only
    (NOTES.md erratum 4).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> L = lipschitz_constants(spec)
    >>> L.alpha_hat, L.beta_hat, L.gamma_hat, L.beta
    (1.0, 0.5, 1.0, 0.5)
    """
    spec = _spec(spec)
    _choice(norm, "norm", _LIPSCHITZ_NORMS)
    n = spec.n
    mask = block_diag(np.ones((spec.n_agents, n, n))).astype(bool)
    A_diag = np.where(mask, spec.A, 0.0)
    A_o = spec.A_o
    B = spec.B_full
    if norm == "P":
        P = block_diag(lyapunov_matrices(spec))
        Ph, Pmh = _spd_power(P, 0.5), _spd_power(P, -0.5)
        A_diag, A_o, B = Ph @ A_diag @ Pmh, Ph @ A_o @ Pmh, Ph @ B
    return LipschitzConstants(float(np.linalg.norm(A_diag, 2)),
                              float(np.linalg.norm(A_o, 2)),
                              float(np.linalg.norm(B, 2)), norm)


def decay_rate(spec):
    """``lambda = min_i lambda_min(P_i^{-1/2} Qhat_i P_i^{-1/2})``.

    The rate in ``z^T Qhat z >= lambda ||z||_P^2``; it is the denominator of
    the lower bound of condition (11) and ``lambda/10`` is the first term of
    ``c`` in Theorem 1.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(decay_rate(spec), 12)     # min(10 / 2.5, 4 / 2)
    2.0
    """
    spec = _spec(spec)
    P, Qh = lyapunov_matrices(spec), q_hat(spec)
    return float(min(scipy.linalg.eigh(Qh[i], P[i], eigvals_only=True)[0]
                     for i in range(spec.n_agents)))


@dataclass(frozen=True)
class ConstantC:
    """``c`` of Theorem 1 and its two terms."""

    value: float
    decay_term: float
    coupling_term: float


def constant_c(spec):
    """Constant ``c`` of Theorem 1, condition (11).

    ``c = 1/(10 lambda_max(Qhat^{-1/2} P Qhat^{-1/2}))
    + lambda_max^{1/2}(P^{-1/2} A_o^T P A_o P^{-1/2})``.

    Evaluated literally on the full
    ``blkdiag`` matrices; the first term equals ``decay_rate(spec)/10`` and
    the second is the induced P-norm ``||A_o||_P``.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(constant_c(spec).value, 5)     # 0.2 + 0.5 sqrt(2.5/2)
    0.75902
    """
    spec = _spec(spec)
    P = block_diag(lyapunov_matrices(spec))
    Qh = block_diag(q_hat(spec))
    Qmh = _spd_power(Qh, -0.5)
    Pmh = _spd_power(P, -0.5)
    first = 1.0 / (10.0 * np.linalg.eigvalsh(_sym(Qmh @ P @ Qmh))[-1])
    A_o = spec.A_o
    second = math.sqrt(max(0.0, np.linalg.eigvalsh(
        _sym(Pmh @ A_o.T @ P @ A_o @ Pmh))[-1]))
    return ConstantC(float(first + second), float(first), float(second))


def gamma_k(spec, gamma):
    """``gamma_K = gamma lambda_max^{1/2}(P^{-1/2} K^T K P^{-1/2})`` (Theorem 1).

    Parameters
    ----------
    spec : CoupledLinearSpec
    gamma : float
        Normalised input Lipschitz constant of Assumption 5.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(gamma_k(spec, 1.0), 4)     # max(3/sqrt(2.5), 1/sqrt(2))
    1.8974
    """
    spec = _spec(spec)
    gamma = _positive_float(gamma, "gamma")
    P = block_diag(lyapunov_matrices(spec))
    Pmh = _spd_power(P, -0.5)
    K = spec.K_full
    lam = np.linalg.eigvalsh(_sym(Pmh @ K.T @ K @ Pmh))[-1]
    return float(gamma * math.sqrt(max(0.0, lam)))


# --------------------------------------------------------------------------- #
# parametric conditions (11)-(13), constants (8)-(10)
# --------------------------------------------------------------------------- #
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


def largest_delta_upper(R, gamma_k):
    """Largest ``delta`` with ``delta exp(delta (1 + gamma_K)) <= R`` (upper side of (11)).

    ``delta = W(R (1 + gamma_K)) / (1 + gamma_K)`` with ``W`` the principal
    Lambert function.

    Examples
    --------
    >>> d = largest_delta_upper(0.1, 1.0)
    >>> round(d * math.exp(2 * d), 12)
    0.1
    """
    R = _positive_float(R, "R")
    if isinstance(gamma_k, bool) or not isinstance(gamma_k, numbers.Real) \
            or not (gamma_k >= 0.0):
        raise ValueError(f"gamma_k must be a real number >= 0, got {gamma_k!r}")
    k = 1.0 + float(gamma_k)
    return float(scipy.special.lambertw(R * k).real / k)


def condition11(decay_rate, c, gamma_k, q, r, delta, n_agents):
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
    lam = _positive_float(decay_rate, "decay_rate")
    c = _positive_float(c, "c")
    q = _positive_int(q, "q")
    r = _positive_int(r, "r")
    delta = _positive_float(delta, "delta")
    n_agents = _positive_int(n_agents, "n_agents")
    lower = math.log((q + 1) ** 2 / q**2) / lam
    upper_lhs = delta * math.exp(delta * (1.0 + gamma_k))
    R = (r / (r + 1)) / (c * (q + 1) * math.sqrt(n_agents))
    dmax = largest_delta_upper(R, gamma_k)
    return Condition11(lower, upper_lhs, R, dmax, lower <= delta,
                       upper_lhs <= R, lower <= dmax,
                       lower <= delta and upper_lhs <= R)


@dataclass(frozen=True)
class Condition12:
    """Condition (12): ``lhs = beta 2T(r+1) exp[T + delta(1+beta+gamma_K)] <= 1``."""

    lhs: float
    holds: bool


def condition12(beta, gamma_k, T, delta, r):
    """Condition (12): ``beta 2T(r+1) exp[T + delta(1 + beta + gamma_K)] <= 1`` (Theorem 1).

    Examples
    --------
    >>> round(condition12(0.025, 0.6809, 1.0, 0.025, 6).lhs, 4)
    0.9929
    """
    beta = _positive_float(beta, "beta")
    T = _positive_float(T, "T")
    delta = _positive_float(delta, "delta")
    r = _positive_int(r, "r")
    if delta > T:
        raise ValueError(f"delta must satisfy delta <= T={T}, got {delta}")
    lhs = beta * 2.0 * T * (r + 1) * math.exp(T + delta * (1.0 + beta + gamma_k))
    return Condition12(lhs, lhs <= 1.0)


@dataclass(frozen=True)
class Condition13:
    """Condition (13): ``T >= 8 delta`` and ``(q+1) >= 2 (T - delta)/delta``."""

    T: float
    eight_delta: float
    q_plus_1: int
    q_bound: float
    holds: bool


def condition13(T, delta, q):
    """Condition (13) of Theorem 2: ``T >= 8 delta`` and ``q + 1 >= 2(T - delta)/delta``.

    Examples
    --------
    >>> r = condition13(1.0, 0.025, 90)
    >>> r.eight_delta, round(r.q_bound, 6), r.holds
    (0.2, 78.0, True)
    """
    T = _positive_float(T, "T")
    delta = _positive_float(delta, "delta")
    q = _positive_int(q, "q")
    if delta > T:
        raise ValueError(f"delta must satisfy delta <= T={T}, got {delta}")
    qb = 2.0 * (T - delta) / delta
    return Condition13(T, 8.0 * delta, q + 1, qb, T >= 8.0 * delta and q + 1 >= qb)


def constraint_constants(delta, epsilon, T, q, n_agents):
    """Constants of constraints (9) and (10) of Problem 1.

    ``a = [delta epsilon / (8 T sqrt(N_a))]^2``,
    ``b = [epsilon / (2 (q+1) N_a)]^2``.

    Examples
    --------
    >>> a, b = constraint_constants(0.025, 0.2, 1.0, 90, 3)
    >>> f"{a:.3e} {b:.3e}"
    '1.302e-07 1.342e-07'
    """
    delta = _positive_float(delta, "delta")
    epsilon = _positive_float(epsilon, "epsilon")
    T = _positive_float(T, "T")
    q = _positive_int(q, "q")
    n_agents = _positive_int(n_agents, "n_agents")
    a = (delta * epsilon / (8.0 * T * math.sqrt(n_agents))) ** 2
    b = (epsilon / (2.0 * (q + 1) * n_agents)) ** 2
    return a, b


def terminal_radius(epsilon, n_agents, fraction=0.5):
    """Radius ``fraction * epsilon / sqrt(N_a)`` of ``Omega_i(fraction * epsilon)``, eq. (8).

    The terminal constraint of Problem 1 is ``Omega_i(epsilon/2)``
    (``fraction=0.5``): ``||z_i||_{P_i} <= epsilon / (2 sqrt(N_a))``.

    Examples
    --------
    >>> round(terminal_radius(0.2, 3), 5)
    0.05774
    """
    epsilon = _positive_float(epsilon, "epsilon")
    n_agents = _positive_int(n_agents, "n_agents")
    fraction = _positive_float(fraction, "fraction")
    return fraction * epsilon / math.sqrt(n_agents)


def time_scaled(spec, factor):
    """The spec in the time ``sigma = factor * t``.

    ``dz/dsigma = f(z, u)/factor``, so ``A``, ``B`` and the cost weights
    ``Q``, ``R`` (``dt = dsigma/factor``) are divided by ``factor``; ``K`` is
    unchanged and so is every ``P_i`` (both Lyapunov readings are
    homogeneous in ``(A_d, Qhat)``).  With ``factor = alpha_hat`` the scaled
    linear part has ``alpha_hat = 1`` (the normalised form of Assumption 5)
    and horizon and update period become ``factor*T`` and ``factor*delta``.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(decay_rate(time_scaled(spec, 4.0)), 12)
    0.5
    """
    spec = _spec(spec)
    factor = _positive_float(factor, "factor")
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


def evaluate_conditions(spec, design, time_scaling="paper",
                        lipschitz_norm="euclidean", beta=None, gamma=None):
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
    spec = _spec(spec)
    if not isinstance(design, DesignParameters):
        raise TypeError(
            f"design must be a DesignParameters, got {type(design).__name__}")
    _choice(time_scaling, "time_scaling", _TIME_SCALINGS)
    lip = lipschitz_constants(spec, lipschitz_norm)
    if time_scaling == "paper":
        working, T, delta = spec, 1.0, design.delta / design.T
    else:
        factor = lip.alpha_hat
        working = time_scaled(spec, factor)
        T, delta = factor * design.T, factor * design.delta
    wlip = lipschitz_constants(working, lipschitz_norm)
    beta = wlip.beta if beta is None else _positive_float(beta, "beta")
    gamma = wlip.gamma if gamma is None else _positive_float(gamma, "gamma")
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


# --------------------------------------------------------------------------- #
# Lemma 1
# --------------------------------------------------------------------------- #
def input_bound(spec, epsilon):
    """``max_{z in Omega_eps} |(K_i z_i)_k| = eps sqrt((K_i P_i^{-1} K_i^T)_kk)`` (Lemma 1).

    ``Omega_eps = {||z||_P <= eps}``; the maximum is attained with all other
    agents at zero.  Returns shape (N, m).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> input_bound(spec, 1.0).round(4)     # 3/sqrt(2.5), 1/sqrt(2)
    array([[1.8974],
           [0.7071]])
    """
    spec = _spec(spec)
    epsilon = _positive_float(epsilon, "epsilon")
    P = lyapunov_matrices(spec)
    Kt = np.swapaxes(spec.K, 1, 2)
    G = spec.K @ np.linalg.solve(P, Kt)
    return epsilon * np.sqrt(np.diagonal(G, axis1=1, axis2=2))


def largest_epsilon_input(spec, u_max=1.0):
    """Largest ``eps`` with ``K z in U = {|u_ik| <= u_max}`` on ``Omega_eps`` (Lemma 1).

    Closed form ``u_max / max_{i,k} sqrt((K_i P_i^{-1} K_i^T)_kk)``.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(largest_epsilon_input(spec), 4)    # sqrt(2.5)/3
    0.527
    """
    u_max = _positive_float(u_max, "u_max")
    return float(u_max / np.max(input_bound(spec, 1.0)))


@dataclass(frozen=True)
class Lemma1Input:
    """Lemma 1, input part: ``K z in U`` on ``Omega_eps``."""

    epsilon: float
    max_abs_u: np.ndarray
    u_max: float
    epsilon_max: float
    holds: bool


def lemma1_input(spec, epsilon, u_max=1.0):
    """Lemma 1 (input constraint): is ``K z in U^{N_a}`` for all ``z in Omega_eps``?

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> lemma1_input(spec, 0.5).holds, lemma1_input(spec, 0.6).holds
    (True, False)
    """
    u_max = _positive_float(u_max, "u_max")
    bound = input_bound(spec, epsilon)
    return Lemma1Input(float(epsilon), bound, u_max,
                       largest_epsilon_input(spec, u_max),
                       bool(np.all(bound <= u_max)))


@dataclass(frozen=True)
class SupEstimate:
    """Supremum of a function over ``Omega_eps``, by sampling and optimisation.

    Attributes
    ----------
    value : float
        ``max(sampled, optimised)``, the reported estimate (a lower bound on
        the true supremum, cross-checked by two methods).
    sampled : float
        Best of the random samples (half on the boundary, half in the ball).
    optimised : float
        Best of the local maximisations (L-BFGS-B) started from the best
        samples.
    argmax : ndarray
        Point attaining ``value``.
    """

    value: float
    sampled: float
    optimised: float
    argmax: np.ndarray


def _closed_loop_eval(closed_loop, Z):
    out = np.asarray(closed_loop(Z), dtype=float)
    if out.shape != Z.shape:
        raise ValueError(
            f"closed_loop must map points of shape (npoints, dim) = {Z.shape} "
            f"to the same shape, got {out.shape}")
    return out


def _sup_on_ellipsoid(func, P, epsilon, n_samples, n_starts, seed):
    """Maximise ``func`` (vectorised, points as rows) over ``{z^T P z <= eps^2}``.

    Points are ``z = eps L^{-T} s y/|y|`` with ``P = L L^T``, ``s`` in
    ``[1e-6, 1]``.
    """
    n_samples = _positive_int(n_samples, "n_samples")
    n_starts = _positive_int(n_starts, "n_starts")
    d = P.shape[0]
    L = np.linalg.cholesky(P)
    M = epsilon * np.linalg.inv(L).T            # z = M w, ||z||_P = eps |w|
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n_samples, d))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    s = np.ones(n_samples)
    half = n_samples // 2
    s[half:] = rng.uniform(1e-6, 1.0, n_samples - half) ** (1.0 / d)
    params = np.column_stack([y, s])

    def points(p):
        yy = p[:, :d]
        ss = np.clip(p[:, d], 1e-6, 1.0)
        w = ss[:, None] * yy / np.linalg.norm(yy, axis=1, keepdims=True)
        return w @ M.T

    vals = func(points(params))
    k_best = int(np.argmax(vals))
    sampled = float(vals[k_best])
    best_val, best_p = sampled, params[k_best]
    optimised = -np.inf
    starts = params[np.argsort(vals)[::-1][:n_starts]]
    eye = np.eye(d + 1)

    def fun_grad(p):
        h = 1e-6 * np.maximum(1.0, np.abs(p))
        batch = np.vstack([p, p + h * eye, p - h * eye])
        v = -func(points(batch))
        return v[0], (v[1:d + 2] - v[d + 2:]) / (2.0 * h)

    bounds = [(None, None)] * d + [(1e-6, 1.0)]
    for p0 in starts:
        res = scipy.optimize.minimize(fun_grad, p0, jac=True,
                                      method="L-BFGS-B", bounds=bounds,
                                      options={"maxiter": 200})
        val = float(func(points(res.x[None, :]))[0])
        optimised = max(optimised, val)
        if val > best_val:
            best_val, best_p = val, res.x
    return SupEstimate(best_val, sampled, float(optimised),
                       points(best_p[None, :])[0])


def _full_P_Qhat(spec):
    return block_diag(lyapunov_matrices(spec)), block_diag(q_hat(spec))


def remainder_ratio(spec, closed_loop, epsilon, n_samples=4000, n_starts=4,
                    seed=0):
    """``sup_{0 < ||z||_P <= eps} ||g(z) - A_c z||_P / ||z||_P`` (Lemma 1).

    ``g(z) = f(z, s K z)`` is the nonlinear closed loop, ``A_c z`` its
    linearisation; the ratio is the relative size of the remainder.

    Parameters
    ----------
    spec : CoupledLinearSpec
    closed_loop : callable
        ``g(z)``, vectorised over points (rows).
    epsilon : float
    n_samples, n_starts : int
        Random samples, and local maximisations started from the best ones.
    seed : int
        Seed of the local ``numpy.random.Generator``.

    Returns
    -------
    SupEstimate

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> g = lambda z: z @ spec.A_c.T + np.column_stack([z[:, 0]**2, 0*z[:, 0]])
    >>> round(remainder_ratio(spec, g, 0.1).value, 6)   # eps / sqrt(2.5)
    0.063246
    """
    spec = _spec(spec)
    epsilon = _positive_float(epsilon, "epsilon")
    if not callable(closed_loop):
        raise TypeError(f"closed_loop must be callable, got {closed_loop!r}")
    P, _ = _full_P_Qhat(spec)
    A_c = spec.A_c

    def ratio(Z):
        E = _closed_loop_eval(closed_loop, Z) - Z @ A_c.T
        return np.sqrt(np.einsum("ki,ij,kj->k", E, P, E)
                       / np.einsum("ki,ij,kj->k", Z, P, Z))

    return _sup_on_ellipsoid(ratio, P, epsilon, n_samples, n_starts, seed)


def lyapunov_rate(spec, closed_loop, epsilon, decay=0.3, n_samples=4000,
                  n_starts=4, seed=0):
    """``sup_{0 < ||z||_P <= eps} [d/dt ||z||_P^2 + decay z^T Qhat z] / ||z||_P^2`` (Lemma 1).

    ``d/dt ||z||_P^2 = 2 z^T P g(z)`` along the nonlinear closed loop
    ``g(z) = f(z, s K z)``.  A value ``<= 0`` means
    ``d/dt ||z||_P^2 <= -decay z^T Qhat z`` on ``Omega_eps`` (the direct
    test; see :func:`lemma1_invariance`).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> g = lambda z: z @ spec.A_c.T
    >>> round(lyapunov_rate(spec, g, 1.0, decay=0.0).value, 4)  # -mu_c
    -1.8544
    """
    spec = _spec(spec)
    epsilon = _positive_float(epsilon, "epsilon")
    if isinstance(decay, bool) or not isinstance(decay, numbers.Real) \
            or not (decay >= 0.0):
        raise ValueError(f"decay must be a real number >= 0, got {decay!r}")
    if not callable(closed_loop):
        raise TypeError(f"closed_loop must be callable, got {closed_loop!r}")
    P, Qh = _full_P_Qhat(spec)

    def rate(Z):
        G = _closed_loop_eval(closed_loop, Z)
        num = 2.0 * np.einsum("ki,ij,kj->k", Z, P, G) \
            + decay * np.einsum("ki,ij,kj->k", Z, Qh, Z)
        return num / np.einsum("ki,ij,kj->k", Z, P, Z)

    return _sup_on_ellipsoid(rate, P, epsilon, n_samples, n_starts, seed)


@dataclass(frozen=True)
class Lemma1Invariance:
    """Lemma 1 (positive invariance of ``Omega_eps`` for the nonlinear closed loop).

    Attributes
    ----------
    epsilon : float
    remainder : SupEstimate
        ``rho = sup ||g(z) - A_c z||_P / ||z||_P`` over ``Omega_eps``.
    remainder_bound : float
        ``margin * lambda``.
    remainder_holds : bool
        ``rho <= margin * lambda`` (the remainder test).
    mu_c : float
        ``lambda_min(P^{-1/2} (-(P A_c + A_c^T P)) P^{-1/2})``: the linear
        decay rate of ``||z||_P^2`` (``>= lambda/2`` under Assumption 3).
    guaranteed_rate : float
        ``mu_c - 2 rho``; ``d/dt ||z||_P^2 <= -guaranteed_rate ||z||_P^2`` on
        ``Omega_eps``, so ``> 0`` proves invariance and attraction.
    rate : SupEstimate
        Direct test, :func:`lyapunov_rate` with ``decay``.
    rate_holds : bool
        ``rate.value <= 0``.
    decay : float
    holds : bool
        ``remainder_holds`` (the test the paper's constant ``c`` presumes).
    """

    epsilon: float
    remainder: SupEstimate
    remainder_bound: float
    remainder_holds: bool
    mu_c: float
    guaranteed_rate: float
    rate: SupEstimate
    rate_holds: bool
    decay: float
    holds: bool


def _mu_c(spec):
    P, _ = _full_P_Qhat(spec)
    A_c = spec.A_c
    Pmh = _spd_power(P, -0.5)
    return float(np.linalg.eigvalsh(
        _sym(-Pmh @ (P @ A_c + A_c.T @ P) @ Pmh))[0])


def lemma1_invariance(spec, closed_loop, epsilon, margin=0.1, decay=0.3,
                      n_samples=4000, n_starts=4, seed=0):
    r"""Lemma 1: is ``Omega_eps`` positively invariant for the nonlinear closed loop?

    Write ``g(z) = f(z, s K z) = A_c z + phi(z)`` and
    ``rho(eps) = sup_{0<||z||_P<=eps} ||phi(z)||_P / ||z||_P``.  Along
    ``g``, with Cauchy-Schwarz in the P inner product,

    ``d/dt ||z||_P^2 = z^T (P A_c + A_c^T P) z + 2 <z, phi(z)>_P``
    ``<= -z^T Qhat z + z^T (P A_o + A_o^T P) z + 2 rho ||z||_P^2``.

    Under Assumption 3 (``P A_o + A_o^T P <= Qhat/2``) and
    ``||z||_P^2 <= z^T Qhat z / lambda``,

    ``d/dt ||z||_P^2 <= -(1/2 - 2 rho/lambda) z^T Qhat z``.

    **Remainder test** (``holds``): ``rho(eps) <= margin * lambda``.  With the
    default ``margin = 1/10`` (the ``lambda/10`` term of ``c`` in Theorem 1)
    it gives ``d/dt ||z||_P^2 <= -(3/10) z^T Qhat z < 0`` on
    ``Omega_eps \ {0}``: ``Omega_eps`` is positively invariant and a region
    of attraction (any ``margin < 1/4`` gives invariance).  Without
    Assumption 3, ``d/dt ||z||_P^2 <= -(mu_c - 2 rho) ||z||_P^2``, reported as
    ``guaranteed_rate``.

    **Direct test** (``rate_holds``): ``sup [2 z^T P g(z) + decay z^T Qhat
    z] / ||z||_P^2 <= 0``, i.e. ``d/dt ||z||_P^2 <= -decay z^T Qhat z`` on
    ``Omega_eps`` without Cauchy-Schwarz.  With ``decay = 1/2 - 2 margin``
    (0.3 by default) the remainder test implies the direct test.

    Both suprema are estimated by sampling cross-checked with L-BFGS-B
    from several starts (:class:`SupEstimate`).  The function must be
    vectorised over points: ``closed_loop(Z)`` with ``Z`` of shape
    ``(npoints, N_a n)``.

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> g = lambda z: z @ spec.A_c.T + np.column_stack([z[:, 0]**2, 0*z[:, 0]])
    >>> lemma1_invariance(spec, g, 0.3).holds     # rho = 0.3/sqrt(2.5) <= 0.2
    True
    """
    spec = _spec(spec)
    margin = _positive_float(margin, "margin")
    lam = decay_rate(spec)
    rem = remainder_ratio(spec, closed_loop, epsilon, n_samples, n_starts, seed)
    rate = lyapunov_rate(spec, closed_loop, epsilon, decay, n_samples,
                         n_starts, seed)
    mu = _mu_c(spec)
    bound = margin * lam
    return Lemma1Invariance(float(epsilon), rem, bound, rem.value <= bound, mu,
                            mu - 2.0 * rem.value, rate, rate.value <= 0.0,
                            float(decay), rem.value <= bound)


def largest_epsilon_invariant(spec, closed_loop, test="remainder", margin=0.1,
                              decay=0.3, epsilon_hi=None, tol=1e-4,
                              n_samples=2000, n_starts=3, seed=0):
    """Largest ``eps`` passing a Lemma 1 invariance test, by bisection.

    Parameters
    ----------
    spec : CoupledLinearSpec
    closed_loop : callable
        Nonlinear closed loop ``g(z) = f(z, s K z)``, vectorised over rows.
    test : {"remainder", "rate"}
        ``"remainder"``: ``rho(eps) <= margin * lambda``; ``"rate"``: the
        direct test with ``decay`` (see :func:`lemma1_invariance`).
    margin, decay : float
    epsilon_hi : float, optional
        Upper end of the search; by default doubled from 1 until the test
        fails (at most 2**40, which is returned if it never fails).
    tol : float
        Absolute tolerance of the bisection on ``eps``.
    n_samples, n_starts, seed
        Passed to the supremum estimates at each step.

    Returns
    -------
    float
        Largest passing ``eps`` found (0.0 if even ``tol`` fails).

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> g = lambda z: z @ spec.A_c.T + np.column_stack([z[:, 0]**2, 0*z[:, 0]])
    >>> round(largest_epsilon_invariant(spec, g, tol=1e-6), 4)  # 0.2 sqrt(2.5)
    0.3162
    """
    spec = _spec(spec)
    _choice(test, "test", ("remainder", "rate"))
    tol = _positive_float(tol, "tol")
    margin = _positive_float(margin, "margin")
    lam = decay_rate(spec)

    def passes(eps):
        if test == "remainder":
            v = remainder_ratio(spec, closed_loop, eps, n_samples, n_starts,
                                seed).value
            return v <= margin * lam
        return lyapunov_rate(spec, closed_loop, eps, decay, n_samples,
                             n_starts, seed).value <= 0.0

    lo = 0.0
    if epsilon_hi is None:
        hi = 1.0
        for _ in range(40):
            if not passes(hi):
                break
            lo, hi = hi, 2.0 * hi
        else:
            return lo
    else:
        hi = _positive_float(epsilon_hi, "epsilon_hi")
        if passes(hi):
            return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if passes(mid):
            lo = mid
        else:
            hi = mid
    return lo
