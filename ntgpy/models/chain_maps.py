"""The chain's flat-system inputs u_i = θ̈_i − f_i as SymPy expressions, each built in one pass.

Written with operators, ``acc - knee_drift(th, w, ...)`` on SymPy symbols is about twenty
evaluated operations: each one flattens its arguments again, and each new Float coefficient
SymPy forms on the way is asked for its assumptions (``is_zero``, two fact deductions of
~30 µs each). In a new process that was 2.1 ms of a knee's map and 4 ms of the paper's warm
centralized build (the whole build ~15 ms, load ~1). :func:`hip_input` and :func:`knee_input`
give the **same expressions** (equal trees, the same Float bits: the cache keys and the
generated C do not change) from one evaluated ``Add`` of the final terms:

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
"""

from __future__ import annotations

import math

from sympy import Add, Float, Mul, Pow, S, Symbol

from .oscillator_chain import hip_drift, knee_drift

__all__ = ["hip_input", "knee_input"]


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
    if not _symbols([acc, th, w]):
        return acc - hip_drift(th, w)
    # −(0.1 (1 − 5.25 θ²) θ̇ − θ), 0.1 distributed as SymPy does
    inner = Add(Float(0.1 * 1.0), Mul(Float(0.1 * -5.25), Pow(th, 2)))
    return Add(acc, Mul(S.NegativeOne, w, inner), th)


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
    if not (_symbols(syms) and all(_nonzero_float(v) for v in (theta_e, p, k))):
        return acc - knee_drift(th, w, theta_e, p, th1, w1, w_nbrs, k, cross_only)
    te, p, k = float(theta_e), float(p), float(k)
    e = Add(th, Float(-te))
    # −(0.01 (1 − p e²) θ̇ − 4 e): 0.01 and 4.0 distributed as SymPy does, then negated
    terms = [acc, Mul(S.NegativeOne, w, Add(Float(0.01 * 1.0), Mul(Float(0.01 * -p), Pow(e, 2)))),
             Mul(Float(4.0), th), Float(4.0 * -te)]
    if th1 is not None:   # −κ 0.057 θ_0 θ̇_0
        terms.append(Mul(Float(-(k * 0.057)), th1, w1))
    c, own = k * 0.1, (1.0 - k) * 0.1
    for wj in w_nbrs:     # −κ 0.1 (θ̇_k − θ̇_j) [− (1 − κ) 0.1 θ̇_k]
        terms += [Mul(Float(-c), w), Mul(Float(c), wj)]
        if cross_only:
            terms.append(Mul(Float(-own), w))
    return Add(*terms)
