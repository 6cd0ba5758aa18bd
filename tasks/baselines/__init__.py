"""Baselines the package runs: kinematic forecasters, a GNS learned simulator, parameter search.

* :mod:`.kinematic`: :func:`static`, :func:`constant_velocity`, :func:`constant_acceleration`.
* :mod:`.gns`: a graph-network learned simulator (imports torch, so import it explicitly:
  ``from physgaia_env.tasks.baselines.gns import train_gns``).
* :mod:`.parameter_search`: :class:`PriorCentre`, :class:`SimulationSearch` (our simulator as
  the forward model, scored by TD).
"""

from .kinematic import KinematicForecaster, constant_acceleration, constant_velocity, static
from .parameter_search import PriorCentre, SimulationSearch

__all__ = ["KinematicForecaster", "PriorCentre", "SimulationSearch", "constant_acceleration", "constant_velocity", "static"]
