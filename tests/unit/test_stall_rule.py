"""The tick loop's own stalls (``StallRule.note_stall``) and the silence rule they feed
(``StallRule.link_lost``), without sockets: a vehicle is judged only on time the ground station
was listening, and a machine that keeps stalling is told so without a line per stall."""

from __future__ import annotations

import math

import numpy as np

from gcs.swarm.stall_rule import STALL_SAY_EVERY_S, StallRule

DT = 0.05


class Loop(StallRule):
    """The rule with its notes kept (a 3 s heartbeat timeout at 20 Hz, the defaults)."""

    def __init__(self) -> None:
        self.notes: list[str] = []
        super().__init__(3.0, 20.0, self.notes.append)


def lost(loop: Loop, now: float, last_heard: float) -> bool:
    return bool(loop.link_lost(now, np.array([last_heard]), np.array([last_heard]))[0])


def test_silence_during_the_loops_own_stall_does_not_lose_a_vehicle() -> None:
    loop = Loop()
    for k in range(20):
        loop.note_stall(k * DT, DT)
    # frozen from t = 0.95 to 4.95; the vehicle was last heard just before
    loop.note_stall(4.95, DT)
    assert not lost(loop, 4.95, 0.95)
    assert len(loop.notes) == 1 and "stalled for 4.0 s" in loop.notes[0]
    # still silent once the loop listens again: lost after the heartbeat timeout (3 s)
    for k in range(1, 80):
        loop.note_stall(4.95 + k * DT, DT)
    assert not lost(loop, 4.95 + 2.9, 0.95)
    assert lost(loop, 4.95 + 3.1, 0.95)
    # without a stall the same silence is a loss as before
    assert lost(Loop(), 4.1, 0.95)


def test_late_ticks_are_no_stall_and_repeated_stalls_get_one_line_per_period() -> None:
    loop = Loop()
    t = 0.0
    loop.note_stall(t, DT)
    t += 3 * DT  # a late tick skips a few periods: not a stall
    loop.note_stall(t, DT)
    assert loop._listening_since == -math.inf and not loop.notes
    t += 2.0  # the first stall is said
    loop.note_stall(t, DT)
    assert len(loop.notes) == 1
    for _ in range(3):  # three more of 1.5 s, within STALL_SAY_EVERY_S of it: counted
        t += 1.5
        loop.note_stall(t, DT)
        t += DT
        loop.note_stall(t, DT)
    assert len(loop.notes) == 1
    t += STALL_SAY_EVERY_S  # the next one is said, with the count of those not said
    loop.note_stall(t, DT)
    assert len(loop.notes) == 2 and "(3 more such stalls since the last line)" in loop.notes[1]
