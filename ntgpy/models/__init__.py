"""Models used with ntgpy.

Submodules (imported explicitly, not eagerly here):

``walking_robot``
    The three coupled Van der Pol oscillators of Dunbar (CDC 2006),
    Section V: drifts, coupling graph, linearisation, paper data, open-loop
    simulation (Fig. 1).
``walking_robot_linear``
    Their coupling graph, linearisation and the example data of Section V (for theory).
``oscillator_chain``
    A chain of N coupled oscillators generalising the paper's (N = 3 is the paper's model):
    set-up, dynamics, plant, coupling graph, agent types.
``chain_linear``, ``chain_systems``
    The chain's linearisation, P_i and assumption checks; its flat systems, terminal laws and
    agent dynamics.
``chain_maps``
    The flat systems' inputs u_i = θ̈_i − f_i as SymPy expressions built in one pass (the same
    expressions as the operator forms, cheaper to build).
``chain_rhc``
    Its receding horizon control: the centralized problem (81 variables for N = 3), each
    agent of Algorithm 1 (27 variables), the runs of Figs. 2 and 3.

Example
-------
>>> from ntgpy.models import walking_robot
>>> walking_robot.N_AGENTS
3
"""
