"""PX4 multicopter flavour: main/sub mode numbers, PX4's texts, timeouts and failsafes."""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot.base import Autopilot
from sim_vehicle_stub.autopilot.core import (
    ACCEPTED,
    PREARM_CHECK,
    TEMP_REJECTED,
    UNSUPPORTED,
    Message,
    Phase,
)
from sim_vehicle_stub.params import PX4_PARAMS, ParamStore
from swarm_base.px4_event_table import ARMING_SUMMARY, EVENT_IDS, HEALTH_SUMMARY
from swarm_base.wire.event_messages import MAVLink_event_message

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

# SYS_STATUS sensor words (present, enabled, health) as read with pymavlink from PX4 1.15 SITL
# (SIH): before the estimator has a position, then once it has. PX4's mavlink SYS_STATUS stream
# sets MAV_SYS_STATUS_PREARM_CHECK only in the health word (while the current mode could arm),
# never in present/enabled; MAVSDK's health().is_armable reads exactly that health bit.
PX4_SENSORS_BOOT = (0x0220000D, 0x0221000D, 0x2200803F)
PX4_SENSORS_READY = (0x0220002D, 0x0221002D, 0x2220803F)
#: PX4 1.15 SITL with the stock airframe (EKF2's own tilt alignment), seen from the first
#: HEARTBEAT: HOME_POSITION after 1 s, the first GLOBAL_POSITION_INT after 33.7 s, the pre-arm
#: bit and arming after 36 s; as fractions of the boot, so a shorter ``boot_time_s`` keeps
#: their order
PX4_HOME_FRACTION = 0.03
PX4_POSITION_FRACTION = 0.94
SETPOINT_STREAM_MAX_GAP_S = 0.5  # PX4 wants > 2 Hz before OFFBOARD is allowed
#: PX4's land detector declares "landed" some seconds after touchdown (ground contact, then
#: maybe landed, then landed); COM_DISARM_LAND counts from there. PX4 1.15 SITL disarmed
#: 16 s after NAV_LAND in the reference run and 10-27 s over others (20 s on a loaded CI run
#: against the emulator's 11 s before this hold)
PX4_LAND_DETECT_S = 5.0

#: PX4 1.15 SITL's failing arming checks while it boots, as its EVENTs carry them: log
#: levels (internal and external nibble), the navigation-mode groups each blocks (bit i:
#: nav_state i; 0x4000 is OFFBOARD), the health component index
CHECK_ATTITUDE = ("check_modes_attitude", 0x22, 0x007ED07E, 20)
CHECK_LOCAL_POSITION = ("check_modes_local_pos", 0x33, 0x007E007C, 20)
CHECK_GLOBAL_POSITION = ("check_modes_global_pos", 0x33, 0x00000038, 20)
CHECK_OFFBOARD_SIGNAL = ("check_modes_offboard_signal", 0x33, 0x00004000, 20)
CHECK_NO_GCS = ("check_rc_dl_no_dllink", 0x66, 0xFFFFFFFF, 12)  # info: blocks nothing
ARM_DENIED_EVENT = "commander_arm_denied_resolve_failures"
LEVELS_PROTOCOL = 0x88
LEVELS_CRITICAL = 0x62  # the arm-denied event: critical outside, info in the log


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word for a main/sub mode pair."""
    return (main << 16) | (sub << 24)


class Px4Autopilot(Autopilot):
    """PX4 multicopter: AUTO/OFFBOARD/POSCTL main modes, offboard-loss failsafe."""

    flavour = "px4"
    mav_autopilot = mavlink.MAV_AUTOPILOT_PX4
    sysid_param = "MAV_SYS_ID"
    mission_mode = (PX4_AUTO << 16) | (PX4_AUTO_MISSION << 24)
    mode_rejected = TEMP_REJECTED
    # PX4 1.15 SITL's texts (it ends them with a tab for its events interface; not here)
    takeoff_text = "Takeoff detected"
    touchdown_text = "Landing detected"
    landed_disarm_text = "Disarmed by landing"
    reports_checks = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        boot_time = self.ready_at_s - self.boot_s
        self.home_set_at_s = self.boot_s + PX4_HOME_FRACTION * boot_time
        self.gps_fix_at_s = self.boot_s + PX4_POSITION_FRACTION * boot_time
        self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_LOITER)
        #: OFFBOARD asked for while disarmed and without a stream: PX4 1.15 ACKs it, keeps
        #: its mode, and takes OFFBOARD once setpoints arrive (its user mode intention)
        self.offboard_requested = False
        self._apply_speed_params()
        #: the failing checks last reported in EVENTs, and the events protocol's sequence
        self._checks_reported: tuple[tuple[str, int, int, int], ...] | None = None
        self._event_seq = 0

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
        return PX4_LAND_DETECT_S + self.params["COM_DISARM_LAND"]

    def accepts_setpoints(self) -> bool:
        return self.main_mode == PX4_OFFBOARD

    def _take_setpoint(self, now: float) -> bool:
        if self.offboard_requested:
            self.offboard_requested = False
            self.custom_mode = px4_custom_mode(PX4_OFFBOARD)
            self.failsafe = ""
        return super()._take_setpoint(now)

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
                if not self.ready:  # as PX4: the reasons are in its last check report
                    out.append(self._event(ARM_DENIED_EVENT, LEVELS_CRITICAL))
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
        self.offboard_requested = False
        if main in (PX4_MANUAL, PX4_ACRO, PX4_STABILIZED):
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Switching denied: no RC"))
            return TEMP_REJECTED
        if main in (PX4_POSCTL, PX4_ALTCTL):
            self.custom_mode = px4_custom_mode(main)
            self.failsafe = ""
            self.hold_here()
            return ACCEPTED
        if main == PX4_OFFBOARD:
            if now - self.last_setpoint_s > SETPOINT_STREAM_MAX_GAP_S and not self.armed:
                self.offboard_requested = True  # measured on PX4 SITL: ACK 0, no text
                return ACCEPTED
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
                out.append(
                    self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing at current position")
                )
                self.start_land()
        else:
            self.custom_mode = px4_custom_mode(PX4_AUTO, PX4_AUTO_RTL)
            if self.armed:
                self.start_rtl()
        return ACCEPTED

    def tick(self, now: float) -> list[Message]:
        out = super().tick(now)
        self._report_checks(out)
        return out

    def report_checks_again(self) -> None:
        self._checks_reported = None

    def _failing_checks(self) -> tuple[tuple[str, int, int, int], ...]:
        """The arming checks PX4 would report failing now: the estimator's while it boots,
        the offboard stream's while none comes, and (for information) no ground station
        yet, so the report changes, and is sent again, when one is first heard."""
        checks: tuple[tuple[str, int, int, int], ...] = ()
        if not self.ready:
            checks = (CHECK_ATTITUDE,)
            if self._now < self.gps_fix_at_s:
                checks += (CHECK_LOCAL_POSITION, CHECK_GLOBAL_POSITION)
        elif not self.armed and self._now - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]:
            checks = (CHECK_OFFBOARD_SIGNAL,)
        if not self.gcs_seen:
            checks += (CHECK_NO_GCS,)
        return checks

    def _report_checks(self, out: list[Message]) -> None:
        """PX4 sends its arming-check report again whenever it changes: a summary event,
        one event per failing check, a health summary."""
        checks = self._failing_checks()
        if checks == self._checks_reported:
            return
        self._checks_reported = checks
        out.append(self._event(ARMING_SUMMARY, LEVELS_PROTOCOL, bytes(17)))
        for name, levels, modes, component in checks:
            out.append(self._event(name, levels, modes.to_bytes(4, "little") + bytes([component])))
        out.append(self._event(HEALTH_SUMMARY, LEVELS_PROTOCOL, bytes(13)))

    def _event(self, name: str, levels: int, args: bytes = b"") -> Message:
        self._event_seq = (self._event_seq + 1) & 0xFFFF
        boot_ms = int(max(0.0, self._now - self.boot_s) * 1000) & 0xFFFFFFFF
        return MAVLink_event_message(
            0, 0, EVENT_IDS[name], boot_ms, self._event_seq, levels, list(args.ljust(40, b"\0"))
        )

    def _tick_flavour(self, now: float, out: list[Message]) -> None:
        lost = now - self.last_setpoint_s > self.params["COM_OF_LOSS_T"]
        if self.main_mode == PX4_OFFBOARD and self.armed and lost:
            self._offboard_loss(out)

    def _offboard_loss(self, out: list[Message]) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated"))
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
            out.append(self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated"))
            self._run_failsafe_action(
                {1: "hold", 2: "rtl", 3: "land"}.get(action, "hold"), "gcs_loss"
            )
