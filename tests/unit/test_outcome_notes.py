"""A flight's closing notes stay one readable line however many vehicles they are about."""

from __future__ import annotations

import numpy as np

from gcs.results.metrics import RunRecord
from gcs.swarm.outcome import MAX_NAMED, note_slow_clocks


class Notes:
    def __init__(self) -> None:
        self.said: list[str] = []

    def _note_slow_clocks(self, record: RunRecord) -> None:
        note_slow_clocks(record, self.said.append)


def _record(rates: list[float]) -> RunRecord:
    n, t = len(rates), np.arange(11.0)
    p = np.zeros((t.size, n, 3))
    rec = RunRecord(
        scenario="s", method="priority", sysid=np.arange(1, n + 1), mission=["m"] * n,
        priority_rank=np.full(n, 3), route=[np.array([[0.0, 0, 0], [1.0, 0, 0]])] * n,
        cruise_speed=np.ones(n), t=t, p=p, v=p.copy(), battery=np.full((t.size, n), 50.0),
    )  # fmt: skip
    rec.extra["vehicle_clock_s"] = 100.0 + t[:, None] * np.array(rates)[None, :]
    return rec


def test_clocks_off_for_a_thousand_vehicles_are_one_short_line() -> None:
    rates = [1.0] * 10 + [1.4] * 600 + [1.71] * 390  # 990 of 1000 off by more than 5 %
    notes = Notes()
    notes._note_slow_clocks(_record(rates))
    assert len(notes.said) == 1
    line = notes.said[0]
    assert "\n" not in line and len(line) < 400, len(line)
    assert f"and {990 - MAX_NAMED} more; 1.40x to 1.71x" in line
    assert "11: 1.40x" in line and "1: 1.00x" not in line  # the first off vehicle is sysid 11


def test_a_few_clocks_off_are_each_named() -> None:
    notes = Notes()
    notes._note_slow_clocks(_record([1.0, 0.8, 1.0, 1.3]))
    assert len(notes.said) == 1 and "2: 0.80x, 4: 1.30x;" in notes.said[0]
    assert "more" not in notes.said[0]
    quiet = Notes()
    quiet._note_slow_clocks(_record([1.0, 1.02]))
    assert quiet.said == []
