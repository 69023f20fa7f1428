"""Optimal control problems over flat outputs, transcribed to an NLP by collocation (layer 3).

This is the NTG transcription used in Section V of Dunbar (CDC 2006): every flat output is a
B-spline (:class:`ntgpy.bspline.BSplineBasis`); costs and constraints are evaluated at
collocation timepts (NTG's "breakpoints"); the decision variables are the stacked spline
coefficients, and states and inputs follow from the flag through the flat system
(:class:`ntgpy.flat.FlatSystem`), never from extra decision variables.

* Integral cost ∫ L(x, u, p) dt: trapezoid rule over the timepts.
* Terminal (and initial) cost: evaluated at the window's end (start).
* Constraints ``lb <= g(x, u, p) <= ub`` at the initial time, at every timept ("trajectory"),
  or at the final time; equalities when ``lb == ub``. Bounds may vary over the timepts and may
  be replaced per solve (the RHC loop moves the initial condition; Problem 1's constraints (9)
  and (10) have time-varying right-hand sides).

Every pointwise function and its exact first and second derivatives with respect to the flag
come from :class:`ntgpy.flat.PointwiseMap`; they are chained to the coefficients through the
constant collocation matrices. Because a flag entry at time t depends on at most
``degree + 1`` coefficients of one output, all the chain-rule sums are fixed sparse linear maps
from pointwise derivative values to the nonzeros of the gradient, the Jacobian and the Hessian
of the Lagrangian. They are built once (at problem construction) and applied in each callback
as one sparse matrix-vector product.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import sympy

from .bspline import BSplineBasis
from .flat import FlatSystem, PointwiseMap, as_expressions

__all__ = ["Constraint", "OptimalControlProblem", "NLP", "Trajectory", "trapezoid_weights",
           "quadrature_weights"]

_LOCATIONS = ("initial", "trajectory", "final")


@dataclass(frozen=True)
class Constraint:
    """``lb <= fun(x, u, p) <= ub`` at the point(s) of one location.

    Parameters
    ----------
    fun : callable
        ``fun(x, u, p)`` returning an expression or a sequence of them, where ``x``, ``u`` are
        tuples of the system's state and input expressions and ``p`` its parameter symbols.
    lb, ub : float or array_like, optional
        Bounds, broadcast to ``(nrows, T)`` for trajectory constraints (a 1-D array of length
        ``nrows`` is per row; for a single-row constraint a 1-D array of length ``T`` is per
        timept). ``-inf``/``inf`` mean unbounded; ``lb == ub`` an equality.
    name : str, optional
        Used to replace the bounds per solve (``bounds={name: (lb, ub)}``).

    Examples
    --------
    >>> c = Constraint(lambda x, u, p: u, lb=-1, ub=1, name="input")
    """

    fun: object
    lb: object = -np.inf
    ub: object = np.inf
    name: str | None = None

    @classmethod
    def equality(cls, fun, value, name=None):
        """``fun(x, u, p) == value``."""
        return cls(fun, value, value, name)


def trapezoid_weights(timepts):
    """Weights ``w`` with ``sum(w * y(timepts)) ≈ ∫ y dt`` by the trapezoid rule.

    Examples
    --------
    >>> trapezoid_weights([0.0, 0.5, 1.0])
    array([0.25, 0.5 , 0.25])
    """
    t = np.asarray(timepts, dtype=float)
    dt = np.diff(t)
    w = np.zeros_like(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def quadrature_weights(timepts, rule="trapezoid"):
    """Weights of a quadrature rule on ``timepts``: ``"trapezoid"`` or ``"simpson"``.

    The trapezoid rule is NTG's and the paper's. Simpson's rule (``scipy.integrate.simpson``,
    which is linear in the integrand, applied to unit vectors) is exact for cubics on pairs
    of intervals; it is offered for problems whose integrand the trapezoid rule would bias.

    Examples
    --------
    >>> quadrature_weights([0.0, 0.5, 1.0], "simpson")
    array([0.16666667, 0.66666667, 0.16666667])
    """
    if rule == "trapezoid":
        return trapezoid_weights(timepts)
    if rule == "simpson":
        from scipy.integrate import simpson

        t = np.asarray(timepts, dtype=float)
        return simpson(np.eye(t.size), x=t, axis=1)
    raise ValueError(f"quadrature must be 'trapezoid' or 'simpson', got {rule!r}")


@dataclass(frozen=True)
class Trajectory:
    """States, inputs and flat outputs on a time grid (python-control's vocabulary).

    Attributes
    ----------
    time : ndarray (T,)
    states : ndarray (nstates, T)
    inputs : ndarray (ninputs, T)
    outputs : ndarray (noutputs, T)
        The flat outputs.
    flag : ndarray (nflag, T)
        Flat outputs and their derivatives, in :attr:`FlatSystem.flag_index` order.
    """

    time: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    flag: np.ndarray


def _broadcast_bounds(name, value, nrows, T):
    a = np.asarray(value, dtype=float)
    if a.ndim == 1 and nrows > 1 and a.size == nrows:
        a = a[:, None]
    try:
        return np.array(np.broadcast_to(a, (nrows, T)), dtype=float)
    except ValueError:
        raise ValueError(
            f"bounds of constraint {name!r} must broadcast to (nrows={nrows}, T={T}), "
            f"got shape {a.shape}") from None


class _Location:
    """Collocation data of one location (initial point, trajectory timepts or final point)."""

    def __init__(self, name, times, basis, system):
        self.name = name
        self.times = np.asarray(times, dtype=float)
        self.T = self.times.size
        nc = basis.ncoef
        blocks = []
        cache = {}
        for j, d in system.flag_index:
            if d not in cache:
                cache[d] = sp.csr_array(basis.collocation(self.times, d))
            row = [None] * system.noutputs
            row[j] = cache[d]
            for k in range(system.noutputs):
                if row[k] is None:
                    row[k] = sp.csr_array((self.T, nc))
            blocks.append(row)
        # M maps stacked coefficients to the flag at every point: row v*T + t is flag entry v
        # at time t.
        self.M = sp.csr_array(sp.block_array(blocks, format="csr"))


class OptimalControlProblem:
    """A finite-horizon optimal control problem on a flat system, collocated on timepts.

    Parameters
    ----------
    system : FlatSystem
    basis : BSplineBasis
        Spline space of every flat output; its interval is the horizon ``[t0, t0 + T]``.
    timepts : array_like
        Collocation timepts in the basis interval, increasing, at least 2. The integral cost is
        the trapezoid rule over them, trajectory constraints hold at each of them.
    integral_cost, terminal_cost, initial_cost : callable, optional
        ``L(x, u, p)`` returning one expression.
    initial, trajectory, final : sequence of Constraint
        Constraints at ``t0``, at every timept, and at ``t0 + T``.
    quadrature : {"trapezoid", "simpson"}
        Rule for the integral cost over the timepts (NTG and the paper: trapezoid).

    Notes
    -----
    The decision variables are the coefficients of all flat outputs stacked,
    ``c = (c_0, ..., c_{noutputs-1})``, each of length ``basis.ncoef``. For the paper's
    centralized problem (three angles, 8 intervals, degree 5, C²) that is 81 variables; for
    each agent of the distributed problem, 27.

    Examples
    --------
    Rest-to-rest double integrator on [0, 1]: minimise ∫u², u = ÿ.

    >>> from ntgpy import FlatSystem, BSplineBasis
    >>> di = FlatSystem(states=lambda y, p: [y[0][0], y[0][1]], inputs=lambda y, p: [y[0][2]])
    >>> ocp = OptimalControlProblem(
    ...     di, BSplineBasis.uniform(0, 1, 4, 5, 2), np.linspace(0, 1, 21),
    ...     integral_cost=lambda x, u, p: u[0]**2,
    ...     initial=[Constraint.equality(lambda x, u, p: x, [0, 0])],
    ...     final=[Constraint.equality(lambda x, u, p: x, [1, 0])])
    >>> ocp.nvars
    15
    """

    def __init__(self, system, basis, timepts, integral_cost=None, terminal_cost=None,
                 initial_cost=None, initial=(), trajectory=(), final=(), quadrature="trapezoid"):
        if not isinstance(system, FlatSystem):
            raise TypeError(f"system must be a FlatSystem, got {type(system).__name__}")
        if not isinstance(basis, BSplineBasis):
            raise TypeError(f"basis must be a BSplineBasis, got {type(basis).__name__}")
        if max(system.nderivs) > basis.degree:
            raise ValueError(
                f"the flat system reads derivative {max(system.nderivs)} of its outputs, but a "
                f"spline of degree={basis.degree} has only derivatives up to {basis.degree}; "
                f"use a basis of degree >= {max(system.nderivs)}")
        tp = np.asarray(timepts, dtype=float)
        if tp.ndim != 1 or tp.size < 2:
            raise ValueError(f"timepts must be a 1-D array of at least 2 points, got shape {tp.shape}")
        if not np.all(np.isfinite(tp)) or not np.all(np.diff(tp) > 0):
            raise ValueError("timepts must be finite and strictly increasing")
        t0, t1 = basis.interval
        if tp[0] < t0 - 1e-12 or tp[-1] > t1 + 1e-12:
            raise ValueError(f"timepts must lie in the basis interval [{t0:g}, {t1:g}], got "
                             f"[{tp[0]:g}, {tp[-1]:g}]")
        self.system = system
        self.basis = basis
        self.timepts = tp
        self.quadrature = quadrature
        self.weights = quadrature_weights(tp, quadrature)
        self.nvars = system.noutputs * basis.ncoef
        x = system.state_exprs
        u = system.input_exprs
        p = system.param_symbols
        loc_times = {"initial": [t0], "trajectory": tp, "final": [t1]}
        costs = {"initial": initial_cost, "trajectory": integral_cost, "final": terminal_cost}
        cons = {"initial": initial, "trajectory": trajectory, "final": final}
        self.locations = {}
        self.constraints = []  # (name, location, first row, nrows, lb, ub, linear)
        self._cost_rows = {}
        names = set()
        row = 0
        self._loc_data = []
        for L in _LOCATIONS:
            loc = _Location(L, loc_times[L], basis, system)
            exprs = []
            has_cost = costs[L] is not None
            if has_cost:
                if not callable(costs[L]):
                    raise TypeError(f"the {L} cost must be a callable (x, u, p) -> expression")
                ce = as_expressions(f"{L} cost", costs[L](x, u, p))
                if len(ce) != 1:
                    raise ValueError(f"the {L} cost must return one expression, got {len(ce)}")
                exprs.append(ce[0])
            loc.has_cost = has_cost
            loc.row0 = row
            cons_list = list(cons[L])
            for k, c in enumerate(cons_list):
                if not isinstance(c, Constraint):
                    raise TypeError(f"{L} constraints must be Constraint objects, got {c!r}")
                if not callable(c.fun):
                    raise TypeError(f"Constraint.fun must be callable, got {c.fun!r}")
                name = c.name if c.name is not None else f"{L}[{k}]"
                if name in names:
                    raise ValueError(f"duplicate constraint name {name!r}")
                names.add(name)
                ge = as_expressions(f"constraint {name!r}", c.fun(x, u, p))
                lb = _broadcast_bounds(name, c.lb, len(ge), loc.T)
                ub = _broadcast_bounds(name, c.ub, len(ge), loc.T)
                _check_bounds(name, lb, ub)
                first_fun = len(exprs)
                exprs.extend(ge)
                self.constraints.append(dict(name=name, location=L, fun0=first_fun,
                                             nrows=len(ge), row0=row, lb=lb, ub=ub))
                row += len(ge) * loc.T
            loc.ncons_fun = len(exprs) - int(has_cost)
            loc.map = PointwiseMap(exprs, system.flag_variables, p)
            self.locations[L] = loc
        self.ncons = row
        self._constraint_by_name = {c["name"]: c for c in self.constraints}
        for c in self.constraints:
            m = self.locations[c["location"]].map
            sl = slice(c["fun0"], c["fun0"] + c["nrows"])
            c["linear"] = bool(np.all(m.linear[sl]) and not np.any(m.reads_params[sl]))
        self._build_assembly()

    # ----------------------------------------------------------------------------------------
    def _build_assembly(self):
        """Sparse maps from pointwise derivative values to gradient/Jacobian/Hessian nonzeros.

        Chain rule through the collocation matrices: with flag entry v at time t equal to
        ``M[v*T + t] @ c``, a pointwise function g has ``∂g/∂c = Σ_v ∂g/∂v · M[v*T + t]`` and
        ``∂²g/∂c² = Σ_{v,w} ∂²g/∂v∂w · M[v*T+t]^T M[w*T+t]``; every term is fixed but for the
        pointwise factor, so each callback is one sparse product.
        """
        n = self.nvars
        # Stacked flag matrix over locations.
        self._M_all = sp.csr_array(sp.vstack([loc.M for loc in self.locations.values()]))
        off = 0
        for loc in self.locations.values():
            loc.flag_slice = slice(off, off + loc.M.shape[0])
            off += loc.M.shape[0]
        # Pointwise value index space: all functions at all locations, f-major, time-minor.
        jrows, jcols, jq, jvals = [], [], [], []     # constraint Jacobian
        gcols, gq, gvals = [], [], []                # objective gradient
        hr, hc, hq, hv = [], [], [], []              # Hessian lower triangle
        hmult_row = []                               # per Hessian pointwise value: row or -1
        hmult_w = []                                 # ... and its cost weight
        qj = qh = qp = 0
        rrow = []
        self._value_cost_w = []
        for loc in self.locations.values():
            T = loc.T
            Mcoo = loc.M.tocoo()
            mrow, mcol, mval = Mcoo.row, Mcoo.col, Mcoo.data
            mvar, mt = np.divmod(mrow, T)
            order = np.argsort(mvar, kind="stable")
            mvar, mt, mcol, mval = mvar[order], mt[order], mcol[order], mval[order]
            starts = np.searchsorted(mvar, np.arange(loc.map.variables.__len__() + 1))
            w = self.weights if loc.name == "trajectory" else np.ones(T)
            loc.w = w
            m = loc.map
            cost_f = 0 if loc.has_cost else -1
            # rows of constraint function f at time t
            def conrow(f, t, loc=loc):
                return loc.row0 + (f - int(loc.has_cost)) * T + t
            loc.jq0 = qj
            for k, (f, v) in enumerate(zip(m.jac_fun, m.jac_var)):
                s = slice(starts[v], starts[v + 1])
                t, col, val = mt[s], mcol[s], mval[s]
                q = qj + k * T + t
                if f == cost_f:
                    gcols.append(col); gq.append(q); gvals.append(val * w[t])
                else:
                    jrows.append(conrow(f, t)); jcols.append(col); jq.append(q); jvals.append(val)
            qj += len(m.jac_fun) * T
            loc.hq0 = qh
            # Second derivatives of different functions w.r.t. the same pair (v, w) are summed
            # first (matrix R below), so B works on distinct pairs only.
            nh = len(m.hess_fun)
            pairs, pidx = np.unique(np.stack([m.hess_var, m.hess_var2]).reshape(2, -1), axis=1,
                                    return_inverse=True)
            pidx = np.asarray(pidx).ravel()
            for k, (v, v2) in enumerate(pairs.T):
                s1 = slice(starts[v], starts[v + 1])
                s2 = slice(starts[v2], starts[v2 + 1])
                t1, c1, a1 = mt[s1], mcol[s1], mval[s1]
                t2, c2, a2 = mt[s2], mcol[s2], mval[s2]
                # all pairs of entries at the same time t
                i1, i2 = _same_time_pairs(t1, t2)
                t, ca, cb = t1[i1], c1[i1], c2[i2]
                val = a1[i1] * a2[i2]
                if v == v2:
                    keep = ca >= cb
                    t, ca, cb, val = t[keep], ca[keep], cb[keep], val[keep]
                else:
                    val = np.where(ca == cb, 2.0 * val, val)
                hr.append(np.maximum(ca, cb)); hc.append(np.minimum(ca, cb))
                hq.append(qp + k * T + t); hv.append(val)
            if nh:
                ff = np.repeat(m.hess_fun, T)
                tt = np.tile(np.arange(T), nh)
                is_cost = ff == cost_f
                hmult_row.append(np.where(is_cost, -1, conrow(ff, tt)))
                hmult_w.append(np.where(is_cost, w[tt], 0.0))
                rrow.append(qp + np.repeat(pidx, T) * T + tt)
            qh += nh * T
            qp += pairs.shape[1] * T
        self._nq_jac, self._nq_hess = qj, qh
        cat = lambda parts, dt=float: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt)
        # Jacobian
        jrows, jcols, jq, jvals = cat(jrows, np.intp), cat(jcols, np.intp), cat(jq, np.intp), cat(jvals)
        key = jrows * n + jcols
        ukey, e = np.unique(key, return_inverse=True)
        self._jac_rows, self._jac_cols = np.divmod(ukey, n)
        self._A_jac = sp.csr_array((jvals, (e, jq)), shape=(ukey.size, qj))
        # Gradient
        self._A_grad = sp.csr_array((cat(gvals), (cat(gcols, np.intp), cat(gq, np.intp))),
                                    shape=(n, qj))
        # gradient and Jacobian values in one product (IPOPT asks for both at each iterate)
        self._A_gj = sp.csr_array(sp.vstack([self._A_grad, self._A_jac]))
        # Hessian (lower triangle)
        hr, hc, hq, hv = cat(hr, np.intp), cat(hc, np.intp), cat(hq, np.intp), cat(hv)
        key = hr * n + hc
        ukey, e = np.unique(key, return_inverse=True)
        self._hess_rows, self._hess_cols = np.divmod(ukey, n)
        self._B_hess = sp.csr_array((hv, (e, hq)), shape=(ukey.size, qp))
        rrow = cat(rrow, np.intp)
        self._R_hess = sp.csr_array((np.ones(qh), (rrow, np.arange(qh))), shape=(qp, qh))
        self._hmult_row = cat(hmult_row, np.intp)
        self._hmult_w = cat(hmult_w)
        self._hmult_is_cost = self._hmult_row < 0
        self._hmult_row_safe = np.where(self._hmult_is_cost, 0, self._hmult_row)

    # ----------------------------------------------------------------------------------------
    @property
    def constraint_names(self):
        return [c["name"] for c in self.constraints]

    def constraint_slice(self, name):
        """Rows of constraint ``name`` in the NLP constraint vector (f-major, time-minor)."""
        c = self._get_constraint(name)
        return slice(c["row0"], c["row0"] + c["nrows"] * self.locations[c["location"]].T)

    def _get_constraint(self, name):
        try:
            return self._constraint_by_name[name]
        except KeyError:
            raise ValueError(f"unknown constraint name {name!r}; known: {self.constraint_names}") from None

    def nlp(self, params=None, bounds=None):
        """The NLP of this problem for given parameters and bounds.

        Parameters
        ----------
        params : None, array_like (nparams, len(timepts)) or callable
            External trajectories read by the flat maps: values at the collocation timepts, or
            a callable ``p(t) -> (nparams, len(t))``. Required when ``system.nparams > 0``.
        bounds : dict, optional
            ``{constraint name: (lb, ub)}`` replacing the bounds given at construction.

        Returns
        -------
        NLP
        """
        return NLP(self, params, bounds)

    def params_at(self, params, times):
        """Parameter values ``(nparams, len(times))`` from an array on timepts or a callable."""
        npar = self.system.nparams
        times = np.asarray(times, dtype=float)
        if npar == 0:
            if params is not None and np.size(params(times) if callable(params) else params):
                raise ValueError("params given, but the flat system has nparams=0")
            return np.zeros((0, times.size))
        if params is None:
            raise ValueError(f"the flat system reads nparams={npar} parameters; pass params")
        if callable(params):
            P = np.asarray(params(times), dtype=float)
            if P.shape != (npar, times.size):
                raise ValueError(f"params(t) must return shape ({npar}, {times.size}), got {P.shape}")
        else:
            P0 = np.asarray(params, dtype=float)
            if P0.shape != (npar, self.timepts.size):
                raise ValueError(
                    f"params must have shape (nparams={npar}, len(timepts)={self.timepts.size}),"
                    f" got {P0.shape}")
            if times.shape == self.timepts.shape and np.array_equal(times, self.timepts):
                P = P0
            else:  # linear interpolation between timepts (exact at the timepts)
                P = np.vstack([np.interp(times, self.timepts, row) for row in P0])
        if not np.all(np.isfinite(P)):
            raise ValueError("params must be finite")
        return np.ascontiguousarray(P)

    def flag(self, coefs, times, deriv_offset=0):
        """Flag ``(nflag, len(times))`` of the splines with stacked ``coefs`` at ``times``."""
        c = self._check_coefs(coefs)
        nc = self.basis.ncoef
        out = []
        for j, d in self.system.flag_index:
            out.append(self.basis.collocation(times, d) @ c[j * nc:(j + 1) * nc])
        return np.array(out)

    def _check_coefs(self, coefs):
        c = np.asarray(coefs, dtype=float)
        if c.shape != (self.nvars,):
            raise ValueError(f"coefs must have shape ({self.nvars},), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("coefs must be finite")
        return c

    def trajectory(self, coefs, times=None, params=None):
        """States, inputs and flat outputs of ``coefs`` on ``times`` (default: the timepts).

        With array ``params``, inputs between timepts use linearly interpolated parameters;
        pass a callable for exact values.
        """
        times = self.timepts if times is None else np.asarray(times, dtype=float)
        F = self.flag(coefs, times)
        P = self.params_at(params, times)
        vals = self.system.maps.value(F, P)
        ns = self.system.nstates
        rows0 = [k for k, (j, d) in enumerate(self.system.flag_index) if d == 0]
        return Trajectory(time=times, states=vals[:ns], inputs=vals[ns:], outputs=F[rows0], flag=F)

    def coefs_from_flat_outputs(self, times, outputs):
        """Least-squares coefficients whose flat outputs fit ``outputs`` ``(noutputs, T)``."""
        Y = np.asarray(outputs, dtype=float)
        if Y.shape != (self.system.noutputs, np.size(times)):
            raise ValueError(f"outputs must have shape ({self.system.noutputs}, {np.size(times)}),"
                             f" got {Y.shape}")
        return np.asarray(self.basis.fit(times, Y.T)).T.ravel()

    def __repr__(self):
        return (f"OptimalControlProblem(system={self.system.name!r}, nvars={self.nvars}, "
                f"ncons={self.ncons}, timepts={self.timepts.size}, "
                f"constraints={self.constraint_names})")


def _same_time_pairs(t1, t2):
    """Index pairs (i, j) with ``t1[i] == t2[j]`` (entries sorted by row order in M)."""
    o1 = np.argsort(t1, kind="stable")
    o2 = np.argsort(t2, kind="stable")
    s1, s2 = t1[o1], t2[o2]
    T = int(max(s1.max(initial=-1), s2.max(initial=-1))) + 1
    c1 = np.bincount(s1, minlength=T)
    c2 = np.bincount(s2, minlength=T)
    st1 = np.concatenate([[0], np.cumsum(c1)])
    st2 = np.concatenate([[0], np.cumsum(c2)])
    npair = c1 * c2
    tot = int(npair.sum())
    tt = np.repeat(np.arange(T), npair)
    within = np.arange(tot) - np.repeat(np.concatenate([[0], np.cumsum(npair)[:-1]]), npair)
    cc2 = np.repeat(c2, npair)
    a = within // np.maximum(cc2, 1)
    b = within % np.maximum(cc2, 1)
    return o1[st1[tt] + a], o2[st2[tt] + b]


def _check_bounds(name, lb, ub):
    if np.any(np.isnan(lb)) or np.any(np.isnan(ub)):
        raise ValueError(f"bounds of constraint {name!r} contain NaN")
    if np.any(lb == np.inf) or np.any(ub == -np.inf):
        raise ValueError(f"bounds of constraint {name!r}: lb may not be +inf nor ub -inf")
    bad = lb > ub
    if np.any(bad):
        i = np.argwhere(bad)[0]
        raise ValueError(f"bounds of constraint {name!r}: lb > ub at index {tuple(i)} "
                         f"({lb[tuple(i)]} > {ub[tuple(i)]})")


class NLP:
    """Callbacks of the transcribed problem for one solve (cyipopt's ``problem_obj`` protocol).

    Built by :meth:`OptimalControlProblem.nlp`. Holds the per-solve data (parameters, bounds)
    and small caches keyed on the last ``x``; it shares everything else with its problem, so
    many NLPs of one problem can be solved at once in different threads.

    Attributes
    ----------
    n, m : int
        Numbers of variables and constraints.
    cl, cu : ndarray (m,)
        Constraint bounds.
    """

    def __init__(self, ocp, params=None, bounds=None):
        self.ocp = ocp
        self.n = ocp.nvars
        self.m = ocp.ncons
        self.params = params
        P = {}
        for name, loc in ocp.locations.items():
            P[name] = ocp.params_at(params, loc.times)
        self._P = P
        cl = np.empty(self.m)
        cu = np.empty(self.m)
        bounds = dict(bounds or {})
        for c in ocp.constraints:
            T = ocp.locations[c["location"]].T
            lb, ub = c["lb"], c["ub"]
            if c["name"] in bounds:
                try:
                    blb, bub = bounds.pop(c["name"])
                except (TypeError, ValueError):
                    raise TypeError(f"bounds[{c['name']!r}] must be a pair (lb, ub)") from None
                lb = _broadcast_bounds(c["name"], blb, c["nrows"], T)
                ub = _broadcast_bounds(c["name"], bub, c["nrows"], T)
                _check_bounds(c["name"], lb, ub)
            sl = slice(c["row0"], c["row0"] + c["nrows"] * T)
            cl[sl] = lb.ravel()
            cu[sl] = ub.ravel()
        if bounds:
            raise ValueError(f"unknown constraint name(s) in bounds: {sorted(bounds)}; "
                             f"known: {ocp.constraint_names}")
        self.cl, self.cu = cl, cu
        # Persistent output buffers (constant rows filled once); the per-location Jacobian and
        # Hessian buffers are views into one vector each, the inputs of the assembly products.
        self._jall = np.empty(ocp._nq_jac)
        self._hall = np.empty(ocp._nq_hess)
        self._bufs = {}
        for name, loc in ocp.locations.items():
            vb, jb, hb = loc.map.buffers(loc.T)
            jv = self._jall[loc.jq0:loc.jq0 + jb.size].reshape(jb.shape)
            hv = self._hall[loc.hq0:loc.hq0 + hb.size].reshape(hb.shape)
            jv[...] = jb
            hv[...] = hb
            self._bufs[name] = (vb, jv, hv)
        self._x_flag = None
        self._x_val = None
        self._x_der = None
        self._x_gj = None
        self.nfev = 0
        self.ndev = 0

    # -- pointwise evaluation with caches -----------------------------------------------------
    def _flags(self, x):
        if self._x_flag is None or not np.array_equal(x, self._x_flag):
            Fall = self.ocp._M_all @ x
            self._F = {name: Fall[loc.flag_slice].reshape(-1, loc.T)
                       for name, loc in self.ocp.locations.items()}
            self._x_flag = np.array(x, dtype=float)
        return self._F

    def _values(self, x):
        if self._x_val is None or not np.array_equal(x, self._x_val):
            F = self._flags(x)
            for name, loc in self.ocp.locations.items():
                loc.map._value(F[name], self._P[name], self._bufs[name][0])
            self._x_val = self._x_flag
            self.nfev += 1
        return self._bufs

    def _derivatives(self, x):
        """Pointwise first and second derivatives at ``x`` (computed together, cached)."""
        if self._x_der is None or not np.array_equal(x, self._x_der):
            F = self._flags(x)
            for name, loc in self.ocp.locations.items():
                _, jb, hb = self._bufs[name]
                loc.map._derivs(F[name], self._P[name], jb, hb)
            self._x_der = self._x_flag
            self.ndev += 1
        return self._jall, self._hall

    # -- callbacks ----------------------------------------------------------------------------
    def objective(self, x):
        """Trapezoid integral cost plus initial and terminal costs."""
        bufs = self._values(x)
        total = 0.0
        for name, loc in self.ocp.locations.items():
            if loc.has_cost:
                total += float(bufs[name][0][0] @ loc.w)
        return total

    def _grad_jac(self, x):
        if self._x_gj is None or not np.array_equal(x, self._x_gj):
            self._gj = self.ocp._A_gj @ self._derivatives(x)[0]
            self._x_gj = self._x_der
        return self._gj

    def gradient(self, x):
        return self._grad_jac(x)[: self.n]

    def constraints(self, x):
        bufs = self._values(x)
        parts = [bufs[name][0][int(loc.has_cost):].ravel()
                 for name, loc in self.ocp.locations.items()]
        return np.concatenate(parts) if parts else np.zeros(0)

    def jacobianstructure(self):
        return self.ocp._jac_rows, self.ocp._jac_cols

    def jacobian(self, x):
        """Nonzeros of the constraint Jacobian, in :meth:`jacobianstructure` order."""
        return self._grad_jac(x)[self.n:]

    def hessianstructure(self):
        return self.ocp._hess_rows, self.ocp._hess_cols

    def hessian(self, x, lagrange, obj_factor):
        """Lower triangle of ``obj_factor ∇²f + Σ λ_i ∇²g_i``, in :meth:`hessianstructure` order."""
        o = self.ocp
        if o._nq_hess == 0:
            return np.zeros(o._B_hess.shape[0])
        hv = self._derivatives(x)[1]
        lam = np.asarray(lagrange, dtype=float)
        mult = np.where(o._hmult_is_cost, obj_factor * o._hmult_w,
                        lam[o._hmult_row_safe] if lam.size else 0.0)
        return o._B_hess @ (o._R_hess @ (hv * mult))

    # -- dense/sparse helpers for the scipy back ends -----------------------------------------
    def jacobian_sparse(self, x):
        r, c = self.jacobianstructure()
        return sp.csr_array((self.jacobian(x), (r, c)), shape=(self.m, self.n))

    def hessian_sparse(self, x, lagrange, obj_factor):
        r, c = self.hessianstructure()
        L = sp.coo_array((self.hessian(x, lagrange, obj_factor), (r, c)), shape=(self.n, self.n))
        D = sp.diags_array(L.diagonal())
        return sp.csr_array(L + L.T - D)
