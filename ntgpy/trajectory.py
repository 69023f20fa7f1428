"""One trajectory type: a protocol with a spline-backed and a sample-backed implementation.

A *trajectory* is what a solve predicts, what the receding horizon loops apply and what the
agents of Algorithm 1 exchange (Dunbar, CDC 2006: the predicted z_i^p(·; t_k), the assumed
ẑ_i(·; t_k) of eq. (4), the feasible z̄_i, ū_i of eqs. (6)–(7)). Every one of them is a
function of *global* time on a window ``[t_start, t_end]``:

* ``states(t)`` → ``(nstates, len(t))``, ``inputs(t)`` → ``(ninputs, len(t))``;
  times outside the window are clipped to it.

Two implementations:

:class:`SplineTrajectory`
    Flat outputs as B-splines (stacked coefficients over a :class:`~ntgpy.bspline.BSplineBasis`);
    states and inputs through the flat maps (:class:`~ntgpy.flat.FlatSystem`), exactly.
:class:`SampledTrajectory`
    Samples on a grid: states by cubic Hermite interpolation when their derivatives are given
    (exact to O(h⁴) and C¹ across a switch of dynamics), else a cubic spline; inputs by a cubic
    spline. Used for what agents exchange (plain arrays cross a network) and for closed-loop
    initial plans.

:data:`Trajectory` is the :class:`typing.Protocol`; code that takes "a trajectory" uses only
``t_start``, ``t_end``, ``states(t)`` and ``inputs(t)``.

This module sits with the flat systems (it imports only :mod:`ntgpy.bspline` and
:mod:`ntgpy.flat`), so that the solvers' results can return it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Protocol, runtime_checkable

import numpy as np
from scipy.interpolate import BSpline, PPoly, make_interp_spline
from scipy.linalg import lapack

from .bspline import BSplineBasis, BSplineProduct, output_slices
from .flat import FlatSystem

__all__ = ["Trajectory", "SplineTrajectory", "SampledTrajectory", "cubic_hermite",
           "CubicSplineFit"]


def cubic_hermite(t, x, xdot) -> PPoly:
    """The piecewise cubic Hermite interpolant of samples ``x`` and slopes ``xdot``, both
    ``(n, len(t))``, on the increasing grid ``t``, along axis 1; extrapolates.

    scipy's ``CubicHermiteSpline(t, x, xdot, axis=1)``, with its coefficients computed by the
    same operations (so the same numbers), built without its input checks: the exchange
    builds several per agent and update, from grids :class:`SampledTrajectory` has checked
    (~40 µs instead of ~110 µs for 700 samples).
    """
    dx = np.diff(t)
    slope = np.diff(x, axis=1) / dx
    d0, d1 = xdot[:, :-1], xdot[:, 1:]
    c3 = (d0 + d1 - 2 * slope) / dx
    c = np.stack((c3 / dx, (slope - d0) / dx - c3, d0, x[:, :-1]))   # (4, n, len(t) - 1)
    return PPoly.construct_fast(np.ascontiguousarray(c.transpose(0, 2, 1)), t, True, 1)


class CubicSplineFit:
    """``make_interp_spline(time, Y, k=3, axis=1)`` (the not-a-knot cubic spline of the
    samples ``Y``, ``(k, len(time))``) for many ``Y`` on one grid: the banded collocation
    matrix is factored once (LAPACK ``dgbtrf``) and each fit is one ``dgbtrs``.

    scipy solves the same banded system with ``dgbsv``, i.e. ``dgbtrf`` then ``dgbtrs``, so
    the coefficients are the same numbers (the collocation matrix from the public
    ``scipy.interpolate.BSpline.design_matrix``); a fit costs ~30 µs instead of ~170 µs for
    601 samples.
    Written by hand because scipy offers no reusable factorisation of its interpolation.
    """

    def __init__(self, time):
        x = np.asarray(time, dtype=float)
        if x.ndim != 1 or x.size < 4 or not np.all(np.diff(x) > 0):
            raise ValueError(f"time must be an increasing 1-D grid of at least 4 times, got "
                             f"shape {x.shape}")
        self.knots = np.concatenate((np.full(4, x[0]), x[2:-2], np.full(4, x[-1])))
        D = BSpline.design_matrix(x, self.knots, 3)  # CSR (n, n): the collocation matrix
        ab = np.zeros((10, x.size), order="F")  # LAPACK band storage, kl = ku = 3
        rows = np.repeat(np.arange(x.size), np.diff(D.indptr))
        ab[6 + rows - D.indices, D.indices] = D.data
        self.lu, self.piv, info = lapack.dgbtrf(ab, 3, 3)
        if info != 0:
            raise ValueError(f"the collocation matrix of time is singular (dgbtrf info={info})")

    def __call__(self, Y) -> BSpline:
        """The interpolating cubic spline of ``Y`` ``(k, len(time))``, along axis 1."""
        c, info = lapack.dgbtrs(self.lu, 3, 3, np.asarray(Y, dtype=float).T, self.piv)
        return BSpline.construct_fast(self.knots, np.ascontiguousarray(c), 3, axis=1)


@runtime_checkable
class Trajectory(Protocol):
    """States and inputs as functions of global time over a window (the protocol)."""

    @property
    def t_start(self) -> float: ...

    @property
    def t_end(self) -> float: ...

    def states(self, t) -> np.ndarray: ...

    def inputs(self, t) -> np.ndarray: ...


def _times(t):
    return np.atleast_1d(np.asarray(t, dtype=float))


@dataclass(frozen=True, eq=False)
class SplineTrajectory:
    """A flat system's trajectory from its flat outputs' spline coefficients.

    Parameters
    ----------
    system : FlatSystem
    basis : BSplineBasis or BSplineProduct
        The spline space of every flat output (or one per output); its interval ``[t0, t1]``
        is the window in *local* time.
    coefs : ndarray (basis.ncoef * noutputs,) or (BSplineProduct.ncoef,)
        Stacked coefficients (output-major), as the NLP's decision variables.
    t_start : float
        Global time of the window's start (local time ``t0``).
    params : callable, optional
        ``params(tau) -> (nparams, len(tau))`` in local time, for systems whose maps read
        parameters (e.g. the neighbours' assumed trajectories of Problem 1, eq. (3)).

    Examples
    --------
    >>> from ntgpy import BSplineBasis, FlatSystem
    >>> di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    >>> basis = BSplineBasis.uniform(0, 1, 1, 3, 2)             # cubics: y = t**3 exactly
    >>> tr = SplineTrajectory(di, basis, [0, 0, 0, 1], t_start=10.0)
    >>> tr.states([10.5]).ravel().tolist(), tr.inputs([10.5]).ravel().tolist()
    ([0.125, 0.75], [3.0])
    """

    system: FlatSystem
    basis: BSplineBasis | BSplineProduct
    coefs: np.ndarray
    t_start: float = 0.0
    params: Callable | None = field(default=None, repr=False)

    def __post_init__(self):
        if not isinstance(self.system, FlatSystem):
            raise TypeError(f"system must be a FlatSystem, got {type(self.system).__name__}")
        if not isinstance(self.basis, (BSplineBasis, BSplineProduct)):
            raise TypeError(f"basis must be a BSplineBasis or BSplineProduct, got "
                            f"{type(self.basis).__name__}")
        c = np.asarray(self.coefs, dtype=float)
        n = sum(b.ncoef for b in self.basis.output_bases(self.system.noutputs))
        if c.shape != (n,):
            raise ValueError(f"coefs must have shape ({n},) (the basis's coefficients of every "
                             f"flat output), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("coefs must be finite")
        object.__setattr__(self, "coefs", c)
        object.__setattr__(self, "t_start", float(self.t_start))
        if self.params is not None and not callable(self.params):
            raise TypeError(f"params must be None or a callable tau -> (nparams, len(tau)), got "
                            f"{type(self.params).__name__}")

    @property
    def t_end(self) -> float:
        t0, t1 = self.basis.interval
        return self.t_start + (t1 - t0)

    @cached_property
    def _spline(self):
        b = self.basis
        if isinstance(b, BSplineProduct):  # one space per output: ``_splines`` instead
            return None
        C = self.coefs.reshape(self.system.noutputs, b.ncoef).T
        return BSpline.construct_fast(b.knots, np.ascontiguousarray(C), b.degree,
                                      extrapolate=False)

    @cached_property
    def _splines(self):
        # per-output splines of a BSplineProduct (a shared basis uses the one vector spline)
        slices = output_slices(self.basis, self.system.noutputs)
        return tuple(BSpline.construct_fast(b.knots, self.coefs[s], b.degree, extrapolate=False)
                     for b, s in zip(self.basis.output_bases(self.system.noutputs), slices))

    def _output_values(self, tau, d):
        # (len(tau), noutputs): every output's d-th derivative
        if self._spline is not None:
            return self._spline(tau, nu=d)
        return np.column_stack([spl(tau, nu=d) for spl in self._splines])

    def local_time(self, t) -> np.ndarray:
        """Local (basis) time of global times ``t``, clipped to the window."""
        t0, t1 = self.basis.interval
        return np.clip(_times(t) - self.t_start + t0, t0, t1)

    def flag(self, t) -> np.ndarray:
        """Flat outputs and derivatives ``(nflag, len(t))`` (:attr:`FlatSystem.flag_index`)."""
        return self._flag_local(self.local_time(t))

    def _flag_local(self, tau):
        # every derivative straight from the one spline (de Boor with nu = d): no derivative
        # spline is built per trajectory
        vals = {d: self._output_values(tau, d)
                for d in sorted({d for _, d in self.system.flag_index})}
        return np.array([vals[d][:, j] for j, d in self.system.flag_index])

    def outputs(self, t, deriv: int = 0) -> np.ndarray:
        """Flat outputs (or their ``deriv``-th derivatives) ``(noutputs, len(t))``."""
        tau = self.local_time(t)
        if deriv == 0 and self._spline is not None:
            return self._spline(tau).T
        if isinstance(self.basis, BSplineProduct):
            return self._output_values(tau, deriv).T
        C = self.coefs.reshape(self.system.noutputs, self.basis.ncoef)
        return (self.basis.collocation(tau, deriv) @ C.T).T

    def _params(self, tau):
        if not self.system.nparams:
            return None
        if self.params is None:
            raise ValueError(f"the flat system reads nparams={self.system.nparams} parameters;"
                             " this trajectory has no params")
        P = np.asarray(self.params(tau), dtype=float)
        if P.shape != (self.system.nparams, tau.size):
            raise ValueError(f"params(tau) must return shape ({self.system.nparams}, "
                             f"{tau.size}), got {P.shape}")
        if not np.all(np.isfinite(P)):
            raise ValueError("params(tau) returned non-finite values")
        return np.ascontiguousarray(P)

    def _values(self, t):
        return self._values_local(self.local_time(t))

    def _values_local(self, tau):
        F = self._flag_local(tau)
        return self.system.maps.value(F, self._params(tau))

    def states(self, t) -> np.ndarray:
        """States ``(nstates, len(t))`` at global times ``t`` (through the flat maps)."""
        return self._values(t)[: self.system.nstates]

    def inputs(self, t) -> np.ndarray:
        """Inputs ``(ninputs, len(t))`` at global times ``t`` (through the flat maps)."""
        return self._values(t)[self.system.nstates:]

    def sample(self, tau, state_derivatives=None) -> "SampledTrajectory":
        """This trajectory on the local grid ``tau`` (from 0) as a :class:`SampledTrajectory`."""
        tau = np.asarray(tau, dtype=float)
        t0, t1 = self.basis.interval
        v = self._values_local(np.clip(tau + t0, t0, t1))
        ns = self.system.nstates
        return SampledTrajectory(self.t_start, tau, v[:ns], state_derivatives, v[ns:],
                                 coefs=self.coefs)


@dataclass(frozen=True, eq=False)
class SampledTrajectory:
    """A trajectory given by samples on a local grid ``tau`` (``tau[0] = 0``).

    Parameters
    ----------
    t_start : float
        Global time of ``tau = 0``.
    tau : ndarray (T,)
        Increasing local sample times.
    x : ndarray (nstates, T)
        State samples.
    xdot : ndarray (nstates, T), optional
        State derivatives: makes state interpolation cubic Hermite (:func:`cubic_hermite`,
        the numbers of ``scipy``'s ``CubicHermiteSpline``), else a not-a-knot cubic spline.
    u : ndarray (ninputs, T), optional
        Input samples (cubic spline); None for state-only trajectories such as the assumed
        trajectories of eq. (4).
    coefs : ndarray, optional
        Spline coefficients the samples came from, when they did (warm starts).

    Examples
    --------
    >>> tau = np.linspace(0, 1, 5)
    >>> tr = SampledTrajectory(2.0, tau, np.vstack([tau**2]), np.vstack([2 * tau]))
    >>> float(tr.states(2.5)[0, 0]), tr.t_end
    (0.25, 3.0)
    """

    t_start: float
    tau: np.ndarray
    x: np.ndarray
    xdot: np.ndarray | None = None
    u: np.ndarray | None = None
    coefs: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        tau = np.asarray(self.tau, dtype=float)
        if tau.ndim != 1 or tau.size < 2 or not np.all(np.diff(tau) > 0):
            raise ValueError(f"tau must be an increasing 1-D grid of at least 2 times, got "
                             f"shape {tau.shape}")
        x = np.asarray(self.x, dtype=float)
        if x.ndim != 2 or x.shape[1] != tau.size:
            raise ValueError(f"x must have shape (nstates, {tau.size}), got {x.shape}")
        object.__setattr__(self, "t_start", float(self.t_start))
        object.__setattr__(self, "tau", tau)
        object.__setattr__(self, "x", x)
        for name in ("xdot", "u"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=float)
                if v.ndim != 2 or v.shape[1] != tau.size or (name == "xdot"
                                                              and v.shape != x.shape):
                    raise ValueError(f"{name} must have shape (k, {tau.size})"
                                     f"{' like x' if name == 'xdot' else ''}, got {v.shape}")
                object.__setattr__(self, name, v)

    @classmethod
    def split(cls, t_start, tau, x, xdot, u, rows, urows, coefs=None) -> list:
        """Several trajectories from stacked samples on one grid, checked once: trajectory k
        has the states ``x[rows[k]]`` (and ``xdot[rows[k]]``), the inputs ``u[urows[k]]``
        and ``coefs[k]`` (``xdot``, ``u``, ``coefs`` may be None); the rows are views.

        The same objects as ``SampledTrajectory(t_start, tau, x[r], ...)`` one by one,
        without checking the shared grid and shapes again for each (a block of agents returns
        hundreds of plans per update).
        """
        whole = cls(t_start, tau, x, xdot, u)  # checks the grid and the stacked shapes
        out = []
        for k, r in enumerate(rows):
            tr = object.__new__(cls)
            q = urows[k] if u is not None else None
            for name, v in (("t_start", whole.t_start), ("tau", whole.tau), ("x", whole.x[r]),
                            ("xdot", None if xdot is None else whole.xdot[r]),
                            ("u", None if u is None else whole.u[q]),
                            ("coefs", None if coefs is None else coefs[k])):
                object.__setattr__(tr, name, v)
            out.append(tr)
        return out

    @property
    def t_end(self) -> float:
        return self.t_start + float(self.tau[-1])

    @property
    def time(self) -> np.ndarray:
        """Global sample times."""
        return self.t_start + self.tau

    @cached_property
    def state_interpolant(self):
        """Interpolant of the states in global time (no clipping): cubic Hermite
        (:func:`cubic_hermite`) with ``xdot``, else a not-a-knot cubic spline."""
        if self.xdot is not None:
            return cubic_hermite(self.time, self.x, self.xdot)
        return make_interp_spline(self.time, self.x, k=3, axis=1)

    @cached_property
    def input_interpolant(self):
        """Cubic spline of the inputs in global time (no clipping)."""
        if self.u is None:
            raise ValueError("this trajectory carries no inputs (u is None)")
        return make_interp_spline(self.time, self.u, k=3, axis=1)

    def _clip(self, t):
        return np.clip(_times(t), self.t_start, self.t_end)

    def states(self, t) -> np.ndarray:
        """States ``(nstates, len(t))`` at global times ``t`` (clipped to the window)."""
        return self.state_interpolant(self._clip(t))

    def inputs(self, t) -> np.ndarray:
        """Inputs ``(ninputs, len(t))`` at global times ``t`` (clipped to the window)."""
        return self.input_interpolant(self._clip(t))
