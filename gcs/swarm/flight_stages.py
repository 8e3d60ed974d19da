"""Where the flight as a whole is: one small sans-IO state machine beside the per-vehicle one.

Why: a flight's own progress was five booleans that had to agree (flying, stop requested,
stopping, aborted, timed out). Here it is one stage, changed only by ``advance`` through the
explicit table ``STAGE_TRANSITIONS`` (the style of ``states.py``), and the reason it ended. An
operator's stop is a request, not a stage: it may come at any time and the flight loop acts on
it at its next step. No I/O, no clock.
"""

from __future__ import annotations

from enum import StrEnum


class Stage(StrEnum):
    DISCOVERING = "discovering"  # waiting for every scenario vehicle's HEARTBEAT
    BRINGING_UP = "bringing up"  # arming and placing each vehicle on its start
    FLYING = "flying"  # t >= 0: the law flies the swarm
    STOPPING = "stopping"  # holding / landing what is still up, waiting for disarms
    ENDED = "ended"


class EndCause(StrEnum):
    """Why the flight went to STOPPING."""

    COMPLETED = "completed"  # every vehicle arrived, landed or was lost
    OPERATOR = "operator stop"  # Ctrl-C, SIGTERM, the web map's hold-all / land-all
    TIMED_OUT = "timed out"  # the flight's time budget ran out
    ABORTED = "aborted"  # bring-up or flight failed: every armed vehicle lands


class StageEvent(StrEnum):
    FOUND = "every vehicle found"
    GO = "every vehicle on its start"
    STOP = "stop"
    DONE = "every vehicle left landed or holding"


#: (stage, event) -> next stage; any other pair is a programming error
STAGE_TRANSITIONS: dict[tuple[Stage, StageEvent], Stage] = {
    (Stage.DISCOVERING, StageEvent.FOUND): Stage.BRINGING_UP,
    (Stage.BRINGING_UP, StageEvent.GO): Stage.FLYING,
    (Stage.DISCOVERING, StageEvent.STOP): Stage.STOPPING,
    (Stage.BRINGING_UP, StageEvent.STOP): Stage.STOPPING,
    (Stage.FLYING, StageEvent.STOP): Stage.STOPPING,
    (Stage.STOPPING, StageEvent.DONE): Stage.ENDED,
    (Stage.DISCOVERING, StageEvent.DONE): Stage.ENDED,  # nothing was found, nothing armed
}


class FlightStages:
    """The flight's stage, whether it ever flew, the operator's stop request and the cause."""

    def __init__(self) -> None:
        self.stage = Stage.DISCOVERING
        self.stop_requested = False
        self.cause: EndCause | None = None
        #: t = 0 has passed (stays True while stopping and after the end)
        self.started = False

    def advance(self, event: StageEvent, cause: EndCause | None = None) -> Stage:
        """Take ``event``; a STOP names its cause (the first one stands)."""
        nxt = STAGE_TRANSITIONS.get((self.stage, event))
        if nxt is None:
            raise RuntimeError(f"flight stage {self.stage} does not take {event!r}")
        if event is StageEvent.STOP:
            if cause is None:
                raise ValueError("a stop needs its cause")
            self.cause = self.cause or cause
        self.stage = nxt
        self.started = self.started or nxt is Stage.FLYING
        return nxt

    @property
    def timed_out(self) -> bool:
        return self.cause is EndCause.TIMED_OUT

    @property
    def aborted(self) -> bool:
        return self.cause is EndCause.ABORTED

    @property
    def ended(self) -> bool:
        return self.stage is Stage.ENDED
