"""The plain data around the emulator: where each vehicle boots (``VehicleSetup``, and
``grid_setups`` for a square grid of them) and the ground truth read back (``VehicleState``).

A module of its own so that callers building setups (scenario files, the CLI) need not load
the emulator, its autopilots and pymavlink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleSetup:
    """Where one vehicle boots: sysid, home (degrees, degrees, metres AMSL), battery, heading."""

    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    battery_pct: float = 100.0
    heading_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be 1..255, got {self.sysid}")
        if not -90.0 <= self.lat_deg <= 90.0 or not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"vehicle {self.sysid}: latitude/longitude out of range")
        if not 0.0 <= self.battery_pct <= 100.0:
            raise ValueError(f"vehicle {self.sysid}: battery_pct must be 0..100")


@dataclass(frozen=True)
class VehicleState:
    """Ground truth of one vehicle for assertions (not what telemetry says, what *is*)."""

    sysid: int
    position_enu: tuple[float, float, float]  # metres in the emulator frame (anchored at ref)
    position_from_home_ned: tuple[float, float, float]
    velocity_enu: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    armed: bool
    landed: bool
    mode: str
    custom_mode: int
    phase: str
    failsafe: str
    battery_pct: float


def grid_setups(
    count: int,
    lat_deg: float = 47.397742,
    lon_deg: float = 8.545594,
    alt_m: float = 488.0,
    spacing_m: float = 5.0,
    sysid_base: int = 1,
    battery_pct: float = 100.0,
) -> list[VehicleSetup]:
    """``count`` vehicles on a square grid, ``spacing_m`` apart, around a reference point."""
    from sim_vehicle_stub.geo import enu_to_geodetic

    if count < 1:
        raise ValueError("count must be >= 1")
    if sysid_base < 1 or sysid_base + count - 1 > 255:
        raise ValueError(f"sysids {sysid_base}..{sysid_base + count - 1} exceed 1..255")
    side = math.ceil(math.sqrt(count))
    enu = np.array([[(k % side) * spacing_m, (k // side) * spacing_m, 0.0] for k in range(count)])
    lat, lon, alt = enu_to_geodetic(lat_deg, lon_deg, alt_m, enu)
    return [
        VehicleSetup(sysid_base + k, float(lat[k]), float(lon[k]), float(alt[k]), battery_pct)
        for k in range(count)
    ]
