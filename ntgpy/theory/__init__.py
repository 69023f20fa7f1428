r"""Linear-data theory of Dunbar (CDC 2006), Sections II-IV.

Lyapunov matrices, Assumptions 2, 3 and 5, Lemma 1, the constants ``c`` and
``gamma_K`` of Theorem 1, the parametric conditions (11)-(13), the constraint
constants ``a`` and ``b`` of (9)-(10), the terminal-set radius of (8) and the
search for a design ``(q, r)`` that satisfies (11)-(13), for any number
``N_a`` of dynamically coupled agents.

This package imports nothing else of ntgpy: it works on linear data (and, for
Lemma 1, on an optional callable for the nonlinear closed loop).  Modules,
bottom-up (each imports only those above it):

* :mod:`~ntgpy.theory.validation`, :mod:`~ntgpy.theory.blocks`: argument
  checks, agent blocks and small symmetric linear algebra;
* :mod:`~ntgpy.theory.specification`: :class:`CoupledLinearSpec`,
  :class:`DesignParameters`, :func:`closed_loop_matrices`;
* :mod:`~ntgpy.theory.lyapunov`: ``Qhat_i``, ``P_i``, the decay rates;
* :mod:`~ntgpy.theory.assumptions`: Assumptions 2, 3 and 5;
* :mod:`~ntgpy.theory.assumption_checks`: Assumptions 2 and 3 for many
  agents, per distinct agent block;
* :mod:`~ntgpy.theory.constants`: ``c``, ``gamma_K`` of Theorem 1, ``a``,
  ``b`` of (9)-(10), the radius of (8);
* :mod:`~ntgpy.theory.conditions`: conditions (11)-(13), time scaling,
  :func:`evaluate_conditions`;
* :mod:`~ntgpy.theory.design`: a design ``(q, r)`` satisfying (11)-(13);
* :mod:`~ntgpy.theory.lemma1`: Lemma 1 (input constraint, invariance).

Conventions
-----------
* ``N_a`` agents, agent ``i`` with state ``z_i`` in R^n and input ``u_i`` in
  R^m; the stacked state is agent-major, ``z = (z_1, ..., z_Na)``.
* ``A`` is the full linearisation ``df/dz(0, 0)`` (``N_a n x N_a n``) with
  ``n x n`` blocks ``A_ij = df_i/dz_j``; ``B`` is the stack of the ``B_i``
  (decoupled inputs, so ``df/du`` is block diagonal).
* Terminal controllers are applied as ``u_i = s K_i z_i`` with
  ``s = feedback_sign``.  The default ``s = -1`` (``u = -K z``) is the only
  reading under which the paper's example gains stabilise (NOTES.md,
  erratum 1); the paper prints ``u = K z`` (``s = +1``).  Hence
  ``A_di = A_ii + s B_i K_i``, ``A_d = blkdiag(A_di)``,
  ``A_c = A + s B K`` and ``A_o = A_c - A_d`` (the off-diagonal blocks of A).
* ``P_i`` solves the Lyapunov equation of Section III,
  ``P_i A_di + A_di^T P_i = -Qhat_i`` with ``Qhat_i = Q_i + K_i^T R_i K_i``
  (``lyapunov="paper"``), or its transpose
  ``A_di P_i + P_i A_di^T = -Qhat_i`` (``lyapunov="transposed"``), the
  reading that reproduces the published -11 and 0.997 (NOTES.md).
* ``||x||_P = sqrt(x^T P x)`` with ``P = blkdiag(P_i)``; induced matrix
  P-norm ``||M||_P = ||P^{1/2} M P^{-1/2}||_2``.
* Functions that take a closed-loop vector field expect a callable
  ``g(z) -> zdot`` vectorised over points: ``z`` has shape
  ``(npoints, N_a n)`` and the result the same shape.

Examples
--------
Two scalar agents (hand-checkable, see ``tests/test_theory.py``):

>>> import numpy as np
>>> from ntgpy import theory
>>> spec = theory.CoupledLinearSpec(
...     A=[[1.0, 0.5], [0.0, 0.0]], B=[[[1.0]], [[1.0]]],
...     K=[[[3.0]], [[1.0]]], Q=[[[1.0]], [[3.0]]], R=[[1.0]], n_agents=2)
>>> theory.lyapunov_matrices(spec)[:, 0, 0]
array([2.5, 2. ])
>>> round(theory.decay_rate(spec), 12)
2.0
"""

from .assumption_checks import (AgentBlockCheck, AssumptionChecks,
                                check_assumptions)
from .assumptions import (Assumption2Result, Assumption3Result,
                          LipschitzConstants, assumption2, assumption3,
                          lipschitz_constants)
from .blocks import block_diag, split_blocks
from .conditions import (Condition11, Condition12, Condition13,
                         TheoremConditions, condition11, condition12,
                         condition13, evaluate_conditions, largest_delta_upper,
                         time_scaled)
from .constants import (ConstantC, constant_c, constraint_constants, gamma_k,
                        terminal_radius)
from .design import find_certifying_design, find_certifying_q_r
from .lemma1 import (Lemma1Input, Lemma1Invariance, SupEstimate, input_bound,
                     largest_epsilon_input, largest_epsilon_invariant,
                     lemma1_input, lemma1_invariance, lyapunov_rate,
                     remainder_ratio)
from .lyapunov import (closed_loop_decay_rate, decay_rate, lyapunov_matrices,
                       q_hat)
from .specification import (CoupledLinearSpec, DesignParameters,
                            closed_loop_matrices)

__all__ = [
    "CoupledLinearSpec",
    "DesignParameters",
    "Assumption2Result",
    "Assumption3Result",
    "LipschitzConstants",
    "ConstantC",
    "Condition11",
    "Condition12",
    "Condition13",
    "TheoremConditions",
    "Lemma1Input",
    "SupEstimate",
    "Lemma1Invariance",
    "AgentBlockCheck",
    "AssumptionChecks",
    "block_diag",
    "split_blocks",
    "closed_loop_matrices",
    "assumption2",
    "q_hat",
    "lyapunov_matrices",
    "assumption3",
    "lipschitz_constants",
    "decay_rate",
    "closed_loop_decay_rate",
    "check_assumptions",
    "constant_c",
    "gamma_k",
    "condition11",
    "largest_delta_upper",
    "condition12",
    "condition13",
    "constraint_constants",
    "terminal_radius",
    "time_scaled",
    "evaluate_conditions",
    "find_certifying_q_r",
    "find_certifying_design",
    "input_bound",
    "largest_epsilon_input",
    "lemma1_input",
    "remainder_ratio",
    "lyapunov_rate",
    "lemma1_invariance",
    "largest_epsilon_invariant",
]
