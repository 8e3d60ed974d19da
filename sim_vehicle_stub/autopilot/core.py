"""The vehicle half of an emulated autopilot: boot timing, arming, guidance phases, the land
detector, AUTO mission flight, and the hooks each flavour fills in.

``AutopilotCore`` holds one vehicle's state and runs its slow state machine (``tick``); it never
touches sockets or physics: flying means setting guidance targets in the shared ``World``. The
MAVLink message handlers sit on top of it in ``base.Autopilot``, the flavour differences in
``px4`` and ``ardupilot``. Nothing builds an ``AutopilotCore`` by itself; it is a separate class
only so that neither half has to be read at once with the other.
"""

from __future__ import annotations

import logging
import math
from enum import Enum
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.mission_executor import FlightLimits, VehicleMission
from sim_vehicle_stub.params import ParamStore
from sim_vehicle_stub.telemetry import TelemetryScheduler
from sim_vehicle_stub.world import World

Message = Any  # a pymavlink MAVLink_message
log = logging.getLogger("sim_vehicle_stub")

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

COMPID_AUTOPILOT = 1
STATUSTEXT_LEN = 50
# SYS_STATUS bit both flavours report healthy once the pre-arm checks pass (see the flavours).
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
TAKEOFF_REACHED_M = 0.3
LANDED_SPEED_MPS = 0.15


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


def _text(s: str) -> bytes:
    return s.encode("ascii", "replace")[:STATUSTEXT_LEN]


class AutopilotCore:
    """Flavour-independent state and state machine of one emulated autopilot."""

    flavour = "base"
    mav_autopilot = mavlink.MAV_AUTOPILOT_GENERIC
    sysid_param = "MAV_SYS_ID"
    mission_mode = 0
    mode_rejected = DENIED
    landed_disarm_text = "Landing detected"
    #: said when the land detector sees the vehicle leave the ground / touch down (None: not)
    takeoff_text: str | None = None
    touchdown_text: str | None = None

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
            sysid, COMPID_AUTOPILOT, self.flavour, (float(home[0]), float(home[1]), float(home[2]))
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

    # ------------------------------------------------------------------ state machine

    _now = 0.0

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

    def enter_hold_mode(self) -> None:
        raise NotImplementedError

    def on_landed(self) -> None:
        """Called once the vehicle has touched down and disarmed after LAND/RTL."""

    def _tick_flavour(self, now: float, out: list[Message]) -> None:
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
        self._tick_flavour(now, out)

    def _tick_disarm(self, now: float, out: list[Message]) -> None:
        """Land detector: disarm after touchdown, or when armed but never taken off."""
        if not self.landed:
            if not self.has_taken_off and self.takeoff_text:
                out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, self.takeoff_text))
            self.has_taken_off = True
            self.touchdown_s = None
            return
        if self.phase == Phase.TAKEOFF:
            return
        if self.has_taken_off:
            if self.touchdown_s is None:
                self.touchdown_s = now
                if self.touchdown_text:
                    out.append(self.statustext(mavlink.MAV_SEVERITY_INFO, self.touchdown_text))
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

    # ------------------------------------------------------------------ mission flight

    def _begin_mission(self, now: float) -> None:
        executor = self.mission.executor
        executor.limits = executor.defaults = FlightLimits.from_params(self.flavour, self.params)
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
