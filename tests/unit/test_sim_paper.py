"""The paper's scenario 1 flown offline with both laws."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.control import LawConfig
from gcs.offline import simulate
from gcs.results.metrics import RunRecord, arrival_index, close_approaches, summarize
from gcs.scenario.loading import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "missions" / "paper-scenario-1")


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[RunRecord, dict]]:
    out = {}
    for method in ("classic", "priority"):
        rec = simulate(SCENARIO, method)
        out[method] = (rec, summarize(rec))
    return out


def _height_above_route(rec: RunRecord, i: int) -> np.ndarray:
    """Altitude of drone i above its planned altitude at the same progress, up to arrival.

    Planned: the straight descending route, but never lower than the ground clearance the
    law keeps above a target on the ground until arrival.
    """
    a, b = SCENARIO.vehicles[i].start, SCENARIO.vehicles[i].target
    e = (b - a)[:2]
    s = np.clip(((rec.p[:, i, :2] - a[:2]) @ e) / (e @ e), 0.0, 1.0)
    planned = np.maximum(a[2] + (b[2] - a[2]) * s, b[2] + LawConfig().target_clearance)
    k = arrival_index(rec)[i]
    return (rec.p[:, i, 2] - planned)[: k + 1]


def _by_sysid(summary: dict) -> dict[int, dict]:
    return {v["sysid"]: v for v in summary["vehicles"]}


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_every_drone_arrives_without_collision(runs, method: str) -> None:
    rec, s = runs[method]
    assert all(v["arrived"] for v in s["vehicles"]), s["vehicles"]
    assert s["collisions"] == 0
    assert s["min_separation_m"] > SCENARIO.collision_distance_m
    assert not rec.extra["timed_out"]
    # landed on the target: last sample on the ground within the arrival radius
    for i, spec in enumerate(SCENARIO.vehicles):
        assert abs(rec.p[-1, i, 2]) < 0.03
        assert ((rec.p[-1, i, :2] - spec.target[:2]) ** 2).sum() ** 0.5 < 0.15


def test_urgent_drones_keep_their_route(runs) -> None:
    _, s = runs["priority"]
    veh = _by_sysid(s)
    for sysid in (3, 4):  # water and medicine
        v = veh[sysid]
        detour = v["travel_distance_m"] - v["real_distance_m"]
        delay = v["travel_time_s"] - v["real_time_s"]
        assert detour <= 0.01 * v["real_distance_m"], v
        assert delay <= 0.02 * v["real_time_s"], v
        assert v["avoids"] == 0, v


def test_lower_priority_drones_give_way(runs) -> None:
    rec, s = runs["priority"]
    pairs = {(int(rec.sysid[i]), int(rec.sysid[j])) for _, i, j in rec.extra["yield_pairs"]}
    # the paper's three conflicts, each resolved by the lower-priority drone
    assert {(5, 4), (2, 1), (5, 3)} <= pairs
    order = [3, 4, 1, 2, 5]
    for a, b in pairs:
        assert order.index(a) > order.index(b), (a, b)
    veh = _by_sysid(s)
    assert veh[5]["avoids"] > 0 and veh[2]["avoids"] > 0
    # 3D avoidance: drone 5 climbs off its route altitude; the urgent drones stay on it
    assert _height_above_route(rec, 4).max() > 0.1
    for i in (2, 3):
        assert np.abs(_height_above_route(rec, i)).max() < 0.01


def test_priority_beats_classic_on_totals(runs) -> None:
    c = runs["classic"][1]["vehicles"]
    p = runs["priority"][1]["vehicles"]
    classic_time = sum(v["travel_time_s"] for v in c)
    priority_time = sum(v["travel_time_s"] for v in p)
    # the paper's figure: priority flocking saves at least 14 % of the swarm's travel time
    assert priority_time <= 0.86 * classic_time, (priority_time, classic_time)

    def detour(vs: list[dict]) -> float:
        return sum(v["travel_distance_m"] - v["real_distance_m"] for v in vs)

    assert detour(p) < detour(c)


def test_classic_stays_in_the_plane(runs) -> None:
    rec, _ = runs["classic"]
    # no vertical avoidance: nobody ever climbs above its planned descent
    for i in range(rec.n):
        assert _height_above_route(rec, i).max() < 0.01


def test_close_approaches_are_reported_consistently(runs) -> None:
    rec, s = runs["priority"]
    events = close_approaches(rec)
    for e in events:
        assert e.distance_m < SCENARIO.safe_distance_m
        assert e.start_t <= e.t <= e.end_t
    if events:
        assert min(e.distance_m for e in events) == pytest.approx(s["min_separation_m"])


def test_deterministic(runs) -> None:
    again = summarize(simulate(SCENARIO, "priority"))
    assert again == runs["priority"][1]
