r"""Lemma 1: the level set ``Omega_eps = {||z||_P <= eps}`` of the terminal controllers.

Two parts: the input constraint (``K z in U`` on ``Omega_eps``, closed form,
:func:`lemma1_input`) and positive invariance of ``Omega_eps`` for the
nonlinear closed loop ``g(z) = f(z, s K z)`` (:func:`lemma1_invariance`,
suprema estimated by sampling cross-checked with L-BFGS-B).

Functions that take the closed loop expect a callable ``g(z) -> zdot``
vectorised over points: ``z`` has shape ``(npoints, N_a n)`` and the result
the same shape.

Examples
--------
>>> from ntgpy.theory import CoupledLinearSpec
>>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
>>> round(largest_epsilon_input(spec), 4)    # sqrt(2.5)/3
0.527
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from .blocks import block_diag
from .lyapunov import (closed_loop_decay_rate, decay_rate, lyapunov_matrices,
                       q_hat)
from .specification import CoupledLinearSpec, require_spec
from .validation import (as_nonnegative_float, as_positive_float,
                         as_positive_int, check_choice)

__all__ = [
    "Lemma1Input",
    "Lemma1Invariance",
    "SupEstimate",
    "input_bound",
    "largest_epsilon_input",
    "largest_epsilon_invariant",
    "lemma1_input",
    "lemma1_invariance",
    "lyapunov_rate",
    "remainder_ratio",
]

ClosedLoop = Callable[[np.ndarray], np.ndarray]


def input_bound(spec: CoupledLinearSpec, epsilon: float) -> np.ndarray:
    """``max_{z in Omega_eps} |(K_i z_i)_k| = eps sqrt((K_i P_i^{-1} K_i^T)_kk)`` (Lemma 1).

    ``Omega_eps = {||z||_P <= eps}``; the maximum is attained with all other
    agents at zero.  Returns shape (N, m).

    Parameters
    ----------
    spec : CoupledLinearSpec
    epsilon : float

    Returns
    -------
    ndarray, shape (N, m)

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> input_bound(spec, 1.0).round(4)     # 3/sqrt(2.5), 1/sqrt(2)
    array([[1.8974],
           [0.7071]])
    """
    spec = require_spec(spec)
    epsilon = as_positive_float(epsilon, "epsilon")
    P = lyapunov_matrices(spec)
    Kt = np.swapaxes(spec.K, 1, 2)
    G = spec.K @ np.linalg.solve(P, Kt)
    return epsilon * np.sqrt(np.diagonal(G, axis1=1, axis2=2))


def largest_epsilon_input(spec: CoupledLinearSpec, u_max: float = 1.0) -> float:
    """Largest ``eps`` with ``K z in U = {|u_ik| <= u_max}`` on ``Omega_eps`` (Lemma 1).

    Closed form ``u_max / max_{i,k} sqrt((K_i P_i^{-1} K_i^T)_kk)``.

    Parameters
    ----------
    spec : CoupledLinearSpec
    u_max : float, default 1.0

    Returns
    -------
    float

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> round(largest_epsilon_input(spec), 4)    # sqrt(2.5)/3
    0.527
    """
    u_max = as_positive_float(u_max, "u_max")
    return float(u_max / np.max(input_bound(spec, 1.0)))


@dataclass(frozen=True)
class Lemma1Input:
    """Lemma 1, input part: ``K z in U`` on ``Omega_eps``.

    Attributes
    ----------
    epsilon : float
    max_abs_u : ndarray, shape (N, m)
        ``max_{z in Omega_eps} |(K_i z_i)_k|`` (:func:`input_bound`).
    u_max : float
    epsilon_max : float
        Largest ``eps`` with ``K z in U`` (:func:`largest_epsilon_input`).
    holds : bool
        ``max_abs_u <= u_max`` everywhere.
    """

    epsilon: float
    max_abs_u: np.ndarray
    u_max: float
    epsilon_max: float
    holds: bool


def lemma1_input(spec: CoupledLinearSpec, epsilon: float,
                 u_max: float = 1.0) -> Lemma1Input:
    """Lemma 1 (input constraint): is ``K z in U^{N_a}`` for all ``z in Omega_eps``?

    Parameters
    ----------
    spec : CoupledLinearSpec
    epsilon, u_max : float

    Returns
    -------
    Lemma1Input

    Examples
    --------
    >>> spec = CoupledLinearSpec(A=[[1.0, 0.5], [0.0, 0.0]], B=[[1.0]],
    ...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=1.0, n_agents=2)
    >>> lemma1_input(spec, 0.5).holds, lemma1_input(spec, 0.6).holds
    (True, False)
    """
    u_max = as_positive_float(u_max, "u_max")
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


def _closed_loop_eval(closed_loop: Callable, Z: np.ndarray) -> np.ndarray:
    out = np.asarray(closed_loop(Z), dtype=float)
    if out.shape != Z.shape:
        raise ValueError(
            f"closed_loop must map points of shape (npoints, dim) = {Z.shape} "
            f"to the same shape, got {out.shape}")
    return out


def _sup_on_ellipsoid(func: Callable, P: np.ndarray, epsilon: float, n_samples: int,
                      n_starts: int, seed: int | None) -> SupEstimate:
    """Maximise ``func`` (vectorised, points as rows) over ``{z^T P z <= eps^2}``.

    Points are ``z = eps L^{-T} s y/|y|`` with ``P = L L^T``, ``s`` in
    ``[1e-6, 1]``.
    """
    n_samples = as_positive_int(n_samples, "n_samples")
    n_starts = as_positive_int(n_starts, "n_starts")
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

    def points(p: np.ndarray) -> np.ndarray:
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

    def fun_grad(p: np.ndarray) -> tuple[float, np.ndarray]:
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


def remainder_ratio(spec: CoupledLinearSpec, closed_loop: ClosedLoop,
                    epsilon: float, n_samples: int = 4000, n_starts: int = 4,
                    seed: int = 0) -> SupEstimate:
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
    spec = require_spec(spec)
    epsilon = as_positive_float(epsilon, "epsilon")
    if not callable(closed_loop):
        raise TypeError(f"closed_loop must be callable, got {closed_loop!r}")
    P = block_diag(lyapunov_matrices(spec))
    A_c = spec.A_c

    def ratio(Z: np.ndarray) -> np.ndarray:
        E = _closed_loop_eval(closed_loop, Z) - Z @ A_c.T
        return np.sqrt(np.einsum("ki,ij,kj->k", E, P, E)
                       / np.einsum("ki,ij,kj->k", Z, P, Z))

    return _sup_on_ellipsoid(ratio, P, epsilon, n_samples, n_starts, seed)


def lyapunov_rate(spec: CoupledLinearSpec, closed_loop: ClosedLoop,
                  epsilon: float, decay: float = 0.3, n_samples: int = 4000,
                  n_starts: int = 4, seed: int = 0) -> SupEstimate:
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
    spec = require_spec(spec)
    epsilon = as_positive_float(epsilon, "epsilon")
    decay = as_nonnegative_float(decay, "decay")
    if not callable(closed_loop):
        raise TypeError(f"closed_loop must be callable, got {closed_loop!r}")
    P, Qh = block_diag(lyapunov_matrices(spec)), block_diag(q_hat(spec))

    def rate(Z: np.ndarray) -> np.ndarray:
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
        :func:`~ntgpy.theory.lyapunov.closed_loop_decay_rate`,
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


def lemma1_invariance(spec: CoupledLinearSpec, closed_loop: ClosedLoop,
                      epsilon: float, margin: float = 0.1, decay: float = 0.3,
                      n_samples: int = 4000, n_starts: int = 4,
                      seed: int = 0) -> Lemma1Invariance:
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
    spec = require_spec(spec)
    margin = as_positive_float(margin, "margin")
    lam = decay_rate(spec)
    rem = remainder_ratio(spec, closed_loop, epsilon, n_samples, n_starts, seed)
    rate = lyapunov_rate(spec, closed_loop, epsilon, decay, n_samples,
                         n_starts, seed)
    mu = closed_loop_decay_rate(spec)
    bound = margin * lam
    return Lemma1Invariance(float(epsilon), rem, bound, rem.value <= bound, mu,
                            mu - 2.0 * rem.value, rate, rate.value <= 0.0,
                            float(decay), rem.value <= bound)


def largest_epsilon_invariant(spec: CoupledLinearSpec, closed_loop: ClosedLoop,
                              test: str = "remainder", margin: float = 0.1,
                              decay: float = 0.3,
                              epsilon_hi: float | None = None,
                              tol: float = 1e-4, n_samples: int = 2000,
                              n_starts: int = 3, seed: int = 0) -> float:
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
    spec = require_spec(spec)
    check_choice(test, "test", ("remainder", "rate"))
    tol = as_positive_float(tol, "tol")
    margin = as_positive_float(margin, "margin")
    lam = decay_rate(spec)

    def passes(eps: float) -> bool:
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
        hi = as_positive_float(epsilon_hi, "epsilon_hi")
        if passes(hi):
            return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if passes(mid):
            lo = mid
        else:
            hi = mid
    return lo
