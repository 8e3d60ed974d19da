"""Scenarios: the vehicles, routes, ranks and limits of one flight, and the files they come from.

``model`` is plain data; ``loading`` reads and checks scenario and priority TOML; the mission
modules read QGroundControl ``.plan`` / ``.waypoints`` files; ``law`` scales the control law to a
scenario; ``random_crossings`` generates test scenarios. Names are loaded on first use, so the
link layer can import ``mission_items`` without pydantic and the loaders.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ScenarioError": "gcs.scenario.errors",
    "law_config": "gcs.scenario.law",
    "scaled_law": "gcs.scenario.law",
    "load_priorities": "gcs.scenario.loading",
    "load_scenario": "gcs.scenario.loading",
    "save_scenario": "gcs.scenario.saving",
    "Geofence": "gcs.scenario.model",
    "Scenario": "gcs.scenario.model",
    "VehicleSpec": "gcs.scenario.model",
    "scenarios_equal": "gcs.scenario.model",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'gcs.scenario' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
