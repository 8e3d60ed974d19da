"""The tick loop's own stalls (``Ticks._note_stall``) and the silence rule they feed
(``Ticks._link_lost``), without sockets: a vehicle is judged only on time the ground station
was listening, and a machine that keeps stalling is told so without a line per stall."""

from __future__ import annotations

import math

import numpy as np

from gcs.swarm.options import FlightOptions
from gcs.swarm.ticks import STALL_SAY_EVERY_S, Ticks

DT = 0.05


class Loop(Ticks):
    """Just the state the two methods use."""

    def __init__(self) -> None:
        self.options = FlightOptions()
        self._last_tick_at: float | None = None
        self._listening_since = -math.inf
        self._stall_said_at = -math.inf
        self._stalls_unsaid = 0
        self.notes: list[str] = []

    def note(self, msg: str) -> None:
        self.notes.append(msg)


def lost(loop: Loop, now: float, last_heard: float) -> bool:
    return bool(loop._link_lost(now, np.array([last_heard]), np.array([last_heard]))[0])


def test_silence_during_the_loops_own_stall_does_not_lose_a_vehicle() -> None:
    loop = Loop()
    for k in range(20):
        loop._note_stall(k * DT, DT)
    # frozen from t = 0.95 to 4.95; the vehicle was last heard just before
    loop._note_stall(4.95, DT)
    assert not lost(loop, 4.95, 0.95)
    assert len(loop.notes) == 1 and "stalled for 4.0 s" in loop.notes[0]
    # still silent once the loop listens again: lost after the heartbeat timeout (3 s)
    for k in range(1, 80):
        loop._note_stall(4.95 + k * DT, DT)
    assert not lost(loop, 4.95 + 2.9, 0.95)
    assert lost(loop, 4.95 + 3.1, 0.95)
    # without a stall the same silence is a loss as before
    assert lost(Loop(), 4.1, 0.95)


def test_late_ticks_are_no_stall_and_repeated_stalls_get_one_line_per_period() -> None:
    loop = Loop()
    t = 0.0
    loop._note_stall(t, DT)
    t += 3 * DT  # a late tick skips a few periods: not a stall
    loop._note_stall(t, DT)
    assert loop._listening_since == -math.inf and not loop.notes
    t += 2.0  # the first stall is said
    loop._note_stall(t, DT)
    assert len(loop.notes) == 1
    for _ in range(3):  # three more of 1.5 s, within STALL_SAY_EVERY_S of it: counted
        t += 1.5
        loop._note_stall(t, DT)
        t += DT
        loop._note_stall(t, DT)
    assert len(loop.notes) == 1
    t += STALL_SAY_EVERY_S  # the next one is said, with the count of those not said
    loop._note_stall(t, DT)
    assert len(loop.notes) == 2 and "(3 more such stalls since the last line)" in loop.notes[1]
