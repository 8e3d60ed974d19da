"""ArduCopter flavour: numbered modes, ArduCopter's texts, GUIDED timeout, slow EKF start."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot.base import Autopilot
from sim_vehicle_stub.autopilot.core import ACCEPTED, FAILED, PREARM_CHECK, Message, Phase
from sim_vehicle_stub.params import ARDUPILOT_PARAMS, ParamStore
from sim_vehicle_stub.telemetry import ARDUPILOT_STREAMS

# ArduCopter custom modes.
AC_STABILIZE, AC_ALT_HOLD, AC_AUTO, AC_GUIDED, AC_LOITER, AC_RTL = 0, 2, 3, 4, 5, 6
AC_LAND, AC_POSHOLD, AC_BRAKE = 9, 16, 17

# ArduCopter 4.7 SITL: PREARM_CHECK present and enabled from boot, healthy once the pre-arm
# checks pass; GPS joins at the fix, AHRS is enabled and healthy once the EKF origin is set.
AP_SENSORS_BOOT = (0x5371FC0F, 0x52419C0F, 0x47519C0F)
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
BRAKE_DECEL_MPS2 = 1.4  # ArduCopter GUIDED timeout / BRAKE: ~1.5 s to stop from 2 m/s


class ArduPilotAutopilot(Autopilot):
    """ArduCopter 4.7: numbered modes, GUIDED velocity timeout, slow EKF start."""

    flavour = "ardupilot"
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

    def _tick_flavour(self, now: float, out: list[Message]) -> None:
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
            self._tick_flavour(now, out)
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
