"""The flocking laws: pure numpy, no I/O, vectorised over all vehicles.

Public entry points: ``LawConfig`` (every constant), ``FlockController`` (the stateful law the
offline simulator and the live swarm both call), ``Command`` and ``Status``.
"""

from gcs.control.config import LawConfig, VehicleLimits
from gcs.control.controller import METHODS, Command, FlockController, Status

__all__ = ["METHODS", "Command", "FlockController", "LawConfig", "Status", "VehicleLimits"]
