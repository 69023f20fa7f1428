"""The oscillator chain's flat systems, terminal laws and agent dynamics (Section V).

By flatness each angle θ_i is a flat output and u_i = θ̈_i − f_i(θ, θ̇): the centralized
system (:func:`centralized_system`, all N angles) and one agent type's system
(:func:`agent_system`, its neighbours' states as parameters, eq. (3)); the decoupled terminal
laws u_i = −K_i z_i (:func:`terminal_controller`) and the flat outputs from the state
(:func:`output_map`); one agent type's dynamics on plain arithmetic (:class:`AgentDynamics`).
"""

from __future__ import annotations


import numpy as np

from ntgpy.coupled import CoupledFlatSystem
from ntgpy.flat import FlatSystem

from . import walking_robot as wr
from .chain_maps import hip_input, knee_input
from .chain_linear import gains
from .oscillator_chain import (STANCE, AgentType, agent_types, check_coupling_mode,
                               check_setup, coupling_graph, equilibrium, hip_drift, knee_drift,
                               knee_parameters)

__all__ = ["centralized_system", "centralized_types", "coupled_type_system",
           "terminal_controller", "output_map", "agent_system", "AgentDynamics", "type_offset"]


def centralized_system(setup):
    """The N oscillators as one flat system: outputs θ_0..θ_{N−1}, states z, inputs u.

    u_i = θ̈_i − f_i(θ, θ̇) by flatness (Section V), z agent-major. A
    :class:`ntgpy.coupled.CoupledFlatSystem` of the agent types (:func:`coupled_type_system`),
    so its maps are generated once per type (at most five, whatever N is); the
    ``agent_types`` of the result index ``types``, in :func:`centralized_types` order.
    """
    s = check_setup(setup)
    g = coupling_graph(s.n_agents, s.params, s.coupling)
    types, kinds = centralized_types(s, g)
    nbrs = [tuple(j for j in up if j != i) for i, up in enumerate(g.upstream)]
    # the types' maps are compiled with a problem's (one library), or on first use
    systems = [coupled_type_system(t, s.params, s.coupling, s.cross_coupling_only)
               for t in types]
    return CoupledFlatSystem(systems, kinds, nbrs,
                             name=f"oscillator chain N={s.n_agents} (centralized)")


def centralized_types(setup, graph=None):
    """The distinct :class:`AgentType` of the chain (first appearance order) and the index of
    each agent's (``graph``: the chain's :func:`coupling_graph`, computed if not given)."""
    at = agent_types(check_setup(setup), graph)
    types = list(dict.fromkeys(at))
    index = {t: k for k, t in enumerate(types)}
    return types, [index[t] for t in at]


def coupled_type_system(atype, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """One agent type of the centralized system: outputs θ_i then its upstream neighbours'
    angles (hip first if read, then the knee neighbours in increasing index; flag up to θ̇),
    states z_i, input u_i = θ̈_i − f_i (the operations of
    :func:`ntgpy.models.oscillator_chain.drift`, in its order)."""
    if not isinstance(atype, AgentType):
        raise TypeError(f"atype must be an AgentType, got {type(atype).__name__}")
    te, p = (0.0, None) if atype.kind == "hip" else knee_parameters(
        1 if atype.kind == "odd" else 2, params)
    k = wr.check_coupling(coupling)
    cross_only = check_coupling_mode(cross_coupling_only, k)

    def inputs(y, pr):   # acc − hip_drift / knee_drift, built in one pass (chain_maps)
        th, w, acc = y[0]
        if atype.kind == "hip":
            return [hip_input(acc, th, w)]
        off = 2 if atype.reads_hip else 1
        th1, w1 = (y[1][0], y[1][1]) if atype.reads_hip else (None, None)
        wn = [y[off + m][1] for m in range(atype.n_knee_neighbours)]
        return [knee_input(acc, th, w, te, p, th1, w1, wn, k, cross_only)]

    return FlatSystem(states=lambda y, pr: [y[0][0] - te, y[0][1]], inputs=inputs,
                      nderivs=(2,) + (1,) * atype.n_others,
                      name=f"chain {atype.kind} (hip={int(atype.reads_hip)}, "
                           f"nbrs={atype.n_knee_neighbours}), centralized",
                      state_names=("z", "dtheta"), input_names=("u",), output_names=(
                          "theta",) + tuple(f"theta_nbr{m}" for m in range(atype.n_others)))


class _TerminalController:
    """u_i = −K_i z_i for all agents (Assumption 2, u = −Kz), vectorised over columns."""

    def __init__(self, K):
        self.K = np.asarray(K, dtype=float).reshape(-1, 2)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return -np.einsum("ij,ij...->i...", self.K, z.reshape((-1, 2) + z.shape[1:]))


def terminal_controller(setup):
    """The decoupled terminal controllers u_i = −K_i z_i of the chain."""
    return _TerminalController(gains(setup)[:, 0, :])


class _OutputMapAll:
    def __init__(self, theta_e):
        self.theta_e = np.asarray(theta_e, dtype=float)

    def __call__(self, z):
        z = np.asarray(z, dtype=float)
        return z[0::2] + self.theta_e.reshape((-1,) + (1,) * (z.ndim - 1))


def output_map(setup):
    """Flat outputs θ_i from z (columns), for the warm start's tail."""
    s = check_setup(setup)
    return _OutputMapAll(equilibrium(s.n_agents, s.params)[0::2])


def agent_system(atype, params=STANCE, coupling=1.0, cross_coupling_only=False):
    """Flat system of one agent type: output θ_i, states z_i, input u_i = θ̈_i − f_i.

    Parameters (the upstream neighbours' states, eq. (3)): the hip's z_0 (if read), then the
    knee neighbours' z_j in increasing index, 2 each; only the velocities θ̇_j enter.
    ``cross_coupling_only``: as in :class:`ChainSetup`.
    """
    if not isinstance(atype, AgentType):
        raise TypeError(f"atype must be an AgentType, got {type(atype).__name__}")
    if atype.kind == "hip":
        te, p = 0.0, None
    else:
        te, p = knee_parameters(1 if atype.kind == "odd" else 2, params)
    k = wr.check_coupling(coupling)
    cross_only = check_coupling_mode(cross_coupling_only, k)
    n_o = atype.n_others

    def states(y, pr):
        return [y[0][0] - te, y[0][1]]

    def inputs(y, pr):   # acc − hip_drift / knee_drift, built in one pass (chain_maps)
        th, w, acc = y[0]
        if atype.kind == "hip":
            return [hip_input(acc, th, w)]
        off = 2 if atype.reads_hip else 0
        th1, w1 = (pr[0], pr[1]) if atype.reads_hip else (None, None)
        wn = [pr[off + 2 * m + 1] for m in range(atype.n_knee_neighbours)]
        return [knee_input(acc, th, w, te, p, th1, w1, wn, k, cross_only)]

    name = f"chain agent {atype.kind} (hip={int(atype.reads_hip)}, " \
           f"nbrs={atype.n_knee_neighbours})"
    return FlatSystem(states=states, inputs=inputs, nderivs=2, nparams=2 * n_o, name=name,
                      state_names=("z", "dtheta"), input_names=("u",), output_names=("theta",))


class AgentDynamics:
    """ż_i = f_i(z_i, z_{−i}, u_i) of one agent type (eq. (1)), on plain arithmetic (SymPy
    symbols for :class:`ntgpy.distributed.Agent`); picklable.

    ``z_others`` are the upstream neighbours' states (hip first if read, then the knee
    neighbours in increasing index, 2 each), the agent's flat-system parameters.
    ``cross_coupling_only``: as in :class:`ChainSetup`.
    """

    def __init__(self, atype, params=STANCE, coupling=1.0, cross_coupling_only=False):
        self.atype = atype
        self.hip = atype.kind == "hip"
        if self.hip:
            self.te, self.p = 0.0, None
        else:
            self.te, self.p = knee_parameters(1 if atype.kind == "odd" else 2, params)
        self.k = wr.check_coupling(coupling)
        self.cross_only = check_coupling_mode(cross_coupling_only, self.k)
        self.off = 2 if atype.reads_hip else 0

    def drift(self, z, zo):
        """f_i from the agent's z_i and its upstream neighbours' stacked states."""
        th = z[0] + self.te
        if self.hip:
            return hip_drift(th, z[1])
        th1, w1 = (zo[0], zo[1]) if self.atype.reads_hip else (None, None)
        wn = [zo[self.off + 2 * m + 1] for m in range(self.atype.n_knee_neighbours)]
        return knee_drift(th, z[1], self.te, self.p, th1, w1, wn, self.k, self.cross_only)

    def __call__(self, z, zo, u):
        return [z[1], self.drift(z, zo) + u[0]]


def type_offset(atype, setup):
    """θ_ie of an agent type (the flat output is θ_i = z_i[0] + θ_ie)."""
    if atype.kind == "hip":
        return 0.0
    return knee_parameters(1 if atype.kind == "odd" else 2, check_setup(setup).params)[0]
