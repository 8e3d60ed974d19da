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
import gc
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import LawConfig, Status
from gcs.link.session.px4_events import EventCatalog
from gcs.link.session.registry import Snapshot, VehicleKey
from gcs.link.session.station import GroundStation
from gcs.link.transport.link import TlogSink
from gcs.results.recorder import RunRecorder
from gcs.scenario.law import flock_controller, law_config
from gcs.scenario.loading import load_priorities
from gcs.scenario.model import Scenario, time_budget_s
from gcs.swarm.bringup import BringUp
from gcs.swarm.discovery import match_vehicles
from gcs.swarm.ending import Ending
from gcs.swarm.failsafe_ledger import FailsafeLedger
from gcs.swarm.flight_stages import EndCause, FlightStages, Stage, StageEvent
from gcs.swarm.frame import FlightFrame, FlightObserver, FlightView
from gcs.swarm.fusion import fuse_positions
from gcs.swarm.options import (
    LOCAL_AGREE_M,
    FlightError,
    FlightOptions,
    FlightResult,
    VehicleMissingError,
)
from gcs.swarm.outcome import Outcome
from gcs.swarm.position_targets import REST_LEAD_XY_M, REST_LEAD_Z_M, PositionTargets
from gcs.swarm.states import AIRBORNE, Event, FleetState, Phase
from gcs.swarm.ticks import Ticks
from gcs.swarm.velocity_trim import VelocityTrim
from swarm_base.clock import SimClock

#: HEARTBEAT.system_status from here up: the autopilot is in a failsafe
MAV_STATE_CRITICAL = 5
#: flight phases a view marks as a failsafe
FAILSAFE_PHASES = ("uncommanded", "fenced")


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
    event_catalog: EventCatalog | None = None,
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
        event_catalog=event_catalog,
    )


class SwarmFlight(BringUp, Ticks, Ending, Outcome):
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
        view: FlightView | None = None,
        observer: FlightObserver | None = None,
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
        self._init_state()
        self._age = np.zeros(self.n)
        if observer is not None:  # e.g. the web map: reads the flight between ticks
            observer.attach(self)

    def _init_state(self) -> None:
        """Per-vehicle and loop bookkeeping of one run (all of it starts empty)."""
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
        self.stages = FlightStages()  # the flight's own stage, stop request and end cause
        self._reload_requested = False
        self._pending_ranks: Mapping[str, int] | None = None
        self._t_start = 0.0
        self.last_command: Any = None  # the law's last Command (None when it did not run)
        self._background: set[asyncio.Task[Any]] = set()
        self._rec = RunRecorder(self.n)
        self.ticks = 0
        self.late_ticks = 0
        self._tick_ms: list[float] = []
        self._lost_ever: list[int] = []
        self._lost_at = np.full(self.n, np.nan)  # clock time of each vehicle's last LINK LOST
        self._lost_wait_said_for = math.nan  # the loss time the last wait line was for
        # silence is counted only while this loop listens: from the end of its own last stall
        self._listening_since = -math.inf
        self._last_tick_at: float | None = None
        self._stall_said_at = -math.inf
        self._stalls_unsaid = 0
        self._fenced_ever: list[int] = []
        self._flight_tick0 = 0
        self._flight_late0 = 0
        self._flight_wall0 = 0.0
        self._run_wall0 = 0.0
        self._flight_cpu0 = 0.0
        self._flight_wall_s = 0.0
        self._flight_cpu_s = 0.0
        self._flight_ticks = 0
        self._flight_late = 0
        self.setpoints_sent = 0
        self.paced_links = 0  # links read once a tick in flight (swarm_base.udp_reads)
        #: every velocity setpoint written to a link, all phases (to set against what the
        #: vehicles counted as received)
        self.setpoints_sent_total = 0
        self._active_vehicle_s = 0.0
        self._last_send_t: float | None = None
        self._stopping: list[int] = []  # vehicles being told to hold/land at a stop
        self._hold_start: dict[int, bool] = {}  # PX4 before OFFBOARD: zero-velocity stream
        #: per vehicle, its registry mode-change count when last seen flying in our mode
        self._mode_seen = np.full(self.n, -1, dtype=np.int64)
        self._p_last = np.full((self.n, 3), np.nan)
        self._v_last = np.zeros((self.n, 3))
        self._local_disagree = np.zeros(self.n, dtype=bool)
        self.trim = VelocityTrim(self.n)  # velocity-estimate bias per vehicle (set-point trim)
        self._trim_said = np.zeros(self.n, dtype=bool)
        self._trims_velocity = np.zeros(self.n, dtype=bool)  # from each autopilot's profile
        #: vehicles sent position + velocity setpoints while steered (options.setpoint and
        #: each autopilot's profile), and their position targets (gcs.swarm.position_targets)
        self._position_setpoints = np.zeros(self.n, dtype=bool)
        # a target's lead at rest (what holds a biased vehicle) scales with the scenario: at
        # most twice the collision distance sideways, once vertically
        self.targets = PositionTargets(
            self.n,
            rest_lead_xy_m=min(REST_LEAD_XY_M, 2.0 * self.law.filter_distance),
            rest_lead_z_m=min(REST_LEAD_Z_M, self.law.filter_distance),
            tau_s=self.law.tracking_tau_s,
        )
        #: the vehicles the law or placing steered this tick (the others get zero velocity)
        self.steered = np.zeros(self.n, dtype=bool)
        self._ground_z: dict[int, float] = {}
        self._climb_since: dict[int, float] = {}  # vehicle -> clock time it was armed
        self._closest = np.full(self.n, np.inf)  # nearest it has come to its start (placing)
        self._armed_by_us: set[int] = set()
        self._limits: dict[int, dict[str, float]] = {}  # what each vehicle's parameters allow
        self._failsafe_saved: dict[int, dict[str, tuple[float, int]]] = {}  # to restore
        #: the same on disk, for the next flight should this one die before restoring
        self.failsafe_ledger = FailsafeLedger()  # $SWARM_GCS_STATE_DIR or the XDG state dir
        self._ledger_said = False
        self.error: str | None = None  # why the run failed, if it did
        self._runaway: str | None = None  # why placing a vehicle was given up
        self.end_states: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ operator controls
    def request_stop(self, then: str | None = None) -> None:
        """Ctrl-C / SIGTERM: end the flight; every vehicle is told to hold (then land).

        ``then`` ("hold" | "land") overrides ``FlightOptions.on_stop`` for this stop, so the
        web map's hold-all and land-all take this same path."""
        if then is not None:
            self.options = replace(self.options, on_stop=then)  # validated by FlightOptions
        elif self.stages.stop_requested:  # Ctrl-C again: say what is going on, change nothing
            self.note(
                "already stopping: every vehicle is told to hold, then land, and the ground "
                f"station stays until they have disarmed (up to {self.options.disarm_wait_s:g} "
                "s); SIGKILL would leave them to their own ground-station-loss failsafes"
                if self.options.on_stop == "land"
                else "already stopping: every vehicle is told to hold (--on-stop hold)"
            )
        self.stages.stop_requested = True

    def request_priority_reload(self) -> None:
        """SIGHUP: re-read the priority file at the next tick."""
        self._reload_requested = True

    def set_ranks(self, ranks: Mapping[str, int]) -> None:
        """Replace the mission ranks in flight; applied at the start of the next tick."""
        self._pending_ranks = dict(ranks)

    def note(self, text: str) -> None:
        """Say ``text`` to the operator, and keep it in the result's messages."""
        self.messages.append(text)
        self._say(text)

    def _precise_state(
        self,
        now: float,
        snap: Snapshot,
        p_global: NDArray[np.float64],
        v_global: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Shared-frame state from local + home where it agrees with the global position
        (``fusion.fuse_positions``); each vehicle whose two disagree is said once."""
        p, v, gap = fuse_positions(now, snap, self.rows, p_global, v_global)
        # how old each position is at the tick: 0 where local data was carried forward to
        # it, else since the last GLOBAL_POSITION_INT (the separation filter allows for it)
        local = np.isfinite(gap) & (gap < LOCAL_AGREE_M)
        self._age = np.where(local, 0.0, np.maximum(0.0, now - snap.position_time[self.rows]))
        for i in np.flatnonzero(np.isfinite(gap) & (gap >= LOCAL_AGREE_M) & ~self._local_disagree):
            self._local_disagree[i] = True
            self.note(
                f"vehicle {self.specs[i].sysid}: LOCAL_POSITION_NED + home is {gap[i]:.2f} m from "
                "GLOBAL_POSITION_INT; using the global position"
            )
        return p, v

    # ------------------------------------------------------------------ entry point
    async def run(self) -> FlightResult:
        """Discover, bring up, fly, stop. Raises ``VehicleMissingError`` when a vehicle never
        shows up (nothing was armed then); any later failure lands every vehicle and is in the
        result's ``error``."""
        installed = self._install_signals()
        ticker: asyncio.Task[None] | None = None
        self._run_wall0 = time.monotonic()
        try:
            await self._discover()
            self.stages.advance(StageEvent.FOUND)
            gc.freeze()  # see _begin_flight
            ticker = asyncio.create_task(self._tick_loop(), name="swarm-ticks")
            try:
                await self._bring_up_all()
                if not self.stages.stop_requested:
                    self._apply_vehicle_limits()
                    self._begin_flight()
                    await self._wait_flight_end()
                else:
                    self.stages.advance(StageEvent.STOP, EndCause.OPERATOR)
            except Exception as exc:
                # no exit path leaves a vehicle flying on: hold, land, wait for the disarm;
                # the run still ends with its record and end states (the error in it)
                if self.stages.stage is not Stage.STOPPING:
                    self.stages.advance(StageEvent.STOP, EndCause.ABORTED)
                where = "flight" if self.stages.started else "bring-up"
                internal = not isinstance(exc, FlightError)
                kind = f"internal error {type(exc).__name__}: " if internal else ""
                self.error = f"{where} failed: {kind}{exc}"
                self.note(f"{self.error}; every armed vehicle holds, then lands")
                await self._finish()
                return self._result()
            await self._finish()
        finally:
            self.station.pace_reads(0.0)
            if not self.stages.ended:
                self.stages.advance(StageEvent.DONE)
            if ticker is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await ticker
            for task in list(self._background):
                task.cancel()
            self._remove_signals(installed)
            gc.unfreeze()  # what the flight held may be collected again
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
        """Fill ``keys`` for vehicles seen so far; returns indices still missing."""
        missing = match_vehicles(self.specs, self.keys, self.registry.by_key, len(self.links))
        for i, key in enumerate(self.keys):
            if key is not None:
                self.rows[i] = self.registry.by_key[key].index
        return missing

    async def _discover(self) -> None:
        deadline = self.clock.now() + self.options.discovery_timeout_s
        if self.view is not None:
            self.view.message(f"waiting for {self.n} vehicles")
        while True:
            missing = self._match()
            if not missing:
                self._trims_velocity[:] = [
                    self._profile(i).tracks_velocity_estimate for i in range(self.n)
                ]
                kind = self.options.setpoint
                self._position_setpoints[:] = [
                    (self._profile(i).default_setpoint if kind == "auto" else kind)
                    == "position-velocity"
                    for i in range(self.n)
                ]
                return
            if self.stages.stop_requested:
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

    # ------------------------------------------------------------------ flight
    def _begin_flight(self) -> None:
        # the objects alive now (vehicles, links, the scenario, pymavlink's classes) go out
        # of the collector's reach until the run ends: a full collection of a 1000-vehicle
        # flight's objects took 55-109 ms, a late control tick each time it ran
        gc.freeze()
        self._t_start = self.clock.now()
        self.stages.advance(StageEvent.GO)
        self._flight_tick0 = len(self._tick_ms)
        self._flight_late0 = self.late_ticks
        self._flight_wall0 = time.monotonic()
        self._flight_cpu0 = time.process_time()
        self.setpoints_sent = 0
        # each link is read once a tick, at its start, in one batch (swarm_base.udp_reads):
        # ~5x fewer reads than as data comes, with every position dated when it arrived
        self.paced_links = self.station.pace_reads(1.0 / self.options.rate_hz)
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
            if self.stages.stop_requested:
                self.stages.advance(StageEvent.STOP, EndCause.OPERATOR)
                return
            if not (self.status == Status.ACTIVE).any() and not self._may_come_back():
                self.stages.advance(StageEvent.STOP, EndCause.COMPLETED)
                return
            if self.clock.now() - self._t_start > limit:
                self.stages.advance(StageEvent.STOP, EndCause.TIMED_OUT)
                self.note(f"flight timed out after {limit:.0f} s; holding the swarm")
                return
            await self.clock.sleep(1.0 / self.options.rate_hz)

    def _may_come_back(self) -> bool:
        """Nobody is flown any more, but a vehicle lost in the air may still come back (a
        radio unplugged for a few seconds): the flight goes on for ``lost_wait_s`` after the
        last loss, so that one is taken back (flown on, or landed) rather than left armed
        with nobody to command it. One being taken back right now is waited for too."""
        if self.state.where(Phase.REACQUIRING):
            return True
        lost = [i for i in self.state.where(Phase.LOST) if self.state.before_lost[i] in AIRBORNE]
        if not lost:
            return False
        wait = self.options.lost_wait_s
        latest = float(np.nanmax(self._lost_at[lost]))
        if self.clock.now() - latest >= wait:
            return False
        if latest != self._lost_wait_said_for:  # said once per loss, not once per flight
            self._lost_wait_said_for = latest
            self.note(
                f"no vehicle left to fly, but {', '.join(str(self.specs[i].sysid) for i in lost)}"
                f" lost in the air: waiting up to {wait:g} s for their links"
            )
        return True

    # ------------------------------------------------------------------ priorities
    def _reload_priorities(self) -> None:
        if self.priorities_path is None:
            self.note("SIGHUP: this scenario has no priority file to reload")
            return
        try:
            ranks = load_priorities(self.priorities_path)
            self.controller.set_ranks(ranks)
        except (ValueError, OSError) as exc:
            self.note(f"priority reload refused, keeping the old ranks: {exc}")
            return
        self.note(f"priorities reloaded from {self.priorities_path}")

    # ------------------------------------------------------------------ what views see
    @property
    def stopping(self) -> bool:
        """The flight is ending (or over): controls that start things are refused."""
        return self.stages.stop_requested or self.stages.stage in (Stage.STOPPING, Stage.ENDED)

    def track(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        return self._rec.track(i)

    def frame(self) -> FlightFrame:
        """The whole swarm now, for the views (``gcs.swarm.frame``)."""
        n, registry = self.n, self.registry
        mode, link, battery = ["-"] * n, np.full(n, np.nan), np.full(n, np.nan)
        armed, failsafe = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for i, key in enumerate(self.keys):
            veh = registry.by_key.get(key) if key is not None else None
            if veh is None:
                continue
            mode[i] = veh.mode or "-"
            link[i] = 100.0 * veh.link_quality
            battery[i] = registry.battery(veh)
            armed[i] = registry.armed(veh)
            failsafe[i] = veh.system_status >= MAV_STATE_CRITICAL
        phase = [ph.value for ph in self.phase]
        failsafe |= np.array([ph in FAILSAFE_PHASES for ph in phase], dtype=bool)
        cmd = self.last_command if self.stages.started else None
        rank = self.controller.rank
        order = np.empty(n, dtype=np.int64)
        ranked = cmd.priority_order if cmd is not None else np.argsort(rank, kind="stable")
        order[np.asarray(ranked, dtype=np.intp)] = np.arange(n)
        total = np.array([max(s.real_distance_m, 1e-9) for s in self.specs])
        d_target = np.linalg.norm(self._p_last - self.target, axis=1)
        progress = np.where(np.isfinite(d_target), 1.0 - np.minimum(1.0, d_target / total), 0.0)
        return FlightFrame(
            t=self.clock.now() - self._t_start if self.stages.started else 0.0,
            p=self._p_last,
            v=self._v_last,
            phase=phase,
            mode=mode,
            battery=battery,
            link_pct=link,
            armed=armed,
            order=order,
            yields=cmd.yield_pairs if cmd is not None else np.zeros((0, 2), dtype=np.intp),
            filter_active=None if cmd is None else cmd.diag.get("filter_active"),
            hard=None if cmd is None else cmd.hard,
            failsafe=failsafe,
            lost=np.array([ph == "lost" for ph in phase], dtype=bool),
            late_ticks=self.late_ticks,
            method=self.method,
            flying=self.stages.started,
            sysid=[s.sysid for s in self.specs],
            mission=[s.mission for s in self.specs],
            rank=rank.tolist(),
            distance_to_target_m=d_target,
            progress=progress,
        )
