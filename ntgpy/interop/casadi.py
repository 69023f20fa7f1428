"""An ntgpy optimal control problem as the identical NLP in CasADi (needs ``casadi``).

:func:`export` writes the NLP that :meth:`ntgpy.OptimalControlProblem.nlp` solves as CasADi
expressions: the same decision variables (stacked spline coefficients), the same collocation
matrices (the problem's :class:`ntgpy.nlp.Transcription`), the same timepts and quadrature
weights, the same constraint rows in the same order with the same bounds. The pointwise
functions are the problem's own SymPy expressions, translated node by node
(:func:`sympy_to_casadi`): the flat maps x(flag, p), u(flag, p) and the costs and constraints
in x, u, p, composed in CasADi (:func:`location_function`); CasADi then differentiates them
itself. So ``nlpsol`` solves the problem ntgpy solves, by other code: the comparison in
``bench/run.py`` (Dunbar, CDC 2006, Fig. 4 with modern solvers) and a cross-check of ntgpy's
sparse derivatives (``tests/interop``).

Examples
--------
>>> import numpy as np
>>> import ntgpy
>>> from ntgpy import BSplineBasis, Constraint, FlatSystem, OptimalControlProblem
>>> cubic = FlatSystem(states=lambda y, p: [y[0][0]], inputs=lambda y, p: [y[0][1] + y[0][0]**3],
...                    nderivs=1)
>>> ocp = OptimalControlProblem(cubic, BSplineBasis.uniform(0, 2, 4, 3, 2), np.linspace(0, 2, 11),
...                             integral_cost=lambda x, u, p: x[0]**2 + u[0]**2,
...                             initial=[Constraint.equality(lambda x, u, p: x, [1.0])])
>>> cnlp = export(ocp)
>>> sol = cnlp.nlpsol()(**cnlp.arguments(np.zeros(ocp.nvars)))
>>> ours = ntgpy.solve(ocp, np.zeros(ocp.nvars))
>>> bool(abs(float(sol["f"]) - ours.cost) < 1e-12 * ours.cost)   # the same NLP, solved twice
True
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import sympy
from numpy.typing import ArrayLike

try:
    import casadi as ca
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("ntgpy.interop.casadi needs the optional dependency casadi: "
                      "pip install 'casadi>=3.6' (from a checkout: pip install '.[bench]')"
                      ) from exc

from ntgpy.ocp import OptimalControlProblem
from ntgpy.solvers import DEFAULT_IPOPT_OPTIONS

__all__ = ["CasadiNLP", "export", "location_function", "sympy_to_casadi"]

_UNARY = {sympy.sin: ca.sin, sympy.cos: ca.cos, sympy.tan: ca.tan, sympy.asin: ca.asin,
          sympy.acos: ca.acos, sympy.atan: ca.atan, sympy.sinh: ca.sinh, sympy.cosh: ca.cosh,
          sympy.tanh: ca.tanh, sympy.asinh: ca.asinh, sympy.acosh: ca.acosh,
          sympy.atanh: ca.atanh, sympy.exp: ca.exp, sympy.log: ca.log, sympy.Abs: ca.fabs,
          sympy.sign: ca.sign, sympy.floor: ca.floor, sympy.ceiling: ca.ceil,
          sympy.erf: ca.erf}
_RELATIONAL = {sympy.StrictLessThan: operator.lt, sympy.LessThan: operator.le,
               sympy.StrictGreaterThan: operator.gt, sympy.GreaterThan: operator.ge,
               sympy.Equality: ca.eq, sympy.Unequality: ca.ne}


def sympy_to_casadi(expr: sympy.Basic, symbols: Mapping[sympy.Symbol, Any],
                    memo: dict | None = None) -> Any:
    """The SymPy expression ``expr`` as a CasADi expression.

    Written by hand because SymPy's ``lambdify`` (the library route) prints floats with 15
    significant digits, which moves constants by up to an ulp, and rebuilds shared
    subexpressions; here every number is the exact double and every distinct subexpression
    becomes one CasADi node (``memo``).

    Parameters
    ----------
    expr : sympy.Expr
    symbols : dict
        ``{sympy.Symbol: casadi expression}`` for every free symbol of ``expr``.
    memo : dict, optional
        Translations already made (shared between calls to share nodes).

    Raises
    ------
    TypeError
        An expression kind without a CasADi translation, named in the message.

    Examples
    --------
    >>> a = sympy.Symbol("a")
    >>> x = ca.SX.sym("x")
    >>> f = ca.Function("f", [x], [sympy_to_casadi(sympy.sin(a)**2 + 2 * a, {a: x})])
    >>> bool(float(f(0.5)) == np.sin(0.5)**2 + 1.0)
    True
    """
    memo = {} if memo is None else memo

    def tr(e):
        hit = memo.get(e)
        if hit is not None:
            return hit
        if e in symbols:
            out = symbols[e]
        elif e.is_Number or e.is_NumberSymbol:
            out = float(e)
        elif e.is_Add:
            out = functools.reduce(operator.add, map(tr, e.args))
        elif e.is_Mul:
            out = functools.reduce(operator.mul, map(tr, e.args))
        elif e.is_Pow:
            base, ex = e.args
            if ex == sympy.S.Half:
                out = ca.sqrt(tr(base))
            elif ex == -1:
                out = 1.0 / tr(base)
            elif ex.is_Integer:
                out = tr(base) ** int(ex)
            else:
                out = ca.power(tr(base), tr(ex))
        elif e.func in _UNARY:
            out = _UNARY[e.func](tr(e.args[0]))
        elif isinstance(e, sympy.atan2):
            out = ca.atan2(tr(e.args[0]), tr(e.args[1]))
        elif isinstance(e, (sympy.Min, sympy.Max)):
            op = ca.fmin if isinstance(e, sympy.Min) else ca.fmax
            out = functools.reduce(op, map(tr, e.args))
        elif isinstance(e, sympy.Piecewise):
            out = None
            for value, cond in reversed(e.args):
                if out is None:
                    if cond != sympy.true:
                        raise TypeError(f"a Piecewise needs a final True branch for CasADi: {e}")
                    out = tr(value)
                else:
                    out = ca.if_else(tr(cond), tr(value), out)
        elif e.func in _RELATIONAL:
            out = _RELATIONAL[e.func](tr(e.args[0]), tr(e.args[1]))
        elif isinstance(e, (sympy.And, sympy.Or)):
            op = ca.logic_and if isinstance(e, sympy.And) else ca.logic_or
            out = functools.reduce(op, map(tr, e.args))
        elif isinstance(e, sympy.Not):
            out = ca.logic_not(tr(e.args[0]))
        elif e in (sympy.true, sympy.false):
            out = float(bool(e))
        elif isinstance(e, sympy.Symbol):
            raise TypeError(f"symbol {e} has no CasADi counterpart (known: "
                            f"{sorted(map(str, symbols))})")
        else:
            raise TypeError(f"no CasADi translation for {type(e).__name__} in {e}")
        memo[e] = out
        return out

    return tr(sympy.sympify(expr))


def location_function(problem: OptimalControlProblem, index: int,
                      name: str | None = None) -> Any:
    """The functions of block ``index`` of ``problem`` as a CasADi SX ``Function(v, p) -> g``.

    ``v`` are the flag variables and ``p`` the parameters (the order of the block's
    :class:`~ntgpy.PointwiseMap`); ``g`` is the block's cost (if any) then its constraint
    functions, as the NLP orders them. Built from the problem's own expressions: the flat maps
    ``x(flag, p)``, ``u(flag, p)`` (:attr:`FlatSystem.state_exprs`, ``input_exprs``) and the
    costs and constraints in x, u, p (:attr:`OptimalControlProblem.functions`), composed in
    CasADi, so that x and u are computed once per point and shared by every function.
    ``.map(T)`` of it evaluates T points at once.
    """
    s = problem.system
    block = problem.transcription.blocks[index]
    lf = problem.functions[index]
    v = ca.SX.sym("v", len(block.functions.variables))
    p = ca.SX.sym("p", len(block.functions.params))
    pv = dict(zip(block.functions.params, ca.vertsplit(p)))
    flag = dict(zip(block.functions.variables, ca.vertsplit(v)))
    flag.update(pv)
    memo: dict = {}
    xu = dict(pv)
    xu.update(zip(problem.state_symbols, [sympy_to_casadi(e, flag, memo) for e in s.state_exprs]))
    xu.update(zip(problem.input_symbols, [sympy_to_casadi(e, flag, memo) for e in s.input_exprs]))
    memo = {}
    exprs = ([lf.cost] if lf.cost is not None else []) + list(lf.constraints)
    terms = [ca.SX(sympy_to_casadi(e, xu, memo)) for e in exprs]
    # CasADi's common subexpression elimination (ntgpy's code generation uses sympy.cse)
    g = ca.cse(ca.vertcat(*terms)) if terms else ca.SX(0, 1)
    return ca.Function(name or f"ntgpy_{block.name}", [v, p], [g], ["v", "p"], ["g"])


def _dm(A):
    """A scipy sparse matrix as a CasADi sparse DM (same pattern and values)."""
    A = sp.csc_array(A)
    A.sort_indices()
    return ca.DM(ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()),
                 A.data.tolist())


@dataclass(frozen=True, eq=False)
class CasadiNLP:
    """minimise ``f(x, p)`` subject to ``lbg <= g(x, p) <= ubg``: an ntgpy NLP in CasADi.

    Made by :func:`export`. Rows of ``g``, entries of ``x`` and the bounds are those of
    :meth:`ntgpy.OptimalControlProblem.nlp` (``NLP.cl``, ``NLP.cu``, ``NLP.constraints``).

    Attributes
    ----------
    problem : OptimalControlProblem
    x : casadi.SX or casadi.MX (nvars, 1)
        The stacked spline coefficients.
    p : casadi.SX or casadi.MX (np, 1)
        The parameters at the points of every block (initial point, timepts, final point), each
        block's ``(nparams, T)`` values stacked column by column (:meth:`parameter_values`).
        Empty when the flat system reads no parameter.
    f, g : casadi.SX or casadi.MX
        Objective (1, 1) and constraints (ncons, 1).
    lbg, ubg : ndarray (ncons,)
        Bounds of ``g`` as exported.
    p_value : ndarray (np,)
        Values of ``p`` for the ``params`` given to :func:`export`.
    """

    problem: OptimalControlProblem
    x: Any
    p: Any
    f: Any
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    p_value: np.ndarray

    def parameter_values(self, params: ArrayLike | Callable | None) -> np.ndarray:
        """Values of :attr:`p` for ``params`` (as :meth:`OptimalControlProblem.nlp` takes)."""
        return np.concatenate(
            [self.problem.params_at(params, b.times).ravel(order="F")
             for b in self.problem.transcription.blocks])

    def function(self, name: str = "ntgpy_fg") -> Any:
        """``casadi.Function(name, [x, p], [f, g])``."""
        return ca.Function(name, [self.x, self.p], [self.f, self.g], ["x", "p"], ["f", "g"])

    def nlpsol(self, name: str = "ntgpy_nlp", solver: str = "ipopt",
               options: dict | None = None) -> Any:
        """``casadi.nlpsol`` of this NLP.

        For ``solver="ipopt"`` ntgpy's IPOPT defaults (``ntgpy.solvers.DEFAULT_IPOPT_OPTIONS``:
        quiet, ``tol`` 1e-8, exact Hessian) are set as ``"ipopt.*"`` options and CasADi's own
        timing printout is off; ``options`` (CasADi's plugin options, IPOPT's as
        ``"ipopt.name"``) override them.
        """
        opts: dict[str, Any] = {}
        if solver == "ipopt":
            opts["print_time"] = False
            opts.update({f"ipopt.{k}": v for k, v in DEFAULT_IPOPT_OPTIONS.items()})
        opts.update(options or {})
        return ca.nlpsol(name, solver, {"x": self.x, "p": self.p, "f": self.f, "g": self.g},
                         opts)

    def arguments(self, x0: ArrayLike, params: ArrayLike | Callable | None = None,
                  bounds: Mapping[str, tuple] | None = None) -> dict[str, np.ndarray]:
        """Keyword arguments ``x0, p, lbg, ubg`` of the :meth:`nlpsol` function.

        Parameters
        ----------
        x0 : array_like (nvars,)
        params : optional
            New parameters (as for :meth:`OptimalControlProblem.nlp`); default: as exported.
        bounds : dict, optional
            New bounds ``{name: (lb, ub)}`` (replacing those given at construction); default:
            as exported.
        """
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.problem.nvars,):
            raise ValueError(f"x0 must have shape ({self.problem.nvars},), got {x0.shape}")
        p = self.p_value if params is None else self.parameter_values(params)
        lbg, ubg = ((self.lbg, self.ubg) if bounds is None
                    else self.problem.constraint_bounds(bounds))
        return {"x0": x0, "p": p, "lbg": lbg, "ubg": ubg}


def export(problem: OptimalControlProblem, params: ArrayLike | Callable | None = None,
           bounds: Mapping[str, tuple] | None = None, *, symbolic: str = "SX") -> CasadiNLP:
    """The NLP of ``problem.nlp(params, bounds)`` as CasADi expressions.

    Per block (initial point, timepts, final point) of the problem's
    :class:`~ntgpy.nlp.Transcription`: the flag ``F = M x`` with the block's collocation
    matrix ``M``, the block's functions (:func:`location_function`, mapped over its points),
    the cost row weighted by the block's quadrature weights into ``f`` (trapezoid or Simpson on
    the timepts), the constraint rows function-major and time-minor into ``g``.

    Parameters
    ----------
    problem : OptimalControlProblem
    params, bounds :
        As for :meth:`OptimalControlProblem.nlp`. The parameters become the symbol ``p``
        (values in :attr:`CasadiNLP.p_value`), so one export serves many parameter values.
    symbolic : {"SX", "MX"}
        CasADi's scalar graph (``SX``: the pointwise functions inlined, fastest to evaluate
        for problems of this size) or matrix graph (``MX``: one mapped call per block).

    Returns
    -------
    CasadiNLP
    """
    if not isinstance(problem, OptimalControlProblem):
        raise TypeError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
    if symbolic not in ("SX", "MX"):
        raise ValueError(f"symbolic must be 'SX' or 'MX', got {symbolic!r}")
    S: Any = ca.SX if symbolic == "SX" else ca.MX  # either graph type, one code path
    nlp = problem.nlp(params=params, bounds=bounds)
    tr = problem.transcription
    x = S.sym("c", tr.nvars)
    flags = ca.mtimes(_dm(tr.flag_matrix), x)
    f = S.zeros(1, 1)
    g, p, p_value = [], [], []
    for k, (b, rows, P) in enumerate(zip(tr.blocks, tr.flag_slices, nlp.block_params)):
        T, fun = b.npoints, b.functions
        Pb = S.sym(f"p_{b.name}", len(fun.params), T)
        p.append(ca.vec(Pb))
        p_value.append(P.ravel(order="F"))
        if fun.nfun == 0:
            continue
        F = ca.reshape(flags[rows.start:rows.stop], T, len(fun.variables)).T
        V = location_function(problem, k).map(T)(F, Pb)
        if b.has_cost:
            f = f + ca.mtimes(V[0, :], ca.DM(b.cost_weights))
        if fun.nfun > int(b.has_cost):
            g.append(ca.vec(V[int(b.has_cost):, :].T))
    return CasadiNLP(problem=problem, x=x, p=ca.vertcat(*p), f=f,
                     g=ca.vertcat(*g) if g else S(0, 1), lbg=nlp.cl, ubg=nlp.cu,
                     p_value=np.concatenate(p_value))
