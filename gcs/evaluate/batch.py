"""Many offline runs flown as one vectorised swarm: the evaluator's fast path.

One ``gcs.offline.simulate`` run of 12 drones spends most of its time in per-tick Python
overhead, not in arithmetic. Here R runs are laid out on a grid of arenas ``spacing_m`` apart
(far beyond every interaction radius, so the neighbour searches never pair drones of two runs)
and one ``FlockController`` with per-run ``groups`` (flock means and the separation filter's
stopping rule per run) steps them all. Each run keeps its own time budget, its own end (all
landed or timed out) and its own random generator for the link model; the record is then cut
back into one ``RunRecord`` per run, in the run's own frame. Tests check that the metrics are
those of the same runs flown one by one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from gcs.control import FlockController, LawConfig
from gcs.offline import fly_lockstep
from gcs.offline_telemetry import LinkModel, Telemetry
from gcs.results.metrics import RunRecord
from gcs.results.recorder import RunRecorder
from gcs.scenario.law import arrival_points_of
from gcs.scenario.model import MAX_RUN_S, Scenario, time_budget_s
from swarm_base.dynamics import Fleet, VehicleModel

Array = NDArray[np.float64]

#: room kept between a run's arena and the next one's, beyond their own extents (metres)
MARGIN_M = 500.0


@dataclass(frozen=True)
class _Plan:
    """A vehicle of one run, moved into its arena and with its mission tagged by the run (so
    runs may use different priority tables)."""

    sysid: int
    mission: str
    cruise_speed_mps: float
    waypoints: Array


def arena_spacing(scenarios: Sequence[Scenario]) -> float:
    """Distance between arena origins: the largest run's extent plus a wide margin."""
    reach = 0.0
    for sc in scenarios:
        pts = np.vstack([v.waypoints for v in sc.vehicles])
        reach = max(reach, float(np.abs(pts[:, :2]).max()))
    return 2.0 * reach + MARGIN_M


def _offsets(count: int, spacing: float) -> Array:
    cols = max(1, math.ceil(math.sqrt(count)))
    r = np.arange(count)
    return np.column_stack([(r % cols) * spacing, (r // cols) * spacing, np.zeros(count)])


def simulate_batch(
    scenarios: Sequence[Scenario],
    method: str,
    cfg: LawConfig,
    seeds: Sequence[int],
    *,
    link: LinkModel | None = None,
    control_hz: float = 20.0,
    physics_hz: float = 200.0,
    model: VehicleModel | None = None,
    timeout_s: Sequence[float | None] | None = None,
) -> list[RunRecord]:
    """Fly every scenario (with its seed) under one law, as ``gcs.offline.simulate`` would fly
    it alone with ``cfg``, the same link model and ``timeout_s`` (per run; None: the
    scenario's time budget); returns the records in order."""
    if len(scenarios) != len(seeds) or not scenarios:
        raise ValueError("simulate_batch needs one seed per scenario and at least one scenario")
    if any(sc.geofence is not None for sc in scenarios):
        raise ValueError("simulate_batch does not fly geofenced scenarios (one fence per run)")
    link = link or LinkModel()
    count = len(scenarios)
    sizes = np.array([len(sc.vehicles) for sc in scenarios])
    start = np.concatenate([[0], np.cumsum(sizes)])
    run_of = np.repeat(np.arange(count), sizes)
    spacing = arena_spacing(scenarios)
    offset = _offsets(count, spacing)
    plans, ranks = [], {}
    for r, sc in enumerate(scenarios):
        ranks.update({f"{r}:{m}": k for m, k in sc.ranks.items()})
        plans += [
            _Plan(v.sysid, f"{r}:{v.mission}", v.cruise_speed_mps, v.waypoints + offset[r])
            for v in sc.vehicles
        ]
    ctrl = FlockController(method, plans, ranks, cfg, groups=run_of)
    fleet = Fleet(
        np.array([p.waypoints[0] for p in plans]),
        battery_pct=np.array([v.battery_pct for sc in scenarios for v in sc.vehicles]),
        model=model,
    )
    fleet.motors_on[:] = True
    dt = 1.0 / control_hz
    n_sub = max(1, round(physics_hz / control_hz))
    rows = [slice(int(start[r]), int(start[r + 1])) for r in range(count)]
    rngs = [np.random.default_rng(s) for s in seeds]
    telemetry = Telemetry(link, dt, list(zip(rows, rngs, strict=True)))
    asked = list(timeout_s) if timeout_s is not None else [None] * count
    limit = np.array(
        [
            min(MAX_RUN_S, time_budget_s(sc) if t is None else t)
            for sc, t in zip(scenarios, asked, strict=True)
        ]
    )
    rec = RunRecorder(fleet.n)
    end_k, timed_out = fly_lockstep(ctrl, fleet, telemetry, rec, run_of, limit, dt, n_sub)
    _check_apart(fleet.p, offset[run_of], spacing)
    meta = {"control_hz": control_hz, "physics_hz": physics_hz, "law": asdict(cfg)}
    return [
        rec.record(
            sc,
            method,
            ctrl.rank[rows[r]],
            cfg.arrival_radius,
            {**meta, "seed": int(seeds[r]), "timed_out": bool(timed_out[r]), "batched": count},
            arrival_points_of(sc, cfg),
            part=(rows[r], int(end_k[r]) + 1, offset[r]),
        )
        for r, sc in enumerate(scenarios)
    ]


def _check_apart(p: Array, home: Array, spacing: float) -> None:
    """Every drone stayed in its own arena, so no two runs could have interacted."""
    wander = float(np.abs(p[:, :2] - home[:, :2]).max(initial=0.0))
    if wander > 0.5 * spacing - 50.0:
        raise RuntimeError(f"a drone left its arena by {wander:.0f} m: the batch may have mixed")
