"""The per-vehicle flight state machine, socket-free: its table, and that phase and the
controller status never disagree."""

from __future__ import annotations

import pytest

from gcs.control import Status
from gcs.swarm.flight_stages import EndCause, FlightStages, Stage, StageEvent
from gcs.swarm.states import STATUS_OF, TRANSITIONS, Event, FleetState, Phase


def test_a_normal_flight_walks_the_table_and_only_flying_is_flown() -> None:
    fleet = FleetState(2)
    assert fleet.fire(0, Event.ARMED) and fleet.fire(0, Event.PLACED)
    assert fleet.fire_all(Event.GO) == [0]  # vehicle 1 is still waiting: GO passes it by
    assert fleet.phase == [Phase.FLYING, Phase.WAITING]
    assert list(fleet.status) == [Status.ACTIVE, Status.ACTIVE]
    assert fleet.fire(0, Event.ARRIVED_LAND) and fleet.status[0] == Status.LANDED
    assert not fleet.fire(0, Event.ARRIVED_LAND)  # a late repeat changes nothing
    assert fleet.fire(0, Event.DISARMED) and fleet.phase[0] is Phase.LANDED


def test_lost_then_back_remembers_what_the_vehicle_was_doing() -> None:
    fleet = FleetState(1)
    for ev in (Event.ARMED, Event.PLACED, Event.GO, Event.LINK_LOST):
        fleet.fire(0, ev)
    assert fleet.phase[0] is Phase.LOST and fleet.status[0] == Status.LOST
    assert fleet.before_lost[0] is Phase.FLYING
    assert fleet.fire(0, Event.LINK_BACK) and fleet.status[0] == Status.FAILSAFE  # obstacle
    assert fleet.fire(0, Event.REACQUIRED) and fleet.phase[0] is Phase.FLYING


def test_leaving_our_mode_makes_an_obstacle_until_it_comes_back() -> None:
    fleet = FleetState(1)
    for ev in (Event.ARMED, Event.PLACED, Event.GO):
        fleet.fire(0, ev)
    assert fleet.fire(0, Event.MODE_LEFT) and fleet.status[0] == Status.FAILSAFE
    assert fleet.fire(0, Event.REACQUIRED) and fleet.status[0] == Status.ACTIVE


def test_every_phase_has_a_status_and_landed_is_final() -> None:
    assert set(STATUS_OF) == set(Phase)
    assert not [key for key in TRANSITIONS if key[0] is Phase.LANDED]
    # only FLYING (and the bring-up phases before it) are flown by the law
    active = {p for p, s in STATUS_OF.items() if s == Status.ACTIVE}
    assert active == {Phase.WAITING, Phase.CLIMBING, Phase.READY, Phase.FLYING}
    # every airborne phase can be told to land
    for phase in Phase:
        if phase not in (Phase.LANDING, Phase.LANDED, Phase.LOST):
            assert (phase, Event.LAND) in TRANSITIONS, phase


def test_the_flight_stage_walks_its_table_and_keeps_the_first_cause() -> None:

    stages = FlightStages()
    assert stages.stage is Stage.DISCOVERING and not stages.started
    stages.advance(StageEvent.FOUND)
    stages.advance(StageEvent.GO)
    assert stages.started and stages.stage is Stage.FLYING
    stages.advance(StageEvent.STOP, EndCause.TIMED_OUT)
    assert stages.timed_out and not stages.aborted
    stages.advance(StageEvent.DONE)
    assert stages.ended and stages.started  # it flew, and that stays known after the end
    with pytest.raises(RuntimeError, match="does not take"):
        stages.advance(StageEvent.GO)  # an ended flight never flies again


def test_a_stop_must_say_why_and_bring_up_can_stop_before_flying() -> None:

    stages = FlightStages()
    stages.advance(StageEvent.FOUND)
    with pytest.raises(ValueError, match="cause"):
        stages.advance(StageEvent.STOP)
    stages.advance(StageEvent.STOP, EndCause.ABORTED)
    assert stages.stage is Stage.STOPPING and stages.aborted and not stages.started
