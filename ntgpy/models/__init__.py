"""Models used with ntgpy.

Submodules (imported explicitly, not eagerly here):

``walking_robot``
    The three coupled Van der Pol oscillators of Dunbar (CDC 2006),
    Section V: drifts, coupling graph, linearisation, paper data, open-loop
    simulation (Fig. 1).

Example
-------
>>> from ntgpy.models import walking_robot
>>> walking_robot.N_AGENTS
3
"""
