"""The chain's flat-system inputs u_i = θ̈_i − f_i and the centralized problem's quadratic costs
as SymPy expressions, each built in one pass.

Written with operators, ``acc - knee_drift(th, w, ...)`` on SymPy symbols is about twenty
evaluated operations: each one flattens its arguments again, and each new Float coefficient
SymPy forms on the way is asked for its assumptions (``is_zero``, two fact deductions of
~30 µs each). In a new process that was 2.1 ms of a knee's map and 4 ms of the paper's warm
centralized build (the whole build ~15 ms, load ~1). :func:`hip_input` and :func:`knee_input`
give the **same expressions** (equal trees, the same Float bits: the cache keys and the
generated C do not change), assembled from the final terms without evaluating any ``Add`` or
``Mul`` (:func:`assembled_sum`; before, one evaluated ``Add`` of the final terms: 2.2 ms of the
paper's centralized warm build then), as SymPy's evaluation would leave them:

* SymPy distributes a number over a sum when the product has exactly those two factors
  (``0.01*(1.0 - p*e**2)`` becomes ``0.01 - 0.01 p e²``, ``4.0*(θ − θ_e)`` becomes
  ``4.0 θ − 4.0 θ_e``), not over a product with more factors (``−(w·(...))`` stays
  ``−w·(...)``); the terms below are written in that distributed form.
* The coefficients SymPy would multiply (Float × Float, 53-bit round to nearest) are
  multiplied here on Python floats (IEEE doubles, also correctly rounded: the same bits);
  a coefficient SymPy would negate is negated here (exact). Coefficients of one monomial
  (a knee's own velocity, once per neighbour) are left to ``Add`` to sum, in the order the
  operators would.

:func:`ntgpy.models.oscillator_chain.hip_drift` and
:func:`~ntgpy.models.oscillator_chain.knee_drift` stay the definition (and evaluate floats
and arrays); any argument outside what is written here (not a SymPy symbol; a symbolic,
integer or zero parameter) takes their operator form. ``tests/models/test_chain_maps.py`` checks the
equality over gaits, couplings and agent types.

The quadratic forms ``m0 z0² + m1 z0 z1 + m2 z1²`` (+ ``r u²``) of the centralized problem's
costs and terminal constraint (:func:`ntgpy.models.chain_rhc.centralized_problem`) were 2.8 ms
of its 12-14 ms warm build in a new process, mostly SymPy's evaluation of the intermediate
products and sums (``Mul.flatten`` asking each new Float coefficient ``is_zero``: two fact
deductions each). :func:`quadratic_form2` and :func:`quadratic_cost2` assemble the final tree
directly (``Mul._from_args``, ``Add._from_args``: SymPy's own constructors of an already
canonical node, as its ``flatten`` ends): each product with its Float coefficient first and
its other factors in SymPy's canonical order (``_args_sortkey``, what ``Mul.flatten`` and
``Add.flatten`` sort by), the sum's terms in that order; ``m1 z0 z1`` with ``z0 = θ + c``
distributed as SymPy distributes a number over a two-term sum (``(m1 θ + m1 c) z1``, ``m1 c``
on doubles: the same bits); a zero ``m1`` drops its term, as SymPy does. Only where that is
what evaluation gives: Float coefficients, ``z0`` a symbol or symbol + nonzero Float, ``z1``
another symbol, ``u`` a sum other than ``z0``, and the terms' monomials distinct (nothing for
``Add`` to combine); anything else takes the operator form.
"""

from __future__ import annotations

import math

from sympy import Add, Expr, Float, Mul, Pow, S, Symbol

try:  # SymPy's canonical order of args and its constructors of canonical nodes (module doc)
    from sympy.core.basic import _args_sortkey
    _DIRECT = callable(getattr(Add, "_from_args", None)) and callable(getattr(Mul, "_from_args",
                                                                              None))
except ImportError:  # pragma: no cover - a SymPy without them: the operator forms throughout
    _args_sortkey, _DIRECT = None, False

from .oscillator_chain import hip_drift, knee_drift

__all__ = ["assembled_sum", "hip_input", "knee_input", "quadratic_cost2", "quadratic_form2"]


def _symbols(values):
    """Whether ``values`` are distinct SymPy symbols."""
    return all(isinstance(v, Symbol) for v in values) and len(set(values)) == len(values)


def _nonzero_float(v):
    """Whether ``v`` is a finite, nonzero float (an int would enter SymPy as an Integer)."""
    return isinstance(v, float) and math.isfinite(v) and v != 0


def hip_input(acc, th, w):
    """``acc - hip_drift(th, w)``: u_0 = θ̈_0 − f_0, the same expression (module doc).

    Examples
    --------
    >>> from sympy import symbols
    >>> th, w, acc = symbols("y0_0 y0_1 y0_2", real=True)
    >>> hip_input(acc, th, w) == acc - hip_drift(th, w)
    True
    """
    if not (_DIRECT and _symbols([acc, th, w])):
        return acc - hip_drift(th, w)
    # −(0.1 (1 − 5.25 θ²) θ̇ − θ), 0.1 distributed as SymPy does
    inner = assembled_sum(0.1 * 1.0, [(0.1 * -5.25, (Pow(th, 2),))])
    out = (None if inner is None else
           assembled_sum(None, [(None, (acc,)), (S.NegativeOne, (w, inner)), (None, (th,))]))
    if out is None:
        inner = Add(Float(0.1 * 1.0), Mul(Float(0.1 * -5.25), Pow(th, 2)))
        return Add(acc, Mul(S.NegativeOne, w, inner), th)
    return out


def knee_input(acc, th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only=False):
    """``acc - knee_drift(th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only)``: u_k = θ̈_k − f_k,
    the same expression (module doc).

    Examples
    --------
    >>> from sympy import symbols
    >>> th, w, acc, th1, w1, w2 = symbols("y0_0 y0_1 y0_2 y1_0 y1_1 y2_1", real=True)
    >>> u = knee_input(acc, th, w, -0.227, 6070.0, th1, w1, [w2], 1.0)
    >>> u == acc - knee_drift(th, w, -0.227, 6070.0, th1, w1, [w2], 1.0)
    True
    """
    w_nbrs = list(w_nbrs)
    syms = [acc, th, w, *([] if th1 is None else [th1, w1]), *w_nbrs]
    if not (_DIRECT and _symbols(syms) and all(_nonzero_float(v) for v in (theta_e, p, k))):
        return acc - knee_drift(th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only)
    te, p, k = float(theta_e), float(p), float(k)
    # −(0.01 (1 − p e²) θ̇ − 4 e): 0.01 and 4.0 distributed as SymPy does, then negated;
    # terms as (coefficient, factors), the number 4.0 (−θ_e) apart (assembled_sum)
    e = assembled_sum(-te, [(None, (th,))])
    inner = None if e is None else assembled_sum(0.01 * 1.0, [(0.01 * -p, (Pow(e, 2),))])
    terms = [(None, (acc,)), (S.NegativeOne, (w, inner)), (4.0, (th,))]
    if th1 is not None:   # −κ 0.057 θ_0 θ̇_0
        terms.append((-(k * 0.057), (th1, w1)))
    c, own = k * 0.1, (1.0 - k) * 0.1
    for wj in w_nbrs:     # −κ 0.1 (θ̇_k − θ̇_j) [− (1 − κ) 0.1 θ̇_k]
        terms += [(-c, (w,)), (c, (wj,))]
        if cross_only:
            terms.append((-own, (w,)))
    out = None if inner is None else assembled_sum(4.0 * -te, terms)
    if out is not None:
        return out
    # otherwise one evaluated Add of the same terms (SymPy combines them)
    e = Add(th, Float(-te))
    terms = [acc, Mul(S.NegativeOne, w, Add(Float(0.01 * 1.0), Mul(Float(0.01 * -p), Pow(e, 2)))),
             Mul(Float(4.0), th), Float(4.0 * -te)]
    if th1 is not None:
        terms.append(Mul(Float(-(k * 0.057)), th1, w1))
    for wj in w_nbrs:
        terms += [Mul(Float(-c), w), Mul(Float(c), wj)]
        if cross_only:
            terms.append(Mul(Float(-own), w))
    return Add(*terms)


def assembled_sum(number, terms):
    """``number + Σ coefficient·Π factors`` as SymPy's evaluation leaves it, assembled directly,
    or None where that is not known to be it (then the caller evaluates).

    ``terms``: ``(coefficient, factors)``, the coefficient a float, a SymPy number or None
    (one), the factors symbols or expressions with distinct bases that SymPy keeps as they are
    (the callers' terms: no factor a number, a product or a power of another); ``number`` a
    nonzero float or None. As ``Add.flatten`` and ``Mul.flatten`` end: terms of one monomial
    (the same factors) combined, their float coefficients added in the terms' order (on
    doubles: the same bits as SymPy's 53-bit Floats); each product's coefficient first, its
    factors in SymPy's canonical order (``_args_sortkey``); the sum's number first, its terms
    in that order. None when a combined coefficient is not a float or is 0 or ±1 (SymPy
    drops or rewrites those), or ``number`` is not a nonzero float.
    """
    if not _DIRECT or (number is not None and not _nonzero_float(number)):
        return None
    combined: dict = {}
    for coeff, factors in terms:
        if any(f is None for f in factors):
            return None
        key = tuple(sorted(factors, key=_args_sortkey))
        if key not in combined:
            combined[key] = coeff
        elif isinstance(combined[key], float) and isinstance(coeff, float):
            combined[key] += coeff
        else:
            return None
    out = []
    for factors, coeff in combined.items():
        if coeff is None:
            out.append(factors[0] if len(factors) == 1 else Mul._from_args(factors, True))
            continue
        if isinstance(coeff, float):
            if not _nonzero_float(coeff) or abs(coeff) == 1.0:
                return None
            coeff = Float(coeff)
        out.append(Mul._from_args((coeff, *factors), True))
    out.sort(key=_args_sortkey)
    if number is None and len(out) == 1:
        return out[0]
    return Add._from_args(((Float(number),) if number is not None else ()) + tuple(out), True)


def _float(v, zero=False):
    """Whether ``v`` is a finite SymPy Float, nonzero unless ``zero``."""
    return isinstance(v, Float) and math.isfinite(float(v)) and (zero or float(v) != 0.0)


def _quad_terms(z, m):
    """The terms of ``m0 z0² + m1 z0 z1 + m2 z1²`` as SymPy's evaluation leaves them, or None
    where the direct assembly is not known to be that (module doc)."""
    z0, z1 = z
    if not (_DIRECT and len(m) == 3 and _float(m[0]) and _float(m[1], zero=True) and _float(m[2])
            and isinstance(z1, Symbol)):
        return None
    if isinstance(z0, Symbol):
        th, c = z0, None
    elif (isinstance(z0, Add) and len(z0.args) == 2 and _float(z0.args[0])
          and isinstance(z0.args[1], Symbol)):
        c, th = z0.args
    else:
        return None
    if th == z1:
        return None
    terms = [Mul._from_args((m[0], Pow(z0, 2)), True), Mul._from_args((m[2], Pow(z1, 2)), True)]
    if float(m[1]) != 0.0:   # SymPy drops 0.0 z0 z1
        if c is None:
            terms.append(Mul._from_args((m[1], *sorted((z0, z1), key=_args_sortkey)), True))
        else:                # m1 (c + θ) distributed, then times z1
            mc = float(m[1]) * float(c)
            if not (math.isfinite(mc) and mc != 0.0):
                return None
            inner = Add._from_args((Float(mc), Mul._from_args((m[1], th), True)), True)
            terms.append(Mul._from_args(tuple(sorted((z1, inner), key=_args_sortkey)), True))
    return terms


def quadratic_form2(z, m) -> Expr:
    """``m[0] z[0]**2 + m[1] z[0] z[1] + m[2] z[1]**2``, the same expression (module doc).

    Examples
    --------
    >>> from sympy import symbols
    >>> th, w = symbols("y0_0 y0_1", real=True)
    >>> z, m = (th + Float(0.227), w), (Float(34.4), Float(5.07), Float(3.84))
    >>> quadratic_form2(z, m) == m[0] * z[0]**2 + m[1] * z[0] * z[1] + m[2] * z[1]**2
    True
    """
    terms = _quad_terms(z, m)
    if terms is None:
        return m[0] * z[0]**2 + m[1] * z[0] * z[1] + m[2] * z[1]**2
    return Add._from_args(tuple(sorted(terms, key=_args_sortkey)), True)


def quadratic_cost2(z, m, r, u) -> Expr:
    """``quadratic_form2(z, m) + r * u**2`` (the stage cost), the same expression (module doc).

    Examples
    --------
    >>> from sympy import symbols
    >>> th, w, a = symbols("y0_0 y0_1 y0_2", real=True)
    >>> z, m, u = (th, w), (Float(30.0), Float(0.0), Float(30.0)), a - w * th
    >>> quadratic_cost2(z, m, Float(0.1), u) == (quadratic_form2(z, m) + Float(0.1) * u**2)
    True
    """
    terms = _quad_terms(z, m)
    if terms is None or not (_float(r) and isinstance(u, Add) and u != z[0]):
        return quadratic_form2(z, m) + r * u**2
    terms.append(Mul._from_args((r, Pow(u, 2)), True))
    return Add._from_args(tuple(sorted(terms, key=_args_sortkey)), True)
