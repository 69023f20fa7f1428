"""Models used with ntgpy.

Submodules (imported explicitly, not eagerly here):

``walking_robot``
    The three coupled Van der Pol oscillators of Dunbar (CDC 2006),
    Section V: drifts, coupling graph, linearisation, paper data, open-loop
    simulation (Fig. 1).
``walking_robot_ocp``
    Their optimal control problems: the centralized 81-variable problem, each agent's
    Problem 1 (27 variables), the centralized and distributed runs of Figs. 2 and 3.
``oscillator_chain``
    A chain of N coupled oscillators generalising the paper's (N = 3 is the paper's model),
    for distributed RHC at scale.

Example
-------
>>> from ntgpy.models import walking_robot
>>> walking_robot.N_AGENTS
3
"""
