"""What the SITL flight tests share: the x10 scenario, homes on the ground below the starts,
`gcs fly` run to its end, and (PX4) the instances to use and what in a tlog says PX4's own
estimator failed. The SITL instances themselves come from ``tests.support.sitl``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from gcs.scenario.model import Scenario

ROOT = Path(__file__).resolve().parents[2]
X10 = ROOT / "missions" / "paper-scenario-1-x10"
#: PX4's ports follow the instance number; 0-4 keep clear of the emulator conformance tests
FIRST_INSTANCE = 0


def homes_at_starts(scenario: Scenario, amsl_offsets: dict[int, float] | None = None) -> list:
    """Each vehicle's home on the ground below its start (lat, lon, alt AMSL, heading)."""
    homes = []
    for v in scenario.vehicles:
        lat, lon, alt = scenario.origin.to_geodetic(np.array([v.start[0], v.start[1], 0.0]))
        alt = float(alt) + (amsl_offsets or {}).get(v.sysid, 0.0)
        homes.append((float(lat), float(lon), alt, 0.0))
    return homes


def run_gcs_fly(args: list[str], timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", "fly", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


#: What PX4 itself says when its estimator has failed (SIH runs sometimes end so: a vehicle
#: then drifts off in HOLD, which the ground station's runaway check catches and refuses).
ESTIMATOR_FAILURE = (
    "High Gyro Bias",
    "High Accelerometer Bias",
    "Navigation failure",
    "Attitude failure",
    "Compass needs calibration",
)


#: ESTIMATOR_STATUS flags: what a PX4 needs to fly our velocity setpoints ...
ESTIMATOR_NEEDED = 2 | 4 | 8 | 16 | 32  # velocity horiz/vert, position rel/abs, altitude
#: ... and what says its estimate failed (constant-position fallback, accel error, GPS glitch)
ESTIMATOR_BAD = 128 | 1024 | 2048
#: ESTIMATOR_STATUS comes at 1 Hz: a failure that made PX4 leave OFFBOARD (its failsafe
#: "Descend", reported as AUTO.LAND) may show in the first message after the switch
AFTER_OFFBOARD_S = 2.0
#: a switch out of OFFBOARD this soon after our own DO_SET_MODE (hold, land) was ours
OURS_WITHIN_S = 5.0
PX4_OFFBOARD = 6  # custom main mode


def estimator_failures(tlog: Path) -> list[str]:
    """What in a flight's tlog says a PX4's own estimator failed while we flew it: a
    STATUSTEXT saying so, or an ESTIMATOR_STATUS without a position and velocity estimate (or
    flagging an accel error or GPS glitch) while it was armed in OFFBOARD or just after it
    left OFFBOARD. PX4 1.14+ gives a failsafe's reason as an event, not a STATUSTEXT ("Failsafe
    activated" only), so the flags are the evidence then. Estimates lost after a hold or
    landing we commanded (SIH's ground contact does that) do not count."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    found = []
    in_offboard: dict[int, bool] = {}
    left_offboard_at: dict[int, float] = {}
    we_set_mode_at: dict[int, float] = {}
    kinds = ["STATUSTEXT", "HEARTBEAT", "ESTIMATOR_STATUS", "COMMAND_LONG"]
    while (msg := log.recv_match(type=kinds)) is not None:
        sysid, kind = msg.get_srcSystem(), msg.get_type()
        if kind == "COMMAND_LONG":  # ours, as the tlog records what we sent
            if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                we_set_mode_at[msg.target_system] = msg._timestamp
        elif kind == "STATUSTEXT":
            if any(text in msg.text for text in ESTIMATOR_FAILURE):
                found.append(f"vehicle {sysid}: {msg.text}")
        elif kind == "HEARTBEAT":
            if msg.type == mavutil.mavlink.MAV_TYPE_GCS:
                continue
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            offboard = armed and (msg.custom_mode >> 16) & 0xFF == PX4_OFFBOARD
            ours = msg._timestamp - we_set_mode_at.get(sysid, -1e9) <= OURS_WITHIN_S
            if in_offboard.get(sysid) and not offboard and not ours:
                left_offboard_at[sysid] = msg._timestamp
            in_offboard[sysid] = offboard
        else:
            flying_ours = in_offboard.get(sysid) or (
                msg._timestamp - left_offboard_at.get(sysid, -1e9) <= AFTER_OFFBOARD_S
            )
            if flying_ours and (
                msg.flags & ESTIMATOR_NEEDED != ESTIMATOR_NEEDED or msg.flags & ESTIMATOR_BAD
            ):
                found.append(f"vehicle {sysid}: ESTIMATOR_STATUS flags {msg.flags:#x} in flight")
    return found
