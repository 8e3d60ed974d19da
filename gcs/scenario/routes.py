"""Mission files turned into what the law flies: routes and fence bounds in the scenario's
ENU frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.frames import Origin
from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_items import (
    GLOBAL_FRAMES,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    POSITION_COMMANDS,
    POSITION_OPTIONAL_COMMANDS,
    RELATIVE_FRAMES,
    TERRAIN_FRAMES,
    MissionPlan,
)


def mission_route_enu(
    plan: MissionPlan,
    origin: Origin,
    start_enu: NDArray[np.float64] | None = None,
    where: str | None = None,
) -> NDArray[np.float64]:
    """The positions a mission flies through, as (K, 3) ENU metres from ``origin``.

    Relative-altitude frames are above the plan's home (or the origin when the file has no
    home); AMSL frames are converted through the origin altitude. Take-off/landing without
    coordinates happen above/below the previous point (the start for the first). Return to
    launch flies to above home at the current altitude, then down to home. Items that do not
    move the vehicle are skipped.
    """
    label = where or str(plan.source or "<mission>")
    home_alt = plan.home[2] if plan.home is not None else origin.alt_m
    prev = None if start_enu is None else np.asarray(start_enu, dtype=float)
    points: list[NDArray[np.float64]] = []
    for it in plan.nav_items:
        cmd = it.command
        if cmd not in POSITION_COMMANDS | POSITION_OPTIONAL_COMMANDS | {20}:
            continue
        item_where = f"{label}: item {it.seq}"
        if cmd != MAV_CMD_NAV_RETURN_TO_LAUNCH and it.frame in TERRAIN_FRAMES:
            raise ScenarioError(f"{item_where}: terrain-relative altitude is not supported")
        if cmd != MAV_CMD_NAV_RETURN_TO_LAUNCH and it.frame not in GLOBAL_FRAMES:
            raise ScenarioError(f"{item_where}: frame {it.frame} is not a global frame")
        if cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if plan.home is None:
                raise ScenarioError(f"{item_where}: RETURN_TO_LAUNCH without a home position")
            lat, lon, alt = plan.home
            point = origin.to_enu(lat, lon, alt)
            if prev is not None and prev[2] > point[2]:  # fly home at altitude, then descend
                above = np.array([point[0], point[1], prev[2]])
                if not np.allclose(above, prev, atol=1e-6):
                    points.append(above)
                prev = above
        else:
            alt = it.z + (home_alt if it.frame in RELATIVE_FRAMES else 0.0)
            if cmd == MAV_CMD_NAV_LAND:
                alt = home_alt if it.frame in RELATIVE_FRAMES else it.z
            if it.x == 0 and it.y == 0:
                if prev is None:
                    raise ScenarioError(f"{item_where}: {it.command_name} has no coordinates")
                point = np.array([prev[0], prev[1], alt - origin.alt_m])
            else:
                point = origin.to_enu(it.lat_deg, it.lon_deg, alt)
        point = np.asarray(point, dtype=float)
        if prev is None or not np.allclose(point, prev, atol=1e-6):
            points.append(point)
        prev = point
    if not points:
        raise ScenarioError(f"{label}: mission has no navigation items with a position")
    return np.vstack(points)


def fence_bounds_enu(
    plan: MissionPlan, origin: Origin, where: str | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Horizontal (x, y) bounding box in ENU of the plan's inclusion fences.

    Exclusion zones cannot be expressed as a box and are refused rather than silently dropped.
    """
    label = where or str(plan.source or "<mission>")
    if not plan.fence:
        raise ScenarioError(f"{label}: geoFence: no polygons or circles")
    corners = []
    for it in plan.fence:
        if it.command in (5002, 5004):
            raise ScenarioError(f"{label}: geoFence: exclusion zones are not supported")
        centre = origin.to_enu(it.lat_deg, it.lon_deg, origin.alt_m)[:2]
        r = it.param1 if it.command == 5003 else 0.0
        corners += [centre - r, centre + r]
    pts = np.vstack(corners)
    return pts.min(axis=0), pts.max(axis=0)
