"""Per-vehicle and swarm metrics from a recorded run (offline simulation or telemetry log).

A ``RunRecord`` is the common currency: the offline simulator fills one, the ground station
fills one while flying, and a ``.tlog`` is turned into one from GLOBAL_POSITION_INT alone.
Metrics and reports are computed from records only, never from a controller's bookkeeping.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass
class RunRecord:
    """Sampled trajectories of N vehicles over T samples, in the shared ENU frame (metres)."""

    scenario: str
    method: str  # "classic" | "priority" | any label (e.g. "tlog")
    sysid: NDArray[np.int64]  # (N,)
    mission: list[str]  # (N,)
    priority_rank: NDArray[np.int64]  # (N,) mission rank from the priority file (1 = most urgent)
    route: list[NDArray[np.float64]]  # N arrays (K_i, 3): planned waypoints, start first
    cruise_speed: NDArray[np.float64]  # (N,) m/s
    t: NDArray[np.float64]  # (T,) seconds since the start of the run
    p: NDArray[np.float64]  # (T, N, 3) positions; NaN where a vehicle was not observed
    v: NDArray[np.float64]  # (T, N, 3) velocities; NaN where unknown
    battery: NDArray[np.float64]  # (T, N) percent; NaN where unknown
    yielding: NDArray[np.bool_] | None = None  # (T, N) separation term active this tick
    arrival_radius_m: float = 0.1
    collision_distance_m: float = 0.2
    safe_distance_m: float = 0.5
    extra: dict = field(default_factory=dict)  # free-form (late ticks, link stats, ...)

    @property
    def n(self) -> int:
        return int(self.sysid.shape[0])
