r"""Assumptions 2 and 3 for many agents, reported per distinct agent block.

For ``N_a`` in the hundreds or thousands the dense nonsymmetric eigenvalue
problem of ``A_c`` (``N_a n x N_a n``) dominates (about 70 s at
``N_a n = 2000`` on one core); :func:`check_assumptions` computes it only up
to ``dense_eig_max_agents`` and otherwise certifies ``A_c`` Hurwitz by the
Lyapunov bound ``max Re eig(A_c) <= -mu_c / 2``
(:func:`~ntgpy.theory.lyapunov.closed_loop_decay_rate`), a symmetric
eigenvalue problem.  Agents whose data ``(A_ii, B_i, K_i, Q_i, R_i)`` are
equal share one :class:`AgentBlockCheck` (one ``A_di`` spectrum, one
``P_i``), which keeps the report short for chains of identical agents.

Examples
--------
Three scalar agents, the last two identical (``A_d = diag(-2, -1, -1)``):

>>> from ntgpy.theory import CoupledLinearSpec
>>> spec = CoupledLinearSpec(
...     A=[[1.0, 0.5, 0.0], [0.0, 0.0, 0.2], [0.0, 0.2, 0.0]], B=[[1.0]],
...     K=[[[3.0]], [[1.0]], [[1.0]]], Q=[[[1.0]], [[3.0]], [[3.0]]], R=1.0,
...     n_agents=3)
>>> checks = check_assumptions(spec)
>>> [b.agents for b in checks.blocks], checks.assumption2_holds
([(0,), (1, 2)], True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .assumptions import ASSUMPTION3_WEIGHTS, assumption2, assumption3
from .blocks import eigenvalues_by_real_part
from .lyapunov import closed_loop_decay_rate, lyapunov_matrices
from .specification import CoupledLinearSpec, require_spec
from .validation import as_positive_int

__all__ = [
    "AgentBlockCheck",
    "AssumptionChecks",
    "check_assumptions",
]


@dataclass(frozen=True, eq=False)
class AgentBlockCheck:
    """First part of Assumption 2 and ``P_i`` for agents sharing their data.

    Attributes
    ----------
    agents : tuple of int
        The agents with these ``A_ii, B_i, K_i, Q_i, R_i``.
    A_ii : ndarray, shape (n, n)
        Own block of the linearisation.
    A_di : ndarray, shape (n, n)
        ``A_ii + s B_i K_i``.
    eig_Ad : ndarray, shape (n,), complex
        Eigenvalues of ``A_di``, by decreasing real part.
    max_real_eig_Ad : float
    P : ndarray, shape (n, n)
        Lyapunov matrix ``P_i`` of Section III in the spec's reading.
    """

    agents: tuple[int, ...]
    A_ii: np.ndarray
    A_di: np.ndarray
    eig_Ad: np.ndarray
    max_real_eig_Ad: float
    P: np.ndarray


@dataclass(frozen=True, eq=False)
class AssumptionChecks:
    """Assumptions 2 and 3 of a spec, as numbers.

    Attributes
    ----------
    n_agents : int
    lyapunov : str
        The spec's Lyapunov reading.
    blocks : tuple of AgentBlockCheck
        One per distinct agent data, in order of first agent.
    max_real_eig_Ad : float
        Largest real part over all ``A_di`` (Assumption 2, first part).
    max_real_eig_Ac : float or None
        Largest real part of the eigenvalues of ``A_c`` (dense), or None
        beyond ``dense_eig_max_agents``.
    Ac_lyapunov_bound : float
        ``-mu_c / 2 = lambda_max(P^{-1/2}(P A_c + A_c^T P) P^{-1/2}) / 2``, an
        upper bound on ``max_real_eig_Ac``; negative proves ``A_c``
        Hurwitz.  Assumption 3 implies it is at most ``-lambda / 4``, since
        ``P A_c + A_c^T P = -Qhat + P A_o + A_o^T P``.
    assumption2_holds : bool or None
        Every ``A_di`` and ``A_c`` Hurwitz; without the dense eigenvalues,
        True when the bound is negative and None (undecided) otherwise.
    assumption3_max_eig : dict
        ``lambda_max(P A_o + A_o^T P - W/2)`` for ``W = Qhat`` (key
        ``"Qhat"``, as stated in Assumption 3) and ``W = Q`` (key ``"Q"``,
        as Section V prints).
    """

    n_agents: int
    lyapunov: str
    blocks: tuple[AgentBlockCheck, ...]
    max_real_eig_Ad: float
    max_real_eig_Ac: float | None
    Ac_lyapunov_bound: float
    assumption2_holds: bool | None
    assumption3_max_eig: dict[str, float]

    @property
    def assumption3_holds(self) -> bool:
        """Assumption 3 as stated (``W = Qhat``): ``max_eig <= 0``."""
        return self.assumption3_max_eig["Qhat"] <= 0.0

    def as_dict(self) -> dict:
        """JSON-ready nested dict (lists for arrays, ``[re, im]`` for eigenvalues)."""
        return {
            "n_agents": self.n_agents, "lyapunov": self.lyapunov,
            "assumption2": {
                "holds": self.assumption2_holds,
                "max_real_eig_Ac": self.max_real_eig_Ac,
                "Ac_lyapunov_bound": self.Ac_lyapunov_bound,
                "max_real_eig_Ad": self.max_real_eig_Ad,
                "blocks": [{"agents": list(b.agents), "count": len(b.agents),
                            "A_ii": b.A_ii.tolist(),
                            "eig_Ad": [[float(v.real), float(v.imag)]
                                       for v in b.eig_Ad],
                            "max_real_eig_Ad": b.max_real_eig_Ad,
                            "P": b.P.tolist()} for b in self.blocks]},
            "assumption3": {w: {"max_eig": v, "holds": bool(v <= 0.0)}
                            for w, v in self.assumption3_max_eig.items()},
        }


def _agent_blocks(spec: CoupledLinearSpec) -> tuple[AgentBlockCheck, ...]:
    """Group the agents by equal ``(A_ii, B_i, K_i, Q_i, R_i)``; one check per group."""
    N, n = spec.n_agents, spec.n
    A_ii = spec.A.reshape(N, n, N, n)[np.arange(N), :, np.arange(N), :]
    A_di = spec.A_d_blocks
    P = lyapunov_matrices(spec)
    groups: dict[bytes, list[int]] = {}
    for i in range(N):
        key = b"".join(np.ascontiguousarray(M[i]).tobytes()
                       for M in (A_ii, spec.B, spec.K, spec.Q, spec.R))
        groups.setdefault(key, []).append(i)
    out = []
    for agents in groups.values():
        i = agents[0]
        eig = eigenvalues_by_real_part(np.linalg.eigvals(A_di[i]))
        out.append(AgentBlockCheck(tuple(agents), A_ii[i].copy(), A_di[i].copy(),
                                   eig, float(eig.real.max()), P[i].copy()))
    return tuple(out)


def check_assumptions(spec: CoupledLinearSpec,
                      dense_eig_max_agents: int = 300) -> AssumptionChecks:
    """Assumptions 2 and 3 for a spec with any number of agents.

    Assumption 2 per distinct agent block (``A_di`` Hurwitz) and for
    ``A_c`` (dense eigenvalues up to ``dense_eig_max_agents`` agents, the
    Lyapunov bound ``-mu_c / 2`` always); Assumption 3 with ``W = Qhat`` and
    ``W = Q`` (:func:`~ntgpy.theory.assumptions.assumption3`).

    Parameters
    ----------
    spec : CoupledLinearSpec
    dense_eig_max_agents : int, default 300
        Largest ``N_a`` for which the eigenvalues of ``A_c`` are computed
        densely (:func:`~ntgpy.theory.assumptions.assumption2`).

    Returns
    -------
    AssumptionChecks

    Examples
    --------
    See :mod:`ntgpy.theory.assumption_checks`.
    """
    spec = require_spec(spec)
    dense_eig_max_agents = as_positive_int(dense_eig_max_agents,
                                           "dense_eig_max_agents")
    blocks = _agent_blocks(spec)
    max_ad = max(b.max_real_eig_Ad for b in blocks)
    bound = -0.5 * closed_loop_decay_rate(spec)
    holds2: bool | None
    if spec.n_agents <= dense_eig_max_agents:
        max_ac = assumption2(spec.A, spec.B, spec.K,
                             spec.feedback_sign).max_real_Ac
        holds2 = bool(max_ad < 0.0 and max_ac < 0.0)
    else:
        max_ac = None
        holds2 = True if (max_ad < 0.0 and bound < 0.0) else None
    a3 = {w: assumption3(spec, weight=w).max_eig for w in ASSUMPTION3_WEIGHTS}
    return AssumptionChecks(spec.n_agents, spec.lyapunov, blocks, float(max_ad),
                            max_ac, float(bound), holds2, a3)
