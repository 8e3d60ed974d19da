"""One profile per autopilot: everything the ground station does differently for PX4 and
ArduPilot, chosen from HEARTBEAT.autopilot (in the style of Skybrush's ``autopilots`` registry).

A profile holds the mode names by role, the start / resume / hold / land / RTL sequences, the
arm refusals worth retrying, the failsafe and limit parameters and how parameters are encoded.
Callers ask ``profile(flavour)`` and never branch on the autopilot themselves.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.modes import LANDING_MODES, ROLE_MODES, Flavour
from gcs.link.protocol.sequences import (
    RETRYABLE_REFUSALS,
    CommandStep,
    Step,
    ardupilot_guided_takeoff,
    px4_offboard_start,
    resume_sequence,
    set_mode_step,
)
from gcs.link.protocol.storage import (
    ARDUPILOT_RULES,
    GENERIC_RULES,
    PX4_RULES,
    StorageRules,
)


@dataclass(frozen=True)
class AutopilotProfile:
    """How to fly one autopilot under ground-station velocity control."""

    flavour: Flavour
    modes: Mapping[str, str]  # role (CONTROL, HOLD, LAND, RTL) -> the autopilot's mode name
    #: the start sequence for a climb to ``altitude_m`` above home, arming retried ``arm_wait_s``
    start: Callable[[float, float], list[Step]]
    #: velocity setpoints must already stream before the control mode is accepted (PX4)
    stream_before_control: bool = False
    #: the autopilot climbs by itself on NAV_TAKEOFF (ArduPilot); else the loop climbs it
    takeoff_by_command: bool = False
    retry_refusals: frozenset[int] = RETRYABLE_REFUSALS  # arm/mode refusals worth retrying
    #: (limit name, parameter, factor to SI): airframe limits read at bring-up
    limit_params: tuple[tuple[str, str, float], ...] = ()
    #: the vehicle's own reaction to losing its ground station, set for the flight, restored
    failsafe_params: Mapping[str, float] = field(default_factory=dict)
    bytewise_params: bool = False  # integer parameters packed bytewise into PARAM_VALUE's float
    #: under velocity setpoints the autopilot's loop tracks its velocity *estimate* (PX4
    #: offboard velocity control), so a biased estimate biases the true velocity and the
    #: ground station trims for it; ArduCopter's GUIDED integrates the setpoint into a
    #: position target held on its GPS-anchored position, which a velocity bias does not move
    tracks_velocity_estimate: bool = False
    #: setpoints a flight sends it unless told otherwise: "position-velocity" where the
    #: velocity loop tracks a drifting estimate (PX4), else "velocity"
    default_setpoint: str = "velocity"
    #: it explains refused arming only in an arming-check report that it sends when its
    #: checks change or when asked (MAV_CMD_RUN_PREARM_CHECKS): PX4's EVENTs; asked for at
    #: bring-up, so a ground station that connected late knows the checks too
    asks_for_check_report: bool = False
    storage: StorageRules = GENERIC_RULES

    @property
    def control_mode(self) -> str | None:
        return self.modes.get("CONTROL")

    def mode_step(self, role: str) -> list[Step]:
        """Switch to a mode by role; without a known mode, the plain MAVLink command."""
        if role in self.modes:
            return [set_mode_step(self.flavour, role)]
        plain = {
            "LAND": ("land", mavlink.MAV_CMD_NAV_LAND),
            "RTL": ("return to launch", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        }
        if role not in plain:
            raise ValueError(f"no {role} mode known for a {self.flavour} vehicle")
        name, command = plain[role]
        return [CommandStep(name, command)]

    def hold(self) -> list[Step]:
        return self.mode_step("HOLD")

    def land(self) -> list[Step]:
        return self.mode_step("LAND")

    def rtl(self) -> list[Step]:
        return self.mode_step("RTL")

    def resume(self) -> list[Step]:
        """Back under velocity control after a link loss (armed and airborne)."""
        return resume_sequence(self.flavour)

    def landing_by_itself(self, mode: str) -> bool:
        """In a mode where the vehicle lands or returns on its own (failsafe or pilot)."""
        return mode in LANDING_MODES

    def limit_param_names(self) -> list[str]:
        return [param for _, param, _ in self.limit_params]

    def limits_from_params(self, values: Mapping[str, float]) -> dict[str, float]:
        """Limits in SI units from the parameters read (a missing or non-positive one is left
        out, so the law's default stays for it)."""
        out: dict[str, float] = {}
        for limit, param, factor in self.limit_params:
            value = values.get(param)
            if value is not None and value > 0:
                out[limit] = value * factor
        return out


def _no_start(altitude_m: float, arm_wait_s: float) -> list[Step]:
    raise ValueError("autopilot is neither PX4 nor ArduPilot; no start sequence known")


# PX4: offboard stream lost for COM_OF_LOSS_T -> COM_OBL_RC_ACT 5 = Hold (a short gap holds it:
# the ground station may take it back); GCS heartbeat lost for COM_DL_LOSS_T (10 s) ->
# NAV_DLL_ACT 3 = Land (in a swarm a return-to-launch would cross the others' paths).
PX4 = AutopilotProfile(
    flavour=Flavour.PX4,
    modes=ROLE_MODES[Flavour.PX4],
    start=lambda altitude_m, arm_wait_s: px4_offboard_start(arm_wait_s=arm_wait_s),
    stream_before_control=True,
    limit_params=(
        ("accel_mps2", "MPC_ACC_HOR", 1.0),
        ("speed_up_mps", "MPC_Z_VEL_MAX_UP", 1.0),
        ("speed_down_mps", "MPC_Z_VEL_MAX_DN", 1.0),
        ("land_speed_mps", "MPC_LAND_SPEED", 1.0),
    ),
    failsafe_params={"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 3.0},
    bytewise_params=True,
    tracks_velocity_estimate=True,
    default_setpoint="position-velocity",
    asks_for_check_report=True,
    storage=PX4_RULES,
)

# ArduCopter: GUIDED stops by itself 3 s after the last setpoint (GUID_TIMEOUT); GCS heartbeat
# lost for FS_GCS_TIMEOUT (5 s) -> FS_GCS_ENABLE 5 = always Land.
ARDUPILOT = AutopilotProfile(
    flavour=Flavour.ARDUPILOT,
    modes=ROLE_MODES[Flavour.ARDUPILOT],
    start=lambda altitude_m, arm_wait_s: ardupilot_guided_takeoff(
        altitude_m, arm_wait_s=arm_wait_s
    ),
    takeoff_by_command=True,
    limit_params=(
        ("accel_mps2", "WPNAV_ACCEL", 0.01),  # cm/s^2; GUIDED velocity control uses it too
        ("speed_up_mps", "WPNAV_SPEED_UP", 0.01),
        ("speed_down_mps", "WPNAV_SPEED_DN", 0.01),
        ("land_speed_mps", "LAND_SPEED", 0.01),
    ),
    failsafe_params={"FS_GCS_ENABLE": 5.0},
    storage=ARDUPILOT_RULES,
)

GENERIC = AutopilotProfile(flavour=Flavour.GENERIC, modes={}, start=_no_start)

PROFILES: dict[Flavour, AutopilotProfile] = {p.flavour: p for p in (PX4, ARDUPILOT, GENERIC)}


def profile(flavour: Flavour) -> AutopilotProfile:
    """The profile of a vehicle's autopilot (GENERIC for any other)."""
    return PROFILES.get(flavour, GENERIC)


