"""One evaluator run: what it is (``RunSpec``), the law it flies and the JSON row it leaves.

A row holds the run's identity, the swarm metrics of ``gcs.results.metrics.summarize`` and,
per vehicle, rank, arrival, stall, delay and detour, so any summary (per class, percentiles)
can be recomputed from the JSON lines alone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from gcs.control import LawConfig
from gcs.evaluate.families import CRUISE_TOP_MPS
from gcs.offline_telemetry import LinkModel
from gcs.results.metrics import RunRecord, summarize
from gcs.scenario.law import scaled_law
from gcs.scenario.model import Scenario

#: a drone that has not arrived and ends slower than this share of its cruise speed is stalled
STALL_SHARE = 0.2
#: the method name of runs flown by ORCA (``gcs.evaluate.orca_peer``), beside the laws
PEER_ORCA = "orca"
#: version of the JSON-line schema below; bump on any change of its keys
SCHEMA = 3


@dataclass(frozen=True)
class RunSpec:
    """Everything that decides one run; runs equal but for ``seed`` can share a batch."""

    family: str
    n: int
    seed: int
    method: str
    filter: bool = True
    noise_m: float = 0.0
    latency_ticks: int = 0
    loss_p: float = 0.0
    law: tuple[tuple[str, Any], ...] = field(default=())  # [law] overrides, sorted
    time_factor: float = 3.0  # run limit: this times the slowest planned flight, plus 30 s

    @property
    def link(self) -> LinkModel:
        return LinkModel(self.noise_m, self.latency_ticks, self.loss_p)

    def batch_key(self) -> tuple[Any, ...]:
        """The runs that fly one law on one link: all but the seed."""
        d = asdict(self)
        d.pop("seed")
        return tuple(d.values())


def family_law(scenario: Scenario, spec: RunSpec) -> LawConfig:
    """The law every run of a family flies: the defaults scaled to the family's arena and top
    cruise speed (one law for all seeds, so runs can be batched and a tuned set is one set),
    the filter protecting the collision distance, then the spec's overrides."""
    overrides = {
        "filter_distance": scenario.collision_distance_m,
        "filter": spec.filter,
        **dict(spec.law),
    }
    return scaled_law(scenario.safe_distance_m, [CRUISE_TOP_MPS], None, overrides)


def time_limit_s(scenario: Scenario, spec: RunSpec) -> float:
    """The run's limit: ``time_factor`` x the slowest planned flight + 30 s (3 x is the
    scenario budget of ``gcs simulate``; big swarms that deadlock are cut sooner with less)."""
    return spec.time_factor * max(v.real_time_s for v in scenario.vehicles) + 30.0


def run_row(spec: RunSpec, record: RunRecord) -> dict[str, Any]:
    """The JSON line of one run (plain Python values; None where undefined)."""
    s = summarize(record)
    end_speed = np.linalg.norm(record.v[-1], axis=1) if record.t.size else np.zeros(record.n)
    vehicles = []
    for i, v in enumerate(s["vehicles"]):
        arrived = bool(v["arrived"])
        stalled = not arrived and float(end_speed[i]) < STALL_SHARE * float(record.cruise_speed[i])
        delay = v["travel_time_s"] - v["real_time_s"] if arrived else None
        late = 100.0 * delay / v["real_time_s"] if delay is not None and v["real_time_s"] else None
        detour = 100.0 * (v["travel_distance_m"] / v["real_distance_m"] - 1.0) if arrived else None
        vehicles.append(
            {
                "sysid": v["sysid"],
                "rank": v["priority_rank"],
                "arrived": arrived,
                "stalled": stalled,
                "delay_s": delay,
                "delay_pct": late,
                "detour_pct": detour,
            }
        )
    n_arrived = sum(v["arrived"] for v in vehicles)
    return {
        **row_identity(spec, record.scenario),
        "collisions": int(s["collisions"]),
        "min_separation_m": s["min_separation_m"],
        "arrived": n_arrived,
        "arrival_rate": n_arrived / max(1, record.n),
        "stalls": sum(v["stalled"] for v in vehicles),
        "timed_out": bool(record.extra.get("timed_out", False)),
        "duration_s": s["duration_s"],
        "makespan_ratio": makespan_ratio(s["vehicles"]),
        "vehicles": vehicles,
    }


def makespan_ratio(vehicles: list[dict[str, Any]]) -> float | None:
    """The last arrival over the slowest drone's planned straight-line time (None unless
    all arrived): 1.0 is everyone on time with nobody in anyone's way."""
    if not vehicles or not all(v["arrived"] for v in vehicles):
        return None
    planned = max(float(v["real_time_s"]) for v in vehicles)
    return max(float(v["travel_time_s"]) for v in vehicles) / planned if planned > 0 else None


def row_identity(spec: RunSpec, scenario: str) -> dict[str, Any]:
    """The keys of a row that say which run it is."""
    return {
        "schema": SCHEMA,
        **{k: val for k, val in asdict(spec).items() if k != "law"},
        "law": dict(spec.law),
        "scenario": scenario,
    }


#: keys every row has, for readers and the schema test
ROW_KEYS = frozenset(
    {
        "schema",
        "family",
        "n",
        "seed",
        "method",
        "filter",
        "noise_m",
        "latency_ticks",
        "loss_p",
        "law",
        "time_factor",
        "scenario",
        "collisions",
        "min_separation_m",
        "makespan_ratio",
        "arrived",
        "arrival_rate",
        "stalls",
        "timed_out",
        "duration_s",
        "vehicles",
    }
)
VEHICLE_KEYS = frozenset(
    {"sysid", "rank", "arrived", "stalled", "delay_s", "delay_pct", "detour_pct"}
)
