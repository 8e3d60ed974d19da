"""The control loop that flies a swarm over MAVLink: telemetry -> arrays -> law -> setpoints.

One ``SwarmFlight`` drives every vehicle of a scenario through the same ``FlockController``
the offline simulator (``gcs.offline``) steps, at a fixed rate on a ``SimClock`` (so ``--speedup``
works and the law integrates in simulated seconds). Phases:

1. discovery: every scenario vehicle (matched by sysid) must send a HEARTBEAT;
2. bring-up, per autopilot flavour: telemetry intervals at the control rate, then
   PX4 = stream setpoints, OFFBOARD, arm, climb to the start; ArduPilot = GUIDED, arm (retried
   while the EKF boots), NAV_TAKEOFF, settle on the start;
3. flight: each tick snapshots all vehicles in the shared ENU frame, runs the law, clamps to the
   geofence and sends one SET_POSITION_TARGET_LOCAL_NED velocity (type_mask 3527) to every
   active vehicle; arrived vehicles descend (the law) and are told to land, or hold;
4. stop: all landed / lost, a timeout, or an operator stop (SIGINT/SIGTERM): every vehicle still
   flying is told to hold, then (configurable) to land.

Safety stays on throughout: a vehicle whose heartbeats stop is LOST and becomes an obstacle at
its last reported position; a vehicle outside the geofence is put in hold (or RTL) loudly; the
hard separation bubble and the speed/altitude limits live in the controller.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.clock import SimClock
from gcs.control import LawConfig, Status, VehicleLimits
from gcs.control.fence import clamp_to_fence
from gcs.frames import enu_to_ned, ned_to_enu
from gcs.link.flavours import AutopilotProfile, profile
from gcs.link.protocol.command import (
    CommandOutcome,
    CommandRequest,
    CommandStatus,
)
from gcs.link.protocol.intervals import TELEMETRY_MESSAGES, interval_requests
from gcs.link.protocol.modes import Flavour
from gcs.link.protocol.params import ParamRead, ParamWrite
from gcs.link.protocol.sequences import (
    SequenceMachine,
    VehicleStatus,
)
from gcs.link.registry import Snapshot, VehicleKey
from gcs.link.runner import walk_sequence
from gcs.link.setpoints import velocity_setpoint
from gcs.link.station import GroundStation
from gcs.link.transport import Link, TlogSink
from gcs.results.metrics import RunRecord
from gcs.results.recorder import RunRecorder
from gcs.scenario.law import flock_controller, law_config
from gcs.scenario.loading import load_priorities
from gcs.scenario.model import Scenario, time_budget_s
from gcs.swarm.states import Event, FleetState, Phase

#: Telemetry asked of every vehicle: the link layer's set plus LOCAL_POSITION_NED at the control
#: rate (float metres, see ``_precise_state``).
FLIGHT_TELEMETRY = (*TELEMETRY_MESSAGES, (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0))
LOCAL_FRESH_S = 0.5  # LOCAL_POSITION_NED older than this (sim s) is not used
LOCAL_AGREE_M = 1.0  # local+home must agree with GLOBAL_POSITION_INT within this
STILL_S = 2.0  # a vehicle's position estimate must hold this still (sim s) before it flies
START_REPEATS = 1  # a vehicle disarmed by its autopilot before it was placed is started again


class FlightError(RuntimeError):
    """The flight could not start (a vehicle missing, bring-up refused); one-line message."""


class VehicleMissingError(FlightError):
    """A scenario vehicle never showed up on any link (CLI exit code 2)."""


@dataclass(frozen=True)
class FlightOptions:
    """How the flight is flown (the law itself is configured by ``LawConfig``)."""

    rate_hz: float = 20.0
    heartbeat_timeout_s: float = 3.0  # sim s without HEARTBEAT (and 1 s silent) -> LOST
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

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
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


def split_global_sysid(sysid: int) -> tuple[int, int]:
    """Scenario sysids above 255 name vehicles on later links: (link index, sysid on it).

    Link k carries scenario sysids 255*k + 1 .. 255*k + 255, so a 500-vehicle scenario
    flies over two links with the sysids each autopilot really has.
    """
    return (sysid - 1) // 255, (sysid - 1) % 255 + 1


def _say(text: str) -> None:
    """Loud operator messages go to stderr, so ``--json`` stdout stays clean."""
    print(f"gcs: {text}", file=sys.stderr, flush=True)


def flight_station(
    scenario: Scenario,
    clock: SimClock,
    options: FlightOptions | None = None,
    *,
    tlog: TlogSink | None = None,
    signing_key: bytes | None = None,
    signing_state_dir: str | Path | None = None,
    wall_clock: Callable[[], float] = time.monotonic,
) -> GroundStation:
    """The ground station a flight of ``scenario`` runs on: its registry in the scenario's
    frame with the flight's heartbeat timeout and altitude reference. Open links on it with
    ``await station.add_link(url)``, then hand it to ``SwarmFlight``."""
    opt = options or FlightOptions()
    return GroundStation(
        scenario.origin,
        clock=clock,
        signing_key=signing_key,
        signing_state_dir=signing_state_dir,
        tlog=tlog,
        heartbeat_timeout_s=opt.heartbeat_timeout_s,
        altitude_ref=opt.altitude_ref,
        capacity=max(64, len(scenario.vehicles)),
        wall_clock=wall_clock,
    )


class SwarmFlight:
    """Fly one scenario with one method over already opened links."""

    def __init__(
        self,
        scenario: Scenario,
        method: str,
        station: GroundStation,
        *,
        options: FlightOptions | None = None,
        law: LawConfig | None = None,
        priorities_path: str | Path | None = None,
        view: Any = None,
        say: Callable[[str], None] = _say,
    ) -> None:
        if not station.links:
            raise ValueError("SwarmFlight needs a ground station with at least one link")
        self.scenario = scenario
        self.method = method
        self.station = station
        self.links = station.links
        self.clock = station.clock
        self.options = options or FlightOptions()
        self.law = law or law_config(scenario)
        # the priority file the scenario named (set by load_scenario), for SIGHUP reloads
        stored = priorities_path or scenario.extra.get("priorities_path")
        self.priorities_path = Path(stored) if stored else None
        self.view = view
        self._say = say
        self.specs = list(scenario.vehicles)
        self.n = len(self.specs)
        self._law_given = law is not None
        self.controller = flock_controller(scenario, method, self.law, self.options.fence_gain)
        self.registry = station.registry
        opt = self.options
        cruise = max(s.cruise_speed_mps for s in self.specs)
        self.settle_tolerance_m = opt.settle_tolerance_m or max(
            0.02, 0.05 * scenario.safe_distance_m
        )
        self.settle_speed_mps = opt.settle_speed_mps or max(0.05, 0.05 * cruise)
        self.runaway_m = opt.runaway_m or max(2.0, scenario.safe_distance_m)
        # "still" before flying: within this of where the estimate was (noise allowed)
        self.still_m = max(0.1, 0.25 * self.runaway_m)
        self.keys: list[VehicleKey | None] = [None] * self.n
        self.rows = np.zeros(self.n, dtype=np.intp)  # registry row of each scenario vehicle
        self.state = FleetState(self.n)
        # views of the state machine (its list and array, changed only through _fire)
        self.phase = self.state.phase
        self.status = self.state.status
        self.v_sp = np.zeros((self.n, 3))  # ENU setpoint sent this tick
        self.send_mask = np.zeros(self.n, dtype=bool)
        self.start = np.array([s.start for s in self.specs], dtype=float)
        self.target = np.array([s.target for s in self.specs], dtype=float)
        self.messages: list[str] = []
        self._stop = asyncio.Event()
        self._stop_requested = False
        self._reload_requested = False
        self._pending_ranks: Mapping[str, int] | None = None
        self._flying = False
        self._t_start = 0.0
        self._yield_to: list[tuple[int, ...]] = [()] * self.n
        self._background: set[asyncio.Task[Any]] = set()
        self._rec = RunRecorder(self.n)
        self.ticks = 0
        self.late_ticks = 0
        self._tick_ms: list[float] = []
        self._lost_ever: list[int] = []
        self._fenced_ever: list[int] = []
        self._timed_out = False
        self._flight_tick0 = 0
        self._flight_late0 = 0
        self._flight_wall0 = 0.0
        self._flight_cpu0 = 0.0
        self._flight_wall_s = 0.0
        self._flight_cpu_s = 0.0
        self._flight_ticks = 0
        self._flight_late = 0
        self.setpoints_sent = 0
        self._active_vehicle_s = 0.0
        self._last_send_t: float | None = None
        self._stopping: list[int] = []  # vehicles being told to hold/land at a stop
        self._hold_start: dict[int, bool] = {}  # PX4 before OFFBOARD: zero-velocity stream
        self._stream_since: dict[int, float] = {}
        self._p_last = np.full((self.n, 3), np.nan)
        self._v_last = np.zeros((self.n, 3))
        self._local_disagree = np.zeros(self.n, dtype=bool)
        self._ground_z: dict[int, float] = {}
        self._climb_since: dict[int, float] = {}  # vehicle -> clock time it was armed
        self._closest = np.full(self.n, np.inf)  # nearest it has come to its start (placing)
        self._armed_by_us: set[int] = set()
        self._limits: dict[int, dict[str, float]] = {}  # what each vehicle's parameters allow
        self._failsafe_saved: dict[int, dict[str, tuple[float, int]]] = {}  # to restore
        self._aborted = False  # bring-up failed: every armed vehicle lands
        self.error: str | None = None  # why the run failed, if it did
        self._runaway: str | None = None  # why placing a vehicle was given up
        self.end_states: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ operator controls
    def request_stop(self) -> None:
        """Ctrl-C / SIGTERM: end the flight; every vehicle is told to hold (then land)."""
        self._stop_requested = True

    def request_priority_reload(self) -> None:
        """SIGHUP: re-read the priority file at the next tick."""
        self._reload_requested = True

    def set_ranks(self, ranks: Mapping[str, int]) -> None:
        """Replace the mission ranks in flight; applied at the start of the next tick."""
        self._pending_ranks = dict(ranks)

    def _note(self, text: str) -> None:
        self.messages.append(text)
        self._say(text)

    # ------------------------------------------------------------------ commands out
    async def _send_command(self, key: VehicleKey, request: CommandRequest) -> CommandOutcome:
        """One command transaction on the station (wall-second timeouts, one at a time per
        vehicle)."""
        return await self.station.send_command(
            key,
            request,
            timeout_wall_s=self.options.command_timeout_wall_s,
            retries=self.options.command_retries,
        )

    def _precise_state(
        self,
        now: float,
        snap: Snapshot,
        p_global: NDArray[np.float64],
        v_global: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions in the shared frame without GLOBAL_POSITION_INT's 1e-7 degree steps.

        GLOBAL_POSITION_INT is quantised to ~1.1 cm (and 1 cm/s), which at the paper's scale
        (0.25 m/s, 1.25 cm per tick) adds jitter to the law and length to every sampled path.
        Each vehicle's float LOCAL_POSITION_NED is relative to its own home, so it is placed
        in the shared frame through that vehicle's HOME_POSITION (converted from lat/lon once;
        its quantisation is a constant offset). Where local data is stale, the home unknown,
        or the two disagree by more than ``LOCAL_AGREE_M``, GLOBAL_POSITION_INT is used.
        """
        rows = self.rows
        home_enu = snap.home_enu[rows]
        local_t = snap.local_time[rows]
        ok = np.isfinite(home_enu).all(axis=1) & (now - local_t < LOCAL_FRESH_S)
        if not ok.any():
            return p_global, v_global
        p_local = home_enu + ned_to_enu(snap.local_p[rows] - snap.home_local[rows])
        gap = np.linalg.norm(p_local - p_global, axis=1)
        agree = np.where(np.isfinite(gap), gap < LOCAL_AGREE_M, True)
        for i in np.flatnonzero(ok & ~agree & ~self._local_disagree):
            self._local_disagree[i] = True
            self._note(
                f"vehicle {self.specs[i].sysid}: LOCAL_POSITION_NED + home is {gap[i]:.2f} m from "
                "GLOBAL_POSITION_INT; using the global position"
            )
        use = ok & agree
        v_local = ned_to_enu(snap.local_v[rows])
        # telemetry is up to one report old: carry it forward to the tick time
        age = np.clip(now - local_t, 0.0, LOCAL_FRESH_S)[:, None]
        p = np.where(use[:, None], p_local + v_local * age, p_global)
        v = np.where(use[:, None], v_local, v_global)
        return p, v

    # ------------------------------------------------------------------ entry point
    async def run(self) -> FlightResult:
        """Discover, bring up, fly, stop. Raises ``VehicleMissingError`` when a vehicle never
        shows up (nothing was armed then); any later failure lands every vehicle and is in the
        result's ``error``."""
        installed = self._install_signals()
        ticker: asyncio.Task[None] | None = None
        try:
            await self._discover()
            ticker = asyncio.create_task(self._tick_loop(), name="swarm-ticks")
            try:
                await self._bring_up_all()
                if not self._stop_requested:
                    self._apply_vehicle_limits()
                    self._begin_flight()
                    await self._wait_flight_end()
            except Exception as exc:
                # no exit path leaves a vehicle flying on: hold, land, wait for the disarm;
                # the run still ends with its record and end states (the error in it)
                self._aborted = True
                where = "flight" if self._flying else "bring-up"
                internal = not isinstance(exc, FlightError)
                kind = f"internal error {type(exc).__name__}: " if internal else ""
                self.error = f"{where} failed: {kind}{exc}"
                self._note(f"{self.error}; every armed vehicle holds, then lands")
                await self._finish()
                return self._result()
            await self._finish()
        finally:
            self._stop.set()
            if ticker is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await ticker
            for task in list(self._background):
                task.cancel()
            self._remove_signals(installed)
        return self._result()

    # ------------------------------------------------------------------ signals
    def _install_signals(self) -> list[int]:
        if (
            not self.options.handle_signals
            or threading.current_thread() is not threading.main_thread()
        ):
            return []
        loop = asyncio.get_running_loop()
        done: list[int] = []
        for sig, handler in (
            (signal.SIGINT, self.request_stop),
            (signal.SIGTERM, self.request_stop),
            (signal.SIGHUP, self.request_priority_reload),
        ):
            try:
                loop.add_signal_handler(sig, handler)
                done.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                continue
        return done

    @staticmethod
    def _remove_signals(installed: Iterable[int]) -> None:
        loop = asyncio.get_running_loop()
        for sig in installed:
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(sig)

    # ------------------------------------------------------------------ discovery
    def _match(self) -> list[int]:
        """Fill ``keys`` for vehicles seen so far; returns indices still missing.

        A scenario with any sysid above 255 numbers vehicles globally: sysid s is vehicle
        (s-1)%255+1 on link (s-1)//255. Otherwise a scenario sysid is found on whichever link
        carries it; the same sysid on two links is refused as ambiguous once all are seen.
        """
        missing = []
        by_sysid: dict[int, list[VehicleKey]] = {}
        for key in self.registry.by_key:
            by_sysid.setdefault(key[1], []).append(key)
        global_numbering = any(s.sysid > 255 for s in self.specs)
        for i, spec in enumerate(self.specs):
            if self.keys[i] is not None:
                continue
            key: VehicleKey | None = None
            if global_numbering:
                k, local = split_global_sysid(spec.sysid)
                if k < len(self.links):
                    cand = (self.links[k].link_id, local)
                    key = cand if cand in self.registry.by_key else None
            elif spec.sysid in by_sysid:
                key = by_sysid[spec.sysid][0]
            if key is None:
                missing.append(i)
                continue
            self.keys[i] = key
            self.rows[i] = self.registry.by_key[key].index
        if not missing and not global_numbering:
            twice = sorted(s for s, keys in by_sysid.items() if len(keys) > 1)
            wanted = [s for s in twice if any(v.sysid == s for v in self.specs)]
            if wanted:
                raise FlightError(
                    f"sysid(s) {', '.join(map(str, wanted))} answer on more than one link; "
                    "number the scenario globally (link k carries sysids 255*k+1..255*k+255)"
                )
        return missing

    async def _discover(self) -> None:
        deadline = self.clock.now() + self.options.discovery_timeout_s
        if self.view is not None:
            self.view.message(f"waiting for {self.n} vehicles")
        while True:
            missing = self._match()
            if not missing:
                return
            if self._stop_requested:
                raise FlightError("stopped by the operator before every vehicle was found")
            if self.clock.now() > deadline:
                names = ", ".join(
                    f"{self.specs[i].sysid} ({self.specs[i].mission})" for i in missing[:8]
                )
                more = f" and {len(missing) - 8} more" if len(missing) > 8 else ""
                where = ", ".join(str(ln.endpoint) for ln in self.links)
                raise VehicleMissingError(
                    f"scenario vehicle(s) {names}{more} sent no HEARTBEAT within "
                    f"{self.options.discovery_timeout_s:g} s on {where}"
                    + "".join(f"; {why}" for ln in self.links for why in ln.signing_trouble())
                )
            await self.clock.sleep(0.1)

    # ------------------------------------------------------------------ bring-up
    def _key(self, i: int) -> VehicleKey:
        key = self.keys[i]
        assert key is not None
        return key

    def _link_of(self, i: int) -> tuple[Link, VehicleKey]:
        key = self.keys[i]
        assert key is not None
        return self.links[key[0]], key

    def _flavour(self, i: int) -> Flavour:
        key = self.keys[i]
        assert key is not None
        return self.registry.by_key[key].flavour

    def _profile(self, i: int) -> AutopilotProfile:
        return profile(self._flavour(i))

    async def _bring_up_all(self) -> None:
        if self.view is not None:
            self.view.message("bringing vehicles up")
        tasks = [asyncio.create_task(self._bring_up(i)) for i in range(self.n)]
        budget = self.options.bringup_timeout_s
        try:
            pending = set(tasks)
            while not self._stop_requested:
                if pending:
                    done, pending = await asyncio.wait(
                        pending, timeout=0.05, return_when=asyncio.FIRST_EXCEPTION
                    )
                    for t in done:
                        exc = t.exception()
                        if exc is not None:
                            self._bring_up_failed(tasks.index(t), exc)
                elif all(ph in (Phase.READY, Phase.LANDED) for ph in self.phase):
                    if all(ph is Phase.LANDED for ph in self.phase):
                        raise FlightError("no vehicle could be brought up")
                    break
                else:
                    await asyncio.sleep(0.02)
                if self._runaway is not None:
                    raise FlightError(self._runaway + "; bring-up refused")
                lost = self.state.where(Phase.LOST)
                if lost:
                    names = ", ".join(str(self.specs[i].sysid) for i in lost)
                    raise FlightError(f"vehicle(s) {names} went silent during bring-up")
                # each vehicle's budget starts once it is armed (the EKF boot is not in it)
                now = self.clock.now()
                late = [
                    i
                    for i, t0 in self._climb_since.items()
                    if self.phase[i] is Phase.CLIMBING and now - t0 > budget
                ]
                if late:
                    names = ", ".join(self._placing_report(i) for i in late[:8])
                    raise FlightError(
                        f"vehicle(s) {names} not on their start point within {budget:g} s "
                        "of arming (bring-up timed out)"
                    )
        finally:
            for t in tasks:
                t.cancel()

    def _bring_up_failed(self, i: int, exc: BaseException) -> None:
        """One vehicle's bring-up failed. Still disarmed on the ground (it would not arm,
        say) and ``on_bringup_failure = "fly-others"``: it stays there as an obstacle and the
        others fly. Otherwise (or once it was armed) the whole bring-up fails."""
        veh = self.registry.vehicles[self.rows[i]]
        grounded = self.phase[i] is Phase.WAITING and not self.registry.armed(veh)
        if not grounded or self.options.on_bringup_failure != "fly-others":
            raise exc
        self.state.fire(i, Event.DISARMED)
        self._armed_by_us.discard(i)
        self._hold_start[i] = False
        self._note(
            f"vehicle {self.specs[i].sysid} cannot fly ({exc}); it stays on the ground as an "
            "obstacle, the others fly (--on-bringup-failure land-all to land them all instead)"
        )

    def _placing_report(self, i: int) -> str:
        """'3 (2.41 m from its start, 0.31 m/s)': why a vehicle is not READY."""
        p, v = self._position(i), self._velocity(i)
        err = float(np.linalg.norm(p - self.start[i]))
        speed = float(np.linalg.norm(v))
        return f"{self.specs[i].sysid} ({err:.2f} m from its start, {speed:.2f} m/s)"

    def _vehicle_status(self, i: int) -> VehicleStatus:
        """What the link layer's sequence machines look at, from live telemetry."""
        veh = self.registry.vehicles[self.rows[i]]
        p = self.registry.position(veh)
        ground = self._ground_z.get(i, float("nan"))
        stream_since = self._stream_since.get(i)
        return VehicleStatus(
            armed=self.registry.armed(veh),
            mode=veh.mode,
            altitude_m=float(p[2] - ground),
            landed_state=self.registry.landed_state(veh),
            setpoint_stream_s=0.0 if stream_since is None else self.clock.now() - stream_since,
        )

    async def _run_sequence(self, i: int, steps: Sequence[Any]) -> None:
        """Drive one of the link layer's sans-IO sequences against vehicle ``i``."""
        key = self._key(i)

        async def issue(request: CommandRequest) -> CommandOutcome:
            # a busy or lossy link may swallow every retry of one transaction: try again a
            # few times before the sequence gives up (these commands are idempotent)
            for _ in range(self.options.command_rounds):
                outcome = await self._send_command(key, request)
                if outcome.status is not CommandStatus.TIMED_OUT:
                    break
            return outcome

        machine = SequenceMachine(
            steps, target_system=key[1], retry_refusals=self._profile(i).retry_refusals
        )
        error = await walk_sequence(
            machine,
            self.clock.now,
            lambda: self._vehicle_status(i),
            issue,
            self.clock.sleep_until,
        )
        if error is not None:
            raise FlightError(error)

    async def _request_telemetry(self, i: int) -> None:
        link, key = self._link_of(i)
        for req in interval_requests(key[1], 0, self.options.rate_hz, FLIGHT_TELEMETRY):
            out = await self._send_command(key, req)
            if not out.ok:
                why = "".join(f"; {w}" for w in link.signing_trouble([key[1]]))
                self._note(f"telemetry interval refused: {out.describe()}{why}")

    async def _wait_state(self, i: int) -> None:
        """Until position and battery of vehicle ``i`` are known, and its position estimate
        has held still for ``STILL_S`` (an estimator settling after its first fix can jump by
        metres; placing a vehicle from a position that is about to jump sends it astray)."""
        veh = self.registry.vehicles[self.rows[i]]
        deadline = self.clock.now() + self.options.arm_wait_s
        while not (self.registry.has_position(veh) and math.isfinite(self.registry.battery(veh))):
            if self.clock.now() > deadline:
                what = (
                    "a position (GPS fix and home)"
                    if not self.registry.has_position(veh)
                    else "its battery"
                )
                raise FlightError(
                    f"vehicle {self.specs[i].sysid} reported no {what} within "
                    f"{self.options.arm_wait_s:g} s"
                )
            await self.clock.sleep(0.05)
        still_since = self.clock.now()
        ref = self.registry.position(veh)
        while self.clock.now() - still_since < STILL_S:
            await self.clock.sleep(0.1)
            p = self.registry.position(veh)
            if not np.isfinite(p).all() or np.linalg.norm(p - ref) > self.still_m:
                still_since, ref = self.clock.now(), p
            if self.clock.now() > deadline:
                raise FlightError(
                    f"vehicle {self.specs[i].sysid}: position estimate still moving after "
                    f"{self.options.arm_wait_s:g} s (not placing a vehicle that does not know "
                    "where it is)"
                )

    async def _read_params(self, i: int) -> None:
        """Vehicle ``i``'s airframe limits (its autopilot's own parameters), and its
        ground-station-loss failsafes set to land (the old values kept for the end)."""
        prof = self._profile(i)
        limits = prof.limit_param_names() if self.options.read_limits else []
        failsafe = dict(prof.failsafe_params) if self.options.set_failsafes else {}
        if not limits and not failsafe:
            return
        key = self._key(i)
        timeout = self.options.command_timeout_wall_s
        bytewise = prof.bytewise_params
        read = ParamRead([*limits, *failsafe], key[1], timeout_s=timeout, bytewise=bytewise)
        await self.station.run_machine(key, read)
        sysid = self.specs[i].sysid
        self._limits[i] = prof.limits_from_params(read.values)
        if read.missing:
            keeps = (
                "; the law keeps a stock quad's limits" if set(read.missing) & set(limits) else ""
            )
            self._note(
                f"vehicle {sysid}: no answer for parameter(s) {', '.join(read.missing)}{keeps}"
            )
        change = {
            name: (value, read.types[name])
            for name, value in failsafe.items()
            if name in read.values and read.values[name] != value
        }
        self._failsafe_saved[i] = {name: (read.values[name], t) for name, (_, t) in change.items()}
        if change:
            write = ParamWrite(change, key[1], timeout_s=timeout, bytewise=bytewise)
            await self.station.run_machine(key, write)
            if write.missing:
                self._note(
                    f"vehicle {sysid}: could not set {', '.join(write.missing)}; if this ground "
                    "station dies the vehicle follows its own settings"
                )
            for name in write.missing:
                self._failsafe_saved[i].pop(name, None)

    async def _restore_failsafes(self) -> None:
        """Put back the failsafe parameters changed at bring-up (vehicles still in touch)."""
        jobs = []
        for i, saved in self._failsafe_saved.items():
            if saved and self.phase[i] is not Phase.LOST:
                key = self._key(i)
                write = ParamWrite(
                    saved,
                    key[1],
                    timeout_s=self.options.command_timeout_wall_s,
                    bytewise=self._profile(i).bytewise_params,
                )
                jobs.append((i, write, self.station.run_machine(key, write)))
        await asyncio.gather(*(job for _, _, job in jobs), return_exceptions=True)
        for i, write, _ in jobs:
            if write.missing:
                self._note(
                    f"vehicle {self.specs[i].sysid}: could not restore "
                    f"{', '.join(write.missing)}; it still lands on ground-station loss"
                )

    def _check_altitude_frame(self, i: int) -> None:
        """Say so when a vehicle's home AMSL altitude and the origin's disagree, and refuse a
        start no climb within the law's ceiling can reach."""
        veh = self.registry.vehicles[self.rows[i]]
        offset = self.registry.home_offset_m(veh)
        sysid = self.specs[i].sysid
        if offset is not None and abs(offset) > self.options.altitude_tolerance_m:
            assert veh.home_lat_lon_alt is not None
            ref = self.options.altitude_ref
            rule = (
                "heights are flown above each vehicle's own home (--altitude-ref ground)"
                if ref == "ground"
                else "heights are AMSL minus the origin's altitude (--altitude-ref amsl)"
            )
            self._note(
                f"vehicle {sysid}: home is {offset:+.1f} m from the scenario origin's altitude "
                f"({veh.home_lat_lon_alt[2]:.1f} vs {self.scenario.origin.alt_m:.1f} m AMSL); "
                + rule
            )
        climb = float(self.start[i, 2] - self._ground_z[i])
        if climb > self.law.alt_max or self.start[i, 2] > self.law.alt_max:
            raise FlightError(
                f"vehicle {sysid}: its start is {climb:.1f} m above its ground, over the "
                f"law's ceiling alt_max = {self.law.alt_max:g} m (check --altitude-ref and the "
                "scenario's origin altitude)"
            )

    async def _bring_up(self, i: int) -> None:
        await self._request_telemetry(i)
        await self._read_params(i)
        await self._wait_state(i)
        veh = self.registry.vehicles[self.rows[i]]
        home = self.registry.home_enu(veh)
        self._ground_z[i] = float(home[2]) if home is not None else float(self._position(i)[2])
        self._check_altitude_frame(i)
        climb = float(self.start[i, 2] - self._ground_z[i])
        self._armed_by_us.add(i)
        veh = self.registry.vehicles[self.rows[i]]
        for attempt in range(1 + START_REPEATS):
            await self._start(i, climb)
            # from here the tick loop places the vehicle on its start point (READY)
            self._climb_since[i] = self.clock.now()
            self.state.fire(i, Event.ARMED)
            # an autopilot disarms a vehicle that does not take off soon after arming (PX4's
            # COM_DISARM_PRELAND): a lost ACK and its retries can take that long; arm again
            while self.phase[i] is Phase.CLIMBING and self.registry.armed(veh):
                await self.clock.sleep(0.1)
            if self.phase[i] is not Phase.CLIMBING or attempt == START_REPEATS:
                return
            self._note(
                f"vehicle {self.specs[i].sysid} disarmed before it was placed (its autopilot "
                "disarms one that does not take off in time); starting it again"
            )

    async def _start(self, i: int, climb: float) -> None:
        """The autopilot's start sequence: armed, in our mode (and climbing, where the
        autopilot takes off by itself)."""
        prof = self._profile(i)
        try:
            steps = prof.start(climb, self.options.arm_wait_s)
        except ValueError as exc:
            raise FlightError(f"vehicle {self.specs[i].sysid}: {exc}") from None
        if prof.stream_before_control:
            # setpoints stream (zero velocity) before the mode switch; the loop then climbs
            self._hold_start[i] = True
            self._stream_since[i] = self.clock.now()
            try:
                await self._run_sequence(i, steps)
            finally:
                self._hold_start[i] = False
        elif prof.takeoff_by_command and self.start[i, 2] - self._position(i)[2] <= (
            self.settle_tolerance_m
        ):
            await self._run_sequence(i, steps[:2])  # already at the start height: mode, arm
        else:
            await self._run_sequence(i, steps)

    def _position(self, i: int) -> NDArray[np.float64]:
        """Latest shared-frame position (as the last tick saw it, else from the registry)."""
        if np.isfinite(self._p_last[i]).all():
            return self._p_last[i].copy()
        return self.registry.position(self.registry.vehicles[self.rows[i]])

    def _velocity(self, i: int) -> NDArray[np.float64]:
        if np.isfinite(self._p_last[i]).all():
            return self._v_last[i].copy()
        v = self.registry.velocity(self.registry.vehicles[self.rows[i]])
        return np.where(np.isfinite(v), v, 0.0)

    # ------------------------------------------------------------------ flight
    def _begin_flight(self) -> None:
        self._t_start = self.clock.now()
        self._flying = True
        self._flight_tick0 = len(self._tick_ms)
        self._flight_late0 = self.late_ticks
        self._flight_wall0 = time.monotonic()
        self._flight_cpu0 = time.process_time()
        self.setpoints_sent = 0
        self.state.fire_all(Event.GO)
        self._say(f"all {self.n} vehicles on their start points: flying {self.method}")
        if self.view is not None:
            self.view.message("flying")

    def _flight_limit(self) -> float:
        if self.options.flight_timeout_s is not None:
            return self.options.flight_timeout_s
        return time_budget_s(self.scenario)

    async def _wait_flight_end(self) -> None:
        limit = self._flight_limit()
        while True:
            if self._stop_requested:
                return
            if not (self.status == Status.ACTIVE).any():
                return
            if self.clock.now() - self._t_start > limit:
                self._timed_out = True
                self._note(f"flight timed out after {limit:.0f} s; holding the swarm")
                return
            await self.clock.sleep(1.0 / self.options.rate_hz)

    # ------------------------------------------------------------------ the tick
    async def _tick_loop(self) -> None:
        dt = 1.0 / self.options.rate_hz
        clock = self.clock
        t0 = clock.now()
        k = 0
        while not self._stop.is_set():
            await clock.sleep_until(t0 + k * dt)
            w0 = time.perf_counter()
            now = clock.now()
            try:
                self._tick(now, dt)
            except Exception as exc:  # never let one bad tick silence the setpoint stream
                self._note(f"tick failed: {type(exc).__name__}: {exc}")
            self._tick_ms.append((time.perf_counter() - w0) * 1e3)
            self.ticks += 1
            k += 1
            behind = clock.now() - (t0 + k * dt)
            if behind > 0:  # the work of this tick ran into the next one
                self.late_ticks += 1
                k += int(behind // dt) + 1  # skip the ticks we can no longer make

    def _tick(self, now: float, dt: float) -> None:
        if self._reload_requested:
            self._reload_requested = False
            self._reload_priorities()
        if self._pending_ranks is not None:
            ranks, self._pending_ranks = self._pending_ranks, None
            try:
                self.controller.set_ranks(ranks)
                self._note(f"priorities now {dict(sorted(ranks.items(), key=lambda kv: kv[1]))}")
            except ValueError as exc:
                self._note(f"priority change refused: {exc}")
        snap = self.registry.snapshot(now)
        rows = self.rows
        p, v = self._precise_state(
            now, snap, snap.p[rows], np.where(np.isfinite(snap.v[rows]), snap.v[rows], 0.0)
        )
        battery = snap.battery[rows]
        self._p_last, self._v_last = p, v
        self._update_lost(self._link_lost(now, snap.last_heartbeat[rows], snap.last_seen[rows]))
        self.send_mask[:] = False
        if self._flying:
            self._tick_flight(now, dt, p, v, battery, snap.armed[rows])
            # vehicles being taken back (PX4 enters OFFBOARD only on a running stream)
            for i, on in self._hold_start.items():
                if on:
                    self.v_sp[i] = 0.0
                    self.send_mask[i] = True
        else:
            self._tick_bringup(p, v)
        self._send_setpoints(now)
        if self.view is not None and getattr(self.view, "enabled", False):
            self._draw(now, p, v, battery, snap)

    def _link_lost(
        self, now: float, last_heartbeat: NDArray[np.float64], last_seen: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Heartbeat timeout, confirmed by silence: a lossy link that still delivers telemetry
        (20 Hz) is not lost because three 1 Hz heartbeats in a row were dropped; a vehicle that
        sends telemetry but no heartbeat at all for three timeouts is lost regardless."""
        t = self.options.heartbeat_timeout_s
        no_heartbeat = now - last_heartbeat > t
        silent = now - last_seen > min(1.0, t)
        return (no_heartbeat & silent) | (now - last_heartbeat > 3.0 * t)

    def _update_lost(self, lost: NDArray[np.bool_]) -> None:
        for i in np.flatnonzero(lost):
            if self.phase[i] is not Phase.LOST and self.state.fire(i, Event.LINK_LOST):
                self._lost_ever.append(int(self.specs[i].sysid))
                self._note(
                    f"LINK LOST: vehicle {self.specs[i].sysid} sent no heartbeat for "
                    f"{self.options.heartbeat_timeout_s:g} s; now an obstacle at its last "
                    "position"
                )
        for i in np.flatnonzero(~lost):
            if self.phase[i] is Phase.LOST and self._flying:
                self.state.fire(i, Event.LINK_BACK)
                self._note(f"LINK BACK: vehicle {self.specs[i].sysid}; taking it back")
                self._spawn(self._reacquire(i))

    async def _reacquire(self, i: int) -> None:
        """A vehicle whose link came back: flown again if it was flown when it went silent
        (our mode set again: PX4 needs a setpoint stream first), else landed."""
        sysid = self.specs[i].sysid
        veh = self.registry.vehicles[self.rows[i]]
        if not self.registry.armed(veh):
            self.state.fire(i, Event.DISARMED)
            self._note(f"vehicle {sysid} came back disarmed; it is an obstacle on the ground")
            return
        if self.state.before_lost[i] is not Phase.FLYING:
            self.state.fire(i, Event.LAND)
            self._note(f"vehicle {sysid} came back; it was out of the flight, so it lands")
            await self._land(i)
            return
        prof = self._profile(i)
        self._hold_start[i] = True  # zero-velocity stream while the mode is set
        try:
            if prof.stream_before_control:
                await self.clock.sleep(1.0)  # PX4 takes OFFBOARD only after a stream
            ok = await self._mode_sequence(i, "RE-ACQUIRE", prof.resume())
        finally:
            self._hold_start[i] = False
        if ok and self.phase[i] is Phase.REACQUIRING:
            self.state.fire(i, Event.REACQUIRED)
            self._note(f"vehicle {sysid} re-acquired in {veh.mode}; flying on")
        elif self.phase[i] is Phase.REACQUIRING:
            self.state.fire(i, Event.LAND)
            await self._land(i)

    def _tick_bringup(self, p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Before t = 0: stream hold setpoints; place climbing vehicles on their start point.

        Placing is bounded: the aim point lies under the law's ceiling, the setpoint is
        clamped to the geofence and the climb speed, and a vehicle that ends up farther from
        its start than it has been by ``runaway_m`` is held and the flight refused."""
        if self._stopping:
            self.v_sp[self._stopping] = 0.0
            self.send_mask[self._stopping] = True
            return
        opt = self.options
        err = np.linalg.norm(p - self.start, axis=1)
        settled = (err < self.settle_tolerance_m) & (
            np.linalg.norm(v, axis=1) < self.settle_speed_mps
        )
        for i in np.flatnonzero(settled):
            self.state.fire(i, Event.PLACED)
        climb_speed = opt.climb_speed_mps or 0.8 * self.law.vz_max
        aim = self.start.copy()
        aim[:, 2] = np.minimum(aim[:, 2], self.law.alt_max)
        for i in range(self.n):
            if self.keys[i] is None or self.status[i] == Status.LOST:
                continue
            ph = self.phase[i]
            if self._hold_start.get(i):
                self.v_sp[i] = 0.0
                self.send_mask[i] = True
            elif ph in (Phase.CLIMBING, Phase.READY) and np.isfinite(p[i]).all():
                if self._ran_away(i, float(err[i])):
                    continue
                cmd = (aim[i] - p[i]) * opt.climb_gain
                speed = float(np.linalg.norm(cmd))
                if speed > climb_speed:
                    cmd *= climb_speed / speed
                self.v_sp[i] = cmd
                self.send_mask[i] = True
        self.v_sp[:] = self._clamp_to_fence(p, self.v_sp)

    def _ran_away(self, i: int, err: float) -> bool:
        """A vehicle moving away from where it is being sent is held, loudly, and the
        bring-up fails (whatever the cause: a wrong frame, a bad estimate, a mode change)."""
        self._closest[i] = min(self._closest[i], err)
        if err - self._closest[i] <= self.runaway_m or self.status[i] != Status.ACTIVE:
            return False
        self.state.fire(i, Event.HOLD)
        self._note(
            f"vehicle {self.specs[i].sysid} is moving away from its start point ({err:.1f} m "
            f"off, it had come within {self._closest[i]:.1f} m); holding it"
        )
        self._spawn(self._hold(i))
        self._runaway = f"vehicle {self.specs[i].sysid} moved away from its start point"
        return True

    def _tick_flight(
        self,
        now: float,
        dt: float,
        p: NDArray[np.float64],
        v: NDArray[np.float64],
        battery: NDArray[np.float64],
        armed: NDArray[np.bool_],
    ) -> None:
        t = now - self._t_start
        ctrl = self.controller
        # arrived vehicles leave the flight: the autopilot's own landing (gentle touchdown,
        # auto-disarm) or hold; they are obstacles from here
        arrived = ctrl.arrived
        for i in np.flatnonzero(arrived & (self.status == Status.ACTIVE)):
            if self.options.at_target == "hold":
                self.state.fire(i, Event.ARRIVED_HOLD)
                self._spawn(self._hold(i))
            else:
                self.state.fire(i, Event.ARRIVED_LAND)
                self._spawn(self._land(i))
        self._mark_touchdowns(armed)
        self._land_empty_batteries(battery)
        self._check_modes()
        for i in np.flatnonzero(~arrived & ~armed & (self.status == Status.ACTIVE)):
            self.state.fire(i, Event.DISARMED)
            self._note(
                f"vehicle {self.specs[i].sysid} disarmed before reaching its target "
                f"(at {np.round(p[i], 2).tolist()}); it is now an obstacle"
            )
        self._check_fence(p)
        if self._stopping:
            # hold/land commands are on their way: keep the stream alive with zero velocity
            self.v_sp[:] = 0.0
            self.send_mask[self._stopping] = True
            return
        active_any = (self.status == Status.ACTIVE).any()
        cmd = ctrl.step(t, dt, p, v, battery, self.status) if active_any else None
        # record one sample per tick (the sim records before stepping, so do we)
        self._rec.sample(t, p, v, battery)
        self._rec.yields(
            None if cmd is None else cmd.yielding, None if cmd is None else cmd.yield_pairs
        )
        if cmd is None:
            return
        yt: list[tuple[int, ...]] = [()] * self.n
        for a, b in cmd.yield_pairs:
            yt[int(a)] = (*yt[int(a)], int(self.specs[int(b)].sysid))
        self._yield_to = yt
        v_cmd = cmd.v_cmd  # the law clamps to the geofence itself
        mask = cmd.commanded & (self.status == Status.ACTIVE)
        self.v_sp[:] = np.where(mask[:, None], v_cmd, 0.0)
        self.send_mask[:] = mask

    def _send_setpoints(self, now: float) -> None:
        idx = np.flatnonzero(self.send_mask)
        if self._flying:
            # vehicle-seconds under control, to express the setpoint rate each one received
            active = int(np.count_nonzero(self.status == Status.ACTIVE))
            if self._last_send_t is not None:
                self._active_vehicle_s += active * (now - self._last_send_t)
            self._last_send_t = now
            self.setpoints_sent += int(idx.size)
        if idx.size == 0:
            return
        ned = enu_to_ned(self.v_sp[idx])
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        per_link: dict[int, list[tuple[Any, int | None]]] = {}
        for i, (vn, ve, vd) in zip(idx, ned.tolist(), strict=True):
            key = self.keys[i]
            if key is None:
                continue
            msg = velocity_setpoint(boot_ms, key[1], 0, vn, ve, vd)
            per_link.setdefault(key[0], []).append((msg, key[1]))
        for link_id, items in per_link.items():
            self.links[link_id].send_many(items)

    def _clamp_to_fence(
        self, p: NDArray[np.float64], v_cmd: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        fence = self.scenario.geofence
        if fence is None:
            return v_cmd
        return clamp_to_fence(p, v_cmd, fence.min_xyz, fence.max_xyz, self.options.fence_gain)

    def _check_fence(self, p: NDArray[np.float64]) -> None:
        fence = self.scenario.geofence
        if fence is None:
            return
        tol = 0.05
        known = np.isfinite(p).all(axis=1)
        outside = known & (
            np.any(p < fence.min_xyz - tol, axis=1) | np.any(p > fence.max_xyz + tol, axis=1)
        )
        for i in np.flatnonzero(outside & (self.status == Status.ACTIVE)):
            self.state.fire(i, Event.FENCE)
            self._fenced_ever.append(int(self.specs[i].sysid))
            action = self.options.fence_action
            self._note(
                f"GEOFENCE BREACH: vehicle {self.specs[i].sysid} at {np.round(p[i], 2).tolist()} "
                f"is outside the fence; commanding {action.upper()}"
            )
            self._spawn(self._hold(i) if action == "hold" else self._rtl(i))

    # ------------------------------------------------------------------ mode commands
    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _mode_sequence(self, i: int, what: str, steps: Sequence[Any]) -> bool:
        try:
            await self._run_sequence(i, steps)
            return True
        except FlightError as exc:
            self._note(f"{what} FAILED for vehicle {self.specs[i].sysid}: {exc}")
            return False

    async def _hold(self, i: int) -> bool:
        return await self._mode_sequence(i, "HOLD", self._profile(i).hold())

    async def _land(self, i: int) -> bool:
        return await self._mode_sequence(i, "LAND", self._profile(i).land())

    async def _rtl(self, i: int) -> bool:
        return await self._mode_sequence(i, "RTL", self._profile(i).rtl())

    # ------------------------------------------------------------------ stop
    async def _finish(self) -> None:
        """Let pending land/hold commands complete; on a stop or timeout hold, then land."""
        if self._flying:
            self._flight_wall_s = time.monotonic() - self._flight_wall0
            self._flight_cpu_s = time.process_time() - self._flight_cpu0
            self._flight_ticks = len(self._tick_ms) - self._flight_tick0
            self._flight_late = self.late_ticks - self._flight_late0
        stop = self._stop_requested or self._timed_out or self._aborted
        snap = self.registry.snapshot(self.clock.now())
        armed = snap.armed[self.rows]
        if stop:
            land = self._aborted or self.options.on_stop == "land"
            targets = [
                i
                for i in range(self.n)
                if self.keys[i] is not None
                and self.phase[i] not in (Phase.LANDING, Phase.LANDED, Phase.LOST)
                and (bool(armed[i]) or i in self._armed_by_us)
                and not self._landing_by_itself(i)
            ]
        else:
            # the end: one still up outside our mode (taken by a pilot, or never taken back)
            # is not left flying on either
            land = True
            targets = [
                i
                for i in self.state.where(Phase.UNCOMMANDED, Phase.REACQUIRING)
                if armed[i] and not self._landing_by_itself(i)
            ]
        if targets:
            self._note(
                f"stopping: vehicle(s) {', '.join(str(self.specs[i].sysid) for i in targets)}"
                " told to hold" + (", then land" if land else "")
            )
        for i in targets:
            self.state.fire(i, Event.HOLD)  # out of the law from here
        # the tick loop streams zero velocity to these while the mode changes go out
        self._stopping = targets
        await asyncio.gather(*(self._hold(i) for i in targets), return_exceptions=True)
        if land and targets:
            await self.clock.sleep(self.options.hold_before_land_s)
            await asyncio.gather(*(self._land(i) for i in targets), return_exceptions=True)
            for i in targets:
                self.state.fire(i, Event.LAND)
        if self._background:
            await asyncio.wait(list(self._background), timeout=self.clock.wall_of(10.0) + 5.0)
        await self._wait_disarmed()
        await self._restore_failsafes()
        self._record_end_states()

    def _land_empty_batteries(self, battery: NDArray[np.float64]) -> None:
        """A drone about to run out of energy lands where it is and becomes an obstacle: its
        mission is lost either way, falling out of the sky is worse."""
        floor = self.options.battery_land_pct
        if floor <= 0:
            return
        empty = np.isfinite(battery) & (battery <= floor) & (self.status == Status.ACTIVE)
        for i in np.flatnonzero(empty):
            self.state.fire(i, Event.LAND)
            self._note(
                f"LOW BATTERY: vehicle {self.specs[i].sysid} at {battery[i]:.0f} % "
                f"(<= {floor:g} %); landing it where it is, an obstacle from now on"
            )
            self._spawn(self._land(i))

    def _check_modes(self) -> None:
        """A flown vehicle seen in another mode than ours (a pilot took it, or its own
        failsafe) is no longer commanded: an obstacle, said once; back in our mode it is
        flown again. Modes are debounced by the registry, so one odd packet changes nothing."""
        for i in self.state.where(Phase.FLYING, Phase.UNCOMMANDED):
            veh = self.registry.vehicles[self.rows[i]]
            ours = profile(veh.flavour).control_mode
            if ours is None or not veh.mode:
                continue
            sysid = self.specs[i].sysid
            if self.phase[i] is Phase.FLYING and veh.mode != ours:
                self.state.fire(i, Event.MODE_LEFT)
                self._note(
                    f"vehicle {sysid} left {ours} (now {veh.mode}: its pilot or its own "
                    "failsafe); no longer commanded, avoided as an obstacle"
                )
            elif (
                self.phase[i] is Phase.UNCOMMANDED and veh.mode == ours and self.registry.armed(veh)
            ):
                self.state.fire(i, Event.REACQUIRED)
                self._note(f"vehicle {sysid} is back in {ours}; flying it again")

    def _landing_by_itself(self, i: int) -> bool:
        """An uncommanded vehicle already landing or returning on its own is left to it."""
        key = self.keys[i]
        veh = self.registry.by_key.get(key) if key is not None else None
        if self.phase[i] is not Phase.UNCOMMANDED or veh is None:
            return False
        return profile(veh.flavour).landing_by_itself(veh.mode)

    def _mark_touchdowns(self, armed: NDArray[np.bool_]) -> None:
        """A landing vehicle is LANDED once its autopilot disarmed it (landed and idle)."""
        for i in np.flatnonzero(~armed):
            # (a flying one is named by the caller; a waiting one was never armed)
            if self.phase[i] not in (Phase.FLYING, Phase.WAITING):
                self.state.fire(int(i), Event.DISARMED)

    async def _wait_disarmed(self) -> None:
        """Bounded wait until every vehicle told to land has disarmed (autopilots disarm a few
        seconds after touchdown); whoever does not is named."""
        deadline = self.clock.now() + self.options.disarm_wait_s
        while True:
            snap = self.registry.snapshot(self.clock.now())
            armed = snap.armed[self.rows]
            self._mark_touchdowns(armed)
            waiting = [i for i in range(self.n) if self.phase[i] is Phase.LANDING]
            if not waiting:
                return
            if self.clock.now() > deadline:
                self._note(
                    f"vehicle(s) {', '.join(str(self.specs[i].sysid) for i in waiting)} still "
                    f"armed {self.options.disarm_wait_s:g} s after being told to land"
                )
                return
            await self.clock.sleep(0.2)

    def _record_end_states(self) -> None:
        """Each vehicle's mode, armed state and position as the flight leaves it."""
        snap = self.registry.snapshot(self.clock.now())
        self.end_states = []
        for i, spec in enumerate(self.specs):
            key = self.keys[i]
            veh = self.registry.by_key.get(key) if key is not None else None
            row = self.rows[i]
            p = snap.p[row] if veh is not None else np.full(3, np.nan)
            state = {
                "sysid": int(spec.sysid),
                "mode": veh.mode if veh is not None else None,
                "armed": bool(snap.armed[row]) if veh is not None else None,
                "position_m": [round(float(x), 3) for x in p] if np.isfinite(p).all() else None,
                "phase": self.phase[i].value,
                "lost": bool(self.status[i] == Status.LOST),
            }
            self.end_states.append(state)
            where = state["position_m"] if state["position_m"] is not None else "unknown"
            self._say(
                f"end: vehicle {spec.sysid} {state['phase']}, mode {state['mode']}, "
                f"{'ARMED' if state['armed'] else 'disarmed'}, at {where}"
            )

    def _apply_vehicle_limits(self) -> None:
        """Cap the law to the tightest airframe limits the vehicles reported (before t = 0)."""
        if not self._limits:
            return
        tight = VehicleLimits()
        for values in self._limits.values():
            tight = tight.tightest(VehicleLimits(**{**asdict(VehicleLimits()), **values}))
        capped = self.law.within(tight)
        if capped == self.law:
            return
        changed = {
            k: (getattr(self.law, k), getattr(capped, k))
            for k in ("a_max", "brake_accel", "vz_max", "landing_speed")
            if getattr(self.law, k) != getattr(capped, k)
        }
        self._note(
            "law capped to the vehicles' own limits: "
            + ", ".join(f"{k} {a:g} -> {b:g}" for k, (a, b) in changed.items())
        )
        self.law = capped
        ranks = self.controller.rank
        self.controller = flock_controller(
            self.scenario, self.method, capped, self.options.fence_gain
        )
        self.controller.rank = ranks  # as reloaded in flight, if it was

    # ------------------------------------------------------------------ priorities
    def _reload_priorities(self) -> None:
        if self.priorities_path is None:
            self._note("SIGHUP: this scenario has no priority file to reload")
            return
        try:
            ranks = load_priorities(self.priorities_path)
            self.controller.set_ranks(ranks)
        except (ValueError, OSError) as exc:
            self._note(f"priority reload refused, keeping the old ranks: {exc}")
            return
        self._note(f"priorities reloaded from {self.priorities_path}")

    # ------------------------------------------------------------------ live view
    def _draw(self, now: float, p: NDArray, v: NDArray, battery: NDArray, snap: Any) -> None:
        from gcs.cli.live_view import VehicleRow

        if hasattr(self.view, "due") and not self.view.due():
            return
        rows = []
        total = np.array([max(s.real_distance_m, 1e-9) for s in self.specs])
        d_target = np.linalg.norm(p - self.target, axis=1)
        for i, s in enumerate(self.specs):
            key = self.keys[i]
            veh = self.registry.by_key.get(key) if key is not None else None
            rows.append(
                VehicleRow(
                    sysid=s.sysid,
                    mission=s.mission,
                    mode=veh.mode if veh else "-",
                    armed=bool(snap.armed[self.rows[i]]) if veh else False,
                    battery_pct=float(battery[i]),
                    priority_rank=int(self.controller.rank[i]),
                    yielding_to=self._yield_to[i] if self._flying else (),
                    distance_to_target_m=float(d_target[i]),
                    speed_mps=float(np.linalg.norm(v[i])),
                    link_quality_pct=100.0 * veh.link_quality if veh else float("nan"),
                    progress=float(1.0 - min(1.0, d_target[i] / total[i]))
                    if np.isfinite(d_target[i])
                    else 0.0,
                    status=self.phase[i].value,
                )
            )
        self.view.update(now - self._t_start if self._flying else 0.0, rows, self.late_ticks)

    # ------------------------------------------------------------------ result
    def _result(self) -> FlightResult:
        tick_ms = np.array(self._tick_ms)
        flight_ms = tick_ms[self._flight_tick0 : self._flight_tick0 + self._flight_ticks]
        flight = {
            "ticks": int(flight_ms.size),
            "late_ticks": self._flight_late,
            "tick_ms_p50": float(np.percentile(flight_ms, 50)) if flight_ms.size else None,
            "tick_ms_p99": float(np.percentile(flight_ms, 99)) if flight_ms.size else None,
            "tick_ms_max": float(flight_ms.max()) if flight_ms.size else None,
            "wall_s": self._flight_wall_s,
            "cpu_pct": 100.0 * self._flight_cpu_s / self._flight_wall_s
            if self._flight_wall_s
            else None,
            "setpoint_hz_per_vehicle": (
                self.setpoints_sent / self._active_vehicle_s if self._active_vehicle_s else None
            ),
        }
        link_stats = {str(ln.endpoint): ln.stats.as_dict() for ln in self.links}
        record = self._rec.record(
            self.scenario,
            self.method,
            self.controller.rank,
            self.law.arrival_radius,
            {
                "source": "mavlink",
                "control_hz": self.options.rate_hz,
                "ticks": self.ticks,
                "late_ticks": self.late_ticks,
                "tick_ms_p50": float(np.percentile(tick_ms, 50)) if tick_ms.size else None,
                "tick_ms_p99": float(np.percentile(tick_ms, 99)) if tick_ms.size else None,
                "flight_phase": flight,
                "lost": list(self._lost_ever),
                "fenced": list(self._fenced_ever),
                "stopped": self._stop_requested,
                "timed_out": self._timed_out,
                "end_states": list(self.end_states),
                "link_stats": link_stats,
                "options": asdict(self.options),
            },
        )
        return FlightResult(
            record=record,
            ticks=self.ticks,
            late_ticks=self.late_ticks,
            tick_ms=tick_ms,
            lost=list(self._lost_ever),
            fenced=list(self._fenced_ever),
            stopped=self._stop_requested,
            timed_out=self._timed_out,
            messages=list(self.messages),
            end_states=list(self.end_states),
            error=self.error,
        )
