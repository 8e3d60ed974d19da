"""Scenarios: the vehicles, routes, ranks and limits of one flight, and the files they come from.

``model`` is plain data; ``loading`` reads and checks scenario and priority TOML; the mission
modules read QGroundControl ``.plan`` / ``.waypoints`` files; ``law`` scales the control law to a
scenario; ``random_crossings`` generates test scenarios.
"""

from gcs.scenario.errors import ScenarioError
from gcs.scenario.law import law_config, scaled_law
from gcs.scenario.loading import load_priorities, load_scenario, save_scenario
from gcs.scenario.model import Geofence, Scenario, VehicleSpec, scenarios_equal

__all__ = [
    "Geofence",
    "Scenario",
    "ScenarioError",
    "VehicleSpec",
    "law_config",
    "load_priorities",
    "load_scenario",
    "save_scenario",
    "scaled_law",
    "scenarios_equal",
]
