"""Scenario, priority and route data as the rest of the GCS sees them.

Plain data: no file formats here (``gcs.scenario.loading`` reads and writes them). The limits
below are what a loaded scenario may hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs.frames import Origin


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


# --- loading ---------------------------------------------------------------------------------

SCENARIO_FILE = "scenario.toml"
PRIORITIES_FILE = "priorities.toml"


# What a multicopter swarm can physically do. Beyond these a value is a typo, and it would give
# a run that never ends (a 1e-9 m/s cruise, a target 1e300 m away) rather than a flight.
ARENA_XY_M = 50_000.0  # |x|, |y| of any start or route point (a 50 km radio/airspace range)
ARENA_Z_M = (-1_000.0, 10_000.0)  # heights; below 0 for a home in a valley (--altitude-ref amsl)
CRUISE_MPS = (0.01, 30.0)  # a crawl to a racing quad's top speed
MAX_ROUTE_POINTS = 1_000  # per vehicle (the MAVLink mission protocol uses 16-bit indices)
MAX_FLIGHT_S = 1_800.0  # planned flight (route length / cruise): a multicopter battery's 30 min
SEPARATION_M = (0.01, 1_000.0)  # collision/safe distances: 1 cm ... 1 km
MAX_RANK = 1_000_000  # ranks only order missions; a bound keeps them in int64 arithmetic


# --- writing ---------------------------------------------------------------------------------


def scenarios_equal(a: Scenario, b: Scenario) -> bool:
    """Same content (the source path is not compared): for write/read round trips."""
    if (a.name, a.origin, a.ranks) != (b.name, b.origin, b.ranks):
        return False
    if (a.collision_distance_m, a.safe_distance_m) != (b.collision_distance_m, b.safe_distance_m):
        return False
    if (a.geofence is None) != (b.geofence is None):
        return False
    if (
        a.geofence is not None
        and b.geofence is not None
        and not (
            np.array_equal(a.geofence.min_xyz, b.geofence.min_xyz)
            and np.array_equal(a.geofence.max_xyz, b.geofence.max_xyz)
        )
    ):
        return False
    if a.extra.get("law") != b.extra.get("law") or len(a.vehicles) != len(b.vehicles):
        return False
    for va, vb in zip(a.vehicles, b.vehicles, strict=True):
        if (va.sysid, va.mission, va.battery_pct, va.cruise_speed_mps) != (
            vb.sysid,
            vb.mission,
            vb.battery_pct,
            vb.cruise_speed_mps,
        ):
            return False
        if not (np.array_equal(va.start, vb.start) and np.array_equal(va.route, vb.route)):
            return False
    return True


# Absolute ceiling of one run in simulated seconds, whatever the scenario or the caller asks
# (a validated scenario's budget is at most 3 x 1800 s + 30 s, below this).
MAX_RUN_S = 6_000.0


def time_budget_s(scenario: Scenario) -> float:
    """Generous limit: three times the slowest planned flight plus half a minute, capped at
    ``MAX_RUN_S`` so that no scenario (a hand-built one skips the loader's checks) runs on."""
    return min(MAX_RUN_S, 3.0 * max(v.real_time_s for v in scenario.vehicles) + 30.0)
