"""The batched runner flies each run as it would fly alone: no coupling between arenas."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs.evaluate.batch import _offsets, arena_spacing, simulate_batch
from gcs.offline import simulate
from gcs.offline_telemetry import LinkModel
from gcs.results.metrics import summarize
from gcs.scenario.families import circle_swap
from gcs.scenario.law import scaled_law
from gcs.scenario.random_crossings import random_crossing

CFG = scaled_law(0.5, [0.35]).with_overrides({"filter_distance": 0.15})


def _moved(sc, offset):
    vs = [
        dataclasses.replace(v, start=v.start + offset, route=v.route + offset) for v in sc.vehicles
    ]
    return dataclasses.replace(sc, vehicles=vs)


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_a_batched_run_is_bit_for_bit_the_run_alone_in_its_arena(method: str) -> None:
    """Five 12-drone swaps (60 drones: the KD-tree neighbour search) with a lossy, late,
    noisy link: each run's trajectory equals that run flown alone at its arena's offset, so
    nothing of one run (flock means, filter iterations, priority order, random draws) reaches
    another. Symmetric swaps are chaotic, which makes this a sharp test."""
    scs = [circle_swap(12, s) for s in range(5)]
    link = LinkModel(noise_m=0.01, latency_ticks=2, loss_p=0.1)
    recs = simulate_batch(scs, method, CFG, list(range(5)), link=link)
    off = _offsets(5, arena_spacing(scs))
    for r in (0, 3, 4):
        alone = simulate(
            _moved(scs[r], off[r]),
            method,
            cfg=CFG,
            seed=r,
            noise_m=0.01,
            latency_ticks=2,
            loss_p=0.1,
        )
        assert alone.p.shape == recs[r].p.shape
        np.testing.assert_allclose(alone.p - off[r], recs[r].p, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(alone.yielding, recs[r].yielding)
        assert alone.extra["timed_out"] == recs[r].extra["timed_out"]


def test_batched_metrics_equal_the_unbatched_runs() -> None:
    """Random crossings flown in their own frame: the same metrics within float noise."""
    scs = [random_crossing(12, s) for s in range(3)]
    recs = simulate_batch(scs, "priority", CFG, [0, 1, 2])
    for s, (sc, rec) in enumerate(zip(scs, recs, strict=True)):
        a, b = summarize(rec), summarize(simulate(sc, "priority", cfg=CFG, seed=s))
        assert a["collisions"] == b["collisions"]
        assert a["min_separation_m"] == pytest.approx(b["min_separation_m"], abs=1e-6)
        assert a["duration_s"] == b["duration_s"]
        for va, vb in zip(a["vehicles"], b["vehicles"], strict=True):
            assert va["arrived"] == vb["arrived"]
            assert va["travel_time_s"] == vb["travel_time_s"]
            assert va["travel_distance_m"] == pytest.approx(vb["travel_distance_m"], abs=1e-6)
            assert va["avoids"] == vb["avoids"]


def test_batch_refuses_what_it_cannot_fly() -> None:
    with pytest.raises(ValueError, match="one seed per scenario"):
        simulate_batch([random_crossing(3, 0)], "priority", CFG, [])
