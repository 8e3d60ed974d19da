"""Stalls that the priority law had, each as the small offline case that showed it: every
drone must now arrive, and no pair may come within the collision distance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.evaluate.families import CRUISE_TOP_MPS, FAMILIES, pad_grid
from gcs.evaluate.runner import run_batch
from gcs.evaluate.runs import RunSpec
from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.families import _scenario
from gcs.scenario.model import scenarios_equal


def ring_onto_pads(n: int = 16, pad_m: float = 0.6, ring_m: float = 4.0):  # type: ignore[no-untyped-def]
    """16 drones from a ring onto a 4 x 4 landing grid whose pads sit 0.6 m apart: closer
    than the law's avoidance radius (1 m), farther than the safe distance (0.5 m)."""
    ang = 2 * math.pi * np.arange(n) / n
    starts = np.column_stack([np.cos(ang) * ring_m, np.sin(ang) * ring_m, np.full(n, 1.0)])
    side = math.ceil(math.sqrt(n))
    cells = np.array([(i, j) for i in range(side) for j in range(side)], float)[:n]
    pads = (cells - cells.mean(axis=0)) * pad_m
    pads = pads[np.argsort(np.arctan2(pads[:, 1], pads[:, 0]))]
    targets = np.column_stack([pads, np.zeros(n)])
    rng = np.random.default_rng(0)
    return _scenario("ring-onto-pads", starts, targets, np.full(n, 0.3), rng, (10, 100), {})


def test_a_landing_grid_tighter_than_the_avoidance_radius_takes_all_16() -> None:
    # before: drones 1 and 6 hovered 0.13-0.16 m beside their pads for ever, held off by the
    # landed drones around them (yielding to them on the near-miss rule, and climbing away)
    sc = ring_onto_pads()
    s = summarize(simulate(sc, "priority"))
    assert [v["sysid"] for v in s["vehicles"] if not v["arrived"]] == []
    assert s["collisions"] == 0 and s["min_separation_m"] > sc.collision_distance_m


def test_classic_onto_the_pads_never_collides() -> None:
    # the paper's baseline keeps its character (everyone pushes everyone: many hover), safely
    sc = ring_onto_pads()
    s = summarize(simulate(sc, "classic"))
    assert s["collisions"] == 0 and s["min_separation_m"] > sc.collision_distance_m


@pytest.mark.parametrize(
    ("family", "n", "seeds"), [("streams", 50, (0, 1, 2)), ("pads", 50, (0, 1))]
)
def test_everyone_arrives_in_congestion(family: str, n: int, seeds: tuple[int, ...]) -> None:
    # before: opposing streams at N = 50 left 2 of 150 drones short of their targets over
    # seeds 0-2 (both timed out beside a landed drone)
    rows = run_batch([RunSpec(family, n, seed, "priority") for seed in seeds])
    for row in rows:
        assert row["collisions"] == 0, row["scenario"]
        assert row["arrived"] == n, (row["scenario"], row["stalls"], row["timed_out"])


def test_every_pad_of_the_family_is_farther_apart_than_the_safe_distance() -> None:
    sc = pad_grid(30, seed=4)
    pads = np.array([v.route[-1] for v in sc.vehicles])
    gaps = np.linalg.norm(pads[:, None, :2] - pads[None, :, :2], axis=2)
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() > sc.safe_distance_m
    assert len({tuple(p) for p in pads.round(6)}) == 30  # one pad each


def test_a_target_beside_a_landed_drone_is_still_reached_from_above() -> None:
    # a pad 0.35 m from another (closer than the safe distance, farther than the filter's
    # 0.25 m): the dome over the first one's drone must not hold the second above its pad
    rng = np.random.default_rng(0)
    starts = np.array([[0.0, 0.0, 0.4], [3.0, 0.5, 1.0]])
    targets = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.0]])
    sc = _scenario("beside", starts, targets, np.array([0.3, 0.2]), rng, (50, 60), {})
    s = summarize(simulate(sc, "priority"))
    assert all(v["arrived"] for v in s["vehicles"]), s["vehicles"]
    assert s["collisions"] == 0


NEW_FAMILIES = ("sphere", "lanes", "box", "lattice")


def _min_gap(points: np.ndarray) -> float:
    gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    np.fill_diagonal(gaps, np.inf)
    return float(gaps.min())


@pytest.mark.parametrize("family", NEW_FAMILIES)
@pytest.mark.parametrize(("n", "seed"), [(12, 0), (12, 1), (12, 2), (13, 3), (200, 4)])
def test_the_new_families_keep_starts_targets_and_landings_apart(
    family: str, n: int, seed: int
) -> None:
    sc = FAMILIES[family](n, seed)
    starts = np.array([v.start for v in sc.vehicles])
    targets = np.array([v.target for v in sc.vehicles])
    assert len(sc.vehicles) == n and sc.geofence is None  # (batched runs fly no geofence)
    assert _min_gap(starts) > sc.safe_distance_m
    assert _min_gap(targets) > sc.safe_distance_m
    # a drone lands straight below a target in the air: no two landing columns may meet
    assert _min_gap(targets[:, :2]) > sc.safe_distance_m
    assert starts[:, 2].min() >= 1.0 - 1e-9 and targets[:, 2].min() >= 0.0
    assert all(v.cruise_speed_mps <= CRUISE_TOP_MPS for v in sc.vehicles)
    assert scenarios_equal(sc, FAMILIES[family](n, seed))  # a pure function of (n, seed)


def test_the_sphere_swaps_antipodes_around_a_centre_at_least_a_radius_plus_1_m_up() -> None:
    sc = FAMILIES["sphere"](1000, 0)
    starts = np.array([v.start for v in sc.vehicles])
    targets = np.array([v.target for v in sc.vehicles])
    r = sc.extra["radius_m"]
    centre = (starts + targets) / 2.0
    assert np.allclose(centre, centre[0]) and centre[0, 2] == pytest.approx(r + 1.0)
    assert np.allclose(np.linalg.norm(starts - centre, axis=1), r)
    assert starts[:, 2].min() >= 1.0 - 1e-9
    assert len({v.cruise_speed_mps for v in sc.vehicles}) == 1  # all reach the centre at once


def test_the_lanes_are_one_lane_and_the_box_grows_with_n() -> None:
    lanes = FAMILIES["lanes"](12, 0)
    pts = np.array([p for v in lanes.vehicles for p in (v.start, v.target)])
    assert np.all(pts[:, 1] == 0.0) and np.all(pts[:, 2] == 1.0)  # one y, one height
    assert FAMILIES["box"](500, 0).extra["side_m"] > 3 * FAMILIES["box"](12, 0).extra["side_m"]


def test_the_lattice_is_crossed_by_one_urgent_drone_with_a_low_battery() -> None:
    for seed in range(3):
        sc = FAMILIES["lattice"](12, seed)
        ranks = [sc.rank_of(v.mission) for v in sc.vehicles]
        assert ranks[-1] == 1 and min(ranks[:-1]) >= 3
        assert sc.vehicles[-1].battery_pct <= 20.0
        block = np.array([v.target - v.start for v in sc.vehicles[:-1]])
        assert np.allclose(block, block[0])  # one velocity: the block keeps its shape
        assert len({v.cruise_speed_mps for v in sc.vehicles[:-1]}) == 1
        urgent = sc.vehicles[-1].target - sc.vehicles[-1].start
        assert abs(float(np.dot(urgent[:2], block[0, :2]))) < 1e-9  # it crosses square on


@pytest.mark.parametrize("family", NEW_FAMILIES)
def test_everyone_arrives_in_the_new_families(family: str) -> None:
    # the priority law with the separation filter on, three seeds flown as one batch
    rows = run_batch([RunSpec(family, 12, seed, "priority", filter=True) for seed in range(3)])
    for row in rows:
        assert row["collisions"] == 0, row["scenario"]
        assert row["min_separation_m"] > 0.15, row["scenario"]
        assert row["arrived"] == 12, (row["scenario"], row["stalls"], row["timed_out"])


def test_a_drone_landing_above_a_landed_one_holds_instead_of_coming_down_on_it() -> None:
    """Two targets 1 m apart in height but 5 cm apart from above: both drones arrive; the
    first lands, and the second, landing on the same spot, must hold above it (before: it
    came down onto it, 0.03 m apart)."""
    rng = np.random.default_rng(0)
    starts = np.array([[-3.0, 0.0, 1.0], [3.0, 0.0, 2.0]])
    targets = np.array([[0.0, 0.0, 1.0], [0.05, 0.0, 2.0]])
    sc = _scenario("stacked", starts, targets, np.array([0.3, 0.3]), rng, (50.0, 100.0), {})
    rec = simulate(sc, "priority")
    summary = summarize(rec)
    assert summary["collisions"] == 0
    assert summary["min_separation_m"] > sc.collision_distance_m
    assert [v["arrived"] for v in summary["vehicles"]] == [True, True]
    assert rec.p[-1, 0, 2] < 0.05 < sc.collision_distance_m < rec.p[-1, 1, 2]  # one down, one up
