"""GLOBAL_POSITION_INT and LOCAL_POSITION_NED of many vehicles at once, packed in numpy.

Why: they are most of what an emulated fleet sends (a flying ground station asks for both at
20 Hz), and building and packing each through pymavlink costs ~40 us of Python; at 1000
vehicles that alone would take more than the emulator's core. Here one physics step's due rows
of one message type are one set of numpy arrays and one ``fastcodec.encode_rows`` call.

The fields are computed as ``telemetry._global_position_int`` / ``_local_position_ned`` compute
them (same rounding: Python's ``round`` and numpy's ``rint`` both round half to even; ``int``
truncates like ``trunc``), so the bytes are pymavlink's; ``tests/unit/test_fast_telemetry.py``
holds them equal. Rows the vectorised builders do not cover (ArduPilot's position-less
GLOBAL_POSITION_INT before its GPS fix, signed vehicles) stay on the per-message path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from swarm_base.wire.codec import MessageSpec, encode_rows, message_spec

if TYPE_CHECKING:
    from sim_vehicle_stub.world import World

GLOBAL_POSITION_INT = message_spec("GLOBAL_POSITION_INT")
LOCAL_POSITION_NED = message_spec("LOCAL_POSITION_NED")


def _boot_ms(now: float, boot_s: NDArray[np.float64]) -> NDArray[np.int64]:
    return np.trunc(np.maximum(0.0, now - boot_s) * 1000.0).astype(np.int64) & 0xFFFFFFFF


def _estimated_velocity(world: World, idx: NDArray[np.intp]) -> NDArray[np.float64]:
    """ENU velocity as the autopilots ``idx`` report it (``World.estimated_state``)."""
    v = world.fleet.v[idx] + world.velocity_bias[idx]
    if world.estimate.enabled:
        v = v + world.estimate.v_offset[idx]
    return v


def _reported_home_alt(world: World, idx: NDArray[np.intp]) -> NDArray[np.float64]:
    alt = world.home_geodetic[idx, 2]
    if world.estimate.enabled:
        alt = alt + world.estimate.home_alt_offset[idx]
    return alt


def global_position_int_fields(
    world: World, idx: NDArray[np.intp], boot_s: NDArray[np.float64], now: float, flavour: str
) -> dict[str, NDArray]:
    """GLOBAL_POSITION_INT of vehicles ``idx`` (all with a GPS fix)."""
    lat, lon, alt = world.estimated_geodetic_cached()
    lat, lon, alt = lat[idx], lon[idx], alt[idx]
    v = _estimated_velocity(world, idx)
    rel = alt - _reported_home_alt(world, idx)
    # ArduPilot truncates the float cm/s to int16, PX4 rounds (telemetry._global_position_int)
    cms = np.trunc if flavour == "ardupilot" else np.rint
    heading = np.trunc(np.degrees(world.heading[idx]) * 100.0).astype(np.int64) % 36000
    return {
        "time_boot_ms": _boot_ms(now, boot_s),
        "lat": np.rint(lat * 1e7),
        "lon": np.rint(lon * 1e7),
        "alt": np.rint(alt * 1000),
        "relative_alt": np.rint(rel * 1000),
        "vx": cms(v[:, 1] * 100),
        "vy": cms(v[:, 0] * 100),
        "vz": cms(-v[:, 2] * 100),
        "hdg": heading,
    }


def local_position_ned_fields(
    world: World, idx: NDArray[np.intp], boot_s: NDArray[np.float64], now: float
) -> dict[str, NDArray]:
    """LOCAL_POSITION_NED of vehicles ``idx``: from their local origins (``World.local_origin``),
    down counted from the reported home."""
    p = world.fleet.p[idx]
    if world.estimate.enabled:
        p = p + world.estimate.p_offset[idx]
    d = p - world.home_enu[idx]
    if world.estimate.enabled:
        d -= world.estimate.local_origin[idx]
    d[:, 2] -= _reported_home_alt(world, idx) - world.home_geodetic[idx, 2]
    v = _estimated_velocity(world, idx)
    return {
        "time_boot_ms": _boot_ms(now, boot_s),
        "x": d[:, 1],
        "y": d[:, 0],
        "z": -d[:, 2],
        "vx": v[:, 1],
        "vy": v[:, 0],
        "vz": -v[:, 2],
    }


def pack_rows(
    spec: MessageSpec,
    fields: dict[str, NDArray],
    sysids: NDArray[np.integer],
    seqs: NDArray[np.integer],
    compid: int,
) -> list[bytes]:
    """One unsigned MAVLink 2 packet per row, each with its own sysid and sequence number."""
    return encode_rows(spec, fields, seqs, sysids, compid).packets()


__all__ = [
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "global_position_int_fields",
    "local_position_ned_fields",
    "pack_rows",
]
