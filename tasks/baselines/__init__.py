"""Baselines the package runs: kinematic forecasters, a GNS learned simulator, parameter search.

* :mod:`.kinematic`: :func:`static`, :func:`constant_velocity`, :func:`constant_acceleration`.
* :mod:`.parameter_search`: :class:`PriorCentre`, :class:`SimulationSearch` (our simulator as
  the forward model, scored by TD).
"""

from .kinematic import KinematicForecaster, constant_acceleration, constant_velocity, static
from .parameter_search import PriorCentre, SimulationSearch

__all__ = ["KinematicForecaster", "PriorCentre", "SimulationSearch", "constant_acceleration", "constant_velocity", "static"]
