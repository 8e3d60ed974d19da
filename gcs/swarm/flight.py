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
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs.control import LawConfig, Status
from gcs.link.session.px4_events import EventCatalog
from gcs.link.session.station import GroundStation
from gcs.link.transport.link import TlogSink
from gcs.scenario.model import Scenario, time_budget_s
from gcs.swarm.bringup import BringUp
from gcs.swarm.commands import VehicleCommands
from gcs.swarm.context import FlightContext, say_to_stderr
from gcs.swarm.discovery import match_vehicles
from gcs.swarm.ending import Ending
from gcs.swarm.flight_stages import EndCause, Stage, StageEvent
from gcs.swarm.frame import FlightFrame, FlightObserver, FlightView
from gcs.swarm.options import FlightError, FlightOptions, FlightResult, VehicleMissingError
from gcs.swarm.outcome import Outcome
from gcs.swarm.states import AIRBORNE, Event, Phase
from gcs.swarm.ticks import ControlLoop
from swarm_base.clock import SimClock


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


class SwarmFlight:
    """Fly one scenario with one method over already opened links.

    The composition root of a flight: one ``FlightContext`` (the shared state) and the parts
    that work on it, ``BringUp``, ``ControlLoop``, ``Ending`` and ``Outcome``, all commanding
    vehicles through one ``VehicleCommands``; the flight's own stage is ``ctx.stages``."""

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
        say: Callable[[str], None] = say_to_stderr,
    ) -> None:
        if not station.links:
            raise ValueError("SwarmFlight needs a ground station with at least one link")
        self.ctx = ctx = FlightContext(
            scenario,
            method,
            station,
            options=options,
            law=law,
            priorities_path=priorities_path,
            view=view,
            say=say,
        )
        self.commands = VehicleCommands(ctx)
        self.bringup = BringUp(ctx, self.commands)
        self.loop = ControlLoop(ctx, self.commands, self.bringup)
        self.ending = Ending(ctx, self.commands)
        self.outcome = Outcome(ctx)
        # what an observer (the web map) reads: ``ObservedFlight``
        self.scenario, self.method, self.law = scenario, method, ctx.law
        if observer is not None:  # e.g. the web map: reads the flight between ticks
            observer.attach(self)

    def note(self, text: str) -> None:
        """Say ``text`` to the operator, and keep it in the result's messages."""
        self.ctx.note(text)

    def frame(self) -> FlightFrame:
        """The whole swarm now, for the views (``gcs.swarm.frame``)."""
        return self.ctx.frame()

    def request_stop(self, then: str | None = None) -> None:
        """Ctrl-C / SIGTERM: end the flight; every vehicle is told to hold (then land).

        ``then`` ("hold" | "land") overrides ``FlightOptions.on_stop`` for this stop, so the
        web map's hold-all and land-all take this same path."""
        if then is not None:
            self.ctx.options = replace(self.ctx.options, on_stop=then)  # validated by FlightOptions
        elif self.ctx.stages.stop_requested:  # Ctrl-C again: say what is going on, change nothing
            self.note(
                "already stopping: every vehicle is told to hold, then land, and the ground "
                f"station stays until they have disarmed (up to {self.ctx.options.disarm_wait_s:g} "
                "s); SIGKILL would leave them to their own ground-station-loss failsafes"
                if self.ctx.options.on_stop == "land"
                else "already stopping: every vehicle is told to hold (--on-stop hold)"
            )
        self.ctx.stages.stop_requested = True

    def request_priority_reload(self) -> None:
        """SIGHUP: re-read the priority file at the next tick."""
        self.ctx.reload_requested = True

    def set_ranks(self, ranks: Mapping[str, int]) -> None:
        """Replace the mission ranks in flight; applied at the start of the next tick."""
        self.ctx.pending_ranks = dict(ranks)

    async def run(self) -> FlightResult:
        """Discover, bring up, fly, stop. Raises ``VehicleMissingError`` when a vehicle never
        shows up (nothing was armed then); any later failure lands every vehicle and is in the
        result's ``error``."""
        installed = self._install_signals()
        ticker: asyncio.Task[None] | None = None
        self.ctx.run_wall0 = time.monotonic()
        try:
            await self._discover()
            self.ctx.stages.advance(StageEvent.FOUND)
            gc.freeze()  # see _begin_flight
            ticker = asyncio.create_task(self.loop.run(), name="swarm-ticks")
            try:
                await self.bringup.run()
                if not self.ctx.stages.stop_requested:
                    self.bringup.apply_vehicle_limits()
                    self._begin_flight()
                    await self._wait_flight_end()
                else:
                    self.ctx.stages.advance(StageEvent.STOP, EndCause.OPERATOR)
            except Exception as exc:
                # no exit path leaves a vehicle flying on: hold, land, wait for the disarm;
                # the run still ends with its record and end states (the error in it)
                if self.ctx.stages.stage is not Stage.STOPPING:
                    self.ctx.stages.advance(StageEvent.STOP, EndCause.ABORTED)
                where = "flight" if self.ctx.stages.started else "bring-up"
                internal = not isinstance(exc, FlightError)
                kind = f"internal error {type(exc).__name__}: " if internal else ""
                self.ctx.error = f"{where} failed: {kind}{exc}"
                self.note(f"{self.ctx.error}; every armed vehicle holds, then lands")
                await self.ending.finish()
                return self.outcome.result()
            await self.ending.finish()
        finally:
            self.ctx.station.pace_reads(0.0)
            if not self.ctx.stages.ended:
                self.ctx.stages.advance(StageEvent.DONE)
            if ticker is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await ticker
            for task in list(self.ctx.background):
                task.cancel()
            self._remove_signals(installed)
            gc.unfreeze()  # what the flight held may be collected again
        return self.outcome.result()

    def _install_signals(self) -> list[int]:
        if (
            not self.ctx.options.handle_signals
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

    def _match(self) -> list[int]:
        """Fill ``keys`` for vehicles seen so far; returns indices still missing."""
        missing = match_vehicles(
            self.ctx.specs, self.ctx.keys, self.ctx.registry.by_key, len(self.ctx.links)
        )
        for i, key in enumerate(self.ctx.keys):
            if key is not None:
                self.ctx.rows[i] = self.ctx.registry.by_key[key].index
        return missing

    async def _discover(self) -> None:
        deadline = self.ctx.clock.now() + self.ctx.options.discovery_timeout_s
        if self.ctx.view is not None:
            self.ctx.view.message(f"waiting for {self.ctx.n} vehicles")
        while True:
            missing = self._match()
            if not missing:
                self.ctx.trims_velocity[:] = [
                    self.ctx.profile(i).tracks_velocity_estimate for i in range(self.ctx.n)
                ]
                kind = self.ctx.options.setpoint
                self.ctx.position_setpoints[:] = [
                    (self.ctx.profile(i).default_setpoint if kind == "auto" else kind)
                    == "position-velocity"
                    for i in range(self.ctx.n)
                ]
                return
            if self.ctx.stages.stop_requested:
                raise FlightError("stopped by the operator before every vehicle was found")
            if self.ctx.clock.now() > deadline:
                names = ", ".join(
                    f"{self.ctx.specs[i].sysid} ({self.ctx.specs[i].mission})" for i in missing[:8]
                )
                more = f" and {len(missing) - 8} more" if len(missing) > 8 else ""
                where = ", ".join(str(ln.endpoint) for ln in self.ctx.links)
                raise VehicleMissingError(
                    f"scenario vehicle(s) {names}{more} sent no HEARTBEAT within "
                    f"{self.ctx.options.discovery_timeout_s:g} s on {where}"
                    + "".join(f"; {why}" for ln in self.ctx.links for why in ln.signing_trouble())
                )
            await self.ctx.clock.sleep(0.1)

    def _begin_flight(self) -> None:
        # the objects alive now (vehicles, links, the scenario, pymavlink's classes) go out
        # of the collector's reach until the run ends: a full collection of a 1000-vehicle
        # flight's objects took 55-109 ms, a late control tick each time it ran
        gc.freeze()
        self.ctx.t_start = self.ctx.clock.now()
        self.ctx.stages.advance(StageEvent.GO)
        self.ctx.flight_tick0 = len(self.ctx.tick_ms)
        self.ctx.flight_late0 = self.ctx.late_ticks
        self.ctx.flight_wall0 = time.monotonic()
        self.ctx.flight_cpu0 = time.process_time()
        self.ctx.setpoints_sent = 0
        # each link is read once a tick, at its start, in one batch (swarm_base.udp_reads):
        # ~5x fewer reads than as data comes, with every position dated when it arrived
        self.ctx.paced_links = self.ctx.station.pace_reads(1.0 / self.ctx.options.rate_hz)
        self.ctx.state.fire_all(Event.GO)
        self.ctx.say(f"all {self.ctx.n} vehicles on their start points: flying {self.ctx.method}")
        if self.ctx.view is not None:
            self.ctx.view.message("flying")

    def _flight_limit(self) -> float:
        if self.ctx.options.flight_timeout_s is not None:
            return self.ctx.options.flight_timeout_s
        return time_budget_s(self.ctx.scenario)

    async def _wait_flight_end(self) -> None:
        limit = self._flight_limit()
        while True:
            if self.ctx.stages.stop_requested:
                self.ctx.stages.advance(StageEvent.STOP, EndCause.OPERATOR)
                return
            if not (self.ctx.status == Status.ACTIVE).any() and not self._may_come_back():
                self.ctx.stages.advance(StageEvent.STOP, EndCause.COMPLETED)
                return
            if self.ctx.clock.now() - self.ctx.t_start > limit:
                self.ctx.stages.advance(StageEvent.STOP, EndCause.TIMED_OUT)
                self.note(f"flight timed out after {limit:.0f} s; holding the swarm")
                return
            await self.ctx.clock.sleep(1.0 / self.ctx.options.rate_hz)

    def _may_come_back(self) -> bool:
        """Nobody is flown any more, but a vehicle lost in the air may still come back (a
        radio unplugged for a few seconds): the flight goes on for ``lost_wait_s`` after the
        last loss, so that one is taken back (flown on, or landed) rather than left armed
        with nobody to command it. One being taken back right now is waited for too."""
        if self.ctx.state.where(Phase.REACQUIRING):
            return True
        lost = [
            i for i in self.ctx.state.where(Phase.LOST) if self.ctx.state.before_lost[i] in AIRBORNE
        ]
        if not lost:
            return False
        wait = self.ctx.options.lost_wait_s
        latest = float(np.nanmax(self.ctx.lost_at[lost]))
        if self.ctx.clock.now() - latest >= wait:
            return False
        if latest != self.ctx.lost_wait_said_for:  # said once per loss, not once per flight
            self.ctx.lost_wait_said_for = latest
            self.note(
                "no vehicle left to fly, but "
                f"{', '.join(str(self.ctx.specs[i].sysid) for i in lost)}"
                f" lost in the air: waiting up to {wait:g} s for their links"
            )
        return True

    @property
    def stopping(self) -> bool:
        """The flight is ending (or over): controls that start things are refused."""
        return self.ctx.stages.stop_requested or self.ctx.stages.stage in (
            Stage.STOPPING,
            Stage.ENDED,
        )

    def track(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        return self.ctx.recorder.track(i)
