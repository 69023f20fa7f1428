"""The trajectories agents exchange and fall back on: eq. (4) and eqs. (6)–(7).

* :func:`assumed_trajectory`: ẑ_i(·; t_{k+1}), eq. (4) — the remainder of the prediction
  z_i^p(·; t_k), then the decoupled closed-loop linear response ż = A_di z; what agent i sends
  to its downstream neighbours (Algorithm 1, steps 1(b)–(c)).
* :func:`feasible_trajectory`: z̄_i and ū_i, eqs. (6)–(7) — agent i's own dynamics driven by
  its neighbours' assumed trajectories and by ū_i: the previous prediction's remainder, then
  the terminal law −K_i z̄_i. Theorem 1: (ū_i, z̄_i) is feasible for Problem 1; it is the
  control an agent applies when its solve fails.
* :func:`input_spline`: the planned inputs' interpolant (the control the plant applies).

All trajectories here are :class:`ntgpy.trajectory.SampledTrajectory` on one local grid
(what a network would carry).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.interpolate import BSpline, make_interp_spline

from ..trajectory import CubicSplineFit, SampledTrajectory

__all__ = ["assumed_trajectory", "feasible_trajectory", "linear_response", "LinearResponse",
           "rk4_fixed_grid", "neighbour_states", "input_spline", "SPLINE_CHUNK"]


class LinearResponse:
    """exp(A s) z0 for one A: :func:`linear_response` with the eigendecomposition done once
    (an agent's A_di is fixed; its assumed trajectory, eq. (4), needs the response at every
    update). Call as ``response(z0, s)``; ``A`` is the matrix."""

    def __init__(self, A):
        self.A = np.asarray(A, dtype=float)
        lam, V = np.linalg.eig(self.A)
        self.eig = (lam, V) if np.linalg.cond(V) < 1e8 else None

    def __call__(self, z0, s) -> np.ndarray:
        z0 = np.asarray(z0, dtype=float)
        s = np.asarray(s, dtype=float)
        if self.eig is not None:
            lam, V = self.eig
            c = np.linalg.solve(V, z0.astype(complex))
            return np.real(V @ (np.exp(np.outer(lam, s)) * c[:, None]))
        return np.array([scipy.linalg.expm(self.A * si) @ z0 for si in s]).T

    def many(self, Z0, s) -> np.ndarray:
        """The responses from each row of ``Z0`` ``(k, n)``, shape ``(k, n, len(s))``: the
        numbers of ``response(Z0[j], s)`` for every j (the same LAPACK solve per row, the same
        products), computed together."""
        Z0 = np.asarray(Z0, dtype=float)
        s = np.asarray(s, dtype=float)
        if self.eig is None:
            return np.stack([self(z0, s) for z0 in Z0])
        lam, V = self.eig
        C = np.linalg.solve(V, Z0.astype(complex)[..., None])[..., 0]
        return np.real(V @ (np.exp(np.outer(lam, s))[None] * C[:, :, None]))


def linear_response(A, z0, s) -> np.ndarray:
    """exp(A s_k) z0 for all s_k, shape (n, len(s)): ż = A z in closed form.

    By eigendecomposition when A is diagonalisable with a well-conditioned eigenbasis (one
    small solve for all times), else ``scipy.linalg.expm`` per time
    (:class:`LinearResponse` keeps the decomposition for many calls).

    Examples
    --------
    >>> linear_response(np.array([[-1.0]]), np.array([2.0]), np.array([0.0, np.log(2)])).round(12)
    array([[2., 1.]])
    """
    return LinearResponse(A)(z0, s)


def assumed_trajectory(plan: SampledTrajectory, A_d, t_next: float) -> SampledTrajectory:
    """ẑ_i(·; t_{k+1}) of eq. (4), on ``plan``'s grid shifted to ``t_next``.

    On [t_{k+1}, t_k + T] the remainder of the plan z_i^p(·; t_k) (cubic Hermite
    interpolation of its samples); on [t_k + T, t_{k+1} + T] the response of ż = A_di z from
    z_i^p(t_k + T; t_k), in closed form (:func:`linear_response`). ``t_next`` is normally
    ``plan.t_start + δ``; a later time (a plan kept after a failed update) works the same way.
    ``A_d`` is the matrix or its :class:`LinearResponse`.
    """
    response = A_d if isinstance(A_d, LinearResponse) else LinearResponse(A_d)
    tau = plan.tau
    tglob = t_next + tau
    head = tglob <= plan.t_end + 1e-12
    Z = np.empty((plan.x.shape[0], tau.size))
    Zd = np.empty_like(Z)
    if head.any():
        S = plan.state_interpolant
        Z[:, head] = S(tglob[head])
        Zd[:, head] = S(tglob[head], 1)
    tail = ~head
    if tail.any():
        s = tglob[tail] - plan.t_end
        Z[:, tail] = response(plan.x[:, -1], s)
        Zd[:, tail] = response.A @ Z[:, tail]
    return SampledTrajectory(t_next, tau, Z, Zd)


def neighbour_states(assumed, neighbours, t) -> np.ndarray:
    """The neighbours' assumed states stacked, ``(Σ n_j, len(t))`` (the agent's parameters)."""
    t = np.atleast_1d(t)
    if not neighbours:
        return np.zeros((0, t.size))
    return np.vstack([assumed[j].state_interpolant(t) for j in neighbours])


def rk4_fixed_grid(f, K, z_now, tg, Og, Om, Ug, Um, head_m) -> np.ndarray:
    """Classical RK4 on the grid ``tg`` with the forcing at the stage times (eq. (6)).

    Stage inputs are the previous control (``Ug``, ``Um``) where ``head_m``, else the terminal
    law −K y at each stage state (eq. (7)). The same loop is compiled by
    :func:`ntgpy.codegen.compile_rk4`; this Python version serves when none is compiled.
    """
    N = tg.size
    Z = np.empty((K.shape[1], N))
    z = np.asarray(z_now, dtype=float).copy()
    Z[:, 0] = z
    h = np.diff(tg)
    for j in range(N - 1):
        if head_m[j]:
            u0, um, u1 = Ug[:, j], Um[:, j], Ug[:, j + 1]
            k1 = f(z, Og[:, j], u0)
            k2 = f(z + 0.5 * h[j] * k1, Om[:, j], um)
            k3 = f(z + 0.5 * h[j] * k2, Om[:, j], um)
            k4 = f(z + h[j] * k3, Og[:, j + 1], u1)
        else:
            k1 = f(z, Og[:, j], -K @ z)
            y2 = z + 0.5 * h[j] * k1
            k2 = f(y2, Om[:, j], -K @ y2)
            y3 = z + 0.5 * h[j] * k2
            k3 = f(y3, Om[:, j], -K @ y3)
            y4 = z + h[j] * k3
            k4 = f(y4, Og[:, j + 1], -K @ y4)
        z = z + (h[j] / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        Z[:, j + 1] = z
    return Z


def feasible_trajectory(agent, rk4, neighbours, z_now, t_now, prev_plan, assumed,
                        input_spline=None):
    """z̄_i and ū_i of eqs. (6)–(7) over [t_k, t_k + T], on the previous plan's grid.

    ū_i = u_i^p(·; t_{k−1}) on [t_k, t_{k−1} + T], then ū_i = −K_i z̄_i; z̄_i integrates agent
    i's own dynamics with the upstream neighbours' assumed trajectories ẑ_{−i}(·; t_k) from the
    measured z_i(t_k). ``neighbours`` lists N_i^u \\ {i} in parameter order, ``assumed`` maps
    each to its assumed trajectory, ``rk4`` is the agent's compiled integrator (or None),
    ``input_spline`` the previous plan's input interpolant when the caller has it (default:
    ``prev_plan.input_interpolant``).

    Integration is classical fourth-order Runge–Kutta on the sample grid, the forcing (ẑ_{−i}
    and the previous control) evaluated at every stage time in one vectorised call. Written by
    hand rather than with ``solve_ivp`` because the forcing is a piecewise polynomial with a
    knot at every grid point: an adaptive solver keeps shrinking its step at the knots
    (measured ~1,700 steps per window with RK23 at rtol 1e-8, 0.5 s per agent and update),
    while RK4 aligned with the knots is fourth-order accurate (global error ~h⁴ ≈ 1e-8) at 4
    right-hand-side calls per grid step.

    Returns
    -------
    SampledTrajectory
        with ``x`` = z̄_i, ``xdot`` = ż̄_i and ``u`` = ū_i.
    """
    tau = prev_plan.tau
    switch = prev_plan.t_end
    K = agent.terminal.K
    tg = t_now + tau
    tm = 0.5 * (tg[:-1] + tg[1:])
    N = tg.size
    # grid points and midpoints in one evaluation of each interpolant
    tgm = np.concatenate((tg, tm))
    Ogm = neighbour_states(assumed, neighbours, tgm)
    Og, Om = np.ascontiguousarray(Ogm[:, :N]), np.ascontiguousarray(Ogm[:, N:])
    head_gm = tgm <= switch + 1e-9
    Ugm = np.zeros((K.shape[0], tgm.size))
    U_prev = prev_plan.input_interpolant if input_spline is None else input_spline
    Ugm[:, head_gm] = U_prev(tgm[head_gm])
    Ug, Um = np.ascontiguousarray(Ugm[:, :N]), np.ascontiguousarray(Ugm[:, N:])
    head_g, head_m = head_gm[:N], np.ascontiguousarray(head_gm[N:])
    if rk4 is not None:
        Z = rk4(np.asarray(z_now, dtype=float), tg, Og, Om, Ug, Um, head_m)
    else:
        Z = rk4_fixed_grid(agent.dynamics_value, K, z_now, tg, Og, Om, Ug, Um, head_m)
    U = np.where(head_g, Ug, -K @ Z)
    Zd = agent.dynamics_value(Z, Og, U)
    return SampledTrajectory(t_now, tau, Z, Zd, U)


#: rows per right-hand-side chunk of :func:`input_spline`'s fit
SPLINE_CHUNK = 128


def input_spline(time, U, fit: CubicSplineFit | None = None, out=None) -> BSpline:
    """``make_interp_spline(time, U, k=3, axis=1)``, the same numbers, for many rows ``U``
    (the control segment: every agent's planned inputs in one interpolant).

    The not-a-knot fit of all agents' planned inputs (N = 1000: 1000 rows × 601 samples) is
    one banded solve with a right-hand side per row, and LAPACK's ``dgbtrs`` treats each
    right-hand side with the same operations however many there are (scipy's fit is
    ``dgbsv``: ``dgbtrf``, then ``dgbtrs``). Solving :data:`SPLINE_CHUNK` rows at a time with
    the factored matrix (:class:`~ntgpy.trajectory.CubicSplineFit`) keeps a chunk's
    right-hand sides in cache: ~13 ms against ~17–25 ms at N = 1000, ~4 against ~6–9 ms at
    N = 300 (CPU, this machine); and rows fitted apart (a block's, as its reply arrives: the
    coefficients written into ``out``'s columns, ``(len(time), rows)``) are the same numbers
    as fitted together. ``fit``: the grid's factored fit, when already made.
    ``tests/distributed/test_segment.py`` checks the equality (tolerance 0).
    """
    U = np.asarray(U, dtype=float)
    if fit is None and out is None and (U.shape[0] <= SPLINE_CHUNK or time.size < 8):
        return make_interp_spline(time, U, k=3, axis=1)
    fit = CubicSplineFit(time) if fit is None else fit
    c = np.empty((time.size, U.shape[0])) if out is None else out
    for a in range(0, U.shape[0], SPLINE_CHUNK):
        c[:, a:a + SPLINE_CHUNK] = fit(U[a:a + SPLINE_CHUNK]).c
    return BSpline.construct_fast(fit.knots, c, 3, axis=1)
