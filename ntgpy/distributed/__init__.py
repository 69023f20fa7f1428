"""Distributed receding horizon control: Algorithm 1 of Dunbar (CDC 2006) (layer 6).

Agents i = 0..N_a−1 (0-based here; the paper counts from 1) with states z_i and inputs u_i are
coupled through their dynamics ż_i = f_i(z_i, z_{−i}, u_i), eq. (1). A user gives each agent
(:class:`Agent`): its flat system, dynamics, cost, constraints and terminal law; and the graph
(:class:`CoupledAgents`). Algorithm 1 supplies the rest: the assumed trajectories (eq. (4),
:func:`assumed_trajectory`), the feasible trajectory and control (eqs. (6)–(7),
:func:`feasible_trajectory`), the deviation constraint (9) and the consistency constraint (10)
of each agent's Problem 1 (:func:`local_problem`), and the synchronous parallel updates
(:class:`DistributedRHC`, run by :func:`ntgpy.closed_loop.run`).

Modules: :mod:`.agents` (agents, graph, terminal sets), :mod:`.problem` (Problem 1),
:mod:`.exchange` (eqs. (4), (6)–(7)), :mod:`.update` (the agents' updates on a worker),
:mod:`.batch` (their trajectories stacked), :mod:`.records` (options, tasks, records),
:mod:`.algorithm` (the controller), :mod:`.executors` (where the updates run, one task per
agent), :mod:`.engine` (agents batched in blocks on long-lived workers, e.g. Dask actors),
:mod:`.worker_memory` (the allocator settings of the workers that hold them).
"""

from .agents import (Agent, AgentsPlant, CoupledAgents, TerminalSet, quadratic_form,
                     terminal_set_from_linearization)
from .algorithm import DistributedRHC, saturated_terminal_plan
from .dask_engine import DaskBlocks
from .engine import BlockEngine, LocalBlocks, contiguous_blocks
from .exchange import assumed_trajectory, feasible_trajectory, linear_response
from .executors import InProcessExecutor
from .problem import CONSISTENCY, DEVIATION, local_problem
from .update import AgentUpdate, DistributedOptions, agent_step

__all__ = ["Agent", "AgentsPlant", "CoupledAgents", "TerminalSet", "quadratic_form",
           "terminal_set_from_linearization", "DistributedRHC", "saturated_terminal_plan",
           "assumed_trajectory", "feasible_trajectory", "linear_response", "InProcessExecutor",
           "local_problem", "DEVIATION", "CONSISTENCY", "AgentUpdate", "DistributedOptions",
           "agent_step", "BlockEngine", "LocalBlocks", "DaskBlocks", "contiguous_blocks"]
