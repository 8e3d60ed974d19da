"""Where each vehicle of a flight is, as one sans-IO state machine per vehicle.

Every change of a vehicle's flight phase goes through ``FleetState.fire`` with an ``Event``;
the explicit transition table ``TRANSITIONS`` says which events a phase takes (in the style of
h11's ``_state.py``). The phase also decides the controller ``Status`` (ACTIVE vehicles are
flown by the law, all others are obstacles), so phase and status can never disagree. An event
a phase does not take changes nothing and is reported back (``fire`` returns False): a late
"arrived" for a vehicle already landing, say, is not an error. No I/O, no clock.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from gcs.control import Status


class Phase(StrEnum):
    """Where one vehicle is in the flight (what the live view shows as status)."""

    WAITING = "waiting"  # discovered, bring-up not finished
    CLIMBING = "climbing"  # armed, being placed on its start point
    READY = "ready"  # hovering on its start, waiting for the others
    FLYING = "flying"  # flown by the law
    ARRIVED = "arrived"  # inside the arrival radius, holding there
    LANDING = "landing"  # told to land (the autopilot's own landing), not yet disarmed
    LANDED = "landed"  # disarmed on the ground
    LOST = "lost"  # link silent: an obstacle at its last position
    REACQUIRING = "reacquiring"  # link back: taking the vehicle under control again
    UNCOMMANDED = "uncommanded"  # left our mode (pilot or its own failsafe): an obstacle
    FENCED = "fenced"  # left the geofence: taken out of the flight, held
    STOPPED = "stopped"  # operator stop or a refused placing: told to hold


class Event(StrEnum):
    ARMED = "armed"  # start sequence done: placing begins
    PLACED = "placed"  # on its start point
    GO = "go"  # t = 0: every vehicle on its start
    ARRIVED_HOLD = "arrived, holding"
    ARRIVED_LAND = "arrived, landing"
    LAND = "told to land"  # low battery, a stop, a failed bring-up
    HOLD = "told to hold"  # a stop with --on-stop hold, a runaway
    DISARMED = "disarmed"
    LINK_LOST = "link lost"
    LINK_BACK = "link back"
    REACQUIRED = "re-acquired"  # back in our mode, flown again
    MODE_LEFT = "left our mode"
    FENCE = "outside the geofence"


#: the phases of a vehicle that may be in the air
AIRBORNE = (
    Phase.CLIMBING,
    Phase.READY,
    Phase.FLYING,
    Phase.ARRIVED,
    Phase.LANDING,
    Phase.UNCOMMANDED,
    Phase.FENCED,
    Phase.STOPPED,
    Phase.REACQUIRING,
)

#: (phase, event) -> next phase. Anything not listed is ignored.
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (Phase.WAITING, Event.ARMED): Phase.CLIMBING,
    (Phase.CLIMBING, Event.ARMED): Phase.CLIMBING,  # armed again after an auto-disarm
    (Phase.WAITING, Event.DISARMED): Phase.LANDED,  # could not be brought up: stays down
    (Phase.CLIMBING, Event.PLACED): Phase.READY,
    (Phase.READY, Event.GO): Phase.FLYING,
    (Phase.FLYING, Event.ARRIVED_HOLD): Phase.ARRIVED,
    (Phase.FLYING, Event.ARRIVED_LAND): Phase.LANDING,
    (Phase.FLYING, Event.DISARMED): Phase.LANDED,
    (Phase.FLYING, Event.MODE_LEFT): Phase.UNCOMMANDED,
    (Phase.FLYING, Event.FENCE): Phase.FENCED,
    (Phase.UNCOMMANDED, Event.REACQUIRED): Phase.FLYING,
    (Phase.UNCOMMANDED, Event.DISARMED): Phase.LANDED,
    (Phase.LOST, Event.LINK_BACK): Phase.REACQUIRING,
    (Phase.REACQUIRING, Event.REACQUIRED): Phase.FLYING,
    (Phase.REACQUIRING, Event.MODE_LEFT): Phase.UNCOMMANDED,
    (Phase.REACQUIRING, Event.DISARMED): Phase.LANDED,
    (Phase.LANDING, Event.DISARMED): Phase.LANDED,
    (Phase.ARRIVED, Event.DISARMED): Phase.LANDED,
    (Phase.STOPPED, Event.DISARMED): Phase.LANDED,
    (Phase.FENCED, Event.DISARMED): Phase.LANDED,
    **{(p, Event.LINK_LOST): Phase.LOST for p in (*AIRBORNE, Phase.WAITING)},
    **{
        (p, Event.LAND): Phase.LANDING for p in (*AIRBORNE, Phase.WAITING) if p is not Phase.LANDING
    },
    **{
        (p, Event.HOLD): Phase.STOPPED
        for p in (
            Phase.WAITING,
            Phase.CLIMBING,
            Phase.READY,
            Phase.FLYING,
            Phase.REACQUIRING,
            Phase.UNCOMMANDED,
        )
    },
}

STATUS_OF: dict[Phase, Status] = {
    Phase.WAITING: Status.ACTIVE,
    Phase.CLIMBING: Status.ACTIVE,
    Phase.READY: Status.ACTIVE,
    Phase.FLYING: Status.ACTIVE,
    Phase.ARRIVED: Status.LANDED,
    Phase.LANDING: Status.LANDED,
    Phase.LANDED: Status.LANDED,
    Phase.LOST: Status.LOST,
    Phase.REACQUIRING: Status.FAILSAFE,
    Phase.UNCOMMANDED: Status.FAILSAFE,
    Phase.FENCED: Status.FAILSAFE,
    Phase.STOPPED: Status.FAILSAFE,
}


#: each phase's number in ``FleetState.code``
PHASE_CODE: dict[Phase, int] = {p: k for k, p in enumerate(Phase)}


class FleetState:
    """The phases of N vehicles and the controller status array they imply (and the phases
    as numbers, ``code``, so that a tick finds the vehicles of a phase without a loop)."""

    def __init__(self, n: int) -> None:
        self.phase: list[Phase] = [Phase.WAITING] * n
        self.code: NDArray[np.int8] = np.full(n, PHASE_CODE[Phase.WAITING], dtype=np.int8)
        self.status: NDArray[np.int64] = np.full(n, int(Status.ACTIVE), dtype=np.int64)
        self.before_lost: list[Phase | None] = [None] * n
        self.history: list[tuple[int, Phase, Event, Phase]] = []

    def fire(self, i: int, event: Event) -> bool:
        """Apply ``event`` to vehicle ``i``; False (nothing changes) if its phase ignores it."""
        old = self.phase[i]
        new = TRANSITIONS.get((old, event))
        if new is None:
            return False
        if new is Phase.LOST:
            self.before_lost[i] = old
        self.phase[i] = new
        self.code[i] = PHASE_CODE[new]
        self.status[i] = int(STATUS_OF[new])
        self.history.append((i, old, event, new))
        return True

    def fire_all(self, event: Event) -> list[int]:
        """``event`` for every vehicle; the indices that changed."""
        return [i for i in range(len(self.phase)) if self.fire(i, event)]

    def where(self, *phases: Phase) -> list[int]:
        return self.among(*phases).tolist()  # type: ignore[no-any-return]

    def among(self, *phases: Phase) -> NDArray[np.intp]:
        """The indices of the vehicles in one of ``phases``, ascending."""
        hit = self.code == PHASE_CODE[phases[0]]
        for p in phases[1:]:
            hit |= self.code == PHASE_CODE[p]
        return np.flatnonzero(hit)
