"""Agent-block helpers and small symmetric linear algebra for :mod:`ntgpy.theory`.

The stacked state is agent-major, ``z = (z_1, ..., z_Na)``, so an
``(N n, N n)`` matrix has ``n x n`` blocks ``M_ij`` (agent ``i`` reads agent
``j``).

Examples
--------
>>> import numpy as np
>>> block_diagonal_part(np.arange(16.0).reshape(4, 4), 2)
array([[ 0.,  1.,  0.,  0.],
       [ 4.,  5.,  0.,  0.],
       [ 0.,  0., 10., 11.],
       [ 0.,  0., 14., 15.]])
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .validation import as_float_array, as_positive_int

__all__ = [
    "block_diag",
    "block_diagonal_part",
    "eigenvalues_by_real_part",
    "split_blocks",
    "spd_power",
    "symmetric_part",
]


def block_diag(blocks: ArrayLike) -> np.ndarray:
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
    blocks = as_float_array(blocks, "blocks")
    if blocks.ndim != 3:
        raise ValueError(
            f"blocks must be a 3-D stack (N, p, q), got shape {blocks.shape}")
    return scipy.linalg.block_diag(*blocks)


def split_blocks(M: ArrayLike, n_agents: int) -> np.ndarray:
    """Blocks ``M_ij`` of an ``(N n, N n)`` matrix, as an array ``(N, N, n, n)``.

    Examples
    --------
    >>> import numpy as np
    >>> split_blocks(np.arange(16.0).reshape(4, 4), 2)[1, 0]
    array([[ 8.,  9.],
           [12., 13.]])
    """
    M = as_float_array(M, "M")
    n_agents = as_positive_int(n_agents, "n_agents")
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] % n_agents:
        raise ValueError(
            f"M must be square with size divisible by n_agents={n_agents}, "
            f"got shape {M.shape}")
    n = M.shape[0] // n_agents
    return M.reshape(n_agents, n, n_agents, n).transpose(0, 2, 1, 3).copy()


def block_diagonal_part(M: np.ndarray, n_agents: int) -> np.ndarray:
    """``blkdiag(M_11, ..., M_NN)``: ``M`` with its off-diagonal agent blocks zeroed.

    ``M`` is square of size ``N n`` (checked by the caller); see the module example.
    """
    n = M.shape[0] // n_agents
    mask = block_diag(np.ones((n_agents, n, n))).astype(bool)
    return np.where(mask, M, 0.0)


def symmetric_part(M: np.ndarray) -> np.ndarray:
    """``(M + M^T) / 2``.

    Examples
    --------
    >>> symmetric_part(np.array([[1.0, 2.0], [0.0, 1.0]]))
    array([[1., 1.],
           [1., 1.]])
    """
    return 0.5 * (M + M.T)


def spd_power(M: np.ndarray, power: float) -> np.ndarray:
    """``M**power`` for a symmetric positive-definite ``M`` (by ``eigh``).

    Examples
    --------
    >>> spd_power(np.diag([4.0, 9.0]), -0.5)
    array([[0.5       , 0.        ],
           [0.        , 0.33333333]])
    """
    w, V = np.linalg.eigh(symmetric_part(M))
    return (V * w**power) @ V.T


def eigenvalues_by_real_part(values: ArrayLike) -> np.ndarray:
    """Complex eigenvalues sorted by decreasing real part, then decreasing imaginary part.

    Examples
    --------
    >>> eigenvalues_by_real_part([-1.0, 2.0, 1j])
    array([ 2.+0.j,  0.+1.j, -1.+0.j])
    """
    values = np.asarray(values, dtype=complex)
    order = np.lexsort((-values.imag, -values.real))
    return values[order]
