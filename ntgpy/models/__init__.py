"""Models used with ntgpy.

Submodules (imported explicitly, not eagerly here):

``walking_robot``
    The three coupled Van der Pol oscillators of Dunbar (CDC 2006),
    Section V: drifts, coupling graph, linearisation, paper data, open-loop
    simulation (Fig. 1).
``oscillator_chain``
    A chain of N coupled oscillators generalising the paper's (N = 3 is the paper's model):
    dynamics, coupling graph, linearisation, P_i.
``chain_rhc``
    Its receding horizon control: the centralized problem (81 variables for N = 3), each
    agent of Algorithm 1 (27 variables), the runs of Figs. 2 and 3.

Example
-------
>>> from ntgpy.models import walking_robot
>>> walking_robot.N_AGENTS
3
"""
