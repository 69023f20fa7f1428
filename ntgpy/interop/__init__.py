"""Exports and adapters to other tools (optional dependencies, imported only on use).

* :mod:`ntgpy.interop.casadi`: an :class:`ntgpy.OptimalControlProblem` as the identical NLP in
  CasADi (needs ``casadi``, the ``bench`` extra).
* :mod:`ntgpy.interop.control`: python-control's ``flatsys`` calls (``point_to_point``,
  ``solve_flat_ocp``, ``BSplineFamily``, ...) on ntgpy's NLP (python-control only for
  ``TimeResponseData``: the ``control`` extra).

``import ntgpy`` imports nothing from here, so the optional tools are never required.
"""
