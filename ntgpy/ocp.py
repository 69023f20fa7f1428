"""Optimal control problems over flat outputs, collocated on timepts (layer 3, the definition).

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

This module holds the definition: it turns the user's costs and constraints into SymPy
expressions of the flag, one :class:`ntgpy.nlp.CollocationBlock` per location, and names the
constraint rows (:class:`TranscribedConstraint`). The sparse chain rule to the coefficients
(:class:`ntgpy.nlp.Transcription`, built once per problem) and the callbacks of each solve
(:class:`ntgpy.nlp.NLP`) are in :mod:`ntgpy.nlp`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial

import numpy as np
import sympy

from .bspline import BSplineBasis, BSplineProduct, fit_outputs, output_slices
from .flat import FlatSystem, as_expressions, pointwise_maps, symbolic_call_error
from .nlp import NLP
from .coupled import CoupledFlatSystem, local_symbols, location_specs, per_type
from .location_functions import LocationFunctions, PlainExpressions, as_written
from .transcription_cache import cached_transcription
from .quadrature import quadrature_weights, trapezoid_weights

__all__ = ["Constraint", "OptimalControlProblem", "LocationFunctions", "TranscribedConstraint",
           "trapezoid_weights", "quadrature_weights"]

LOCATIONS = ("initial", "trajectory", "final")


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


@dataclass(frozen=True, eq=False)
class TranscribedConstraint:
    """A named constraint as placed in the NLP (what :meth:`OptimalControlProblem.constraint`
    returns).

    Attributes
    ----------
    name : str
    location : {"initial", "trajectory", "final"}
    rows : slice
        Its rows in the NLP constraint vector: ``nfun * npoints`` rows, function-major and
        time-minor (row ``rows.start + f * npoints + t``).
    functions : slice
        Its functions in the :class:`~ntgpy.nlp.CollocationBlock` of its location.
    npoints : int
        Points of its location (1, or the number of timepts).
    lb, ub : ndarray (nfun, npoints)
        Bounds given at construction (read-only); :meth:`OptimalControlProblem.nlp` may
        replace them per solve.
    linear : bool
        Affine in the coefficients with a Jacobian that is the same at every solve (no
        second derivative, reads no parameter).
    """

    name: str
    location: str
    rows: slice
    functions: slice
    npoints: int
    lb: np.ndarray
    ub: np.ndarray
    linear: bool

    @property
    def nfun(self):
        """Functions (rows per point)."""
        return self.functions.stop - self.functions.start


def _bounds(name, lb, ub, nfun, T):
    """``lb`` and ``ub`` broadcast to ``(nfun, T)``, checked, read-only."""
    out = []
    for value in (lb, ub):
        a = np.asarray(value, dtype=float)
        if a.ndim == 1 and nfun > 1 and a.size == nfun:
            a = a[:, None]
        try:
            a = np.array(np.broadcast_to(a, (nfun, T)), dtype=float)
        except ValueError:
            raise ValueError(
                f"bounds of constraint {name!r} must broadcast to (nrows={nfun}, T={T}), "
                f"got shape {a.shape}") from None
        a.setflags(write=False)
        out.append(a)
    lb, ub = out
    if np.any(np.isnan(lb)) or np.any(np.isnan(ub)):
        raise ValueError(f"bounds of constraint {name!r} contain NaN")
    if np.any(lb == np.inf) or np.any(ub == -np.inf):
        raise ValueError(f"bounds of constraint {name!r}: lb may not be +inf nor ub -inf")
    bad = lb > ub
    if np.any(bad):
        i = tuple(np.argwhere(bad)[0])
        raise ValueError(f"bounds of constraint {name!r}: lb > ub at index {i} "
                         f"({lb[i]} > {ub[i]})")
    return lb, ub


def _write_bounds(name, lb, ub, nfun, T, cl, cu, rows):
    """``cl[rows], cu[rows] = lb, ub`` broadcast to ``(nfun, T)``, checked as :func:`_bounds`
    checks them, through views instead of two checked copies (the per-solve path of
    :meth:`OptimalControlProblem.constraint_bounds`); any other bound gets its error."""
    try:
        a, b = (np.asarray(v, dtype=float) for v in (lb, ub))
        a, b = (v[:, None] if v.ndim == 1 and nfun > 1 and v.size == nfun else v for v in (a, b))
        # lb <= ub is False at a NaN too; the assignments raise unless both broadcast
        if (max(a.ndim, b.ndim) <= 2 and (a <= b).all() and not (a == np.inf).any()
                and not (b == -np.inf).any()):
            cl[rows].reshape(nfun, T)[...], cu[rows].reshape(nfun, T)[...] = a, b
            return
    except (TypeError, ValueError):
        pass
    a, b = _bounds(name, lb, ub, nfun, T)   # raises its error
    cl[rows], cu[rows] = a.ravel(), b.ravel()


class OptimalControlProblem:
    """A finite-horizon optimal control problem on a flat system, collocated on timepts.

    Parameters
    ----------
    system : FlatSystem
    basis : BSplineBasis or BSplineProduct
        Spline space of every flat output, or one per output; its interval is the horizon.
    timepts : array_like
        Collocation timepts in the basis interval, increasing, at least 2. The integral cost is
        the trapezoid rule over them, trajectory constraints hold at each of them.
    integral_cost, terminal_cost, initial_cost : callable, optional
        ``L(x, u, p)`` returning one expression.
    initial, trajectory, final : sequence of Constraint
        Constraints at ``t0``, at every timept, and at ``t0 + T``.
    quadrature : {"trapezoid", "simpson"} or array_like (len(timepts),)
        Rule for the integral cost over the timepts (NTG and the paper: trapezoid) or weights.

    Attributes
    ----------
    system, basis, timepts, quadrature :
        As given.
    weights : ndarray (len(timepts),)
        Quadrature weights of the integral cost.
    nvars, ncons : int
        Numbers of NLP variables (stacked coefficients) and constraint rows.
    coef_slices : tuple of slice
        Flat output ``j``'s coefficients in the stacked vector.
    constraints : tuple of TranscribedConstraint
        In row order.
    transcription : ntgpy.nlp.Transcription
        The blocks (initial point, timepts, final point) and the sparse chain rule, built once
        (:func:`ntgpy.transcription_cache.cached_transcription`).
    transcription_cached : bool
        Whether the transcription was loaded from the cache (built before with the same
        basis, timepts, quadrature and the maps' structure) instead of assembled.
    functions : tuple of LocationFunctions
        The costs and constraints per location in symbols ``state_symbols``,
        ``input_symbols`` (tuples of sympy.Symbol) and the system's parameters.

    Notes
    -----
    The decision variables are the coefficients of all flat outputs stacked,
    ``c = (c_0, ..., c_{noutputs-1})`` (:attr:`coef_slices`). For the paper's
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
            kind = f"{type(system).__module__}.{type(system).__qualname__}"
            raise TypeError(f"system must be a FlatSystem (ntgpy.FlatSystem), got {kind}" + (
                "; convert it by ntgpy.interop.control.flat_system" * kind.startswith("control")))
        if not isinstance(basis, (BSplineBasis, BSplineProduct)):
            raise TypeError(f"basis must be a BSplineBasis or a BSplineProduct, got "
                            f"{type(basis).__name__}")
        try:
            basis.output_bases(system.noutputs, system.nderivs)
        except ValueError as exc:
            raise ValueError(f"basis: {exc}") from None
        tp = np.asarray(timepts, dtype=float)
        if tp.ndim != 1 or tp.size < 2:
            raise ValueError(f"timepts must be a 1-D array of at least 2 points, got shape "
                             f"{tp.shape}")
        if not np.all(np.isfinite(tp)) or not np.all(np.diff(tp) > 0):
            raise ValueError(f"timepts must be finite and strictly increasing, got "
                             f"{np.array2string(tp, threshold=8)}")
        t0, t1 = basis.interval
        if tp[0] < t0 - 1e-12 or tp[-1] > t1 + 1e-12:
            raise ValueError(f"timepts must lie in the basis interval [{t0:g}, {t1:g}], got "
                             f"[{tp[0]:g}, {tp[-1]:g}]")
        self.system = system
        self.basis = basis
        self.timepts = tp
        self.quadrature = quadrature
        self.weights = quadrature_weights(tp, quadrature)
        self.coef_slices = output_slices(basis, system.noutputs)
        self.nvars = self.coef_slices[-1].stop
        times = {"initial": np.array([t0]), "trajectory": tp, "final": np.array([t1])}
        costs = {"initial": initial_cost, "trajectory": integral_cost, "final": terminal_cost}
        cons = {"initial": initial, "trajectory": trajectory, "final": final}
        self.state_symbols = tuple(sympy.Symbol(f"x_{k}", real=True)
                                   for k in range(system.nstates))
        self.input_symbols = tuple(sympy.Symbol(f"u_{k}", real=True)
                                   for k in range(system.ninputs))
        # every location's expressions, then all maps in one build (one library), then blocks
        pending, specs, taken, row, blocks, records, functions = [], [], set(), 0, [], [], []
        coupled = isinstance(system, CoupledFlatSystem)
        for loc in LOCATIONS:
            sp_, finish, placed = (self._coupled_location if coupled else self._location)(
                loc, costs[loc], cons[loc], times[loc].size, row, taken)
            taken.update(p[0] for p in placed)
            pending.append((loc, row, finish, placed, slice(len(specs), len(specs) + len(sp_))))
            specs, row = specs + sp_, placed[-1][2].stop if placed else row
        maps = pointwise_maps(specs, systems=system.types if coupled else (system,))
        for loc, first_row, finish, placed, at in pending:
            T, (fun, written, has_cost) = times[loc].size, finish(maps[at])
            functions.append((loc, written))   # LocationFunctions when read
            blocks.append((loc, times[loc], fun, has_cost,
                           self.weights if loc == "trajectory" else np.ones(T), first_row))
            for name, fs, rows, lb, ub in placed:
                linear = bool(np.all(fun.linear[fs]) and not np.any(fun.reads_params[fs]))
                records.append(TranscribedConstraint(name, loc, rows, fs, T, lb, ub, linear))
        self._functions = tuple(functions)
        self.constraints = tuple(records)
        self._by_name = {c.name: c for c in records}
        # the blocks' flag matrices and the chain rule, from the cache when there
        self.transcription, self.transcription_cached = cached_transcription(
            basis, system, blocks, self.nvars)
        self.ncons = self.transcription.ncons

    def _location(self, loc, cost_fn, constraints, T, row, taken):
        """Map specs, ``finish(maps) -> (map, written, has-cost)`` (``written()``: the cost
        and constraints as written) and placed constraints of a location (``taken``: earlier
        names)."""
        exprs, cost = self._cost_expressions(loc, cost_fn)
        placed, plain = [], []  # expressions in x, u, p (PlainExpressions)
        for k, c in enumerate(constraints):
            name, ge, gs = self._constraint_expressions(loc, k, c, taken, placed)
            lb, ub = _bounds(name, c.lb, c.ub, len(ge), T)
            placed.append((name, slice(len(exprs), len(exprs) + len(ge)),
                           slice(row, row + len(ge) * T), lb, ub))
            exprs.extend(ge)
            plain.append(gs)
            row += len(ge) * T
        s = self.system
        written = partial(as_written, cost, plain)
        return ([(exprs, s.flag_variables, s.param_symbols)],
                lambda maps: (maps[0], written, bool(cost)), placed)

    def _coupled_location(self, loc, cost_fn, constraints, T, row, taken):
        """:meth:`_location` of a :class:`CoupledFlatSystem`: each type's cost and constraints
        on its own states and inputs, one map per type (:func:`~ntgpy.coupled.location_map`);
        the cost the sum over agents, a constraint's rows agent after agent."""
        s, ntypes = self.system, len(self.system.types)
        costs = per_type(f"the {loc} cost", cost_fn, ntypes, optional=True)
        symbols = [local_symbols(t) for t in s.types]
        local, plain = [], []  # per type: expressions on its flag; cost and constraints in x, u
        for k, t in enumerate(s.types):
            ce, cs = self._cost_expressions(loc, costs[k], t, symbols[k])
            local.append(ce)
            plain.append([cs if cs else None])
        nf = int(any(c is not None for c in costs))
        placed, counts = [], []
        for c_k, c in enumerate(constraints):
            funs = per_type(f"{loc} constraint {c_k}", getattr(c, "fun", c), ntypes)
            for k, t in enumerate(s.types):
                name, ge, gs = self._constraint_expressions(
                    loc, c_k, replace(c, fun=funs[k]) if isinstance(c, Constraint) else c,
                    taken, placed, t, symbols[k])
                local[k].extend(ge)
                plain[k].append(gs)
            counts.append(np.array([len(plain[k][-1]) for k in s.agent_types]))
            total = int(counts[-1].sum())
            placed.append((name, slice(nf, nf + total), slice(row, row + total * T),
                           *_bounds(name, c.lb, c.ub, total, T)))
            nf, row = nf + total, row + total * T
        return (*location_specs(s, local, [c is not None for c in costs], counts, symbols,
                                plain, self.state_symbols, self.input_symbols), placed)

    def _expressions(self, label, fun, system=None, symbols=None):
        """``fun`` on the flat maps (expressions of the flag) and, as
        :class:`PlainExpressions`, on plain symbols x, u (``system``, ``symbols``: an agent
        type's and its plain ``(x, u, p)``)."""
        s = self.system if system is None else system
        xs, us = (self.state_symbols, self.input_symbols) if symbols is None else symbols[:2]
        try:
            on_flag = fun(s.state_exprs, s.input_exprs, s.param_symbols)
        except (TypeError, AttributeError) as exc:
            raise symbolic_call_error(f"{label} (x, u, p)", exc) from None
        on_flag = as_expressions(label, on_flag)
        return on_flag, PlainExpressions(label, fun, (xs, us, s.param_symbols), len(on_flag))

    def _cost_expressions(self, loc, cost, system=None, symbols=None):
        """``[expression]`` of the cost at ``loc`` on the flag and on x, u (a
        :class:`PlainExpressions` of one; ``[]`` without)."""
        if cost is None:
            return [], []
        if not callable(cost):
            raise TypeError(f"the {loc} cost must be a callable (x, u, p) -> expression, got "
                            f"{cost!r}")
        ce, cs = self._expressions(f"{loc} cost", cost, system, symbols)
        if len(ce) != 1:
            raise ValueError(f"the {loc} cost must return one expression, got {len(ce)}")
        return ce, cs

    def _constraint_expressions(self, loc, k, c, taken, placed, system=None, symbols=None):
        """Name and expressions (on the flag, on x, u) of constraint ``c``, the ``k``-th at
        ``loc``."""
        if not isinstance(c, Constraint):
            raise TypeError(f"{loc} constraints must be Constraint objects, got {c!r}")
        if not callable(c.fun):
            raise TypeError(f"Constraint.fun must be callable, got {c.fun!r}")
        name = c.name if c.name is not None else f"{loc}[{k}]"
        if name in taken or name in {p[0] for p in placed}:
            raise ValueError(f"duplicate constraint name {name!r}")
        return (name, *self._expressions(f"constraint {name!r}", c.fun, system, symbols))

    @property
    def functions(self):
        """The costs and constraints per location as written (:class:`LocationFunctions`),
        built on first access (the user's functions called on plain symbols; on a
        :class:`CoupledFlatSystem` O(N) SymPy)."""
        if not all(isinstance(f, LocationFunctions) for f in self._functions):
            self._functions = tuple(f if isinstance(f, LocationFunctions) else
                                    LocationFunctions(f[0], *f[1]())
                                    for f in self._functions)
        return self._functions

    # ----------------------------------------------------------------------------------------
    @property
    def constraint_names(self):
        return [c.name for c in self.constraints]

    def constraint(self, name):
        """The :class:`TranscribedConstraint` called ``name``.

        Raises
        ------
        ValueError
            No constraint has that name.
        """
        try:
            return self._by_name[name]
        except (KeyError, TypeError):
            raise ValueError(f"unknown constraint name {name!r}; known: "
                             f"{self.constraint_names}") from None

    def constraint_slice(self, name):
        """Rows of constraint ``name`` in the NLP constraint vector (f-major, time-minor)."""
        return self.constraint(name).rows

    def constraint_bounds(self, bounds=None):
        """The NLP's bound vectors ``(cl, cu)``, shape ``(ncons,)`` each.

        Parameters
        ----------
        bounds : dict, optional
            ``{constraint name: (lb, ub)}`` replacing the bounds given at construction
            (broadcast like :class:`Constraint`'s).
        """
        if bounds is not None and not isinstance(bounds, dict):
            raise TypeError(f"bounds must be a dict {{name: (lb, ub)}}, got {bounds!r}")
        bounds = dict(bounds or {})
        if "_base_bounds" not in self.__dict__:   # the construction's, once (they are fixed)
            self._base_bounds = np.empty((2, self.ncons))
            for c in self.constraints:
                self._base_bounds[:, c.rows] = c.lb.ravel(), c.ub.ravel()
        cl, cu = self._base_bounds.copy()
        for c in self.constraints:
            if c.name in bounds:
                try:
                    blb, bub = bounds.pop(c.name)
                except (TypeError, ValueError):
                    raise TypeError(f"bounds[{c.name!r}] must be a pair (lb, ub)") from None
                _write_bounds(c.name, blb, bub, c.nfun, c.npoints, cl, cu, c.rows)
        if bounds:
            raise ValueError(f"unknown constraint name(s) in bounds: {sorted(bounds)}; "
                             f"known: {self.constraint_names}")
        return cl, cu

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
        ntgpy.nlp.NLP
        """
        block_params = [self.params_at(params, b.times) for b in self.transcription.blocks]
        cl, cu = self.constraint_bounds(bounds)
        return NLP(self.transcription, block_params, cl, cu)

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
                raise ValueError(f"params(t) must return shape ({npar}, {times.size}), got "
                                 f"{P.shape}")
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

    def flag(self, coefs, times):
        """Flag ``(nflag, len(times))`` of the splines with stacked ``coefs`` at ``times``."""
        c = self._check_coefs(coefs)
        bases = self.basis.output_bases(self.system.noutputs)
        return np.array([bases[j].collocation(times, d) @ c[self.coef_slices[j]]
                         for j, d in self.system.flag_index])

    def _check_coefs(self, coefs):
        c = np.asarray(coefs, dtype=float)
        if c.shape != (self.nvars,):
            raise ValueError(f"coefs must have shape ({self.nvars},), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("coefs must be finite")
        return c

    def coefs_from_flat_outputs(self, times, outputs):
        """Least-squares coefficients whose flat outputs fit ``outputs`` ``(noutputs, T)``: a
        starting guess (of least norm when ``times`` do not determine every coefficient)."""
        Y = np.asarray(outputs, dtype=float)
        if Y.shape != (self.system.noutputs, np.size(times)):
            raise ValueError(f"outputs must have shape ({self.system.noutputs}, {np.size(times)}),"
                             f" got {Y.shape}")
        return fit_outputs(self.basis, times, Y)

    def __repr__(self):
        return (f"OptimalControlProblem(system={self.system.name!r}, nvars={self.nvars}, "
                f"ncons={self.ncons}, timepts={self.timepts.size}, "
                f"constraints={self.constraint_names})")


