"""Run metrics (``gcs.results.summary_schema``) on hand-built records whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from gcs.results.metrics import RunRecord, close_approaches, min_separation, summarize


def record(p: np.ndarray, *, yielding=None, battery=None, dt: float = 1.0) -> RunRecord:
    """Two vehicles: 0 flies x = 0..10 at 1 m/s toward (8, 0, 0); 1 hovers, target far."""
    t_count, n = p.shape[0], p.shape[1]
    routes = [np.array([[0.0, 0, 0], [8.0, 0, 0]]), np.array([[5.0, 0.3, 0], [5.0, 20.0, 0]])]
    return RunRecord(
        scenario="hand",
        method="test",
        sysid=np.array([7, 9]),
        mission=["water", "food"],
        priority_rank=np.array([1, 3]),
        route=routes[:n],
        cruise_speed=np.array([2.0, 1.0]),
        t=np.arange(t_count) * dt,
        p=p,
        v=np.zeros_like(p),
        battery=np.full((t_count, n), 50.0) if battery is None else battery,
        yielding=yielding,
        arrival_radius_m=0.5,
        collision_distance_m=0.2,
        safe_distance_m=0.5,
    )


def base_positions(y1: float = 0.3) -> np.ndarray:
    t = np.arange(11.0)
    p = np.zeros((11, 2, 3))
    p[:, 0, 0] = t  # vehicle 0 at (t, 0, 0)
    p[:, 1] = (5.0, y1, 0.0)
    return p


def test_summary_of_a_straight_flight() -> None:
    s = summarize(record(base_positions()))
    v0, v1 = s["vehicles"]
    assert v0["sysid"] == 7 and v0["mission"] == "water" and v0["priority_rank"] == 1
    assert v0["real_distance_m"] == pytest.approx(8.0)
    assert v0["real_time_s"] == pytest.approx(4.0)  # 8 m at 2 m/s
    assert v0["travel_time_s"] == pytest.approx(8.0)  # first sample within 0.5 m of (8,0,0)
    assert v0["travel_distance_m"] == pytest.approx(8.0)  # path up to arrival only
    assert v0["arrived"] is True and v0["avoids"] is None
    assert v1["arrived"] is False and v1["travel_time_s"] is None
    assert v1["travel_distance_m"] == 0.0
    assert s["min_separation_m"] == pytest.approx(0.3)  # vehicle 0 passes at t = 5
    assert s["collisions"] == 0
    assert s["duration_s"] == pytest.approx(10.0)
    assert set(s) == {"vehicles", "min_separation_m", "collisions", "duration_s"}


def test_collisions_count_pairs_not_samples() -> None:
    p = base_positions(y1=0.1)
    p[6, 0] = (5.05, 0.0, 0.0)  # two samples within 0.2 m of vehicle 1
    assert summarize(record(p))["collisions"] == 1


def test_nan_samples_are_skipped() -> None:
    p = base_positions()
    p[3, 0] = np.nan  # vehicle 0 not observed at t = 3
    p[:2, 1] = np.nan  # vehicle 1 seen only from t = 2
    bat = np.full((11, 2), 50.0)
    bat[0, 0] = np.nan
    bat[1, 0] = 60.0
    bat[-1, 0] = 40.0
    s = summarize(record(p, battery=bat))
    v0 = s["vehicles"][0]
    assert v0["travel_distance_m"] == pytest.approx(8.0)  # 2 -> 4 joined straight
    assert (v0["battery_start"], v0["battery_end"]) == (60.0, 40.0)
    assert s["min_separation_m"] == pytest.approx(0.3)
    all_nan = np.full((3, 2, 3), np.nan)
    s2 = summarize(record(all_nan))
    assert s2["min_separation_m"] is None and s2["collisions"] == 0
    assert s2["vehicles"][0]["battery_start"] == 50.0


def test_avoids_count_ticks_with_the_separation_term_on() -> None:
    yielding = np.zeros((11, 2), dtype=bool)
    yielding[4:7, 1] = True
    s = summarize(record(base_positions(), yielding=yielding))
    assert [v["avoids"] for v in s["vehicles"]] == [0, 3]


def test_close_approaches_are_episodes() -> None:
    p = base_positions()
    events = close_approaches(record(p))
    assert len(events) == 1
    e = events[0]
    assert (e.sysid_a, e.sysid_b) == (7, 9)
    assert e.t == 5.0 and e.distance_m == pytest.approx(0.3)
    np.testing.assert_allclose(e.point, (5.0, 0.15, 0.0))
    assert e.as_dict()["sysids"] == [7, 9]
    # a wider radius: the episode spans t = 4..6 (d = 1.04 at t = 4 and 6)
    wide = close_approaches(record(p), radius=1.1)
    assert len(wide) == 1 and (wide[0].start_t, wide[0].end_t) == (4.0, 6.0)
    # two separate passes give two episodes
    p2 = p.copy()
    p2[8:, 0] = (5.0, 0.0, 0.0)  # comes back to the hover point later
    assert [ev.t for ev in close_approaches(record(p2))] == [5.0, 8.0]


def test_large_swarm_min_separation_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    n = 320  # above the dense threshold: per-sample KD-tree
    p = rng.uniform(0, 30.0, (3, n, 3))
    p[1, 5] = np.nan
    rec = RunRecord(
        scenario="big",
        method="test",
        sysid=np.arange(1, n + 1),
        mission=["food"] * n,
        priority_rank=np.full(n, 3),
        route=[np.array([[0.0, 0, 0], [1.0, 0, 0]])] * n,
        cruise_speed=np.ones(n),
        t=np.arange(3.0),
        p=p,
        v=np.zeros_like(p),
        battery=np.full((3, n), 50.0),
    )
    expected = min(np.nanmin(pdist(p[k][np.isfinite(p[k]).all(axis=1)])) for k in range(3))
    assert min_separation(rec) == pytest.approx(expected)
    brute = sum(int((pdist(p[k][np.isfinite(p[k]).all(axis=1)]) < 0.5).sum()) for k in range(3))
    # independent random samples: every close pair-sample is its own episode
    assert brute > 0 and len(close_approaches(rec)) == brute


def test_a_vehicle_clock_slower_than_the_run_gives_travel_times_in_that_clock() -> None:
    """A SITL falling behind real time stamps its samples at 0.8 s per run second: its row
    says so (rate 0.8) and gives the travel time in its own clock (8 * 0.8 s); a vehicle
    without a clock gets no ``vehicle_clock``."""
    rec = record(base_positions())
    clock = np.full((rec.t.size, 2), np.nan)
    clock[:, 0] = 100.0 + 0.8 * rec.t  # boot time of vehicle 0, 100 s at the run's start
    rec.extra["vehicle_clock_s"] = clock
    rows = summarize(rec)["vehicles"]
    assert rows[0]["travel_time_s"] == pytest.approx(8.0)  # first sample within 0.5 m of x=8
    assert rows[0]["vehicle_clock"] == pytest.approx(
        {"travel_time_s": 6.4, "rate": 0.8, "max_silence_s": 1.0}  # samples 1 s apart
    )
    assert "vehicle_clock" not in rows[1]
    assert "vehicle_clock" not in summarize(record(base_positions()))["vehicles"][0]


def test_a_vehicle_whose_clock_stands_still_reports_the_silence() -> None:
    """The same clock reading at t = 3, 4, 5 and 6, a new one at 7: no new position for 4 s,
    and the row says so."""
    rec = record(base_positions())
    clock = np.full((rec.t.size, 2), np.nan)
    clock[:, 0] = 100.0 + rec.t
    clock[4:7, 0] = clock[3, 0]
    rec.extra["vehicle_clock_s"] = clock
    assert summarize(rec)["vehicles"][0]["vehicle_clock"]["max_silence_s"] == pytest.approx(4.0)


def test_a_clock_that_stops_before_the_end_is_not_called_slow() -> None:
    """A PX4 that lost its global position stops sending GLOBAL_POSITION_INT: its clock
    stands still from t = 4 to the end. It ran at the run's rate while it moved (1.0x, not
    4/9), and the silence it ended with is still reported."""
    rec = record(base_positions())
    clock = np.full((rec.t.size, 2), np.nan)
    clock[:, 0] = 100.0 + rec.t
    clock[5:, 0] = clock[4, 0]
    rec.extra["vehicle_clock_s"] = clock
    row = summarize(rec)["vehicles"][0]["vehicle_clock"]
    assert row["rate"] == pytest.approx(1.0)
    assert row["max_silence_s"] == pytest.approx(float(rec.t[-1] - rec.t[4]))
