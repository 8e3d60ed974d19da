"""Telemetry: which messages each vehicle streams at what rate, and how each one is built.

Rates live in two (vehicles x messages) arrays, so finding the messages that are due is one
numpy comparison per tick however many vehicles there are; only due messages cost Python work.
PX4 streams a default set from boot; ArduPilot (fresh parameter store) streams only HEARTBEAT
until the ground station asks with MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM.
Timestamps (time_boot_ms, time_usec, SYSTEM_TIME) follow simulated time.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from sim_vehicle_stub.mission_executor import VehicleMission
    from sim_vehicle_stub.world import World

M = mavlink
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
BATTERY_STATUS = M.MAVLINK_MSG_ID_BATTERY_STATUS
AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT

STREAMABLE: tuple[int, ...] = (
    HEARTBEAT,
    SYS_STATUS,
    SYSTEM_TIME,
    GPS_RAW_INT,
    ATTITUDE,
    LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT,
    VFR_HUD,
    BATTERY_STATUS,
    HOME_POSITION,
    EXTENDED_SYS_STATE,
    MISSION_CURRENT,
)
COLUMN = {msg_id: k for k, msg_id in enumerate(STREAMABLE)}

# Default rates in Hz, close to what PX4 sends on its offboard/GCS links at boot.
PX4_DEFAULT_HZ = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    SYSTEM_TIME: 1.0,
    GPS_RAW_INT: 1.0,
    ATTITUDE: 10.0,
    LOCAL_POSITION_NED: 5.0,
    GLOBAL_POSITION_INT: 5.0,
    VFR_HUD: 2.0,
    BATTERY_STATUS: 1.0,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 1.0,
    MISSION_CURRENT: 1.0,
}
ARDUPILOT_DEFAULT_HZ = {HEARTBEAT: 1.0}

# ArduPilot REQUEST_DATA_STREAM groups -> the MAV1_* parameter and the messages we emulate.
ARDUPILOT_STREAMS: dict[int, tuple[str, tuple[int, ...]]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: ("MAV1_RAW_SENS", ()),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        "MAV1_EXT_STAT",
        (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT),
    ),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("MAV1_RC_CHAN", ()),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: ("MAV1_RAW_CTRL", ()),
    M.MAV_DATA_STREAM_POSITION: ("MAV1_POSITION", (GLOBAL_POSITION_INT, LOCAL_POSITION_NED)),
    M.MAV_DATA_STREAM_EXTRA1: ("MAV1_EXTRA1", (ATTITUDE,)),
    M.MAV_DATA_STREAM_EXTRA2: ("MAV1_EXTRA2", (VFR_HUD,)),
    M.MAV_DATA_STREAM_EXTRA3: ("MAV1_EXTRA3", (SYSTEM_TIME, BATTERY_STATUS, EXTENDED_SYS_STATE)),
}
PARAM_TO_STREAM = {name: sid for sid, (name, _) in ARDUPILOT_STREAMS.items()}

UNIX_EPOCH_AT_SIM_ZERO = time.time()


def _interval_of(hz: float) -> float:
    return 1.0 / hz if hz > 0 else math.inf


class TelemetryScheduler:
    """Per-vehicle, per-message intervals and next send times (simulated seconds)."""

    def __init__(self, n: int, flavour: str, now: float) -> None:
        defaults = PX4_DEFAULT_HZ if flavour == "px4" else ARDUPILOT_DEFAULT_HZ
        row = np.array([_interval_of(defaults.get(m, 0.0)) for m in STREAMABLE])
        self.default_interval = row
        self.interval = np.tile(row, (n, 1))
        # spread the first sends over one interval so N vehicles do not burst together
        phase = np.random.default_rng(12345).random((n, len(STREAMABLE)))
        self.next_due = now + phase * np.where(np.isfinite(self.interval), self.interval, 1.0)
        self.next_due[~np.isfinite(self.interval)] = math.inf
        self.sent = np.zeros((n, len(STREAMABLE)), dtype=np.int64)
        self._now = now

    def set_interval(self, i: int, msg_id: int, interval_s: float | None) -> bool:
        """Interval for one message; None = flavour default, inf = stop. False if unknown."""
        k = COLUMN.get(msg_id)
        if k is None:
            return False
        value = self.default_interval[k] if interval_s is None else float(interval_s)
        self.interval[i, k] = value
        if math.isfinite(value):
            self.next_due[i, k] = min(self.next_due[i, k], self._now + value)
        else:
            self.next_due[i, k] = math.inf
        return True

    def rate_hz(self, i: int, msg_id: int) -> float:
        k = COLUMN[msg_id]
        v = self.interval[i, k]
        return 0.0 if not math.isfinite(v) else 1.0 / v

    def apply_ardupilot_stream(self, i: int, param_name: str, rate_hz: float) -> None:
        """A MAV1_* stream rate (Hz) sets the interval of every message of its group."""
        stream = PARAM_TO_STREAM.get(param_name)
        if stream is None:
            return
        for msg_id in ARDUPILOT_STREAMS[stream][1]:
            self.set_interval(i, msg_id, _interval_of(rate_hz))

    def due(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """(vehicle indices, message columns) due now, sorted by vehicle; advances schedules."""
        self._now = now
        mask = self.next_due <= now
        if not mask.any():
            return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
        rows, cols = np.nonzero(mask)
        interval = self.interval[rows, cols]
        nxt = self.next_due[rows, cols] + interval
        # a loop that was briefly late catches up on the next pass (rate kept); one that fell
        # more than an interval behind drops what it missed instead of bursting
        late = nxt <= now - interval
        nxt[late] = now + interval[late]
        self.next_due[rows, cols] = nxt
        self.sent[rows, cols] += 1
        return rows, cols


# ---------------------------------------------------------------------- message builders


class TelemetrySource(Protocol):
    """What the message builders read from one vehicle (``autopilot.Autopilot`` is one).

    A protocol, not the ``Autopilot`` class: the autopilot builds its replies with this
    module, so importing the autopilot here would close an import circle.
    """

    index: int
    sysid: int
    flavour: str
    mav_autopilot: int
    boot_s: float
    armed: bool
    custom_mode: int
    world: World
    mission: VehicleMission

    @property
    def ready(self) -> bool: ...
    @property
    def has_gps_fix(self) -> bool: ...
    @property
    def home_set(self) -> bool: ...
    @property
    def landed(self) -> bool: ...
    def base_mode(self) -> int: ...
    def system_status(self) -> int: ...
    def sys_status_sensors(self) -> tuple[int, int, int]: ...
    def landed_state(self) -> int: ...


GRAVITY = 9.81
CELL_COUNT = 4


def _boot_ms(ap: TelemetrySource, now: float) -> int:
    return int(max(0.0, now - ap.boot_s) * 1000.0) & 0xFFFFFFFF


def _voltage_mv(pct: float) -> int:
    return int((3.5 + 0.7 * pct / 100.0) * CELL_COUNT * 1000)


def battery_remaining_pct(flavour: str, msg_id: int, pct: float) -> int:
    """The integer percent each firmware puts in ``battery_remaining``.

    PX4's mavlink streams round the remaining fraction up in SYS_STATUS (ceilf) and to the
    nearest in BATTERY_STATUS (roundf), so a fresh 10 % pack reads 10 in both. ArduPilot
    stores the percentage in a uint8_t (AP_BattMonitor capacity_remaining_pct), which
    truncates: 9.99 % reads 9 in both messages.
    """
    pct = min(max(pct, 0.0), 100.0)
    if flavour != "px4":
        return int(pct)
    if msg_id == SYS_STATUS:
        return math.ceil(pct)
    return math.floor(pct + 0.5)  # C roundf: halves away from zero (pct >= 0)


def _current_ca(ap: TelemetrySource) -> int:
    return 1200 if ap.armed else 50  # centi-amperes


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def build_message(ap: TelemetrySource, msg_id: int, now: float) -> Any | None:
    """The message ``msg_id`` describing vehicle ``ap`` now (a list for MISSION_CURRENT, which
    carries PX4's MISSION_ITEM_REACHED repeats), or None if not emulated / not available."""
    builder = BUILDERS.get(msg_id)
    return None if builder is None else builder(ap, now)


def _heartbeat(ap: TelemetrySource, now: float) -> Any:
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR,
        ap.mav_autopilot,
        ap.base_mode(),
        ap.custom_mode,
        ap.system_status(),
        3,
    )


def _sys_status(ap: TelemetrySource, now: float) -> Any:
    pct = float(ap.world.fleet.battery[ap.index])
    present, enabled, health = ap.sys_status_sensors()
    return M.MAVLink_sys_status_message(
        present,
        enabled,
        health,
        250,
        _voltage_mv(pct),
        _current_ca(ap),
        battery_remaining_pct(ap.flavour, SYS_STATUS, pct),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _battery_status(ap: TelemetrySource, now: float) -> Any:
    pct = float(ap.world.fleet.battery[ap.index])
    cell = _voltage_mv(pct) // CELL_COUNT
    voltages = [cell] * CELL_COUNT + [65535] * (10 - CELL_COUNT)
    return M.MAVLink_battery_status_message(
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        2500,
        voltages,
        _current_ca(ap),
        -1,
        -1,
        battery_remaining_pct(ap.flavour, BATTERY_STATUS, pct),
        0,
        M.MAV_BATTERY_CHARGE_STATE_OK if pct > 15 else M.MAV_BATTERY_CHARGE_STATE_LOW,
    )


def _geo(ap: TelemetrySource) -> tuple[float, float, float]:
    """Where the autopilot estimates it is (lat, lon, alt AMSL)."""
    lat, lon, alt = ap.world.estimated_geodetic_cached()
    i = ap.index
    return float(lat[i]), float(lon[i]), float(alt[i])


def _heading_cdeg(ap: TelemetrySource) -> int:
    return int(math.degrees(ap.world.heading[ap.index]) * 100.0) % 36000


def _global_position_int(ap: TelemetrySource, now: float) -> Any:
    if not ap.has_gps_fix and ap.flavour == "px4":
        return None  # PX4 sends none until its global position is valid
    if not ap.has_gps_fix:  # ArduPilot before its GPS fix: a message, but no position in it
        return M.MAVLink_global_position_int_message(
            _boot_ms(ap, now), 0, 0, 0, 0, 0, 0, 0, _heading_cdeg(ap)
        )
    lat, lon, alt = _geo(ap)
    _, v = ap.world.estimated_state(ap.index)
    rel = alt - ap.world.reported_home_alt(ap.index)
    # ArduPilot converts the float cm/s to int16 by C truncation (SITL at rest reads 1-2 cm/s
    # where LOCAL_POSITION_NED says 2-3); PX4 kept as it was (not measured)
    cms: Any = int if ap.flavour == "ardupilot" else round
    return M.MAVLink_global_position_int_message(
        _boot_ms(ap, now),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        round(rel * 1000),
        cms(v[1] * 100),
        cms(v[0] * 100),
        cms(-v[2] * 100),
        _heading_cdeg(ap),
    )


def _local_position_ned(ap: TelemetrySource, now: float) -> Any | None:
    if ap.flavour == "ardupilot" and not ap.ready:
        return None  # ArduCopter sends none until the EKF uses GPS
    i = ap.index
    p, v = ap.world.estimated_state(i)
    d = p - ap.world.local_origin(i)
    d[2] -= ap.world.reported_home_alt(i) - ap.world.home_geodetic[i, 2]
    return M.MAVLink_local_position_ned_message(
        _boot_ms(ap, now),
        float(d[1]),
        float(d[0]),
        float(-d[2]),
        float(v[1]),
        float(v[0]),
        float(-v[2]),
    )


def _attitude(ap: TelemetrySource, now: float) -> Any:
    i = ap.index
    f = ap.world.fleet
    tau = max(f.model.tau_xy_s, 1e-3)
    acc_e, acc_n = (f.v_cmd[i, :2] - f.v[i, :2]) / tau if f.motors_on[i] else (0.0, 0.0)
    yaw = float(ap.world.heading[i])
    fwd = acc_n * math.cos(yaw) + acc_e * math.sin(yaw)
    right = -acc_n * math.sin(yaw) + acc_e * math.cos(yaw)
    pitch = -math.atan2(min(max(fwd, -8.0), 8.0), GRAVITY)
    roll = math.atan2(min(max(right, -8.0), 8.0), GRAVITY)
    return M.MAVLink_attitude_message(_boot_ms(ap, now), roll, pitch, _wrap_pi(yaw), 0.0, 0.0, 0.0)


def _gps_raw_int(ap: TelemetrySource, now: float) -> Any:
    if not ap.has_gps_fix:
        return M.MAVLink_gps_raw_int_message(
            int(now * 1e6), M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 0, 65535, 0
        )
    lat, lon, alt = _geo(ap)
    _, v = ap.world.estimated_state(ap.index)
    speed = math.hypot(v[0], v[1])
    cog = int(math.degrees(math.atan2(v[0], v[1])) * 100) % 36000 if speed > 0.2 else 65535
    fix, sats = (M.GPS_FIX_TYPE_3D_FIX, 12) if ap.ready else (M.GPS_FIX_TYPE_2D_FIX, 5)
    if ap.flavour == "ardupilot":
        fix = M.GPS_FIX_TYPE_3D_FIX  # ArduPilot: a 3D fix well before the EKF uses it
    return M.MAVLink_gps_raw_int_message(
        int(now * 1e6),
        fix,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        80,
        120,
        int(speed * 100),
        cog,
        sats,
    )


def _vfr_hud(ap: TelemetrySource, now: float) -> Any:
    _, _, alt = _geo(ap) if ap.has_gps_fix else (0.0, 0.0, 0.0)
    _, v = ap.world.estimated_state(ap.index)
    speed = float(math.hypot(v[0], v[1]))
    throttle = 50 if ap.armed and not ap.landed else 0
    heading = _heading_cdeg(ap) // 100
    return M.MAVLink_vfr_hud_message(speed, speed, heading, throttle, alt, float(v[2]))


def _home_position(ap: TelemetrySource, now: float) -> Any | None:
    if not ap.home_set:
        return None
    lat, lon, _ = ap.world.home_geodetic[ap.index]
    alt = ap.world.reported_home_alt(ap.index)
    # home in the local frame, whose origin (the EKF's) need not be home (PX4's is not)
    e, n, u = ap.world.home_enu[ap.index] - ap.world.local_origin(ap.index)
    return M.MAVLink_home_position_message(
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        float(n),
        float(e),
        float(-u),
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(now * 1e6),
    )


def _system_time(ap: TelemetrySource, now: float) -> Any:
    return M.MAVLink_system_time_message(
        int((UNIX_EPOCH_AT_SIM_ZERO + now) * 1e6), _boot_ms(ap, now)
    )


def _extended_sys_state(ap: TelemetrySource, now: float) -> Any:
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_MC, ap.landed_state())


def _autopilot_version(ap: TelemetrySource, now: float) -> Any:
    caps = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    if ap.flavour == "px4":
        caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        version = (1 << 24) | (15 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
    else:
        caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        version = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
    return M.MAVLink_autopilot_version_message(
        caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5E000000 + ap.sysid
    )


def _mission_current(ap: TelemetrySource, now: float) -> list[Any]:
    """MISSION_CURRENT, plus PX4's repeats of the last MISSION_ITEM_REACHED."""
    return ap.mission.server.periodic_messages()


BUILDERS = {
    MISSION_CURRENT: _mission_current,
    HEARTBEAT: _heartbeat,
    SYS_STATUS: _sys_status,
    SYSTEM_TIME: _system_time,
    GPS_RAW_INT: _gps_raw_int,
    ATTITUDE: _attitude,
    LOCAL_POSITION_NED: _local_position_ned,
    GLOBAL_POSITION_INT: _global_position_int,
    VFR_HUD: _vfr_hud,
    BATTERY_STATUS: _battery_status,
    HOME_POSITION: _home_position,
    EXTENDED_SYS_STATE: _extended_sys_state,
    AUTOPILOT_VERSION: _autopilot_version,
}
