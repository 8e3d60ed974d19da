"""The law a scenario is flown with: the paper's defaults scaled to its arena, capped by the
airframe, then its ``[law]`` table."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import FlockController
from gcs.control.config import (
    REFERENCE_CRUISE_MPS,
    REFERENCE_SAFE_DISTANCE_M,
    LawConfig,
    VehicleLimits,
)
from gcs.control.route import arrival_points
from gcs.scenario.model import Scenario


def scaled_law(
    safe_distance_m: float,
    cruise_speeds: Any,
    limits: VehicleLimits | None = None,
    overrides: dict[str, Any] | None = None,
) -> LawConfig:
    """The law for an arena: the paper-tuned defaults scaled to this safe distance (lengths)
    and fastest cruise speed (speeds), capped to what the airframe allows (``limits``, a
    ``VehicleLimits``; a stock quad's by default), then the scenario's ``[law]`` overrides,
    checked as one set."""

    length = safe_distance_m / REFERENCE_SAFE_DISTANCE_M
    speed = float(np.max(cruise_speeds)) / REFERENCE_CRUISE_MPS
    base = LawConfig().scaled(length, speed).within(limits or VehicleLimits())
    return base.with_overrides(overrides)


def law_config(scenario: Scenario, limits: VehicleLimits | None = None) -> LawConfig:
    """The ``LawConfig`` a scenario is flown with (offline and live alike)."""
    # the separation filter protects the scenario's own collision distance
    law = {"filter_distance": scenario.collision_distance_m, **(scenario.extra.get("law") or {})}
    return scaled_law(
        scenario.safe_distance_m, [v.cruise_speed_mps for v in scenario.vehicles], limits, law
    )


def arrival_points_of(scenario: Scenario, cfg: LawConfig) -> NDArray[np.float64]:
    """Where each of the scenario's drones counts as arrived under ``cfg`` (N, 3)."""
    return arrival_points(np.array([v.target for v in scenario.vehicles]).reshape(-1, 3), cfg)


def flock_controller(
    scenario: Scenario, method: str, cfg: LawConfig, fence_gain: float = 1.0
) -> FlockController:
    """The controller a scenario is flown with, its geofence included, offline and live alike."""
    fence = scenario.geofence
    box = None if fence is None else (fence.min_xyz, fence.max_xyz)
    return FlockController(
        method, scenario.vehicles, scenario.ranks, cfg, fence=box, fence_gain=fence_gain
    )
