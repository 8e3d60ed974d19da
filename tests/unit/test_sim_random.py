"""A 50-drone random crossing under the priority law, and the crossing generator itself."""

from __future__ import annotations

import numpy as np

from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.random_crossings import random_crossing


def test_fifty_drone_crossing_priority() -> None:
    sc = random_crossing(50, seed=0)
    rec = simulate(sc, "priority")
    s = summarize(rec)
    assert not rec.extra["timed_out"]
    assert sum(v["arrived"] for v in s["vehicles"]) == 50
    assert s["collisions"] == 0
    assert s["min_separation_m"] > sc.collision_distance_m
    assert sum(v["avoids"] for v in s["vehicles"]) > 0  # they did meet


def test_generator_is_seeded_and_well_formed() -> None:
    a, b, c = random_crossing(40, seed=3), random_crossing(40, seed=3), random_crossing(40, 4)
    starts = np.array([v.start for v in a.vehicles])
    targets = np.array([v.target for v in a.vehicles])
    assert np.array_equal(starts, np.array([v.start for v in b.vehicles]))
    assert not np.array_equal(starts, np.array([v.start for v in c.vehicles]))
    assert [v.sysid for v in a.vehicles] == list(range(1, 41))
    assert all(v.mission in a.ranks for v in a.vehicles)
    assert (targets[:, 2] == 0.0).all() and (starts[:, 2] >= 0.5).all()

    def min_gap(pts: np.ndarray) -> float:
        d = np.linalg.norm(pts[:, None, :2] - pts[None, :, :2], axis=2)
        return float(d[np.triu_indices(len(pts), 1)].min())

    # spacing along the edge >= 1 m implies straight-line spacing >= 1 m / sqrt(2) at corners
    assert min_gap(starts) >= 1.0 / np.sqrt(2) - 1e-9
    assert min_gap(targets) >= 1.0 / np.sqrt(2) - 1e-9
    lengths = np.array([v.real_distance_m for v in a.vehicles])
    assert lengths.min() > 0.2 * a.extra["side_m"]  # targets lie on another side
