"""Read a scenario directory's ``scenario.toml`` into vehicle setups (without importing gcs).

Only what the emulator needs is read: the origin (lat_deg, lon_deg, alt_m) and, per vehicle,
sysid, start [x, y, z] in ENU metres from the origin and battery_pct. Each vehicle boots on
the ground below its start (ground = the origin altitude); the start height is where the
ground station takes it after takeoff, so it is not used for placement.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from sim_vehicle_stub.geo import enu_to_geodetic
from sim_vehicle_stub.vehicles import VehicleSetup

# The ground station's arena limit (gcs.scenario.model): a start beyond it is a typo, and NaN/inf
# would only turn into an invalid latitude deep inside the emulator.
MAX_START_OFFSET_M = 50_000.0


class ScenarioFileError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


def _number(table: dict[str, Any], key: str, where: str) -> float:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioFileError(f"{where}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def load_scenario_vehicles(
    path: str | Path,
) -> tuple[tuple[float, float, float], list[VehicleSetup]]:
    """(origin, vehicle setups) from DIR/scenario.toml or a .toml file path."""
    p = Path(path)
    file = p / "scenario.toml" if p.is_dir() else p
    if not file.is_file():
        raise ScenarioFileError(f"{file}: no such scenario file")
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioFileError(f"{file}: not valid TOML: {exc}") from None
    origin = data.get("origin")
    if not isinstance(origin, dict):
        raise ScenarioFileError(f"{file}: missing [origin] table (lat_deg, lon_deg, alt_m)")
    lat0 = _number(origin, "lat_deg", f"{file} [origin]")
    lon0 = _number(origin, "lon_deg", f"{file} [origin]")
    alt0 = _number(origin, "alt_m", f"{file} [origin]")
    if not -90 <= lat0 <= 90 or not -180 <= lon0 <= 180:
        raise ScenarioFileError(f"{file} [origin]: lat_deg/lon_deg out of range")
    vehicles = data.get("vehicles")
    if not isinstance(vehicles, list) or not vehicles:
        raise ScenarioFileError(f"{file}: needs at least one [[vehicles]] entry")
    setups: list[VehicleSetup] = []
    seen: set[int] = set()
    for k, v in enumerate(vehicles, start=1):
        where = f"{file} [[vehicles]] #{k}"
        if not isinstance(v, dict):
            raise ScenarioFileError(f"{where}: must be a table")
        sysid = v.get("sysid")
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise ScenarioFileError(f"{where}: 'sysid' must be an integer 1..255, got {sysid!r}")
        if sysid in seen:
            raise ScenarioFileError(f"{where}: duplicate sysid {sysid}")
        seen.add(sysid)
        start = v.get("start")
        if (
            not isinstance(start, list)
            or len(start) != 3
            or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in start)
        ):
            raise ScenarioFileError(f"{where}: 'start' must be [x, y, z] metres, got {start!r}")
        if not all(math.isfinite(c) and abs(c) <= MAX_START_OFFSET_M for c in start):
            raise ScenarioFileError(
                f"{where}: 'start' must be finite and within {MAX_START_OFFSET_M:g} m of the "
                f"origin on each axis, got {start!r}"
            )
        battery = _number(v, "battery_pct", where) if "battery_pct" in v else 100.0
        if not 0 <= battery <= 100:
            raise ScenarioFileError(f"{where}: 'battery_pct' must be 0..100, got {battery}")
        lat, lon, alt = enu_to_geodetic(lat0, lon0, alt0, np.array([start[0], start[1], 0.0]))
        setups.append(VehicleSetup(sysid, float(lat), float(lon), float(alt), battery))
    return (lat0, lon0, alt0), setups
