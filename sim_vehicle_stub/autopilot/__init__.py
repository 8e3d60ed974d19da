"""Per-vehicle autopilot logic: arming, modes, takeoff/land/RTL, offboard/guided, failsafes.

One ``Autopilot`` per emulated vehicle; ``handle`` answers an incoming MAVLink message with
the messages a real autopilot would send back (COMMAND_ACK, PARAM_VALUE, STATUSTEXT ...), and
``tick`` runs the slow state machine (timeouts, phase changes, failsafes) a few tens of times
per simulated second. Neither touches sockets or physics: flying means setting guidance
targets in the shared ``World``. The two flavours differ in mode numbering, acknowledgement
codes, parameters and timeouts; ``Px4Autopilot`` and ``ArduPilotAutopilot``
hold those differences.

Modules: ``core`` (state, phases, the state machine), ``base`` (``Autopilot``: the message
handlers), ``px4`` and ``ardupilot`` (the flavours). ``make_autopilot`` builds one.
"""

from __future__ import annotations

from sim_vehicle_stub.autopilot.ardupilot import (
    AC_ALT_HOLD,
    AC_AUTO,
    AC_BRAKE,
    AC_GUIDED,
    AC_LAND,
    AC_LOITER,
    AC_POSHOLD,
    AC_RTL,
    AC_STABILIZE,
    ArduPilotAutopilot,
)
from sim_vehicle_stub.autopilot.base import Autopilot, ned_to_enu
from sim_vehicle_stub.autopilot.core import AutopilotCore, Phase
from sim_vehicle_stub.autopilot.px4 import (
    PX4_ACRO,
    PX4_ALTCTL,
    PX4_AUTO,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_READY,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_MANUAL,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_STABILIZED,
    Px4Autopilot,
    px4_custom_mode,
)
from sim_vehicle_stub.telemetry import TelemetryScheduler
from sim_vehicle_stub.world import World

__all__ = [
    "AC_ALT_HOLD",
    "AC_AUTO",
    "AC_BRAKE",
    "AC_GUIDED",
    "AC_LAND",
    "AC_LOITER",
    "AC_POSHOLD",
    "AC_RTL",
    "AC_STABILIZE",
    "PX4_ACRO",
    "PX4_ALTCTL",
    "PX4_AUTO",
    "PX4_AUTO_LAND",
    "PX4_AUTO_LOITER",
    "PX4_AUTO_MISSION",
    "PX4_AUTO_READY",
    "PX4_AUTO_RTL",
    "PX4_AUTO_TAKEOFF",
    "PX4_MANUAL",
    "PX4_OFFBOARD",
    "PX4_POSCTL",
    "PX4_STABILIZED",
    "ArduPilotAutopilot",
    "Autopilot",
    "AutopilotCore",
    "Phase",
    "Px4Autopilot",
    "make_autopilot",
    "ned_to_enu",
    "px4_custom_mode",
]


def make_autopilot(
    flavour: str,
    index: int,
    sysid: int,
    world: World,
    telemetry: TelemetryScheduler,
    now: float,
    boot_time_s: float,
) -> Autopilot:
    """Build the autopilot of the given flavour ("px4" or "ardupilot")."""
    if flavour == "px4":
        return Px4Autopilot(
            index, sysid, world, telemetry, now, boot_time_s, Px4Autopilot.make_params()
        )
    if flavour == "ardupilot":
        return ArduPilotAutopilot(
            index, sysid, world, telemetry, now, boot_time_s, ArduPilotAutopilot.make_params()
        )
    raise ValueError(f"unknown flavour {flavour!r} (expected 'px4' or 'ardupilot')")
