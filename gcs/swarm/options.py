"""What a swarm flight is told (``FlightOptions``), what it returns (``FlightResult``), how it
fails, and the timing constants its parts share."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.intervals import TELEMETRY_MESSAGES, UNUSED_MESSAGES
from gcs.results.metrics import RunRecord

#: Telemetry asked of every vehicle: the link layer's set plus LOCAL_POSITION_NED at the control
#: rate (float metres, see ``_precise_state``).
FLIGHT_TELEMETRY = (
    *TELEMETRY_MESSAGES,
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0),
    *UNUSED_MESSAGES,
)


LOCAL_FRESH_S = 0.5  # LOCAL_POSITION_NED older than this (sim s) is not used


LOCAL_AGREE_M = 1.0  # local+home must agree with GLOBAL_POSITION_INT within this


STILL_S = 2.0  # a vehicle's position estimate must hold this still (sim s) before it flies


#: after the ground station's own stall, sim seconds before the bring-up may start the flight:
#: what the vehicles sent meanwhile is read oldest first, so the state it judged by was the
#: state before the stall; a mode change needs two 1 Hz heartbeats to be believed
FRESH_AFTER_STALL_S = 2.5


#: sim seconds a vehicle being placed may go unseen in our mode (armed) before the bring-up is
#: refused: the mode is judged from 1 Hz heartbeats confirmed twice, so one still shown in its
#: old mode for a moment after the climb is fine; one taken by its failsafe before that is not
OURS_WITHIN_S = 3.0


START_REPEATS = 1  # a vehicle disarmed by its autopilot before it was placed is started again


class FlightError(RuntimeError):
    """The flight could not start (a vehicle missing, bring-up refused); one-line message."""


class VehicleMissingError(FlightError):
    """A scenario vehicle never showed up on any link (CLI exit code 2)."""


SETPOINT_KINDS = ("auto", "velocity", "position-velocity")


@dataclass(frozen=True)
class FlightOptions:
    """How the flight is flown (the law itself is configured by ``LawConfig``)."""

    rate_hz: float = 20.0
    heartbeat_timeout_s: float = 3.0  # sim s without HEARTBEAT (and 1 s silent) -> LOST
    #: with nobody left to fly, sim seconds the flight still waits for a vehicle lost in the
    #: air to come back (then it is flown on or landed); longer than the autopilots' own
    #: ground-station-loss failsafe delays (ArduPilot FS_GCS_TIMEOUT 5 s, PX4 COM_DL_LOSS_T
    #: 10 s), so by then the vehicle has acted on its own
    lost_wait_s: float = 20.0
    discovery_timeout_s: float = 30.0  # sim seconds for every vehicle's first HEARTBEAT
    #: sim seconds from a vehicle's arming to hovering on its start point; the boot wait
    #: before arming (``arm_wait_s``) is not part of it
    bringup_timeout_s: float = 90.0
    flight_timeout_s: float | None = None  # None: 3 x slowest planned flight + 30 s
    at_target: str = "land"  # "land" | "hold"
    on_stop: str = "land"  # after hold on Ctrl-C/SIGTERM: "land" | "hold"
    fence_action: str = "hold"  # vehicle outside the geofence: "hold" | "rtl"
    fence_gain: float = 1.0  # 1/s: allowed speed toward a fence wall per metre left
    #: on the start point within this (m, m/s) before t = 0; None: from the scenario's scale
    #: (5 % of the safe distance, 5 % of the fastest cruise), never below what a real
    #: vehicle's estimate noise allows (2 cm, 5 cm/s)
    settle_tolerance_m: float | None = None
    settle_speed_mps: float | None = None
    climb_gain: float = 1.2  # 1/s: P gain placing a vehicle on its start point
    climb_speed_mps: float | None = None  # None: 80 % of the law's vertical speed limit
    #: a vehicle being placed that ends up this much farther from its start than it has been
    #: is held and the flight refused (None: the scenario's safe distance, at least 2 m)
    runaway_m: float | None = None
    altitude_ref: str = "ground"  # "ground": heights above each vehicle's home; "amsl"
    altitude_tolerance_m: float = 5.0  # home AMSL this far from the origin's: say so
    command_timeout_wall_s: float = 0.5  # per attempt; link latency does not scale with speedup
    command_retries: int = 6
    command_rounds: int = 3  # whole transactions tried before a sequence step fails
    arm_wait_s: float = 90.0  # sim seconds an autopilot may keep refusing to arm while booting
    hold_before_land_s: float = 2.0  # on a stop: hold this long (sim s) before landing
    #: a flying vehicle whose battery falls to this % is landed where it is (0: never);
    #: PX4's own emergency level (BAT_EMERGEN_THR) is 5 %
    battery_land_pct: float = 5.0
    disarm_wait_s: float = 90.0  # at the end: sim seconds for every vehicle to disarm
    read_limits: bool = True  # read each vehicle's acceleration/speed limits at bring-up
    set_failsafes: bool = True  # vehicles land by themselves if this GCS dies (restored after)
    #: a vehicle that cannot be brought up while still on the ground (it will not arm):
    #: "fly-others" keeps it there as an obstacle, "land-all" ends the flight for everyone
    on_bringup_failure: str = "fly-others"
    handle_signals: bool = True  # SIGINT/SIGTERM stop, SIGHUP reloads priorities
    #: encode each tick's setpoints for a whole link at once (swarm_base.wire.codec), not with
    #: one pymavlink message per vehicle; the bytes on the wire are the same (False: pymavlink,
    #: kept to measure against)
    fast_setpoints: bool = True
    #: trim each vehicle's setpoints by the horizontal bias between the velocity it reports
    #: and the change of its reported position (gcs.swarm.velocity_trim), so it truly flies
    #: the law's velocity when its autopilot tracks a biased velocity estimate
    velocity_trim: bool = True
    #: what each tick sends a vehicle the law (or placing) steers: "position-velocity" (the
    #: law's velocity integrated into a position target in the vehicle's own local frame, with
    #: the velocity as feed-forward: gcs.swarm.position_targets), "velocity" (velocity only),
    #: or "auto": each autopilot's own choice (position + velocity for PX4, whose velocity
    #: loop tracks a drifting estimate; velocity for ArduCopter, whose GUIDED integrates it)
    setpoint: str = "auto"
    #: GLOBAL_POSITION_INT asked at this rate (Hz; None: the control rate). The law flies on
    #: LOCAL_POSITION_NED + home where the two agree; the global position checks that, stands
    #: in where they disagree (the separation filter allows for its age) and is what `gcs
    #: report` reads from a tlog. A large swarm may ask a quarter of the control rate: a
    #: third fewer packets to send, carry and read
    global_position_hz: float | None = None

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        if self.setpoint not in SETPOINT_KINDS:
            raise ValueError(
                f"setpoint must be one of {', '.join(SETPOINT_KINDS)}, got {self.setpoint!r}"
            )
        g = self.global_position_hz
        if g is not None and not (math.isfinite(g) and 0 < g <= self.rate_hz):
            raise ValueError(
                f"global_position_hz must be > 0 and at most the control rate "
                f"({self.rate_hz:g} Hz), got {g}"
            )
        for name in (
            "heartbeat_timeout_s",
            "discovery_timeout_s",
            "bringup_timeout_s",
            "arm_wait_s",
            "disarm_wait_s",
            "altitude_tolerance_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.lost_wait_s) and self.lost_wait_s >= 0):
            raise ValueError(f"lost_wait_s must be finite and >= 0, got {self.lost_wait_s}")
        if not 0 <= self.battery_land_pct < 100:
            raise ValueError(f"battery_land_pct must be in [0, 100), got {self.battery_land_pct}")
        for name in ("settle_tolerance_m", "settle_speed_mps", "climb_speed_mps", "runaway_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name, allowed in (
            ("at_target", ("land", "hold")),
            ("on_stop", ("land", "hold")),
            ("fence_action", ("hold", "rtl")),
            ("altitude_ref", ("ground", "amsl")),
            ("on_bringup_failure", ("fly-others", "land-all")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}")

    def telemetry(self) -> tuple[tuple[int, float], ...]:
        """``FLIGHT_TELEMETRY`` with GLOBAL_POSITION_INT at ``global_position_hz``."""
        if self.global_position_hz is None:
            return FLIGHT_TELEMETRY
        fraction = self.global_position_hz / self.rate_hz
        gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        return tuple((m, fraction if m == gpi else f) for m, f in FLIGHT_TELEMETRY)


@dataclass
class FlightResult:
    """What a flight produced: the record for metrics plus the loop's own bookkeeping."""

    record: RunRecord
    ticks: int
    late_ticks: int
    tick_ms: NDArray[np.float64]  # wall milliseconds of work per tick
    lost: list[int]  # sysids marked lost
    fenced: list[int]
    stopped: bool  # an operator stop ended the flight
    timed_out: bool
    messages: list[str] = field(default_factory=list)  # loud events, in order
    end_states: list[dict[str, Any]] = field(default_factory=list)  # per vehicle, at the end
    error: str | None = None  # the bring-up or the flight failed (every vehicle was landed)
