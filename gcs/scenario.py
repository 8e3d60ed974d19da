"""Scenario, priority and route data as the rest of the GCS sees them.

Loading and validation of the files lives here too (see ``load_scenario``); every error is a
``ScenarioError`` whose message is one line naming the file, the field and, where the parser
gives it, the line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs.frames import Origin


class ScenarioError(ValueError):
    """A malformed scenario, priority or mission file (one-line message; CLI exit code 2)."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of a scenario, in the shared ENU frame (metres)."""

    sysid: int
    mission: str
    battery_pct: float
    start: NDArray[np.float64]  # (3,)
    route: NDArray[np.float64]  # (K, 3) waypoints after the start; the last one is the target
    cruise_speed_mps: float

    @property
    def target(self) -> NDArray[np.float64]:
        return self.route[-1]

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """Start followed by the route: (K + 1, 3)."""
        return np.vstack([self.start[None, :], self.route])

    @property
    def real_distance_m(self) -> float:
        """Length of the planned route (start through every waypoint)."""
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum())

    @property
    def real_time_s(self) -> float:
        return self.real_distance_m / self.cruise_speed_mps


@dataclass(frozen=True)
class Geofence:
    """An axis-aligned box in the shared frame that no vehicle may leave."""

    min_xyz: NDArray[np.float64]
    max_xyz: NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    origin: Origin
    collision_distance_m: float
    safe_distance_m: float
    vehicles: list[VehicleSpec]
    ranks: dict[str, int]  # mission type -> rank (1 = most urgent)
    geofence: Geofence | None = None
    extra: dict = field(default_factory=dict)

    def rank_of(self, mission: str) -> int:
        return self.ranks[mission]
