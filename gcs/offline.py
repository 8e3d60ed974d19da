"""Offline lockstep simulator: the same controller and vehicle model as a MAVLink run, no sockets.

The control law runs at ``control_hz`` on the true state of a ``swarm_base.dynamics.Fleet``
stepped at ``physics_hz``; samples are recorded at the control rate into a ``RunRecord``, so the
metrics of an offline run and of a telemetry log come from the same code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.control import FlockController, LawConfig, Status
from gcs.offline_telemetry import LinkModel, Telemetry
from gcs.results.metrics import RunRecord
from gcs.results.recorder import RunRecorder
from gcs.scenario.law import arrival_points_of, flock_controller, law_config
from gcs.scenario.model import MAX_RUN_S, Scenario, time_budget_s
from swarm_base.dynamics import Fleet, VehicleModel


@dataclass(frozen=True)
class SimEvent:
    """Something that happens to the swarm at sim time ``t`` (seconds).

    ``battery_pct`` sets vehicle ``sysid``'s battery (a fault or a swap), ``ranks`` replaces the
    mission -> rank table (a reloaded priority file), ``lost`` freezes vehicle ``sysid`` in a
    hover that no longer takes commands (an obstacle everyone must avoid).
    """

    t: float
    sysid: int | None = None
    battery_pct: float | None = None
    ranks: Mapping[str, int] | None = None
    lost: bool = False


# Recorded samples: each holds positions, velocities and batteries of every vehicle, so this
# bounds memory at about MAX_SAMPLES x vehicles x 64 bytes even at a high control rate.
MAX_SAMPLES = 120_000


def fly_lockstep(
    ctrl: FlockController,
    fleet: Fleet,
    telemetry: Telemetry,
    rec: RunRecorder,
    run_of: NDArray[np.intp],
    limit: NDArray[np.float64],
    dt: float,
    n_sub: int,
    before_tick: Callable[[float, NDArray[np.int64]], None] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The one lockstep loop (``simulate`` flies one run, ``gcs.evaluate.batch`` many at
    once): each tick records the state, then the law steps on what ``telemetry`` shows and
    the physics follows for ``n_sub`` sub-steps. Run ``r`` (its vehicles: ``run_of == r``)
    ends when none of them is flown any more, or timed out at ``limit[r]`` seconds or
    ``MAX_SAMPLES``; its drones then hold still as obstacles while the others fly on.
    ``before_tick(t, status)`` may change batteries, ranks or statuses first (scripted
    events). Returns each run's last sample index and whether it timed out."""
    count = len(limit)
    status = np.full(fleet.n, int(Status.ACTIVE), dtype=np.int64)
    done = np.zeros(count, dtype=bool)
    timed_out = np.zeros(count, dtype=bool)
    end_k = np.zeros(count, dtype=np.int64)
    k = 0
    while True:
        t = k * dt
        if before_tick is not None:
            before_tick(t, status)
        landed_now = ctrl.route.arrived & fleet.on_ground & (status == Status.ACTIVE)
        fleet.motors_on[landed_now] = False
        status[landed_now] = Status.LANDED
        rec.sample(t, fleet.p, fleet.v, fleet.battery)
        flying = np.bincount(run_of, status == Status.ACTIVE, count) > 0
        over = ~done & flying & ((t >= limit) | (len(rec) >= MAX_SAMPLES))
        ends = ~done & (~flying | over)
        timed_out |= over
        end_k[ends] = k
        done |= ends
        if done.all():
            rec.yields(None, None)
            return end_k, timed_out
        # a finished run's drones hold still, out of everyone's way (its record is cut here)
        status[done[run_of] & (status == Status.ACTIVE)] = Status.LOST
        seen, v_seen, age = telemetry.observe(fleet.p, fleet.v)
        cmd = ctrl.step(t, dt, seen, v_seen, fleet.battery.copy(), status, age)
        rec.yields(cmd.yielding & ~done[run_of], cmd.yield_pairs)
        fleet.set_velocity(np.where(cmd.commanded[:, None], cmd.v_cmd, 0.0))
        for _ in range(n_sub):
            fleet.step(dt / n_sub)
        k += 1


def simulate(
    scenario: Scenario,
    method: str,
    *,
    cfg: LawConfig | None = None,
    seed: int = 0,
    control_hz: float = 20.0,
    physics_hz: float = 200.0,
    timeout_s: float | None = None,
    events: Sequence[SimEvent] | None = None,
    noise_m: float = 0.0,
    model: VehicleModel | None = None,
    latency_ticks: int = 0,
    loss_p: float = 0.0,
) -> RunRecord:
    """Fly ``scenario`` with ``method`` until every drone has landed on its target or timeout.

    Drones start airborne at their start points with motors on; after arrival the controller
    descends them and the motors stop on ground contact. ``noise_m`` adds Gaussian position
    noise (seeded by ``seed``) to what the controller sees; 0 gives an exactly repeatable run.
    ``latency_ticks`` delays what it sees by whole control ticks and ``loss_p`` drops samples
    (the last one is kept), both with their age passed to the law (``gcs.offline_telemetry``).
    Without ``cfg`` the defaults plus the scenario's ``[law]`` overrides are used. The run
    stops (``timed_out``) at the timeout, ``MAX_RUN_S`` or ``MAX_SAMPLES``, whichever is first.
    """
    _check_rates(control_hz, physics_hz, timeout_s)
    if cfg is None:
        cfg = law_config(scenario)
    specs = scenario.vehicles
    n = len(specs)
    rng = np.random.default_rng(seed)
    link = LinkModel(noise_m, latency_ticks, loss_p)
    ctrl = flock_controller(scenario, method, cfg)
    fleet = Fleet(
        np.array([s.start for s in specs]),
        battery_pct=np.array([s.battery_pct for s in specs]),
        model=model,
    )
    fleet.motors_on[:] = True
    apply_events = _scripted_events(events or [], scenario, fleet, ctrl)

    dt = 1.0 / control_hz
    telemetry = Telemetry(link, dt, [(slice(0, n), rng)])
    n_sub = max(1, round(physics_hz / control_hz))
    limit = min(MAX_RUN_S, time_budget_s(scenario) if timeout_s is None else float(timeout_s))

    rec = RunRecorder(n)
    _, over = fly_lockstep(
        ctrl, fleet, telemetry, rec, np.zeros(n, dtype=np.intp), np.array([limit]), dt, n_sub,
        before_tick=apply_events,
    )  # fmt: skip
    timed_out = bool(over[0])
    return rec.record(
        scenario,
        method,
        ctrl.rank,
        cfg.arrival_radius,
        {
            "control_hz": control_hz,
            "physics_hz": physics_hz,
            "seed": seed,
            "timed_out": timed_out,
            "law": asdict(cfg),
        },
        arrival_points_of(scenario, cfg),
    )


def _check_rates(control_hz: float, physics_hz: float, timeout_s: float | None) -> None:
    if not (math.isfinite(control_hz) and math.isfinite(physics_hz)):
        raise ValueError("control_hz and physics_hz must be finite")
    if control_hz <= 0 or physics_hz <= 0:
        raise ValueError("control_hz and physics_hz must be > 0")
    if timeout_s is not None and not timeout_s > 0:  # also refuses nan
        raise ValueError(f"timeout_s must be > 0, got {timeout_s}")


def _scripted_events(
    events: Sequence[SimEvent], scenario: Scenario, fleet: Fleet, ctrl: FlockController
) -> Callable[[float, NDArray[np.int64]], None]:
    """``fly_lockstep``'s ``before_tick``: applies each event once its time has come (an
    unknown sysid is refused here, before the run starts)."""
    sysid_index = {s.sysid: k for k, s in enumerate(scenario.vehicles)}
    pending = sorted(events, key=lambda e: e.t)
    for ev in pending:
        if ev.sysid is not None and ev.sysid not in sysid_index:
            raise ValueError(f"event at t={ev.t}: unknown sysid {ev.sysid}")

    def apply_events(t: float, status: NDArray[np.int64]) -> None:
        while pending and pending[0].t <= t + 1e-9:
            ev = pending.pop(0)
            idx = sysid_index.get(ev.sysid) if ev.sysid is not None else None
            if ev.battery_pct is not None and idx is not None:
                fleet.battery[idx] = float(ev.battery_pct)
            if ev.ranks is not None:
                ctrl.set_ranks(ev.ranks)
            if ev.lost and idx is not None:
                status[idx] = Status.LOST

    return apply_events
