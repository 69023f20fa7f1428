"""Flat systems for the build benchmark (bench/build.py): the maps a user brings.

Three of python-control's kind of examples, written here as ntgpy flat systems (the flat
outputs' derivatives come from SymPy's chain rule on functions of time, then are renamed to the
flag symbols):

* ``kinematic_car``: rear-axle position (x, y) flat; θ = atan2(ẏ, ẋ), v = √(ẋ² + ẏ²),
  δ = atan(l (ẋÿ − ẏẍ) / v³). Flag up to the 2nd derivative.
* ``pvtol``: the planar VTOL aircraft (python-control's ``pvtol``, Murray's *Optimization-based
  control*): the centre of oscillation (z1, z2) is flat, θ = atan2(−z̈1, z̈2 + g), inputs need
  θ̈, hence the 4th derivatives.
* ``car_trailer``: a car towing a trailer hitched at the rear axle; the trailer's axle (x, y) is
  flat; θ1 = atan2(ẏ, ẋ), θ0 = θ1 + atan(d θ̇1 / v1), the car's speed and steering follow, so
  atan and atan2 are nested and the flag reaches the 3rd derivative.
"""

import sympy

from ntgpy import FlatSystem
from ntgpy.flat import flag_symbols

_t = sympy.Symbol("t", real=True)


def _on_flag(exprs, funcs, nderivs):
    """Replace the derivatives of the time functions ``funcs`` by the flag symbols."""
    flag = flag_symbols(nderivs)
    subs = {}
    for j, f in enumerate(funcs):
        for d in range(nderivs[j], 0, -1):
            subs[sympy.Derivative(f, (_t, d))] = flag[j][d]
    out = [sympy.sympify(e).subs(subs) for e in exprs]
    out = [e.subs({f: flag[j][0] for j, f in enumerate(funcs)}) for e in out]
    return out


def _system(exprs, nstates, nderivs, name):
    # Callables (flag, params) -> expressions, the form every ntgpy version accepts, so that
    # bench/build.py --baseline can build these on an older tree.
    return FlatSystem(states=lambda y, p: exprs[:nstates], inputs=lambda y, p: exprs[nstates:],
                      nderivs=nderivs, name=name)


def kinematic_car(length=3.0):
    """Kinematic car (bicycle model) with the rear axle's position flat."""
    x, y = sympy.Function("x")(_t), sympy.Function("y")(_t)
    xd, yd = x.diff(_t), y.diff(_t)
    v = sympy.sqrt(xd**2 + yd**2)
    theta = sympy.atan2(yd, xd)
    delta = sympy.atan(length * (xd * y.diff(_t, 2) - yd * x.diff(_t, 2)) / v**3)
    nd = (2, 2)
    ex = _on_flag([x, y, theta, v, delta], [x, y], nd)
    return _system(ex, 3, nd, "kinematic car")


def pvtol(m=4.0, J=0.0475, r=0.25, g=9.8, c=0.05):
    """Planar VTOL aircraft, centre of oscillation flat (4th derivatives in the inputs)."""
    eps = J / (m * r)
    z1, z2 = sympy.Function("z1")(_t), sympy.Function("z2")(_t)
    theta = sympy.atan2(-z1.diff(_t, 2), z2.diff(_t, 2) + g)
    x = z1 + eps * sympy.sin(theta)
    y = z2 - eps * sympy.cos(theta)
    xd, yd, thd = x.diff(_t), y.diff(_t), theta.diff(_t)
    xdd, ydd, thdd = xd.diff(_t), yd.diff(_t), thd.diff(_t)
    F1 = J * thdd / r
    # m ẍ = F1 cos θ − F2 sin θ − c ẋ,  m ÿ = F1 sin θ + F2 cos θ − m g − c ẏ
    F2 = (-(m * xdd + c * xd) * sympy.sin(theta)
          + (m * ydd + m * g + c * yd) * sympy.cos(theta))
    nd = (4, 4)
    ex = _on_flag([x, y, theta, xd, yd, thd, F1, F2], [z1, z2], nd)
    return _system(ex, 6, nd, "pvtol")


def car_trailer(length=3.0, hitch=5.0):
    """Car towing a trailer (hitched at the car's rear axle), the trailer's axle flat."""
    x, y = sympy.Function("x")(_t), sympy.Function("y")(_t)
    xd, yd = x.diff(_t), y.diff(_t)
    v1 = sympy.sqrt(xd**2 + yd**2)
    th1 = sympy.atan2(yd, xd)
    th0 = th1 + sympy.atan(hitch * th1.diff(_t) / v1)
    x0 = x + hitch * sympy.cos(th1)
    y0 = y + hitch * sympy.sin(th1)
    v0 = v1 / sympy.cos(th0 - th1)
    delta = sympy.atan(length * th0.diff(_t) / v0)
    nd = (3, 3)
    ex = _on_flag([x0, y0, th0, th1, v0, delta], [x, y], nd)
    return _system(ex, 4, nd, "car with trailer")
