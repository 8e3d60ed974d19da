"""``Autopilot``: the MAVLink side of one emulated autopilot, flavour-independent.

``handle`` answers an incoming MAVLink message with the messages a real autopilot would send
back (COMMAND_ACK, PARAM_VALUE, STATUSTEXT ...): commands, parameters, setpoints and the
mission protocol. What the handlers act on (state, phases, guidance) is ``core.AutopilotCore``;
``Px4Autopilot`` and ``ArduPilotAutopilot`` subclass ``Autopilot``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot.core import (
    ACCEPTED,
    DENIED,
    TEMP_REJECTED,
    UNSUPPORTED,
    AutopilotCore,
    Message,
    Phase,
)
from sim_vehicle_stub.mission_server import HANDLED_MESSAGES as MISSION_MESSAGES
from sim_vehicle_stub.telemetry import build_message

FORCE_ARM_MAGIC = 21196
# POSITION_TARGET_TYPEMASK bits: x y z ignored, vx vy vz ignored, yaw ignored
IGNORE_POSITION = 0b111
VELOCITY_ONLY_MASK = 0b111111  # the position and velocity bits
IGNORE_YAW = 1024
SETPOINT_TYPE = "SET_POSITION_TARGET_LOCAL_NED"


#: the frames in which a velocity-only setpoint needs no position or rotation
VELOCITY_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED)


def is_velocity_setpoint(type_mask: int, frame: int) -> bool:
    """A SET_POSITION_TARGET_LOCAL_NED that sets velocity only, in a local frame: a ground
    station's stream, applied by ``Autopilot._fly_velocity``."""
    return type_mask & VELOCITY_ONLY_MASK == IGNORE_POSITION and frame in VELOCITY_FRAMES


def ned_to_enu(v: tuple[float, float, float]) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]], dtype=float)


class Autopilot(AutopilotCore):
    """Flavour-independent part of one emulated autopilot: its MAVLink message handlers."""

    #: answers MAV_CMD_RUN_PREARM_CHECKS with its arming-check report again (PX4's EVENTs)
    reports_checks = False

    def report_checks_again(self) -> None:
        """Send the arming-check report again at the next tick (flavours that have one)."""

    # ------------------------------------------------------------------ message entry point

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
        elif command == c.MAV_CMD_RUN_PREARM_CHECKS and self.reports_checks:
            self.report_checks_again()
            result = ACCEPTED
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

    def cmd_arm(self, arm: bool, force: bool, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_set_mode(self, base: int, main: int, sub: int, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_takeoff(self, alt_param: float, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def cmd_simple_mode(self, what: str, now: float, out: list[Message]) -> int:
        raise NotImplementedError

    def _on_set_mode(self, msg: Message, now: float, src: tuple[int, int]) -> list[Message]:
        out: list[Message] = []
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        if self.flavour == "ardupilot":
            main, sub = msg.custom_mode, 0
        result = self.cmd_set_mode(msg.base_mode, main, sub, now, out)
        # ArduPilot acknowledges the SET_MODE message id; PX4 turns it into DO_SET_MODE
        acked = mavlink.MAVLINK_MSG_ID_SET_MODE if self.flavour == "ardupilot" else 176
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
        mask = msg.type_mask
        if is_velocity_setpoint(mask, msg.coordinate_frame):
            self._fly_velocity(mask, msg.vx, msg.vy, msg.vz, msg.yaw)
            return []
        pos = ned_to_enu((msg.x, msg.y, msg.z))
        vel = ned_to_enu((msg.vx, msg.vy, msg.vz))
        if msg.coordinate_frame in (c.MAV_FRAME_LOCAL_NED,):
            pos = self.world.target_of_local(self.index, pos)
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

    def _fly_velocity(self, mask: int, vn: float, ve: float, vd: float, yaw: float) -> None:
        """A ground station's velocity stream (20 Hz per vehicle, most of what a fleet hears):
        no position and no rotation, so no per-message numpy."""
        if not mask & IGNORE_YAW and math.isfinite(yaw):
            self.world.heading[self.index] = yaw
        self.world.set_velocity(self.index, ve, vn, -vd)
        self.phase = Phase.VELOCITY
        self.on_setpoint_applied()

    def velocity_setpoint(
        self, now: float, mask: int, vn: float, ve: float, vd: float, yaw: float
    ) -> None:
        """A velocity-only SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED or LOCAL_OFFSET_NED) from
        its wire fields, as ``handle`` would take the message (the emulator's fast path)."""
        self._now = now
        self.rx_types[SETPOINT_TYPE] = self.rx_types.get(SETPOINT_TYPE, 0) + 1
        if self._take_setpoint(now):
            self._fly_velocity(mask, vn, ve, vd, yaw)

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
