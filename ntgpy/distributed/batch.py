"""Several agents' trajectories on one exchange grid, stacked, and what Algorithm 1 computes
from them for all the agents at once.

Done one agent at a time, the work around each Problem 1 solve (an interpolant built per
assumed trajectory, per previous plan and per candidate, each evaluated on the grid) cost
more than the solve itself once the solve takes about a millisecond (SQP). Here it is done
once per *group* of agents on stacked rows (agent-major: agent j's states are the rows
``rows[j]``):

* :func:`assumed_stack`: eq. (4) for all the agents whose previous plans share a grid, the
  numbers of one cubic Hermite interpolant of their stacked samples (evaluated by its own
  operations on the steps the shifted grid needs, without building it);
* :class:`TrajectoryStack`: the assumed trajectories ẑ_j(·; t_k) of a group and of the
  neighbours it reads, with the values at the grid points, at the last one (a cubic of the
  interpolant) and at the midpoints (eq. (6)'s RK4 stages) evaluated once for all rows;
  :class:`StackParams` is one agent's Problem 1 parameters (eq. (3)) read from it;
* :func:`spline_samples`: the candidates' flat outputs and their derivatives from one B-spline
  evaluation per agent type and their states and inputs from one call of the flat maps.

Every operation here acts per row, or per time column: a row's numbers do not depend on which
other rows are stacked with it, so a group of one agent (the per-agent executors) and a block
of many give the same results bit for bit.
"""

from __future__ import annotations

from functools import cached_property
from typing import Mapping, Sequence

import numpy as np
from scipy.interpolate import BSpline

from ..bspline import BSplineBasis
from ..trajectory import SampledTrajectory, cubic_hermite

__all__ = ["TrajectoryStack", "assumed_stack", "StackParams", "ParamsGroup", "spline_samples",
           "row_index", "rows_of"]


def row_index(rows: Mapping[int, slice], agents: Sequence[int]) -> np.ndarray:
    """The stacked row indices of ``agents`` (in order) under the row map ``rows``."""
    # a list of ints, not one arange per agent: a few agents' rows per call, once per agent
    return np.array([r for j in agents for r in range(rows[j].start, rows[j].stop)],
                    dtype=np.intp)


def rows_of(rows: Mapping[int, slice], lists: Sequence[Sequence[int]]):
    """:func:`row_index` of each list of agents in ``lists``, concatenated: ``(index, ends)``,
    list k's rows ``index[ends[k]:ends[k + 1]]`` (one array operation for a group's members
    instead of one list per member)."""
    flat = [j for a in lists for j in a]
    cum = np.zeros(len(lists) + 1, dtype=np.intp)
    np.cumsum([len(a) for a in lists], out=cum[1:])
    if not flat:
        return np.zeros(0, dtype=np.intp), np.zeros(len(lists) + 1, dtype=np.intp)
    st = np.fromiter((rows[j].start for j in flat), np.intp, len(flat))
    ln = np.fromiter((rows[j].stop for j in flat), np.intp, len(flat)) - st
    ln = np.maximum(ln, 0)
    ends = np.zeros(len(flat) + 1, dtype=np.intp)
    np.cumsum(ln, out=ends[1:])
    index = np.arange(ends[-1], dtype=np.intp) + np.repeat(st - ends[:-1], ln)
    return index, ends[cum]


def _times(s) -> np.ndarray:
    """``np.atleast_1d(np.asarray(s, dtype=float))``, without the two calls when ``s`` is a 1-D
    float array already (the timepts and grids a step asks for, ~6 times per agent)."""
    if type(s) is np.ndarray and s.ndim == 1 and s.dtype == np.float64:
        return s
    return np.atleast_1d(np.asarray(s, dtype=float))


class TrajectoryStack:
    """Trajectories of several agents on one local grid ``tau`` from one global ``t_start``.

    ``x`` and ``xdot`` are ``(R, len(tau))`` (agent j's rows ``rows[j]``); states between the
    samples are the cubic Hermite interpolant of each row (:func:`ntgpy.trajectory.cubic_hermite`,
    the interpolant :class:`SampledTrajectory` uses), whose values are computed once for all
    rows: :attr:`grid` at the grid points, :attr:`mid` between them. Plans also carry inputs
    ``u`` (agent j's rows ``urows[j]``) and their spline coefficients ``coefs[j]`` (or None).
    """

    def __init__(self, t_start: float, tau: np.ndarray, x: np.ndarray, xdot: np.ndarray,
                 rows: Mapping[int, slice], u: np.ndarray | None = None,
                 urows: Mapping[int, slice] | None = None, coefs: Mapping | None = None):
        self.t_start, self.tau = float(t_start), tau
        self.x, self.xdot, self.rows = x, xdot, dict(rows)
        self.u, self.urows, self.coefs = u, urows, coefs
        self._values: dict = {}

    @classmethod
    def of(cls, trajectories: Mapping[int, SampledTrajectory]) -> "TrajectoryStack":
        """The stack of ``{agent: trajectory}``, which must share ``t_start`` and ``tau``."""
        items = list(trajectories.items())
        t0, tau = items[0][1].t_start, items[0][1].tau
        for j, a in items:
            if a.t_start != t0 or not (a.tau is tau or np.array_equal(a.tau, tau)):
                raise ValueError(f"trajectory of agent {j} is not on the stack's grid (t_start "
                                 f"{a.t_start} vs {t0})")
        rows, urows, r, q = {}, {}, 0, 0
        for j, a in items:
            rows[j] = slice(r, r + a.x.shape[0])
            r += a.x.shape[0]
            if a.u is not None:
                urows[j] = slice(q, q + a.u.shape[0])
                q += a.u.shape[0]
        U = None
        if len(urows) == len(items):
            U = np.vstack([np.asarray(a.u) for _, a in items])
        X = np.vstack([a.x for _, a in items])
        Xd = np.vstack([np.asarray(a.xdot) for _, a in items])
        return cls(t0, tau, X, Xd, rows, U, urows if U is not None else None,
                   {j: a.coefs for j, a in items})

    @property
    def time(self) -> np.ndarray:
        return self.t_start + self.tau

    @property
    def t_end(self) -> float:
        return self.t_start + float(self.tau[-1])

    @cached_property
    def hermite(self):
        """The rows' cubic Hermite interpolant in global time (one ``PPoly`` for all)."""
        return cubic_hermite(self.time, self.x, self.xdot)

    @cached_property
    def grid(self) -> np.ndarray:
        """Values at the grid points: the samples themselves (each interpolant's constant
        coefficient there), except at the last point, where the interpolant evaluates a cubic
        of its last piece (the numbers of ``SampledTrajectory.states`` at the grid)."""
        G = np.hstack([self.x[:, :-1], self._last])
        G.setflags(write=False)
        return G

    @cached_property
    def _last(self) -> np.ndarray:
        """:attr:`grid`'s last column, ``(R, 1)``."""
        t = self.time
        return cubic_hermite(t[-2:], self.x[:, -2:], self.xdot[:, -2:])(t[-1:])

    def _at_grid(self, idx) -> np.ndarray:
        """``grid[:, idx]``, without building :attr:`grid` when it is not built (the samples,
        and the last column where ``idx`` asks for it)."""
        if "grid" in self.__dict__:
            return self.grid[:, idx]
        out = self.x[:, idx]
        end = idx == self.tau.size - 1
        if end.any():
            out[:, end] = self._last
        return out

    @cached_property
    def mid(self) -> np.ndarray:
        """Values at the midpoints of the grid steps, ``(R, len(tau) − 1)``: :attr:`hermite`'s
        numbers (``_hermite_midpoints``, without building it when it is not built)."""
        t = self.time
        tm = 0.5 * (t[:-1] + t[1:])
        if "hermite" in self.__dict__ or not np.array_equal(
                np.searchsorted(t, tm, side="right"), np.arange(1, t.size)):
            return self.hermite(tm)  # (a midpoint rounded onto a grid point: not seen)
        return _hermite_midpoints(t, self.x, self.xdot, tm)

    def values(self, s) -> np.ndarray:
        """All rows at local times ``s`` (from ``t_start``), read-only, kept per ``s``: at
        grid points the :attr:`grid` values, elsewhere the interpolants (the values of the
        trajectories' own interpolants, without interpolating at the grid)."""
        s = _times(s)
        key = s.tobytes()
        out = self._values.get(key)
        if out is None:
            tau = self.tau
            idx = np.minimum(np.searchsorted(tau, s), tau.size - 1)
            hit = tau[idx] == s
            if s is tau or (s.size == tau.size and np.array_equal(s, tau)):
                out = self.grid  # the whole grid (the candidates' parameters)
            elif hit.all():
                out = self._at_grid(idx)
            else:
                out = np.empty((self.x.shape[0], s.size))
                out[:, hit] = self._at_grid(idx[hit])
                out[:, ~hit] = self._between(s[~hit])
            out.setflags(write=False)
            self._values[key] = out
        return out

    def _between(self, s):
        """All rows at local times ``s`` off the grid: :attr:`hermite`'s values. Unless it is
        built already, from the interpolant of only the grid steps that hold an ``s`` (the
        same coefficients of those steps, the same breakpoint each value is measured from,
        hence the same numbers; a few timepts need a few of the 600 steps)."""
        t, x = self.time, self.t_start + s
        if "hermite" in self.__dict__ or 4 * s.size >= t.size:
            return self.hermite(x)
        # the step PPoly evaluates each x in: t_k <= x < t_k+1 (the first / last beyond the ends)
        k = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 2)
        pts = np.unique(np.concatenate((k, k + 1)))
        return cubic_hermite(t[pts], self.x[:, pts], self.xdot[:, pts])(x)

    def trajectory(self, j: int) -> SampledTrajectory:
        """Agent ``j``'s rows as a :class:`SampledTrajectory`."""
        r = self.rows[j]
        return SampledTrajectory(self.t_start, self.tau, self.x[r], self.xdot[r])


def _hermite_midpoints(t, x, xdot, tm):
    """The values of ``cubic_hermite(t, x, xdot)`` at ``tm`` (``tm[k]`` strictly inside step
    k): :func:`_pieces_at` on every step, values only (the coefficients as
    :func:`ntgpy.trajectory.cubic_hermite` computes them, scipy's ``PPoly`` evaluation order),
    instead of the (4, steps, rows) coefficient array and a search per point (about half the
    time for the chain's 600 rows). ``tests/distributed/test_batch_values.py`` checks the
    equality with the interpolant (tolerance 0)."""
    Z = np.empty((x.shape[0], t.size - 1))
    _pieces_at(x, xdot, np.arange(t.size - 1), tm - t[:-1], np.diff(t), Z, None, slice(None))
    return Z


_PASS = 16384  # numbers per temporary in a pass of _pieces_at (~128 kB: they stay in cache)


def _hermite_at(t, x, xdot, tq, Z, Zd):
    """The values and slopes of ``cubic_hermite(t, x, xdot)`` at increasing times ``tq`` into
    ``Z`` and ``Zd`` ``(R, len(tq))``, by the interpolant's own operations on only the steps
    that hold a ``tq``, instead of the (4, steps, rows) coefficient array, a search per point
    and row and two evaluations (eq. (4)'s shifted grid, each update): the step PPoly finds
    (``t_k <= tq < t_{k+1}``, the first / last beyond the ends), searched once for all rows;
    its coefficients as :func:`ntgpy.trajectory.cubic_hermite` computes them; scipy's
    ``PPoly`` evaluation order in ``s = tq − t_k`` (value ``0 + c0 + c1 s + c2 s² + c3 (s² s)``,
    slope ``0 + c1 + (c2 s) 2 + (c3 s²) 3``), a few rows at a time.

    Where ``tq`` is a grid point (``s = 0``, most of the chain's shifted grid) and every
    coefficient is finite, the products are signed zeros and PPoly's sums are ``0 + x_k`` and
    ``0 + xdot_k`` exactly (the sample, −0 turned +0): those are taken from the samples.
    ``tests/distributed/test_batch_assumed.py`` checks the equality (tolerance 0)."""
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    s = tq - t[k]
    dt = t[1:] - t[:-1]  # np.diff(t)
    on = s == 0.0
    if on.any() and _finite_pieces(dt, x, xdot):
        a = _steps(k)  # all columns from the samples (row by row), then the others overwritten
        if isinstance(a, slice):
            np.add(0.0, x[:, a], out=Z)
            np.add(0.0, xdot[:, a], out=Zd)
        else:
            rows = max(1, _PASS // k.size)
            buf = np.empty((min(rows, x.shape[0]), k.size))
            for r in range(0, x.shape[0], rows):
                b = buf[:x[r:r + rows].shape[0]]
                np.add(0.0, np.take(x[r:r + rows], k, axis=1, out=b), out=Z[r:r + rows])
                np.add(0.0, np.take(xdot[r:r + rows], k, axis=1, out=b), out=Zd[r:r + rows])
        off = np.flatnonzero(~on)
        if off.size:
            with np.errstate(invalid="ignore", over="ignore"):  # PPoly does not warn either
                _pieces_at(x, xdot, k[off], s[off], dt[k[off]], Z, Zd, off)
        return
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite samples: as PPoly, quietly
        _pieces_at(x, xdot, k, s, dt[k], Z, Zd, slice(None))


def _finite_pieces(dt, x, xdot) -> bool:
    """Whether every step's Hermite coefficients are finite: with ``|x|, |xdot| <= M`` and
    steps ``>= h`` they are at most ``8 M (1 + 1/h)³`` in magnitude (False on NaN)."""
    h = dt.min()
    if not h > 0.0:
        return False
    M = np.array([x.max(), -x.min(), xdot.max(), -xdot.min()]).max()  # NaN propagates
    with np.errstate(over="ignore", invalid="ignore"):  # inf, NaN: not finite, quietly
        return bool(8.0 * M * (1.0 + 1.0 / h) ** 3 < 1e300)


def _steps(k):
    """The columns of steps ``k``: a slice when they are consecutive (views, not copies)."""
    m = k.size
    if k[-1] - k[0] == m - 1 and (m == 1 or bool(np.all(np.diff(k) == 1))):
        return slice(int(k[0]), int(k[0]) + m)
    return k


def _pieces_at(x, xdot, k, s, dx, Z, Zd, cols):
    """The cubic Hermite pieces of steps ``k`` (of widths ``dx``) at local times ``s``: values
    into columns ``cols`` of ``Z`` and slopes into those of ``Zd`` (None: values only), a pass
    of a few rows at a time in buffers of its own (no temporaries over all rows); the
    operations of :func:`_hermite_at`'s docstring."""
    z2 = s * s
    z3 = z2 * s
    k1 = k + 1
    rows = max(1, _PASS // k.size)
    bufs = np.empty((7, min(rows, x.shape[0]), k.size))
    for r in range(0, x.shape[0], rows):
        xr, dr = x[r:r + rows], xdot[r:r + rows]
        x0, d0, x1, d1, tmp, v, d = bufs[:, :xr.shape[0]]
        np.take(xr, k, axis=1, out=x0)
        np.take(dr, k, axis=1, out=d0)
        np.take(xr, k1, axis=1, out=x1)
        np.take(dr, k1, axis=1, out=d1)
        slope = np.subtract(x1, x0, out=x1)
        slope /= dx
        c3 = np.add(d0, d1, out=d1)  # (d0 + d1 - 2 slope) / dx
        c3 -= np.multiply(2, slope, out=tmp)
        c3 /= dx
        c2 = slope  # (slope - d0) / dx - c3
        c2 -= d0
        c2 /= dx
        c2 -= c3
        c3 /= dx  # the cubic coefficient c3 / dx
        np.add(0.0, x0, out=v)
        v += np.multiply(d0, s, out=tmp)
        v += np.multiply(c2, z2, out=tmp)
        v += np.multiply(c3, z3, out=tmp)
        Z[r:r + rows, cols] = v
        if Zd is None:
            continue
        np.add(0.0, d0, out=d)
        c2 *= s
        c2 *= 2.0
        d += c2
        c3 *= z2
        c3 *= 3.0
        d += c3
        Zd[r:r + rows, cols] = d


def assumed_stack(x, xdot, rows: Mapping[int, slice], t_start: float, tau: np.ndarray,
                  responses: Mapping, t_next: float):
    """ẑ_j(·; t_{k+1}) of eq. (4) for every agent of stacked previous plans ``(x, xdot)``
    (``rows[j]``: agent j's rows, all plans from ``t_start`` on ``tau``), on the same grid from
    ``t_next``: the numbers of :func:`ntgpy.distributed.assumed_trajectory` agent by agent.

    On [t_{k+1}, t_k + T] the plans' cubic Hermite interpolant, evaluated once for all rows; on
    [t_k + T, t_{k+1} + T] each agent's linear response ``responses[j]`` (a
    :class:`~ntgpy.distributed.exchange.LinearResponse`) from its plan's last sample.
    Returns ``(Z, Zdot)``, shaped like ``x``.
    """
    tglob = t_next + tau
    t_end = t_start + float(tau[-1])
    head = tglob <= t_end + 1e-12
    Z = np.empty_like(x)
    Zd = np.empty_like(x)
    h = int(np.count_nonzero(head))  # a prefix: tglob increases
    if h:
        tq, t = tglob[:h], t_start + tau
        if x.dtype == np.float64 and xdot.dtype == np.float64 and np.isfinite(tq).all():
            _hermite_at(t, x, xdot, tq, Z[:, :h], Zd[:, :h])
        else:  # (not seen: the interpolant itself)
            S = cubic_hermite(t, x, xdot)
            Z[:, :h], Zd[:, :h] = S(tq), S(tq, 1)
    tail = ~head
    if tail.any():
        s = tglob[tail] - t_end
        groups: dict = {}  # agents sharing one response (one agent type): one batched call
        for j, r in rows.items():
            groups.setdefault(id(responses[j]), []).append(j)
        cols = np.flatnonzero(tail)
        for js in groups.values():
            resp = responses[js[0]]
            Zt = resp.many(np.stack([x[rows[j], -1] for j in js]), s)
            Zdt = resp.A @ Zt
            idx = row_index(rows, js)
            Z[np.ix_(idx, cols)] = Zt.reshape(-1, s.size)
            Zd[np.ix_(idx, cols)] = Zdt.reshape(-1, s.size)
    return Z, Zd


class StackParams:
    """Problem 1's parameters of one agent, its neighbours' then its own assumed states
    (ẑ_{−i}, ẑ_i, eq. (3)), read from a :class:`TrajectoryStack` from ``t_now`` at local
    times: ``params(s) → (len(index), len(s))``, the rows ``index`` of
    :meth:`TrajectoryStack.values`. Each answer is kept (read-only) for its times: one step
    asks for the same times several times (NLP, sampling, records).
    """

    __slots__ = ("stack", "index", "group", "answers")

    def __init__(self, stack: TrajectoryStack, index: np.ndarray, group=None):
        self.stack, self.index = stack, index
        # (ParamsGroup, this member's position in it), whose answers are kept; or None
        self.group = group
        self.answers: dict | None = {} if group is None else None

    def __call__(self, s):
        if self.group is not None:  # every member of the group at once, kept by the group
            g, k = self.group
            return g.values(s)[k]
        s = _times(s)
        key = s.tobytes()
        out = self.answers.get(key)
        if out is None:
            out = self.answers[key] = self.stack.values(s)[self.index]
            out.setflags(write=False)
        return out


class ParamsGroup:
    """The :class:`StackParams` of ``count`` agents with the same number of parameter rows
    (``index``: their rows of ``stack``, concatenated in order), answered together: a time
    grid asked of one member (:attr:`members`) is gathered for all in one row gather of
    :meth:`TrajectoryStack.values` (the same numbers as each alone), each member's answer a
    read-only view of it. (The members refer to the group, not the group to them: no
    reference cycle keeps a step's arrays alive after it.)"""

    def __init__(self, stack: TrajectoryStack, index: np.ndarray, count: int):
        self.stack, self.index, self.count = stack, index, int(count)
        if self.count < 1 or index.size % self.count:
            raise ValueError(f"index must hold count={count!r} members' rows of one length, "
                             f"got {index.size} rows")
        self.nrows = index.size // self.count
        self._answers: dict = {}

    @property
    def members(self) -> list:
        """New :class:`StackParams` of the members, in order."""
        n = self.nrows
        return [StackParams(self.stack, self.index[k * n:(k + 1) * n], (self, k))
                for k in range(self.count)]

    def values(self, s) -> np.ndarray:
        """All members' parameters at local times ``s``: ``(members, rows, len(s))``,
        read-only, kept per ``s``."""
        s = _times(s)
        key = s.tobytes()
        out = self._answers.get(key)
        if out is None:
            V = self.stack.values(s)[self.index]
            V.setflags(write=False)
            out = self._answers[key] = V.reshape(self.count, self.nrows, s.size)
        return out


def spline_samples(system, basis, coefs: Sequence[np.ndarray], tau: np.ndarray,
                   params: Sequence) -> list:
    """States and inputs ``(nstates + ninputs, len(tau))`` of several trajectories of one flat
    system and spline space (``coefs[k]``, stacked output-major, as
    :class:`~ntgpy.trajectory.SplineTrajectory`) at the local grid ``tau`` (from 0), their
    parameters ``params[k]`` at ``tau``: ``SplineTrajectory(...).sample(tau)`` for each, with
    one B-spline evaluation per derivative order and one call of the flat maps for all.
    ``params`` may also be all of them stacked already, ``(nparams, len(coefs) · len(tau))``
    (trajectory-major along time).

    ``basis`` must be one :class:`~ntgpy.bspline.BSplineBasis` (shared by every output).
    """
    if not isinstance(basis, BSplineBasis):
        raise TypeError(f"basis must be a BSplineBasis, got {type(basis).__name__}")
    no, nc, K = system.noutputs, basis.ncoef, len(coefs)
    t0, t1 = basis.interval
    C = np.hstack([np.asarray(c, dtype=float).reshape(no, nc).T for c in coefs])
    spl = BSpline.construct_fast(basis.knots, np.ascontiguousarray(C), basis.degree,
                                 extrapolate=False)
    loc = np.clip(tau + t0, t0, t1)
    vals = {d: spl(loc, nu=d) for d in sorted({d for _, d in system.flag_index})}
    T = tau.size
    F = np.empty((len(system.flag_index), K * T))
    for r, (j, d) in enumerate(system.flag_index):
        F[r] = vals[d][:, j::no].T.ravel()  # agent-major along time
    P = None
    if system.nparams:
        P = params if isinstance(params, np.ndarray) else np.hstack(params)
    V = system.maps.value(F, P)
    return [V[:, k * T:(k + 1) * T] for k in range(K)]
