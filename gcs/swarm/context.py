"""The state the parts of one swarm flight share, declared in one place.

Why: a flight is several parts (bring-up, the control loop, the ending, its vehicle commands)
that read and write one picture of the swarm: who each vehicle is, its phase, its setpoint,
what was said. Here that picture is one object the parts are given, with the few helpers all of
them use; a part's own bookkeeping stays in the part. No I/O of its own: it holds the station.
"""

from __future__ import annotations

import asyncio
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import LawConfig
from gcs.control.fence import clamp_to_fence
from gcs.link.protocol.modes import Flavour
from gcs.link.session.autopilots import AutopilotProfile, profile
from gcs.link.session.registry import Vehicle, VehicleKey
from gcs.link.session.station import GroundStation
from gcs.link.transport.link import Link
from gcs.results.recorder import RunRecorder
from gcs.scenario.law import flock_controller, law_config
from gcs.scenario.model import Scenario
from gcs.swarm.failsafe_ledger import FailsafeLedger
from gcs.swarm.flight_stages import FlightStages
from gcs.swarm.frame import FlightFrame, FlightView
from gcs.swarm.options import (
    FlightOptions,
)
from gcs.swarm.position_targets import (
    REST_LEAD_XY_M,
    REST_LEAD_Z_M,
    PositionTargets,
)
from gcs.swarm.stall_rule import StallRule
from gcs.swarm.states import Event, FleetState, Phase
from gcs.swarm.velocity_trim import VelocityTrim

#: How far back (sim seconds) a vehicle's warnings are quoted when it leaves our mode: a
#: failsafe says why a moment before it switches (PX4: "Failsafe activated")
SAID_BEFORE_MODE_CHANGE_S = 5.0
#: HEARTBEAT.system_status from here up: the autopilot is in a failsafe
MAV_STATE_CRITICAL = 5
#: flight phases a view marks as a failsafe
FAILSAFE_PHASES = ("uncommanded", "fenced")


def say_to_stderr(text: str) -> None:
    """Loud operator messages go to stderr, so ``--json`` stdout stays clean."""
    print(f"gcs: {text}", file=sys.stderr, flush=True)


class FlightContext:
    """One flight's shared state: the scenario, the station, per-vehicle arrays and phases."""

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
        say: Callable[[str], None] = say_to_stderr,
    ) -> None:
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
        self.say = say
        self.specs = list(scenario.vehicles)
        self.n = len(self.specs)
        self.law_given = law is not None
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
        self._init_vehicles()
        self._init_figures()
        self._init_handover()

    def _init_vehicles(self) -> None:
        """Who each vehicle is, its phase and setpoint, and what the flight said and recorded."""
        self.keys: list[VehicleKey | None] = [None] * self.n
        #: the registry row of each scenario vehicle
        self.rows: NDArray[np.intp] = np.zeros(self.n, dtype=np.intp)
        self.state = FleetState(self.n)
        # views of the state machine (its list and array, changed only through _fire)
        self.phase = self.state.phase
        self.status = self.state.status
        self.v_sp = np.zeros((self.n, 3))  # ENU setpoint sent this tick
        self.send_mask = np.zeros(self.n, dtype=bool)
        self.start = np.array([s.start for s in self.specs], dtype=float)
        self.target = np.array([s.target for s in self.specs], dtype=float)
        self.messages: list[str] = []
        #: the loop's own stalls and the link-loss rule they feed
        self.stall_rule = StallRule(
            self.options.heartbeat_timeout_s, self.options.rate_hz, self.note
        )
        self.stages = FlightStages()  # the flight's own stage, stop request and end cause
        self.reload_requested = False
        self.pending_ranks: Mapping[str, int] | None = None
        self.t_start = 0.0
        self.last_command: Any = None  # the law's last Command (None when it did not run)
        self.background: set[asyncio.Task[Any]] = set()
        self.recorder = RunRecorder(self.n)

    def _init_figures(self) -> None:
        """The loop's own figures: ticks, their times, what was sent, losses and breaches."""
        self.ticks = 0
        self.late_ticks = 0
        self.tick_ms: list[float] = []
        self.lost_ever: list[int] = []
        self.lost_at = np.full(self.n, np.nan)  # clock time of each vehicle's last LINK LOST
        self.lost_wait_said_for = math.nan  # the loss time the last wait line was for
        self.fenced_ever: list[int] = []
        self.flight_tick0 = 0
        self.flight_late0 = 0
        self.flight_wall0 = 0.0
        self.run_wall0 = 0.0
        self.flight_cpu0 = 0.0
        self.flight_wall_s = 0.0
        self.flight_cpu_s = 0.0
        self.flight_ticks = 0
        self.flight_late = 0
        self.setpoints_sent = 0
        self.paced_links = 0  # links read once a tick in flight (swarm_base.udp_reads)
        #: every velocity setpoint written to a link, all phases (to set against what the
        #: vehicles counted as received)
        self.setpoints_sent_total = 0
        self.active_vehicle_s = 0.0
        self.last_send_t: float | None = None

    def _init_handover(self) -> None:
        """Per-vehicle bring-up, tracking and ending state (placing, limits, failsafes)."""
        self.stopping_vehicles: list[int] = []  # being told to hold/land at a stop
        self.hold_start: dict[int, bool] = {}  # PX4 before OFFBOARD: zero-velocity stream
        #: per vehicle, its registry mode-change count when last seen flying in our mode
        self.mode_seen: NDArray[np.int64] = np.full(self.n, -1, dtype=np.int64)
        self.p_last: NDArray[np.float64] = np.full((self.n, 3), np.nan)
        self.v_last: NDArray[np.float64] = np.zeros((self.n, 3))
        self.local_disagree = np.zeros(self.n, dtype=bool)
        self.trim = VelocityTrim(self.n)  # velocity-estimate bias per vehicle (set-point trim)
        self.trim_said = np.zeros(self.n, dtype=bool)
        self.trims_velocity = np.zeros(self.n, dtype=bool)  # from each autopilot's profile
        #: vehicles sent position + velocity setpoints while steered (options.setpoint and
        #: each autopilot's profile), and their position targets (gcs.swarm.position_targets)
        self.position_setpoints = np.zeros(self.n, dtype=bool)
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
        self.ground_z: dict[int, float] = {}
        self.climb_since: dict[int, float] = {}  # vehicle -> clock time it was armed
        self.closest = np.full(self.n, np.inf)  # nearest it has come to its start (placing)
        self.armed_by_us: set[int] = set()
        self.limits: dict[int, dict[str, float]] = {}  # what each vehicle's parameters allow
        self.failsafe_saved: dict[int, dict[str, tuple[float, int]]] = {}  # to restore
        #: the same on disk, for the next flight should this one die before restoring
        self.failsafe_ledger = FailsafeLedger()  # $SWARM_GCS_STATE_DIR or the XDG state dir
        self.ledger_said = False
        self.error: str | None = None  # why the run failed, if it did
        self.runaway: str | None = None  # why placing a vehicle was given up
        self.end_states: list[dict[str, Any]] = []
        self.age: NDArray[np.float64] = np.zeros(self.n)

    def note(self, text: str) -> None:
        """Say ``text`` to the operator, and keep it in the result's messages."""
        self.messages.append(text)
        self.say(text)

    def key(self, i: int) -> VehicleKey:
        key = self.keys[i]
        assert key is not None
        return key

    def link_of(self, i: int) -> tuple[Link, VehicleKey]:
        key = self.keys[i]
        assert key is not None
        return self.links[key[0]], key

    def flavour(self, i: int) -> Flavour:
        key = self.keys[i]
        assert key is not None
        return self.registry.by_key[key].flavour

    def profile(self, i: int) -> AutopilotProfile:
        return profile(self.flavour(i))

    def spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self.background.add(task)
        task.add_done_callback(self.background.discard)

    def position(self, i: int) -> NDArray[np.float64]:
        """Latest shared-frame position (as the last tick saw it, else from the registry)."""
        if np.isfinite(self.p_last[i]).all():
            p: NDArray[np.float64] = self.p_last[i].copy()
            return p
        return self.registry.position(self.registry.vehicles[self.rows[i]])

    def velocity(self, i: int) -> NDArray[np.float64]:
        if np.isfinite(self.p_last[i]).all():
            last: NDArray[np.float64] = self.v_last[i].copy()
            return last
        v = self.registry.velocity(self.registry.vehicles[self.rows[i]])
        known: NDArray[np.float64] = np.where(np.isfinite(v), v, 0.0)
        return known

    def said_lately(self, veh: Vehicle) -> str:
        """The vehicle's own warnings of the last moments, quoted ("" when none)."""
        return veh.said_since(self.clock.now() - SAID_BEFORE_MODE_CHANGE_S)

    def mode_changed_since_ours(self, *phases: Phase) -> NDArray[np.intp]:
        """The vehicles in ``phases`` whose confirmed mode changed since they were last found
        in our mode (``_mode_seen``; all of them before that): the only ones whose mode needs
        a look this tick, so a swarm that keeps its modes costs one array comparison."""
        idx = self.state.among(*phases)
        changed: NDArray[np.intp] = idx[
            self.registry.mode_changes(self.rows[idx]) != self.mode_seen[idx]
        ]
        return changed

    def clamp_to_fence(
        self, p: NDArray[np.float64], v_cmd: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        fence = self.scenario.geofence
        if fence is None:
            return v_cmd
        return clamp_to_fence(p, v_cmd, fence.min_xyz, fence.max_xyz, self.options.fence_gain)

    def mark_touchdowns(self, armed: NDArray[np.bool_]) -> None:
        """A landing vehicle is LANDED once its autopilot disarmed it (landed and idle)."""
        for i in np.flatnonzero(~armed):
            # (a flying one is named by the caller; a waiting one was never armed)
            if self.phase[i] not in (Phase.FLYING, Phase.WAITING):
                self.state.fire(int(i), Event.DISARMED)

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
        d_target = np.linalg.norm(self.p_last - self.target, axis=1)
        progress = np.where(np.isfinite(d_target), 1.0 - np.minimum(1.0, d_target / total), 0.0)
        return FlightFrame(
            t=self.clock.now() - self.t_start if self.stages.started else 0.0,
            p=self.p_last,
            v=self.v_last,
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
