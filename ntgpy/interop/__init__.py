"""Exports and adapters to other tools (optional dependencies, imported only on use).

* :mod:`ntgpy.interop.casadi`: an :class:`ntgpy.OptimalControlProblem` as the identical NLP in
  CasADi (needs ``casadi``, the ``bench`` extra).

``import ntgpy`` imports nothing from here, so the optional tools are never required.
"""
