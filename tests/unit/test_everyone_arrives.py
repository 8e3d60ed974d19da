"""Stalls that the priority law had, each as the small offline case that showed it: every
drone must now arrive, and no pair may come within the collision distance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.evaluate.families import pad_grid
from gcs.evaluate.runner import run_batch
from gcs.evaluate.runs import RunSpec
from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.families import _scenario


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
