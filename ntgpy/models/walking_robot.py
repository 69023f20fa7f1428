r"""The three coupled Van der Pol oscillators of Section V (walking robot).

Equations of motion (units (rad/s)^2), ``kappa = coupling`` (1 in the paper):

.. math::

    \ddot\theta_1 &= 0.1 (1 - 5.25 \theta_1^2) \dot\theta_1 - \theta_1 + u_1 \\
    \ddot\theta_2 &= 0.01 (1 - p_2 (\theta_2 - \theta_{2e})^2) \dot\theta_2
        - 4 (\theta_2 - \theta_{2e}) + \kappa 0.057 \theta_1 \dot\theta_1
        + \kappa 0.1 (\dot\theta_2 - \dot\theta_3) + u_2 \\
    \ddot\theta_3 &= 0.01 (1 - p_3 (\theta_3 - \theta_{3e})^2) \dot\theta_3
        - 4 (\theta_3 - \theta_{3e}) + \kappa 0.057 \theta_1 \dot\theta_1
        + \kappa 0.1 (\dot\theta_3 - \dot\theta_2) + u_3

The term κ 0.1 (θ̇_2 − θ̇_3) contains the knee's own velocity, so κ also scales each knee's own
damping (the coefficient of θ̇_i at the equilibrium, 0.01 + 0.1 κ; positive, so it feeds
energy in). ``cross_coupling_only=True`` in :func:`drift` (off by default) scales
only the cross terms (−0.1 θ̇_3 in θ2's equation, −0.1 θ̇_2 in θ3's, and 0.057 θ_1 θ̇_1): the
knee's own +0.1 θ̇_i keeps its κ = 1 value.

Conventions
-----------
* Full state, agent-major: ``x = (theta1, dtheta1, theta2, dtheta2, theta3,
  dtheta3)``; error state ``z_i = (theta_i - theta_ie, dtheta_i)`` with
  ``theta_1e = 0`` (:func:`to_z`, :func:`from_z`).
* Agents are numbered **0-based** in code (agent ``i`` of the paper is
  index ``i - 1``).
* :func:`drift` uses plain arithmetic only, so the same function serves
  floats, numpy arrays (vectorised) and sympy symbols (flat-system
  constructors, and :mod:`ntgpy.models.walking_robot_linear`'s graph and linearisation).

Examples
--------
>>> from ntgpy.models import walking_robot as wr
>>> [round(f, 6) for f in wr.drift((0.1, 0.0, 0.5), (0.0, 0.2, 0.0))]
[-0.1, -1.511562, 0.216]
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import sympy as sp


__all__ = [
    "GaitParameters",
    "STANCE",
    "SWING",
    "N_AGENTS",
    "gait_parameters",
    "drift",
    "rhs",
    "equilibrium",
    "agent_rhs",
    "to_z",
    "from_z",
    "harmonic_balance",
    "OpenLoopResponse",
    "simulate_open_loop",
]

N_AGENTS = 3
"""Number of oscillators (agents)."""


@dataclass(frozen=True)
class GaitParameters:
    """Control parameters ``(theta2e, theta3e, p2, p3)`` of Section V.

    Examples
    --------
    >>> GaitParameters(-0.227, 0.559, 6070.0, 192.0).p2
    6070.0
    """

    theta2e: float
    theta3e: float
    p2: float
    p3: float

    def __post_init__(self):
        for name in ("theta2e", "theta3e", "p2", "p3"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(
                    f"{name} must be a real number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("p2", "p3"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"{name} must be >= 0 (Van der Pol damping), got "
                    f"{getattr(self, name)!r}")


STANCE = GaitParameters(-0.227, 0.559, 6070.0, 192.0)
"""Parameters on ``t mod 2 pi in [0, pi)``; the ones used for control."""

SWING = GaitParameters(-0.559, 0.226, 226.0, 5240.0)
"""Parameters on ``t mod 2 pi in [pi, 2 pi)``."""


def check_params(params):
    """``params`` if it is a :class:`GaitParameters`, else a clear ``TypeError``."""
    if not isinstance(params, GaitParameters):
        raise TypeError(
            f"params must be a GaitParameters, got {type(params).__name__}")
    return params


def check_coupling(coupling):
    """κ as a float (or a SymPy expression), else a clear error."""
    if isinstance(coupling, sp.Basic):
        return coupling
    if isinstance(coupling, bool) or not isinstance(coupling, numbers.Real):
        raise TypeError(
            f"coupling must be a real number (or a sympy expression), got "
            f"{coupling!r}")
    if not math.isfinite(coupling):
        raise ValueError(f"coupling must be finite, got {coupling!r}")
    return float(coupling)


def _positive(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not (math.isfinite(value) and value > 0):
        raise ValueError(
            f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _count(value, name):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) \
            or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def gait_parameters(t):
    """Switching gait of Fig. 1: STANCE on ``t mod 2 pi in [0, pi)``, SWING otherwise.

    Examples
    --------
    >>> gait_parameters(1.0) is STANCE, gait_parameters(4.0) is SWING
    (True, True)
    """
    if isinstance(t, bool) or not isinstance(t, numbers.Real):
        raise TypeError(f"t must be a real scalar, got {t!r}")
    return STANCE if math.fmod(float(t), 2.0 * math.pi) % (2.0 * math.pi) \
        < math.pi else SWING


def _three(value, name):
    try:
        items = list(value)
    except TypeError as exc:
        raise TypeError(
            f"{name} must be a sequence of 3 entries (one per oscillator), "
            f"got {value!r}") from exc
    if len(items) != N_AGENTS:
        raise ValueError(
            f"{name} must have 3 entries (one per oscillator), got "
            f"{len(items)}")
    return items


def drift(theta, dtheta, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """Drifts ``f_i`` with ``theta_i'' = f_i(theta, dtheta) + u_i`` (Section V equations of motion).

    Plain arithmetic only: works on floats, numpy arrays (elementwise) and
    sympy symbols.

    Parameters
    ----------
    theta, dtheta : sequence of 3
        Angles and angular velocities (each entry a float, array or sympy
        expression).
    params : GaitParameters, default STANCE
    coupling : float or sympy expression, default 1.0
        ``kappa``, scaling the ``0.1 (dtheta_2 - dtheta_3)`` velocity
        coupling and the ``0.057 theta_1 dtheta_1`` term (1 = paper). It also scales each
        knee's own damping: the knee's own coefficient is ``0.01 + 0.1 kappa``.
    cross_coupling_only : bool, default False
        Scale only the cross terms (``-0.1 dtheta_j`` of the other knee and ``0.057 theta_1
        dtheta_1``); the knee's own ``+0.1 dtheta_i`` stays at ``kappa = 1``'s value. Written
        as ``kappa 0.1 (dtheta_i - dtheta_j) + (1 - kappa) 0.1 dtheta_i``, so at
        ``kappa = 1`` it equals the default bit for bit. Needs ``kappa != 0`` (with 0 the
        cross terms, and the other knee, leave the equations).

    Returns
    -------
    list of 3
        ``[f_1, f_2, f_3]``.

    Examples
    --------
    >>> import sympy as sp
    >>> th, w = sp.symbols("theta1:4"), sp.symbols("dtheta1:4")
    >>> sorted(map(str, drift(th, w)[0].free_symbols))
    ['dtheta1', 'theta1']
    """
    p = check_params(params)
    k = check_coupling(coupling)
    if not isinstance(cross_coupling_only, (bool, np.bool_)):
        raise TypeError(f"cross_coupling_only must be a bool, got {cross_coupling_only!r}")
    if cross_coupling_only and not isinstance(k, sp.Basic) and k == 0:
        raise ValueError("cross_coupling_only=True needs coupling != 0, got coupling=0")
    th1, th2, th3 = _three(theta, "theta")
    w1, w2, w3 = _three(dtheta, "dtheta")
    e2 = th2 - p.theta2e
    e3 = th3 - p.theta3e
    f1 = 0.1 * (1.0 - 5.25 * th1**2) * w1 - th1
    f2 = (0.01 * (1.0 - p.p2 * e2**2) * w2 - 4.0 * e2
          + k * 0.057 * th1 * w1 + k * 0.1 * (w2 - w3))
    f3 = (0.01 * (1.0 - p.p3 * e3**2) * w3 - 4.0 * e3
          + k * 0.057 * th1 * w1 + k * 0.1 * (w3 - w2))
    if cross_coupling_only:
        f2 = f2 + (1.0 - k) * 0.1 * w2
        f3 = f3 + (1.0 - k) * 0.1 * w3
    return [f1, f2, f3]


def check_state(x, name="x"):
    """``x`` as a float array with 6 rows (the full state), else a clear ``ValueError``."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[0] != 2 * N_AGENTS:
        raise ValueError(
            f"{name} must have 6 rows (theta1, dtheta1, theta2, dtheta2, "
            f"theta3, dtheta3), got shape {x.shape}")
    return x


def rhs(t, x, u=None, params=STANCE, coupling=1.0):
    """Full right-hand side ``dx/dt`` for ``scipy.integrate.solve_ivp`` (Section V).

    Parameters
    ----------
    t : float
    x : array_like, shape (6,) or (6, k)
        State ``(theta1, dtheta1, theta2, dtheta2, theta3, dtheta3)``
        (``k`` columns: solve_ivp's ``vectorized`` convention).
    u : array_like of shape (3,) or (3, k), callable ``u(t)``, or None
        Torques; None means zero (open loop).
    params : GaitParameters, default STANCE
    coupling : float, default 1.0

    Returns
    -------
    ndarray, same shape as ``x``

    Examples
    --------
    >>> rhs(0.0, equilibrium(STANCE)).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    x = check_state(x)
    if u is None:
        u = np.zeros(N_AGENTS)
    elif callable(u):
        u = u(t)
    u = np.asarray(u, dtype=float)
    if u.shape[:1] != (N_AGENTS,):
        raise ValueError(
            f"u must have 3 entries (one torque per oscillator), got shape "
            f"{u.shape}")
    f = drift(x[0::2], x[1::2], params, coupling)
    acc = [f[i] + u[i] for i in range(N_AGENTS)]
    shape = np.broadcast_shapes(x.shape[1:], *(np.shape(a) for a in acc))
    out = np.empty((2 * N_AGENTS,) + shape)
    out[0::2] = x[1::2]
    for i in range(N_AGENTS):
        out[2 * i + 1] = acc[i]
    return out


def agent_rhs(i, others, params=STANCE, coupling=1.0):
    """ż_i = f_i(z_i, z_{−i}, u_i) of oscillator ``i`` alone (eq. (1)), in numpy.

    ``others`` are the upstream neighbours whose states ``z_others`` (2 each, in that order)
    the returned ``f(z, z_others, u)`` reads; written from :func:`drift` (an independent
    reference for compiled agent dynamics).
    """
    xe = equilibrium(params)

    def f(z, zo, u):
        th, w = [0.0] * N_AGENTS, [0.0] * N_AGENTS
        th[i], w[i] = z[0] + xe[2 * i], z[1]
        for k, j in enumerate(others):
            th[j], w[j] = zo[2 * k] + xe[2 * j], zo[2 * k + 1]
        return np.array([z[1], drift(th, w, params, coupling)[i] + u[0]])

    return f


def equilibrium(params=STANCE):
    """Unstable fixed point ``x_e`` with ``theta_e = (0, theta2e, theta3e)``, ``dtheta = 0``.

    Examples
    --------
    >>> equilibrium(STANCE).tolist()
    [0.0, 0.0, -0.227, 0.0, 0.559, 0.0]
    """
    p = check_params(params)
    return np.array([0.0, 0.0, p.theta2e, 0.0, p.theta3e, 0.0])


def _along(vec, ndim, axis):
    shape = [1] * ndim
    shape[axis] = vec.size
    return vec.reshape(shape)


def to_z(x, params=STANCE, axis=0):
    """Error state ``z = x - x_e``, ``z_i = (theta_i - theta_ie, dtheta_i)`` (Section V).

    Parameters
    ----------
    x : array_like with 6 entries along ``axis``
    params : GaitParameters
    axis : int, default 0

    Examples
    --------
    >>> to_z(equilibrium(STANCE)).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[axis] != 2 * N_AGENTS:
        raise ValueError(
            f"x must have 6 entries along axis {axis}, got shape {x.shape}")
    return x - _along(equilibrium(params), x.ndim, axis)


def from_z(z, params=STANCE, axis=0):
    """Full state ``x = z + x_e`` (inverse of :func:`to_z`).

    Examples
    --------
    >>> from_z(np.zeros(6)).tolist()
    [0.0, 0.0, -0.227, 0.0, 0.559, 0.0]
    """
    z = np.asarray(z, dtype=float)
    if z.ndim == 0 or z.shape[axis] != 2 * N_AGENTS:
        raise ValueError(
            f"z must have 6 entries along axis {axis}, got shape {z.shape}")
    return z + _along(equilibrium(params), z.ndim, axis)


def harmonic_balance(t, params=None):
    """Harmonic-balance approximation of the limit cycle (Section V).

    ``theta1c = (50 pi/180) cos t``,
    ``theta_ic = theta_ie + (3 pi/180 - theta_ie) cos 2t`` for i = 2, 3.

    Parameters
    ----------
    t : float or array_like
    params : GaitParameters, optional
        Fixed parameters; by default the switching gait
        :func:`gait_parameters` at each time (``theta_ic`` is continuous at
        the switches because ``cos 2t = 1`` there).

    Returns
    -------
    ndarray, shape (3,) + shape(t)

    Examples
    --------
    >>> harmonic_balance(0.0).round(4).tolist()
    [0.8727, 0.0524, 0.0524]
    """
    t = np.asarray(t, dtype=float)
    if params is None:
        stance = np.mod(t, 2.0 * np.pi) < np.pi
        e2 = np.where(stance, STANCE.theta2e, SWING.theta2e)
        e3 = np.where(stance, STANCE.theta3e, SWING.theta3e)
    else:
        p = check_params(params)
        e2, e3 = p.theta2e, p.theta3e
    a = 3.0 * np.pi / 180.0
    return np.stack([50.0 * np.pi / 180.0 * np.cos(t) + 0.0 * t,
                     e2 + (a - e2) * np.cos(2.0 * t),
                     e3 + (a - e3) * np.cos(2.0 * t)])


@dataclass(frozen=True, eq=False)
class OpenLoopResponse:
    """Open-loop response (Fig. 1).

    Attributes
    ----------
    t : ndarray, shape (k,)
    x : ndarray, shape (6, k)
    t_extrema : ndarray
        Times of the extrema of ``theta1`` (``dtheta1 = 0``), including
        ``t = 0`` when ``dtheta1(0) = 0``.
    theta1_extrema : ndarray
        ``theta1`` at those times; ``|theta1_extrema|`` are the half-cycle
        amplitudes.

    ``t, x = response`` unpacks the grid and the states.
    """

    t: np.ndarray
    x: np.ndarray
    t_extrema: np.ndarray
    theta1_extrema: np.ndarray

    def __iter__(self):
        return iter((self.t, self.x))

    @property
    def theta(self):
        """Angles, shape (3, k)."""
        return self.x[0::2]

    def theta1_amplitude(self, window=2.0 * math.pi):
        """Largest ``|theta1|`` over ``[t_end - window, t_end]``.

        Uses the grid and the exact extrema (events) in the window.
        """
        window = _positive(window, "window")
        t0 = self.t[-1] - window
        grid = np.abs(self.x[0, self.t >= t0])
        ext = np.abs(self.theta1_extrema[self.t_extrema >= t0])
        return float(max(np.max(grid), np.max(ext, initial=0.0)))


def simulate_open_loop(theta0_deg=(40.0, 3.0, -3.0), t_final=30.0, *,
                       dtheta0=(0.0, 0.0, 0.0), n_points=None, coupling=1.0,
                       rtol=1e-10, atol=1e-12, method="DOP853"):
    """Open-loop (``u = 0``) response under the switching gait (Fig. 1).

    Integrated piecewise on each ``[k pi, (k+1) pi)`` with the parameters
    of that half period (exact across the switches).

    Parameters
    ----------
    theta0_deg : sequence of 3
        Initial angles in degrees.
    t_final : float
    dtheta0 : sequence of 3
        Initial velocities (rad/s).
    n_points : int, optional
        Output grid size; default one point per 0.01 s.
    coupling : float
    rtol, atol : float
    method : str
        ``solve_ivp`` method.

    Returns
    -------
    OpenLoopResponse

    Examples
    --------
    >>> t, x = simulate_open_loop(t_final=1.0, n_points=3)
    >>> x.shape, round(float(x[0, 0]), 4)
    ((6, 3), 0.6981)
    """
    t_final = _positive(t_final, "t_final")
    th0 = np.deg2rad(np.asarray(_three(theta0_deg, "theta0_deg"), dtype=float))
    w0 = np.asarray(_three(dtheta0, "dtheta0"), dtype=float)
    if n_points is None:
        n_points = int(round(t_final / 0.01)) + 1
    n_points = _count(n_points, "n_points")
    grid = np.linspace(0.0, t_final, n_points)
    x = np.empty((2 * N_AGENTS, n_points))
    state = np.empty(2 * N_AGENTS)
    state[0::2], state[1::2] = th0, w0

    def event(t, y, *args):
        return y[1]

    t_ext, th_ext = [], []
    if w0[0] == 0.0:
        t_ext.append(0.0)
        th_ext.append(th0[0])
    n_seg = int(math.ceil(t_final / math.pi - 1e-12))
    for k in range(n_seg):
        t0, t1 = k * math.pi, min((k + 1) * math.pi, t_final)
        params = STANCE if k % 2 == 0 else SWING
        last = k == n_seg - 1
        sel = (grid >= t0) & ((grid <= t1) if last else (grid < t1))
        t_eval = grid[sel]
        count = t_eval.size
        if count == 0 or t_eval[-1] != t1:
            t_eval = np.append(t_eval, t1)   # end of segment = next start
        sol = scipy.integrate.solve_ivp(
            rhs, (t0, t1), state, method=method, t_eval=t_eval,
            events=event, args=(None, params, coupling), rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: "
                               f"{sol.message}")
        x[:, sel] = sol.y[:, :count]
        for te, ye in zip(sol.t_events[0], sol.y_events[0]):
            if not t_ext or te - t_ext[-1] > 1e-6:
                t_ext.append(float(te))
                th_ext.append(float(ye[0]))
        state = sol.y[:, -1]
    for arr in (grid, x):
        arr.setflags(write=False)
    return OpenLoopResponse(grid, x, np.array(t_ext), np.array(th_ext))
