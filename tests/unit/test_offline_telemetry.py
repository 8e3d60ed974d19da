"""The offline link model: a perfect link is the old simulator, latency and loss age samples."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gcs.offline import simulate
from gcs.offline_telemetry import LinkModel, Telemetry
from gcs.scenario.random_crossings import random_crossing


def _feed(model: LinkModel, ticks: int) -> list[tuple[np.ndarray, np.ndarray | None]]:
    tel = Telemetry(model, 0.05, [(slice(0, 2), np.random.default_rng(0))])
    out = []
    for k in range(ticks):
        p = np.array([[k, 0.0, 0.0], [0.0, k, 0.0]])
        seen, _, age = tel.observe(p, np.zeros((2, 3)))
        out.append((seen, age))
    return out


def test_latency_shows_the_sample_k_ticks_old_with_its_age() -> None:
    seen = _feed(LinkModel(latency_ticks=3), 6)
    assert [float(s[0, 0]) for s, _ in seen] == [0, 0, 0, 0, 1, 2]
    assert all(a is not None and np.allclose(a, 0.15) for _, a in seen)


def test_a_lost_sample_keeps_the_last_one_and_its_age_grows() -> None:
    seen = _feed(LinkModel(loss_p=0.5), 40)
    for (prev, prev_age), (cur, age) in itertools.pairwise(seen):
        assert prev_age is not None and age is not None
        held = np.isclose(age, prev_age + 0.05)
        assert np.array_equal(cur[held], prev[held])
        assert np.all(np.isclose(age, 0.0) | held)
    assert max(float(a.max()) for _, a in seen if a is not None) > 0.05


def test_a_perfect_link_is_the_true_state_and_no_age() -> None:
    (seen, age), *_ = _feed(LinkModel(), 1)
    assert age is None and seen[0, 0] == 0.0


def test_bad_link_values_are_refused() -> None:
    for kw in ({"noise_m": -1.0}, {"latency_ticks": 1.5}, {"loss_p": 1.0}):
        with pytest.raises(ValueError):
            LinkModel(**kw)  # type: ignore[arg-type]


def test_a_late_lossy_link_still_flies_and_is_repeatable() -> None:
    sc = random_crossing(6, 1)
    a = simulate(sc, "priority", seed=3, latency_ticks=2, loss_p=0.2, noise_m=0.01)
    b = simulate(sc, "priority", seed=3, latency_ticks=2, loss_p=0.2, noise_m=0.01)
    np.testing.assert_array_equal(a.p, b.p)
    assert not a.extra["timed_out"]
