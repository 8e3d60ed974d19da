"""Head-on encounters and live priority changes, flown in the offline simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.frames import Origin
from gcs.offline import SimEvent, simulate
from gcs.results.metrics import arrival_index, summarize
from gcs.scenario.model import Scenario, VehicleSpec

ALT = 1.0


def head_on(battery_1: float = 20.0, battery_2: float = 50.0) -> Scenario:
    """Two drones on one line at one altitude flying at each other (same mission rank)."""
    vs = [
        VehicleSpec(1, "food", battery_1, np.array([0.0, 0, ALT]), np.array([[6.0, 0, ALT]]), 0.3),
        VehicleSpec(2, "food", battery_2, np.array([6.0, 0, ALT]), np.array([[0.0, 0, ALT]]), 0.3),
    ]
    return Scenario("head-on", Path("."), Origin(47.0, 8.0, 400.0), 0.15, 0.5, vs, {"food": 3})


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_head_on_resolves_without_deadlock(method: str) -> None:
    sc = head_on()
    rec = simulate(sc, method, timeout_s=60.0)
    s = summarize(rec)
    assert [v["arrived"] for v in s["vehicles"]] == [True, True]
    assert s["collisions"] == 0
    assert s["min_separation_m"] > 0.2
    # no deadlock: nobody needs more than twice the planned time
    for v in s["vehicles"]:
        assert v["travel_time_s"] < 2.0 * v["real_time_s"], v


def test_head_on_classic_is_planar() -> None:
    rec = simulate(head_on(), "classic", timeout_s=60.0)
    k = arrival_index(rec)
    for i in range(2):
        assert np.abs(rec.p[: k[i] + 1, i, 2] - ALT).max() < 1e-6


def test_head_on_priority_yielder_climbs_and_returns() -> None:
    rec = simulate(head_on(), "priority", timeout_s=60.0)
    k = arrival_index(rec)
    s = summarize(rec)
    leader, yielder = 0, 1  # same rank, drone 1 has the lower battery
    z_y = rec.p[: k[yielder] + 1, yielder, 2]
    assert z_y.max() > ALT + 0.2  # went over the leader
    assert abs(z_y[-1] - ALT) < 0.05  # and back on its route altitude at arrival
    path = rec.p[: k[leader] + 1, leader]
    assert np.abs(path[:, 1]).max() < 0.01 and np.abs(path[:, 2] - ALT).max() < 0.01
    lead = s["vehicles"][leader]
    assert lead["avoids"] == 0
    assert lead["travel_distance_m"] <= lead["real_distance_m"] * 1.01
    assert lead["travel_time_s"] <= lead["real_time_s"] * 1.02
    pairs = {(int(i), int(j)) for _, i, j in rec.extra["yield_pairs"]}
    assert pairs == {(yielder, leader)}


def test_lowering_battery_mid_run_changes_who_yields() -> None:
    sc = head_on(battery_1=20.0, battery_2=50.0)
    base = simulate(sc, "priority", timeout_s=60.0)
    assert {(int(i), int(j)) for _, i, j in base.extra["yield_pairs"]} == {(1, 0)}
    # at t = 3 s (drones still 4 m apart) drone 2 reports 5 %: it now goes first
    ev = [SimEvent(t=3.0, sysid=2, battery_pct=5.0)]
    rec = simulate(sc, "priority", timeout_s=60.0, events=ev)
    ticks_before = round(3.0 * rec.extra["control_hz"])
    yp = rec.extra["yield_pairs"]
    assert yp.shape[0] > 0 and (yp[:, 0] >= ticks_before).all()
    assert {(int(i), int(j)) for _, i, j in yp} == {(0, 1)}
    s = summarize(rec)
    assert s["collisions"] == 0 and all(v["arrived"] for v in s["vehicles"])
    assert rec.p[:, 0, 2].max() > ALT + 0.2  # now drone 1 climbs
    assert np.abs(rec.p[: arrival_index(rec)[1] + 1, 1, 2] - ALT).max() < 0.01
    assert s["vehicles"][1]["battery_start"] == pytest.approx(50.0)
    assert s["vehicles"][1]["battery_end"] < 5.0


def test_reloaded_priority_file_changes_who_yields() -> None:
    vs = head_on().vehicles
    sc = Scenario(
        "head-on-ranks",
        Path("."),
        Origin(47.0, 8.0, 400.0),
        0.15,
        0.5,
        [vs[0], VehicleSpec(2, "water", 50.0, vs[1].start, vs[1].route, 0.3)],
        {"food": 3, "water": 1},
    )
    ev = [SimEvent(t=2.0, ranks={"food": 1, "water": 3})]
    rec = simulate(sc, "priority", timeout_s=60.0, events=ev)
    assert {(int(i), int(j)) for _, i, j in rec.extra["yield_pairs"]} == {(1, 0)}
    assert rec.priority_rank.tolist() == [1, 3]


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_lost_vehicle_is_avoided(method: str) -> None:
    """A drone that stops taking commands mid-route is an obstacle the other flies around."""
    sc = head_on(battery_1=50.0, battery_2=20.0)  # drone 2 would have priority
    rec = simulate(sc, method, timeout_s=60.0, events=[SimEvent(t=4.0, sysid=2, lost=True)])
    s = summarize(rec)
    assert s["vehicles"][0]["arrived"] and not s["vehicles"][1]["arrived"]
    assert s["collisions"] == 0 and s["min_separation_m"] > 0.2
