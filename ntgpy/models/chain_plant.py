"""The chain of oscillators' plant on numpy arrays: ẋ = (θ̇, f(θ, θ̇) + u) of
:mod:`ntgpy.models.oscillator_chain` for N agents, vectorised over the agents (and over columns
of states), with the same operations in the same order as
:func:`~ntgpy.models.oscillator_chain.drift`, so the same numbers. Built by
:func:`~ntgpy.models.oscillator_chain.rhs` and :func:`~ntgpy.models.oscillator_chain.plant_z`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ChainPlant"]


#: Largest N for which the plant evaluates one state on Python floats (:meth:`ChainPlant.__call__`):
#: ~1 µs per knee against the vectorised ~25 µs a call (measured crossover near N = 60).
_SCALAR_MAX_N = 48


class _ChainArrays:
    """Per-knee constants for the vectorised drift (built once per N)."""

    def __init__(self, n, params, coupling, cross_only=False):
        kk = np.arange(1, n)
        odd = kk % 2 == 1
        self.n = n
        self.theta_e = np.where(odd, params.theta2e, params.theta3e)
        self.p = np.where(odd, params.p2, params.p3)
        self.has_lo = kk - 1 >= 1
        self.has_hi = kk + 1 <= n - 1
        self.k = float(coupling)
        self.cross_only = bool(cross_only)
        # per knee (θ_ke, p_k, has a lower knee neighbour, has an upper one), Python scalars
        self.columns = tuple(zip(self.theta_e.tolist(), self.p.tolist(), self.has_lo.tolist(),
                                 self.has_hi.tolist()))


def _drift_array(th, w, ca):
    """Vectorised :func:`~ntgpy.models.oscillator_chain.drift` on arrays (N, ...) (identical
    arithmetic per element: the hip's line is
    :func:`~ntgpy.models.oscillator_chain.hip_drift`'s)."""
    f = np.empty_like(th)
    th0, w0 = th[0], w[0]
    f[0] = 0.1 * (1.0 - 5.25 * th0**2) * w0 - th0
    thk, wk = th[1:], w[1:]
    te = ca.theta_e.reshape((-1,) + (1,) * (th.ndim - 1))
    p = ca.p.reshape(te.shape)
    e = thk - te
    fk = 0.01 * (1.0 - p * e**2) * wk - 4.0 * e
    if ca.k != 0:
        k = ca.k
        fk = fk + k * 0.057 * th[0] * w[0]
        zero = np.zeros_like(wk[:1])
        lo = np.concatenate([zero, k * 0.1 * (wk[1:] - wk[:-1])])   # knee j with j − 1
        hi = np.concatenate([k * 0.1 * (wk[:-1] - wk[1:]), zero])   # knee j with j + 1
        m_lo = ca.has_lo.reshape(te.shape)
        m_hi = ca.has_hi.reshape(te.shape)
        own = (1.0 - k) * 0.1 * wk if ca.cross_only else None   # knee_drift's cross_only
        fk = np.where(m_lo, fk + lo, fk)
        if own is not None:
            fk = np.where(m_lo, fk + own, fk)
        fk = np.where(m_hi, fk + hi, fk)
        if own is not None:
            fk = np.where(m_hi, fk + own, fk)
    f[1:] = fk
    return f



class ChainPlant:
    """ẋ = (θ̇, f(θ, θ̇) + u), vectorised over the N agents (and columns); picklable.

    One state of a chain of at most ``_SCALAR_MAX_N`` agents (each call of ``solve_ivp``) is
    evaluated on Python floats with the same numbers (``_eval_column``).

    Parameters
    ----------
    n : int
        Number of agents N.
    params : GaitParameters
    coupling : float
        κ.
    xe : ndarray (2N,)
        Added to the state before the drift is evaluated: the equilibrium for error
        coordinates z (:func:`~ntgpy.models.oscillator_chain.plant_z`), zeros for the full
        state (:func:`~ntgpy.models.oscillator_chain.rhs`).
    cross_only : bool
        :class:`~ntgpy.models.oscillator_chain.ChainSetup`'s ``cross_coupling_only``
        (validated there).
    """

    def __init__(self, n, params, coupling, xe, cross_only=False):
        self.n, self.params, self.coupling = n, params, float(coupling)
        self.ca = _ChainArrays(n, params, coupling, cross_only)
        self.xe = np.asarray(xe, dtype=float)
        if self.xe.shape != (2 * n,):
            raise ValueError(f"xe must have shape ({2 * n},), got {self.xe.shape}")

    def __call__(self, t, x, u=None):
        if callable(u):
            u = u(t)
        x = np.asarray(x, dtype=float)
        if x.shape[0] != 2 * self.n:
            raise ValueError(f"x must have {2 * self.n} rows, got shape {x.shape}")
        if x.ndim == 1 and self.n <= _SCALAR_MAX_N and (u is None or np.ndim(u) <= 1):
            return self._eval_column(x, u)
        return self._eval(x, u)

    def _eval_column(self, x, u):
        """:meth:`_eval` of one state (what ``solve_ivp`` asks for), on Python floats.

        The same operations in the same order as :func:`_drift_array`, so the same numbers
        (``th**2`` of the hip is a scalar power there too, the knees' ``e**2`` a product):
        for small N a numpy call per operation costs more than the arithmetic (~25 µs a call
        at N = 3 against ~5 µs here, measured).
        """
        ca, n = self.ca, self.n
        xx = (x + self.xe).tolist()
        th, w = xx[0::2], xx[1::2]
        th0, w0 = th[0], w[0]
        f = [0.1 * (1.0 - 5.25 * th0**2) * w0 - th0]
        k = ca.k
        drive, c, own = k * 0.057 * th0 * w0, k * 0.1, (1.0 - k) * 0.1
        for j, (te, p, lo, hi) in enumerate(ca.columns, start=1):
            wj = w[j]
            e = th[j] - te
            fj = 0.01 * (1.0 - p * (e * e)) * wj - 4.0 * e
            if k != 0:
                fj = fj + drive
                if lo:
                    fj = fj + c * (wj - w[j - 1])
                    if ca.cross_only:
                        fj = fj + own * wj
                if hi:
                    fj = fj + c * (wj - w[j + 1])
                    if ca.cross_only:
                        fj = fj + own * wj
            f.append(fj)
        out = np.empty(2 * n)
        out[0::2] = x[1::2]
        if u is not None:
            f = [fj + uj for fj, uj in zip(f, np.asarray(u, dtype=float).reshape(n).tolist())]
        out[1::2] = f
        return out

    def _eval(self, x, u):
        xe = self.xe.reshape((-1,) + (1,) * (x.ndim - 1))
        xx = x + xe
        f = _drift_array(xx[0::2], xx[1::2], self.ca)
        out = np.empty(np.broadcast_shapes(x.shape, (2 * self.n,) + np.shape(f)[1:]))
        out[0::2] = x[1::2]
        if u is None:
            out[1::2] = f
        else:
            out[1::2] = f + np.asarray(u, dtype=float).reshape(f.shape[:1] + np.shape(u)[1:])
        return out
