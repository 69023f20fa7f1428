"""Argument checks shared by the :mod:`ntgpy.theory` modules.

Each check returns the converted value or raises ``TypeError``/``ValueError``
naming the argument, the value received and what was expected.

Examples
--------
>>> as_positive_int(3, "q")
3
>>> per_agent_stack([[1.0]], "Q", 2, (1, 1)).shape
(2, 1, 1)
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "FEEDBACK_SIGNS",
    "LYAPUNOV_READINGS",
    "as_float_array",
    "as_nonnegative_float",
    "as_positive_float",
    "as_positive_int",
    "check_choice",
    "check_symmetric_positive_definite",
    "per_agent_stack",
    "readonly_copy",
]

FEEDBACK_SIGNS = (-1, 1)
"""Allowed ``feedback_sign`` values (``u_i = feedback_sign * K_i z_i``)."""

LYAPUNOV_READINGS = ("paper", "transposed")
"""Allowed ``lyapunov`` readings of the Lyapunov equation of Section III."""


def as_float_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a finite float array; TypeError/ValueError naming ``name``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name} must be a real numeric array, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr!r}")
    return arr


def readonly_copy(arr: ArrayLike) -> np.ndarray:
    """A read-only float copy of ``arr`` (for frozen dataclasses)."""
    arr = np.array(arr, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


def as_positive_int(value: Any, name: str) -> int:
    """``value`` as a positive ``int`` (``bool`` is rejected)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(
            f"{name} must be a positive integer, got {value!r} "
            f"of type {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def as_positive_float(value: Any, name: str) -> float:
    """``value`` as a positive finite ``float`` (``bool`` is rejected)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(
            f"{name} must be a positive real number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(
            f"{name} must be a positive finite number, got {value!r}")
    return value


def as_nonnegative_float(value: Any, name: str) -> float:
    """``value`` as a real ``float >= 0`` (``bool`` is rejected)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not (float(value) >= 0.0):
        raise ValueError(f"{name} must be a real number >= 0, got {value!r}")
    return float(value)


def check_choice(value: Any, name: str, options: Sequence) -> Any:
    """``value`` if it is one of ``options``, else ValueError."""
    if value not in options:
        raise ValueError(f"{name} must be one of {options!r}, got {value!r}")
    return value


def per_agent_stack(value: ArrayLike, name: str, n_agents: int,
                    shape: tuple[int, int]) -> np.ndarray:
    """Per-agent stack of blocks of ``shape``; a single block is broadcast.

    A 2-D input (one block) is used for every agent; a 3-D input must have
    ``n_agents`` blocks; a scalar is accepted for ``1 x 1`` blocks.
    """
    arr = as_float_array(value, name)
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


def check_symmetric_positive_definite(blocks: np.ndarray, name: str) -> None:
    """Raise ValueError unless every block ``blocks[i]`` is symmetric positive definite."""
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
