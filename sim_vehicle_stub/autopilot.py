"""Per-vehicle autopilot logic: arming, modes, takeoff/land/RTL, offboard/guided, failsafes.

One ``Autopilot`` per emulated vehicle; ``handle`` answers an incoming MAVLink message with
the messages a real autopilot would send back (COMMAND_ACK, PARAM_VALUE, STATUSTEXT ...), and
``tick`` runs the slow state machine (timeouts, phase changes, failsafes) a few tens of times
per simulated second. Neither touches sockets or physics: flying means setting guidance
targets in the shared ``World``. The two flavours differ in mode numbering, acknowledgement
codes, parameters and timeouts (DESIGN section 6); ``Px4Autopilot`` and ``ArduPilotAutopilot``
hold those differences.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from enum import Enum
from typing import Any, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.mission_executor import FlightLimits, VehicleMission
from sim_vehicle_stub.mission_server import HANDLED_MESSAGES as MISSION_MESSAGES
from sim_vehicle_stub.params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamStore
from sim_vehicle_stub.telemetry import ARDUPILOT_STREAMS, TelemetryScheduler, build_message
from sim_vehicle_stub.world import World

Message = Any  # a pymavlink MAVLink_message
log = logging.getLogger("sim_vehicle_stub")

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

FORCE_ARM_MAGIC = 21196
COMPID_AUTOPILOT = 1

# PX4 custom mode: main mode in bits 16-23, sub mode in bits 24-31.
PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL, PX4_AUTO, PX4_ACRO, PX4_OFFBOARD, PX4_STABILIZED = (
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION = 1, 2, 3, 4
PX4_AUTO_RTL, PX4_AUTO_LAND = 5, 6

# ArduCopter custom modes.
AC_STABILIZE, AC_ALT_HOLD, AC_AUTO, AC_GUIDED, AC_LOITER, AC_RTL = 0, 2, 3, 4, 5, 6
AC_LAND, AC_POSHOLD, AC_BRAKE = 9, 16, 17

STATUSTEXT_LEN = 50

# SYS_STATUS sensor words (present, enabled, health) as read with pymavlink from PX4 1.15 SITL
# (SIH): before the estimator has a position, then once it has. PX4's mavlink SYS_STATUS stream
# sets MAV_SYS_STATUS_PREARM_CHECK only in the health word (while the current mode could arm),
# never in present/enabled; MAVSDK's health().is_armable reads exactly that health bit.
PX4_SENSORS_BOOT = (0x0220000D, 0x0221000D, 0x2200803F)
PX4_SENSORS_READY = (0x0220002D, 0x0221002D, 0x2220803F)
PX4_POSITION_FRACTION = 0.5
# ArduCopter 4.7 SITL: PREARM_CHECK present and enabled from boot, healthy once the pre-arm
# checks pass; GPS joins at the fix, AHRS is enabled and healthy once the EKF origin is set.
AP_SENSORS_BOOT = (0x5371FC0F, 0x52419C0F, 0x47519C0F)
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
SENSOR_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
SENSOR_AHRS = mavlink.MAV_SYS_STATUS_AHRS
# ArduCopter 4.7 SITL boot, as fractions of the time until arming is allowed (41 s there):
# firmware up ("ArduPilot Ready", streams start) at 2.45 s, GPS fix (GLOBAL_POSITION_INT stops
# carrying zeros) at 10 s, home / EKF origin at 20 s.
AP_INIT_FRACTION = 0.06
AP_GPS_FIX_FRACTION = 0.245
AP_HOME_FRACTION = 0.48
AP_PREARM_REPORT_S = 30.0  # ArduPilot repeats failing pre-arm checks every 30 s
# NAV_TAKEOFF in GUIDED on SITL: 0.5 m up 4.3 s after the ACK, 4.7 m (of 5) after 7.5 s, i.e. a
# spool-up of about 3.4 s on the ground, then a climb of about 1.4 m/s.
AP_TAKEOFF_SPOOL_S = 3.4
AP_TAKEOFF_CLIMB_MPS = 1.5
SETPOINT_STREAM_MAX_GAP_S = 0.5  # PX4 wants > 2 Hz before OFFBOARD is allowed
TAKEOFF_REACHED_M = 0.3
LANDED_SPEED_MPS = 0.15
BRAKE_DECEL_MPS2 = 1.4  # ArduCopter GUIDED timeout / BRAKE: ~1.5 s to stop from 2 m/s


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word for a main/sub mode pair."""
    return (main << 16) | (sub << 24)


class Phase(Enum):
    """What the guidance is doing for this vehicle."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    VELOCITY = "velocity"  # offboard / guided velocity setpoints
    POSITION = "position"  # offboard / guided position setpoints
    BRAKE = "brake"  # guided velocity timed out: decelerate, then hold
    LAND = "land"
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    MISSION = "mission"


def ned_to_enu(v: tuple[float, float, float]) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]], dtype=float)


def _text(s: str) -> bytes:
    return s.encode("ascii", "replace")[:STATUSTEXT_LEN]


class Autopilot:
    """Flavour-independent part of one emulated autopilot."""

    flavor = "base"
    mav_autopilot = mavlink.MAV_AUTOPILOT_GENERIC
    sysid_param = "MAV_SYS_ID"
    mission_mode = 0
    mode_rejected = DENIED
    landed_disarm_text = "Landing detected"

    def __init__(
        self,
        index: int,
        sysid: int,
        world: World,
        telemetry: TelemetryScheduler,
        now: float,
        boot_time_s: float,
        params: ParamStore,
    ) -> None:
        self.index = index
        self.sysid = sysid
        self.world = world
        self.telemetry = telemetry
        self.params = params
        self.params.set(self.sysid_param, sysid)
        self.boot_s = now
        self._now = now
        self.ready_at_s = now + boot_time_s
        # when the position (GPS fix) and home become known; flavours move these earlier
        self.gps_fix_at_s = now
        self.home_set_at_s = self.ready_at_s
        self.init_at_s = now  # before this only HEARTBEAT leaves (ArduPilot's MAV_STATE_BOOT)
        self.armed = False
        self.armed_at_s = 0.0
        self.has_taken_off = False
        self.custom_mode = 0
        self.phase = Phase.GROUND
        self.failsafe = ""  # non-empty while a failsafe owns the vehicle
        self.last_setpoint_s = -math.inf
        self.last_gcs_heartbeat_s = -math.inf
        self.gcs_seen = False
        self.takeoff_alt_enu = 0.0
        self.touchdown_s: float | None = None
        self.battery_warned: set[str] = set()
        home = world.home_geodetic[index]
        self.mission = VehicleMission(
            sysid, COMPID_AUTOPILOT, self.flavor, (float(home[0]), float(home[1]), float(home[2]))
        )
        self.counters: dict[str, int] = {"commands": 0, "setpoints": 0}
        self.log: list[str] = []  # STATUSTEXTs sent, for tests and debugging
        self.rx_types: dict[str, int] = {}  # message types received
        self.unsupported_commands: dict[int, int] = {}

    # ------------------------------------------------------------------ state queries

    @property
    def ready(self) -> bool:
        """Estimator has a position: arming and position modes are possible."""
        return self._now >= self.ready_at_s

    @property
    def initialised(self) -> bool:
        """Firmware start-up done: telemetry streams may flow."""
        return self._now >= self.init_at_s

    @property
    def has_gps_fix(self) -> bool:
        """Telemetry carries a position (before this, ArduPilot sends zeros)."""
        return self._now >= self.gps_fix_at_s

    @property
    def home_set(self) -> bool:
        """Home is known: HOME_POSITION is sent from now on."""
        return self._now >= self.home_set_at_s

    def sys_status_sensors(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) sensor words as the real autopilot fills them."""
        raise NotImplementedError

    @property
    def landed(self) -> bool:
        f = self.world.fleet
        i = self.index
        return bool(f.p[i, 2] - f.ground_z[i] < 0.05 and abs(f.v[i, 2]) < LANDED_SPEED_MPS)

    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.phase == Phase.TAKEOFF and self.armed:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.phase == Phase.LAND and self.armed and not self.landed:
            return mavlink.MAV_LANDED_STATE_LANDING
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        if not self.initialised:
            return mavlink.MAV_STATE_BOOT
        if self.failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def base_mode(self) -> int:
        raise NotImplementedError

    def mode_name(self) -> str:
        raise NotImplementedError

    # ------------------------------------------------------------------ message entry points

    _now = 0.0

    def handle(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        """Answer one message addressed to this vehicle (or broadcast)."""
        self._now = now
        name = msg.get_type()
        self.rx_types[name] = self.rx_types.get(name, 0) + 1
        handler: Callable[[Message, float, tuple[int, int]], list[Message]] | None = getattr(
            self, "_on_" + name.lower(), None
        )
        if handler is None:
            if name in MISSION_MESSAGES:
                return self.mission.handle(msg, now)
            return []
        return handler(msg, now, src)

    def tick(self, now: float) -> list[Message]:
        """Slow state machine: phase transitions, timeouts, failsafes."""
        self._now = now
        out: list[Message] = self.mission.poll(now)
        if self.phase != Phase.MISSION and self.mission.executor.active:
            self.mission.stop()
        if self.phase == Phase.GROUND and not self.armed:
            return out
        self._tick_phase(now, out)
        self._tick_failsafes(now, out)
        if self.armed:
            self._tick_disarm(now, out)
        return out

    # ------------------------------------------------------------------ helpers

    def statustext(self, severity: int, text: str) -> Message:
        self.log.append(text)
        return mavlink.MAVLink_statustext_message(severity, _text(text))

    def ack(self, command: int, result: int, src: tuple[int, int]) -> Message:
        return mavlink.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1])

    def _position(self) -> np.ndarray:
        return self.world.fleet.p[self.index].copy()

    def _home(self) -> np.ndarray:
        return self.world.home_enu[self.index]

    def arm(self, now: float) -> None:
        self.armed = True
        self.armed_at_s = now
        self.has_taken_off = not self.landed
        self.touchdown_s = None
        self.world.fleet.motors_on[self.index] = True
        if self.landed:
            self.world.hold_position(self.index, self._position())
            self.phase = Phase.GROUND
        if self.custom_mode == self.mission_mode and not self.mission.server.mission_complete:
            self._begin_mission(now)  # arming in mission mode starts the mission

    def disarm(self) -> None:
        self.armed = False
        self.world.fleet.motors_on[self.index] = False
        self.world.hold_position(self.index, self._position())
        self.phase = Phase.GROUND
        self.failsafe = ""

    def hold_here(self) -> None:
        self.phase = Phase.HOLD if not (self.landed and not self.has_taken_off) else Phase.GROUND
        self.world.hold_position(self.index, self._position())

    def start_takeoff(self, alt_above_home_m: float) -> None:
        i = self.index
        p = self._position()
        self.takeoff_alt_enu = self._home()[2] + alt_above_home_m
        p[2] = self.takeoff_alt_enu
        self.world.hold_position(i, p)
        self.phase = Phase.TAKEOFF
        self.has_taken_off = True

    def start_land(self) -> None:
        i = self.index
        self.world.follow_velocity(i, np.array([0.0, 0.0, -self.land_speed()]))
        p = self._position()
        self.world.p_target[i] = p
        self.world.hold_axis[i] = np.array([True, True, False])
        self.phase = Phase.LAND

    def start_rtl(self) -> None:
        i = self.index
        p = self._position()
        climb_to = self._home()[2] + self.rtl_alt()
        if p[2] < climb_to - 0.5 and not self.landed:
            p[2] = climb_to
            self.world.hold_position(i, p)
            self.phase = Phase.RTL_CLIMB
        else:
            self._rtl_return()

    def _rtl_return(self) -> None:
        target = self._home().copy()
        target[2] = max(self._position()[2], target[2] + 2.0)
        self.world.hold_position(self.index, target)
        self.phase = Phase.RTL_RETURN

    # ------------------------------------------------------------------ flavour hooks

    def land_speed(self) -> float:
        raise NotImplementedError

    def rtl_alt(self) -> float:
        raise NotImplementedError

    def cruise_limits(self) -> tuple[float, float, float]:
        raise NotImplementedError

    def auto_disarm_delay(self) -> float:
        raise NotImplementedError

    def landed_disarm_delay(self) -> float:
        raise NotImplementedError

    def on_takeoff_done(self) -> None:
        raise NotImplementedError

    def on_landed(self) -> None:
        """Called once the vehicle has touched down and disarmed after LAND/RTL."""

    def _tick_flavor(self, now: float, out: list[Message]) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ tick parts

    def _tick_phase(self, now: float, out: list[Message]) -> None:
        i = self.index
        f = self.world.fleet
        if self.phase == Phase.TAKEOFF:
            if f.p[i, 2] >= self.takeoff_alt_enu - TAKEOFF_REACHED_M:
                self.on_takeoff_done()
        elif self.phase == Phase.RTL_CLIMB:
            if f.p[i, 2] >= self.world.p_target[i, 2] - TAKEOFF_REACHED_M:
                self._rtl_return()
        elif self.phase == Phase.RTL_RETURN:
            d = np.hypot(*(f.p[i, :2] - self._home()[:2]))
            if d < 0.5 and np.hypot(f.v[i, 0], f.v[i, 1]) < 0.3:
                self.start_land()
        elif self.phase == Phase.MISSION:
            self.mission_tick(now, out)
        self._tick_flavor(now, out)

    def _tick_disarm(self, now: float, out: list[Message]) -> None:
        """Land detector: disarm after touchdown, or when armed but never taken off."""
        if not self.landed:
            self.has_taken_off = True
            self.touchdown_s = None
            return
        if self.phase == Phase.TAKEOFF:
            return
        if self.has_taken_off:
            if self.touchdown_s is None:
                self.touchdown_s = now
            elif now - self.touchdown_s >= self.landed_disarm_delay():
                out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, self.landed_disarm_text))
                self.disarm()
                self.on_landed()
        elif 0 < self.auto_disarm_delay() <= now - self.armed_at_s:
            out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "Disarmed: no takeoff"))
            self.disarm()

    def _tick_failsafes(self, now: float, out: list[Message]) -> None:
        self._battery_failsafe(now, out)
        self._gcs_loss_failsafe(now, out)

    def _battery_failsafe(self, now: float, out: list[Message]) -> None:
        raise NotImplementedError

    def _gcs_loss_failsafe(self, now: float, out: list[Message]) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ message handlers

    def _on_heartbeat(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.last_gcs_heartbeat_s = now
            self.gcs_seen = True
        return []

    def _on_timesync(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        if msg.tc1 != 0:
            return []
        return [mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1)]

    def _on_ping(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        if msg.target_system != 0:
            return []  # a reply to someone's ping, not a request
        return [mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, src[0], src[1])]

    def _on_command_long(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
        return self._command(msg.command, params, msg.param7, None, now, src)

    def _on_command_int(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7)
        return self._command(msg.command, params, msg.z, msg.frame, now, src)

    def _command(
        self,
        command: int,
        p: tuple[float, ...],
        p7: float,
        frame: int | None,
        now: float,
        src: tuple[int, int],
    ) -> list[Message]:
        self.counters["commands"] += 1
        out: list[Message] = []
        c = mavlink
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self.cmd_arm(p[0] > 0.5, _as_int(p[1]) == FORCE_ARM_MAGIC, now, out)
        elif command == c.MAV_CMD_DO_SET_MODE:
            result = self.cmd_set_mode(_as_int(p[0]), _as_int(p[1]), _as_int(p[2]), now, out)
        elif command == c.MAV_CMD_NAV_TAKEOFF:
            result = self.cmd_takeoff(p7, now, out)
        elif command == c.MAV_CMD_NAV_LAND:
            result = self.cmd_simple_mode("land", now, out)
        elif command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self.cmd_simple_mode("rtl", now, out)
        elif command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.cmd_message_interval(_as_int(p[0]), p[1])
        elif command == c.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(_as_int(p[0]), command, now, src)
        elif command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(c.MAVLINK_MSG_ID_AUTOPILOT_VERSION, command, now, src)
        elif command == c.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(c.MAVLINK_MSG_ID_HOME_POSITION, command, now, src)
        elif command == c.MAV_CMD_DO_CHANGE_SPEED:
            result = self.cmd_change_speed(p[1])
        elif command == c.MAV_CMD_DO_REPOSITION:
            result = self.cmd_reposition(p, p7, frame, now, out)
        elif command in (c.MAV_CMD_MISSION_START, c.MAV_CMD_DO_SET_MISSION_CURRENT):
            result = self.cmd_mission(command, p, now, out)
        else:
            self.unsupported_commands[command] = self.unsupported_commands.get(command, 0) + 1
            result = UNSUPPORTED
        return [self.ack(command, result, src), *out]

    def _request_message(
        self, msg_id: int, command: int, now: float, src: tuple[int, int]
    ) -> list[Message]:
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION and not self.home_set:
            return [self.ack(command, TEMP_REJECTED, src)]
        reply = build_message(self, msg_id, now)
        if reply is None:
            return [self.ack(command, UNSUPPORTED, src)]
        replies = reply if isinstance(reply, list) else [reply]
        return [self.ack(command, ACCEPTED, src), *replies]

    def cmd_message_interval(self, msg_id: int, interval_us: float) -> int:
        if interval_us < -0.5:
            interval_s: float | None = math.inf
        elif interval_us < 0.5:
            interval_s = None  # default rate
        else:
            interval_s = interval_us * 1e-6
        return ACCEPTED if self.telemetry.set_interval(self.index, msg_id, interval_s) else DENIED

    def cmd_change_speed(self, speed: float) -> int:
        if speed <= 0:
            return DENIED
        xy, up, down = self.cruise_limits()
        self.world.set_limits(self.index, min(speed, xy * 3), up, down)
        self.mission.executor.set_speed(speed)  # AUTO flies at the new speed too
        return ACCEPTED

    def cmd_reposition(
        self, p: tuple[float, ...], p7: float, frame: int | None, now: float, out: list[Message]
    ) -> int:
        if frame is None:  # DO_REPOSITION is only meaningful as COMMAND_INT
            return UNSUPPORTED
        if not self.armed or self.landed:
            return TEMP_REJECTED
        target = self._global_target(p[4], p[5], p7, frame)
        if target is None:
            return UNSUPPORTED
        self.enter_hold_mode()
        self.world.hold_position(self.index, target)
        return ACCEPTED

    def _global_target(self, lat: float, lon: float, alt: float, frame: int) -> np.ndarray | None:
        c = mavlink
        if frame in (c.MAV_FRAME_GLOBAL, c.MAV_FRAME_GLOBAL_INT):
            alt_amsl = alt
        elif frame in (c.MAV_FRAME_GLOBAL_RELATIVE_ALT, c.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_amsl = alt + self.world.home_geodetic[self.index, 2]
        else:
            return None
        cur = self._position()
        target = self.world.enu_of(lat, lon, alt_amsl)
        if math.isnan(alt):
            target[2] = cur[2]
        return target

    def cmd_mission(
        self, command: int, p: tuple[float, ...], now: float, out: list[Message]
    ) -> int:
        """MISSION_START (switches to the AUTO mission mode) and DO_SET_MISSION_CURRENT."""
        result, extra = self.mission.command(command, p, now)
        out.extend(extra)
        if command == mavlink.MAV_CMD_MISSION_START and result == ACCEPTED:
            return self.start_mission_mode(now, out)
        return result

    def start_mission_mode(self, now: float, out: list[Message]) -> int:
        """Enter the flavour's mission mode; the mission flies once the vehicle is armed."""
        if not self.mission.has_mission():
            out.append(
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Mission rejected: no mission")
            )
            return self.mode_rejected
        self.failsafe = ""
        self.custom_mode = self.mission_mode
        if self.armed:
            self._begin_mission(now)
        else:
            self.hold_here()
        return ACCEPTED

    def _begin_mission(self, now: float) -> None:
        executor = self.mission.executor
        executor.limits = executor.defaults = FlightLimits.from_params(self.flavor, self.params)
        self.world.set_limits(self.index, *self.cruise_limits())
        if self.mission.start(now, self._position_ned(), self.landed):
            self.phase = Phase.MISSION
        else:
            self.hold_here()

    def _position_ned(self) -> np.ndarray:
        d = self._position() - self._home()
        return np.array([d[1], d[0], -d[2]])

    def mission_tick(self, now: float, out: list[Message]) -> None:
        try:
            step = self.mission.update(now, self._position_ned(), self.landed)
        except Exception:  # a mission bug must not take the vehicle down: hold, say so
            log.exception("vehicle %d: mission executor failed; holding", self.sysid)
            self.counters["mission_errors"] = self.counters.get("mission_errors", 0) + 1
            self.mission.stop()
            self.enter_hold_mode()
            out.append(self.statustext(mavlink.MAV_SEVERITY_ERROR, "Mission failed: holding"))
            return
        v = step.velocity_ned
        self.world.follow_velocity(self.index, np.array([v[1], v[0], -v[2]], dtype=float))
        out.extend(step.messages)

    def cmd_arm(self, arm: bool, force: bool, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_set_mode(self, base: int, main: int, sub: int, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_takeoff(self, alt_param: float, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_simple_mode(self, what: str, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def enter_hold_mode(self) -> None:
        raise NotImplementedError

    def _on_set_mode(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        out: list[Message] = []
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        if self.flavor == "ardupilot":
            main, sub = msg.custom_mode, 0
        result = self.cmd_set_mode(msg.base_mode, main, sub, now, out)
        # ArduPilot acknowledges the SET_MODE message id; PX4 turns it into DO_SET_MODE
        acked = mavlink.MAVLINK_MSG_ID_SET_MODE if self.flavor == "ardupilot" else 176
        return [self.ack(acked, result, src), *out]

    # parameters ----------------------------------------------------------------------

    def _param_value(self, index: int) -> Message:
        name, value, ptype = self.params.entry(index)
        return mavlink.MAVLink_param_value_message(
            name.encode(), value, ptype, len(self.params), index
        )

    def _on_param_request_list(
        self, msg: Message, now: float, src: tuple[int, int]
    ) -> list[Message]:
        return [self._param_value(i) for i in range(len(self.params))]

    def _on_param_request_read(
        self, msg: Message, now: float, src: tuple[int, int]
    ) -> list[Message]:
        name = _param_name(msg.param_id)
        index = msg.param_index if msg.param_index >= 0 else self.params.index_of(name)
        if not 0 <= index < len(self.params):
            return []  # real autopilots stay silent for unknown names
        return [self._param_value(index)]

    def _on_param_set(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        name = _param_name(msg.param_id)
        if name not in self.params:
            return []
        value = self.params.from_wire(name, msg.param_value, msg.param_type)
        if not math.isfinite(value):
            return [self._param_value(self.params.index_of(name))]
        self.params.set(name, value)
        self.on_param_changed(name)
        return [self._param_value(self.params.index_of(name))]

    def on_param_changed(self, name: str) -> None:
        """Flavour hook: a parameter that changes behaviour now (the sysid needs a reboot)."""

    # setpoints -----------------------------------------------------------------------

    def accepts_setpoints(self) -> bool:
        raise NotImplementedError

    def _take_setpoint(self, now: float) -> bool:
        """Count a setpoint and feed the stream watchdogs; True if this mode may fly it."""
        self.last_setpoint_s = now
        self.counters["setpoints"] += 1
        return self.accepts_setpoints()

    def _on_set_position_target_local_ned(
        self, msg: Message, now: float, src: tuple[int, int]
    ) -> list[Message]:
        if not self._take_setpoint(now):
            return []
        c = mavlink
        pos = ned_to_enu((msg.x, msg.y, msg.z))
        vel = ned_to_enu((msg.vx, msg.vy, msg.vz))
        if msg.coordinate_frame in (c.MAV_FRAME_LOCAL_NED,):
            pos = pos + self._home()
        elif msg.coordinate_frame in (c.MAV_FRAME_LOCAL_OFFSET_NED, c.MAV_FRAME_BODY_OFFSET_NED):
            if msg.coordinate_frame == c.MAV_FRAME_BODY_OFFSET_NED:
                pos = _rotate_body(pos, self.world.heading[self.index])
            pos = pos + self._position()
            if msg.coordinate_frame == c.MAV_FRAME_BODY_OFFSET_NED:
                vel = _rotate_body(vel, self.world.heading[self.index])
        elif msg.coordinate_frame == c.MAV_FRAME_BODY_NED:
            vel = _rotate_body(vel, self.world.heading[self.index])
            pos = pos + self._home()
        else:
            return []
        self._apply_setpoint(msg.type_mask, pos, vel, msg.yaw)
        return []

    def _on_set_position_target_global_int(
        self, msg: Message, now: float, src: tuple[int, int]
    ) -> list[Message]:
        if not self._take_setpoint(now):
            return []
        pos = self._global_target(
            msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, msg.coordinate_frame
        )
        if pos is None:
            return []
        vel = ned_to_enu((msg.vx, msg.vy, msg.vz))
        self._apply_setpoint(msg.type_mask, pos, vel, msg.yaw)
        return []

    def _apply_setpoint(self, type_mask: int, pos: np.ndarray, vel: np.ndarray, yaw: float) -> None:
        ignore_pos = np.array([type_mask & 2, type_mask & 1, type_mask & 4], dtype=bool)  # E,N,U
        ignore_vel = np.array([type_mask & 16, type_mask & 8, type_mask & 32], dtype=bool)
        hold = ~ignore_pos
        has_vel = ~ignore_vel
        if not hold.any() and not has_vel.any():
            return  # acceleration / attitude-only setpoints are not emulated
        if not type_mask & 1024 and math.isfinite(yaw):
            self.world.heading[self.index] = yaw
        # axes with neither position nor velocity keep their current position
        keep = ~hold & ~has_vel
        pos = np.where(keep, self._position(), pos)
        hold = hold | keep
        vel = np.where(has_vel, vel, 0.0)
        self.world.set_axes(self.index, hold, pos, vel)
        self.phase = Phase.POSITION if hold.all() else Phase.VELOCITY
        self.on_setpoint_applied()

    def on_setpoint_applied(self) -> None:
        """Flavour hook after a setpoint changed the guidance targets."""


def _as_int(value: float, default: int = 0) -> int:
    """Command parameters arrive as floats and may be NaN ("unused")."""
    return round(value) if math.isfinite(value) else default


def _rotate_body(v: np.ndarray, heading: float) -> np.ndarray:
    """Body frame (forward, right, down given as ENU-swapped) -> ENU, using heading from north."""
    fwd, right = v[1], v[0]  # ned_to_enu put body x (forward) into [1], body y into [0]
    north = fwd * math.cos(heading) - right * math.sin(heading)
    east = fwd * math.sin(heading) + right * math.cos(heading)
    return np.array([east, north, v[2]])


def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


class Px4Autopilot(Autopilot):
    """PX4 multicopter: AUTO/OFFBOARD/POSCTL main modes, offboard-loss failsafe."""

    flavor = "px4"
    mav_autopilot = mavlink.MAV_AUTOPILOT_PX4
    sysid_param = "MAV_SYS_ID"
    mission_mode = (PX4_AUTO << 16) | (PX4_AUTO_MISSION << 24)
    mode_rejected = TEMP_REJECTED

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # PX4 1.15 SITL: HOME_POSITION at 2.2 s and the first GLOBAL_POSITION_INT at 2.3 s,
        # pre-arm checks pass at 4.2 s: position and home come half way through the boot
        self.gps_fix_at_s = self.home_set_at_s = self.boot_s + PX4_POSITION_FRACTION * (
            self.ready_at_s - self.boot_s
        )
        self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)
        self._apply_speed_params()

    @staticmethod
    def make_params() -> ParamStore:
        return ParamStore(PX4_PARAMS, bytewise_ints=True)

    def _apply_speed_params(self) -> None:
        self.world.set_limits(self.index, *self.cruise_limits())

    def on_param_changed(self, name: str) -> None:
        if name.startswith("MPC_"):
            self._apply_speed_params()

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def sub_mode(self) -> int:
        return (self.custom_mode >> 24) & 0xFF

    def base_mode(self) -> int:
        m = mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.main_mode in (PX4_AUTO, PX4_OFFBOARD):
            base |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.main_mode == PX4_AUTO:
            base |= m.MAV_MODE_FLAG_AUTO_ENABLED
        if self.main_mode in (PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL):
            base |= m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def mode_name(self) -> str:
        if self.main_mode == PX4_AUTO:
            subs = {1: "AUTO.READY", 2: "AUTO.TAKEOFF", 3: "AUTO.LOITER", 4: "AUTO.MISSION"}
            subs |= {5: "AUTO.RTL", 6: "AUTO.LAND"}
            return subs.get(self.sub_mode, "AUTO")
        names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
        return names.get(self.main_mode, "UNKNOWN")

    def land_speed(self) -> float:
        return self.params["MPC_LAND_SPEED"]

    def rtl_alt(self) -> float:
        return self.params["RTL_RETURN_ALT"]

    def cruise_limits(self) -> tuple[float, float, float]:
        p = self.params
        return p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]

    def auto_disarm_delay(self) -> float:
        return self.params["COM_DISARM_PRELAND"]

    def landed_disarm_delay(self) -> float:
        return self.params["COM_DISARM_LAND"]

    def accepts_setpoints(self) -> bool:
        return self.main_mode == PX4_OFFBOARD

    def enter_hold_mode(self) -> None:
        self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)
        self.failsafe = ""
        self.hold_here()

    def on_takeoff_done(self) -> None:
        if self.main_mode == PX4_AUTO and self.sub_mode == PX4_AUTO_TAKEOFF:
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)
        self._apply_speed_params()
        self.phase = Phase.HOLD

    def cmd_arm(self, arm: bool, force: bool, now: float, out: list[Message]) -> int:
        if not arm:
            if self.armed and not self.landed and not force:
                out.append(
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                )
                return TEMP_REJECTED
            if self.armed:
                self.disarm()
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self._arm_blocker()
            if reason:
                out.append(
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                )
                return TEMP_REJECTED
        self.arm(now)
        out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command"))
        return ACCEPTED

    def sys_status_sensors(self) -> tuple[int, int, int]:
        present, enabled, health = PX4_SENSORS_READY if self.ready else PX4_SENSORS_BOOT
        if self.armed or not self._arm_blocker():
            health |= PREARM_CHECK
        return present, enabled, health

    def _arm_blocker(self) -> str:
        if not self.ready:
            return "Resolve system health failures first"
        if self.world.fleet.battery[self.index] / 100.0 < self.params["BAT_CRIT_THR"]:
            return "battery critically low"
        if (
            self.main_mode == PX4_OFFBOARD
            and self._now - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]
        ):
            return "no offboard signal"
        return ""

    def cmd_set_mode(self, base: int, main: int, sub: int, now: float, out: list[Message]) -> int:
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        if main in (PX4_MANUAL, PX4_ACRO, PX4_STABILIZED):
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching denied: no RC"))
            return TEMP_REJECTED
        if main in (PX4_POSCTL, PX4_ALTCTL):
            self.custom_mode = px4_custom_mode(main)
            self.failsafe = ""
            self.hold_here()
            return ACCEPTED
        if main == PX4_OFFBOARD:
            if now - self.last_setpoint_s > SETPOINT_STREAM_MAX_GAP_S:
                out.append(
                    self.statustext(
                        mavlink.MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard is currently not available",
                    )
                )
                return TEMP_REJECTED
            self.custom_mode = px4_custom_mode(PX4_OFFBOARD)
            self.failsafe = ""
            return ACCEPTED
        if main != PX4_AUTO:
            return TEMP_REJECTED
        if sub == PX4_AUTO_LOITER:
            self.enter_hold_mode()
            return ACCEPTED
        if sub == PX4_AUTO_TAKEOFF:
            return self.cmd_takeoff(math.nan, now, out)
        if sub == PX4_AUTO_LAND:
            return self.cmd_simple_mode("land", now, out)
        if sub == PX4_AUTO_RTL:
            return self.cmd_simple_mode("rtl", now, out)
        if sub == PX4_AUTO_MISSION:
            return self.cmd_mission(mavlink.MAV_CMD_MISSION_START, (0.0,) * 6, now, out)
        return TEMP_REJECTED

    def cmd_takeoff(self, alt_param: float, now: float, out: list[Message]) -> int:
        if not self.armed or not self.ready:
            out.append(
                self.statustext(
                    mavlink.MAV_SEVERITY_CRITICAL,
                    "Takeoff denied! Please disarm and retry"
                    if self.armed
                    else "Takeoff denied: vehicle not armed",
                )
            )
            return TEMP_REJECTED
        home_alt = self.world.home_geodetic[self.index, 2]
        above_home = self.params["MIS_TAKEOFF_ALT"]
        if math.isfinite(alt_param):
            above_home = alt_param - home_alt  # PX4 takes an AMSL altitude
            if above_home < 1.0:
                above_home = self.params["MIS_TAKEOFF_ALT"]
        self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_TAKEOFF)
        self.failsafe = ""
        xy, _, down = self.cruise_limits()
        self.world.set_limits(self.index, xy, self.params["MPC_TKO_SPEED"], down)
        self.start_takeoff(above_home)
        return ACCEPTED

    def cmd_simple_mode(self, what: str, now: float, out: list[Message]) -> int:
        if not self.ready:
            return TEMP_REJECTED
        self.failsafe = ""
        self._apply_speed_params()
        if what == "land":
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LAND)
            if self.armed:
                self.start_land()
        else:
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_RTL)
            if self.armed:
                self.start_rtl()
        return ACCEPTED

    def _tick_flavor(self, now: float, out: list[Message]) -> None:
        lost = now - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]
        if self.main_mode == PX4_OFFBOARD and self.armed and lost:
            self._offboard_loss(out)

    def _offboard_loss(self, out: list[Message]) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        out.append(
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard signal")
        )
        self._run_failsafe_action(
            {0: "position", 1: "altitude", 2: "position", 3: "rtl", 4: "land", 5: "hold"}.get(
                action, "hold"
            ),
            "offboard_loss",
        )

    def _run_failsafe_action(self, action: str, reason: str) -> None:
        self._apply_speed_params()
        if action == "position":
            self.custom_mode = px4_custom_mode(PX4_POSCTL)
            self.hold_here()
        elif action == "altitude":
            self.custom_mode = px4_custom_mode(PX4_ALTCTL)
            self.hold_here()
        elif action == "rtl":
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_RTL)
            self.start_rtl()
        elif action == "land":
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LAND)
            self.start_land()
        else:
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)
            self.hold_here()
        self.failsafe = reason

    def _battery_failsafe(self, now: float, out: list[Message]) -> None:
        frac = self.world.fleet.battery[self.index] / 100.0
        p = self.params
        if frac < p["BAT_LOW_THR"] and "low" not in self.battery_warned:
            self.battery_warned.add("low")
            out.append(
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Low battery level! Return advised")
            )
        if self.landed or not self.armed:
            return
        action = int(p["COM_LOW_BAT_ACT"])
        if frac < p["BAT_EMERGEN_THR"] and action == 3 and "emergency" not in self.battery_warned:
            self.battery_warned.add("emergency")
            out.append(
                self.statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Emergency battery level! Landing")
            )
            self._run_failsafe_action("land", "battery")
        elif frac < p["BAT_CRIT_THR"] and "critical" not in self.battery_warned:
            self.battery_warned.add("critical")
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Critical battery level!"))
            if action == 2:
                self._run_failsafe_action("land", "battery")
            elif action == 3:
                self._run_failsafe_action("rtl", "battery")

    def _gcs_loss_failsafe(self, now: float, out: list[Message]) -> None:
        action = int(self.params["NAV_DLL_ACT"])
        if action == 0 or not self.gcs_seen or self.failsafe == "gcs_loss" or self.landed:
            return
        if now - self.last_gcs_heartbeat_s > self.params["COM_DL_LOSS_T"]:
            out.append(
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: no data link")
            )
            self._run_failsafe_action(
                {1: "hold", 2: "rtl", 3: "land"}.get(action, "hold"), "gcs_loss"
            )


class ArduPilotAutopilot(Autopilot):
    """ArduCopter 4.7: numbered modes, GUIDED velocity timeout, slow EKF start."""

    flavor = "ardupilot"
    mav_autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    sysid_param = "MAV_SYSID"
    mission_mode = AC_AUTO
    mode_rejected = FAILED
    landed_disarm_text = "Disarming motors"
    MODES: ClassVar[dict[int, str]] = {
        AC_STABILIZE: "STABILIZE",
        AC_ALT_HOLD: "ALT_HOLD",
        AC_AUTO: "AUTO",
        AC_GUIDED: "GUIDED",
        AC_LOITER: "LOITER",
        AC_RTL: "RTL",
        AC_LAND: "LAND",
        AC_POSHOLD: "POSHOLD",
        AC_BRAKE: "BRAKE",
    }
    NEEDS_POSITION = (AC_AUTO, AC_GUIDED, AC_LOITER, AC_RTL, AC_POSHOLD, AC_BRAKE)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.custom_mode = AC_STABILIZE
        self.world.set_limits(self.index, *self.cruise_limits())
        self.boot_reported = False
        self.origin_reported = False
        self.spool_until_s = -math.inf
        self._last_tick_s = self.boot_s
        boot_time = self.ready_at_s - self.boot_s
        # ArduCopter heartbeats with MAV_STATE_BOOT while it initialises (SITL: ~1.5-2.5 s
        # after its first client connects); its mission storage holds 0 items until then
        self.init_at_s = self.boot_s + AP_INIT_FRACTION * boot_time
        self.mission.server.storage_ready_at_s = self.init_at_s
        self.gps_fix_at_s = self.boot_s + AP_GPS_FIX_FRACTION * boot_time
        self.home_set_at_s = self.boot_s + AP_HOME_FRACTION * boot_time
        self._next_prearm_report_s = self.boot_s + AP_PREARM_REPORT_S

    def sys_status_sensors(self) -> tuple[int, int, int]:
        present, enabled, health = AP_SENSORS_BOOT
        if self.has_gps_fix:
            present, enabled, health = (w | SENSOR_GPS for w in (present, enabled, health))
        if self.home_set:
            enabled, health = enabled | SENSOR_AHRS, health | SENSOR_AHRS
        if self.ready or self.armed:
            health |= PREARM_CHECK
        return present, enabled, health

    def _prearm_failure(self) -> str:
        """The pre-arm check that fails now (ArduCopter's wording), or ''."""
        if not self.home_set:
            return "AHRS: waiting for home"
        if not self.ready:
            return "Need Position Estimate"
        return ""

    @staticmethod
    def make_params() -> ParamStore:
        return ParamStore(ARDUPILOT_PARAMS, bytewise_ints=False)

    def base_mode(self) -> int:
        m = mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.custom_mode in (AC_AUTO, AC_GUIDED, AC_RTL, AC_LAND):
            base |= m.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.custom_mode == AC_AUTO:
            base |= m.MAV_MODE_FLAG_AUTO_ENABLED
        base |= m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def mode_name(self) -> str:
        return self.MODES.get(self.custom_mode, str(self.custom_mode))

    def land_speed(self) -> float:
        return self.params["LAND_SPEED"] / 100.0

    def rtl_alt(self) -> float:
        return self.params["RTL_ALT"] / 100.0

    def cruise_limits(self) -> tuple[float, float, float]:
        p = self.params
        return p["WPNAV_SPEED"] / 100.0, p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0

    def on_param_changed(self, name: str) -> None:
        if name.startswith("WPNAV_"):
            self.world.set_limits(self.index, *self.cruise_limits())
        elif name.startswith("MAV1_"):
            self.telemetry.apply_ardupilot_stream(self.index, name, self.params[name])

    def auto_disarm_delay(self) -> float:
        return self.params["DISARM_DELAY"]

    def _on_request_data_stream(
        self, msg: Message, now: float, src: tuple[int, int]
    ) -> list[Message]:
        """Legacy stream groups; the rate is remembered in the group's MAV1_* parameter."""
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        streams = (
            list(ARDUPILOT_STREAMS)
            if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
            else [msg.req_stream_id]
        )
        for stream in streams:
            if stream in ARDUPILOT_STREAMS:
                name = ARDUPILOT_STREAMS[stream][0]
                self.params.set(name, rate)
                self.telemetry.apply_ardupilot_stream(self.index, name, rate)
        return []

    def landed_disarm_delay(self) -> float:
        return 2.0  # SITL: "SIM Hit ground" to "Disarming motors" 2.1 s in LAND

    def accepts_setpoints(self) -> bool:
        # GUIDED ignores setpoints until the vehicle has taken off
        return self.custom_mode == AC_GUIDED and self.armed and self.has_taken_off

    def enter_hold_mode(self) -> None:
        self.custom_mode = AC_LOITER
        self.failsafe = ""
        self.hold_here()

    def on_takeoff_done(self) -> None:
        self.world.set_limits(self.index, *self.cruise_limits())
        self.phase = Phase.HOLD

    def on_setpoint_applied(self) -> None:
        self.world.set_limits(self.index, *self.cruise_limits())

    def cmd_arm(self, arm: bool, force: bool, now: float, out: list[Message]) -> int:
        if not arm:
            if self.armed and not self.landed and not force:
                return FAILED
            if self.armed:
                self.disarm()
                out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "Disarming motors"))
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self._prearm_failure()
            if reason:  # SITL answers an arm command with "Arm: <reason>"
                out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {reason}"))
                return FAILED
            if self.custom_mode in (AC_RTL, AC_LAND, AC_BRAKE):
                out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable"))
                return FAILED
        self.arm(now)
        out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "Arming motors"))
        return ACCEPTED

    def cmd_set_mode(self, base: int, main: int, sub: int, now: float, out: list[Message]) -> int:
        if main not in self.MODES:
            return FAILED
        # disarmed, ArduCopter switches to any mode (GUIDED before the EKF has a position too)
        if main in self.NEEDS_POSITION and self.armed and not self.ready:
            out.append(
                self.statustext(
                    mavlink.MAV_SEVERITY_WARNING,
                    f"Mode change to {self.MODES[main]} failed: requires position",
                )
            )
            return FAILED
        if main == AC_AUTO:
            return self.cmd_mission(mavlink.MAV_CMD_MISSION_START, (0.0,) * 6, now, out)
        self.custom_mode = main
        self.failsafe = ""
        self.world.set_limits(self.index, *self.cruise_limits())
        if main == AC_LAND:
            if self.armed:
                self.start_land()
        elif main == AC_RTL:
            if self.armed:
                self.start_rtl()
        elif main == AC_BRAKE:
            self.world.follow_velocity(self.index, self.world.fleet.v[self.index].copy())
            self.phase = Phase.BRAKE
        elif self.phase not in (Phase.TAKEOFF,):
            self.hold_here()
        return ACCEPTED

    def cmd_takeoff(self, alt_param: float, now: float, out: list[Message]) -> int:
        if self.custom_mode != AC_GUIDED or not self.armed or not self.landed:
            return FAILED
        alt = alt_param if math.isfinite(alt_param) and alt_param > 0 else 1.0
        xy, _, down = self.cruise_limits()
        self.world.set_limits(self.index, xy, AP_TAKEOFF_CLIMB_MPS, down)
        self.start_takeoff(alt)
        # the motors spool up first: the target stays on the ground until that is done
        self.world.p_target[self.index, 2] = self._position()[2]
        self.spool_until_s = now + AP_TAKEOFF_SPOOL_S
        return ACCEPTED

    def landed_state(self) -> int:
        if self.phase == Phase.TAKEOFF and self._now < self.spool_until_s:
            return mavlink.MAV_LANDED_STATE_ON_GROUND  # still spooling up: land_complete holds
        return super().landed_state()

    def cmd_simple_mode(self, what: str, now: float, out: list[Message]) -> int:
        return self.cmd_set_mode(1, AC_LAND if what == "land" else AC_RTL, 0, now, out)

    def _tick_flavor(self, now: float, out: list[Message]) -> None:
        if self.phase == Phase.TAKEOFF and now >= self.spool_until_s:
            self.world.p_target[self.index, 2] = self.takeoff_alt_enu
        if not self.origin_reported and self.home_set:
            self.origin_reported = True
            out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set"))
        if not self.boot_reported and self.ready:
            self.boot_reported = True
            out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS"))
        if not self.armed and now >= self._next_prearm_report_s:
            self._next_prearm_report_s = now + AP_PREARM_REPORT_S
            reason = self._prearm_failure()
            if reason:
                out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}"))
        dt = max(0.0, now - self._last_tick_s)
        self._last_tick_s = now
        if (
            self.phase == Phase.VELOCITY
            and now - self.last_setpoint_s > self.params["GUID_TIMEOUT"]
        ):
            self.phase = Phase.BRAKE  # the velocity target now ramps down (below)
        elif self.phase == Phase.BRAKE:
            target = self.world.v_target[self.index]
            speed = float(np.linalg.norm(target))
            if speed > 0.0:  # decelerate like ArduCopter does: ~1.5 s from 2 m/s
                target *= max(0.0, 1.0 - BRAKE_DECEL_MPS2 * dt / speed)
            v = self.world.fleet.v[self.index]
            if speed < 0.05 and float(np.linalg.norm(v)) < 0.1:
                self.hold_here()

    def tick(self, now: float) -> list[Message]:
        if not self.boot_reported and not self.armed and self.phase == Phase.GROUND:
            self._now = now
            # the mission protocol's timers run while the EKF still waits for GPS: ArduPilot
            # accepts uploads then and re-requests lost items as always
            out: list[Message] = self.mission.poll(now)
            self._tick_flavor(now, out)
            return out
        return super().tick(now)

    def _battery_failsafe(self, now: float, out: list[Message]) -> None:
        p = self.params
        low_mah = p["BATT_LOW_MAH"]
        if low_mah <= 0 or "low" in self.battery_warned or self.landed or not self.armed:
            return
        remaining = p["BATT_CAPACITY"] * self.world.fleet.battery[self.index] / 100.0
        if remaining < low_mah:
            self.battery_warned.add("low")
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Battery 1 is low"))
            action = int(p["BATT_FS_LOW_ACT"])
            if action in (1, 2):
                self.cmd_set_mode(1, AC_LAND if action == 1 else AC_RTL, 0, now, out)
                self.failsafe = "battery"

    def _gcs_loss_failsafe(self, now: float, out: list[Message]) -> None:
        action = int(self.params["FS_GCS_ENABLE"])
        if action == 0 or not self.gcs_seen or self.failsafe == "gcs_loss" or self.landed:
            return
        if now - self.last_gcs_heartbeat_s > self.params["FS_GCS_TIMEOUT"]:
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: GCS"))
            self.cmd_set_mode(1, AC_LAND if action == 5 else AC_RTL, 0, now, out)
            self.failsafe = "gcs_loss"


def make_autopilot(
    flavor: str,
    index: int,
    sysid: int,
    world: World,
    telemetry: TelemetryScheduler,
    now: float,
    boot_time_s: float,
) -> Autopilot:
    """Build the autopilot of the given flavour ("px4" or "ardupilot")."""
    if flavor == "px4":
        return Px4Autopilot(
            index, sysid, world, telemetry, now, boot_time_s, Px4Autopilot.make_params()
        )
    if flavor == "ardupilot":
        return ArduPilotAutopilot(
            index, sysid, world, telemetry, now, boot_time_s, ArduPilotAutopilot.make_params()
        )
    raise ValueError(f"unknown flavor {flavor!r} (expected 'px4' or 'ardupilot')")
