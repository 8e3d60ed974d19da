"""Per-flavour sequences (sans-IO): ArduPilot's boot-time arm refusals, PX4's setpoint stream."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.command import CommandOutcome, CommandStatus
from gcs.link.protocol.intervals import interval_requests, legacy_stream_requests
from gcs.link.protocol.modes import Flavour
from gcs.link.protocol.sequences import (
    Failed,
    Finished,
    IssueCommand,
    SequenceMachine,
    VehicleStatus,
    WaitUntil,
    ardupilot_guided_takeoff,
    px4_offboard_start,
)
from gcs.link.session.autopilots import profile


def status(**kw: object) -> VehicleStatus:
    base = {
        "armed": False,
        "mode": "",
        "altitude_m": math.nan,
        "landed_state": 1,
        "setpoint_stream_s": 0.0,
    }
    base.update(kw)
    return VehicleStatus(**base)  # type: ignore[arg-type]


def answer(action: IssueCommand, result: int | None) -> CommandOutcome:
    st = (
        CommandStatus.TIMED_OUT
        if result is None
        else CommandStatus.ACCEPTED
        if result == mavlink.MAV_RESULT_ACCEPTED
        else CommandStatus.REFUSED
    )
    return CommandOutcome(action.request, st, result, attempts=1)


def test_ardupilot_arm_is_retried_through_the_ekf_wait_then_takes_off() -> None:
    m = SequenceMachine(ardupilot_guided_takeoff(5.0, arm_wait_s=60.0), target_system=2)
    t = 0.0
    a = m.next_action(t, status())
    assert isinstance(a, IssueCommand) and a.request.command == mavlink.MAV_CMD_DO_SET_MODE
    assert a.request.params[:2] == (1.0, 4.0)  # custom mode enabled, GUIDED
    m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), t)
    arm_attempts = 0
    while True:
        a = m.next_action(t, status(mode="GUIDED"))
        if isinstance(a, WaitUntil):
            t = a.t
            continue
        assert isinstance(a, IssueCommand)
        if a.request.command != mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            break
        arm_attempts += 1
        # refused (as ArduCopter does until its EKF uses GPS) for the first 40 s
        result = mavlink.MAV_RESULT_FAILED if t < 40.0 else mavlink.MAV_RESULT_ACCEPTED
        m.on_outcome(answer(a, result), t)
        t += 0.1
    assert arm_attempts > 10 and t >= 40.0
    assert a.request.command == mavlink.MAV_CMD_NAV_TAKEOFF and a.request.params[6] == 5.0
    m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), t)
    assert isinstance(m.next_action(t, status(armed=True, altitude_m=1.0)), WaitUntil)
    assert isinstance(m.next_action(t + 5, status(armed=True, altitude_m=4.8)), Finished)


def test_ardupilot_arm_refused_past_the_window_fails_with_the_reason() -> None:
    m = SequenceMachine(ardupilot_guided_takeoff(5.0, arm_wait_s=10.0), target_system=2)
    t = 0.0
    a = m.next_action(t, status())
    assert isinstance(a, IssueCommand)
    m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), t)
    while True:
        a = m.next_action(t, status())
        if isinstance(a, Failed):
            break
        if isinstance(a, WaitUntil):
            t = a.t
            continue
        assert isinstance(a, IssueCommand)
        m.on_outcome(answer(a, mavlink.MAV_RESULT_TEMPORARILY_REJECTED), t)
    assert t >= 10.0
    assert "arm failed" in a.error and "MAV_RESULT_TEMPORARILY_REJECTED" in a.error


def test_ardupilot_climb_abandoned_at_once_when_its_failsafe_takes_it() -> None:
    """ArduCopter's GCS failsafe switches a climbing vehicle to LAND: the climb wait fails
    the moment that is seen, not when its 60 s run out. Before it was seen armed in GUIDED
    (the registry's state lags the ACKs by a heartbeat or two) nothing is judged."""
    m = SequenceMachine(ardupilot_guided_takeoff(5.0), target_system=2)
    t = 0.0
    for _ in range(3):  # mode, arm, takeoff: accepted
        a = m.next_action(t, status())
        assert isinstance(a, IssueCommand)
        m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), t)
    # still shown disarmed in STABILIZE (lagging state): waits, no failure
    assert isinstance(m.next_action(0.5, status(mode="STABILIZE", altitude_m=0.0)), WaitUntil)
    assert isinstance(
        m.next_action(1.5, status(armed=True, mode="GUIDED", altitude_m=1.2)), WaitUntil
    )
    a = m.next_action(2.5, status(armed=True, mode="LAND", altitude_m=2.0))
    assert isinstance(a, Failed)
    assert "climb to 5 m abandoned" in a.error and "mode=LAND" in a.error
    # and a vehicle that keeps GUIDED still reaches its height
    m = SequenceMachine(ardupilot_guided_takeoff(5.0), target_system=2)
    for _ in range(3):
        a = m.next_action(0.0, status())
        m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), 0.0)
    assert isinstance(
        m.next_action(1.0, status(armed=True, mode="GUIDED", altitude_m=1.0)), WaitUntil
    )
    assert isinstance(
        m.next_action(9.0, status(armed=True, mode="GUIDED", altitude_m=4.9)), Finished
    )


def test_ardupilot_climb_never_seen_in_guided_is_abandoned_after_its_grace() -> None:
    """A ground-station stall between the takeoff's ACK and the climb wait: ArduCopter's
    failsafe took the vehicle before the wait first looked, so ``holds`` is never true. A
    status older than the ACKs is waited out for ``held_within_s`` (5 s), not for the 60 s
    climb budget."""
    m = SequenceMachine(ardupilot_guided_takeoff(5.0), target_system=2)
    for _ in range(3):  # mode, arm, takeoff: accepted
        a = m.next_action(0.0, status())
        m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), 0.0)
    landing = status(armed=True, mode="LAND", altitude_m=0.8)
    for t in (0.0, 2.0, 4.9):
        assert isinstance(m.next_action(t, landing), WaitUntil)
    a = m.next_action(5.1, landing)
    assert isinstance(a, Failed)
    assert "climb to 5 m abandoned: not seen in our control within 5 s" in a.error
    assert "mode=LAND" in a.error


def test_denied_is_not_retried() -> None:
    m = SequenceMachine(ardupilot_guided_takeoff(5.0), target_system=2)
    a = m.next_action(0.0, status())
    assert isinstance(a, IssueCommand)
    m.on_outcome(answer(a, mavlink.MAV_RESULT_DENIED), 0.0)
    assert isinstance(m.next_action(0.1, status()), Failed)


def test_px4_waits_for_the_setpoint_stream_before_offboard() -> None:
    m = SequenceMachine(px4_offboard_start(min_stream_s=1.0), target_system=1)
    assert isinstance(m.next_action(0.0, status(setpoint_stream_s=0.0)), WaitUntil)
    assert isinstance(m.next_action(0.5, status(setpoint_stream_s=0.5)), WaitUntil)
    a = m.next_action(1.1, status(setpoint_stream_s=1.1))
    assert isinstance(a, IssueCommand) and a.request.command == mavlink.MAV_CMD_DO_SET_MODE
    assert a.request.params[:3] == (1.0, 6.0, 0.0)  # custom main mode 6 = OFFBOARD
    m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), 1.1)
    a = m.next_action(1.2, status(setpoint_stream_s=1.2))
    assert isinstance(a, IssueCommand) and a.request.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    m.on_outcome(answer(a, mavlink.MAV_RESULT_ACCEPTED), 1.2)
    assert isinstance(m.next_action(1.3, status(armed=True, mode="OFFBOARD")), Finished)


def test_px4_without_setpoints_fails_instead_of_switching() -> None:
    m = SequenceMachine(px4_offboard_start(timeout_s=2.0), target_system=1)
    t = 0.0
    while not isinstance(a := m.next_action(t, status()), Failed):
        assert not isinstance(a, IssueCommand)
        t += 0.5
    assert "setpoint stream" in a.error


def test_land_per_flavour() -> None:
    (px4,) = profile(Flavour.PX4).land()
    (apm,) = profile(Flavour.ARDUPILOT).land()
    assert px4.params == (1.0, 4, 6)  # AUTO.LAND
    assert apm.params == (1.0, 9)  # LAND


def test_interval_requests_ask_position_at_the_control_rate() -> None:
    reqs = interval_requests(5, 1, 20.0)
    by_msg = {int(r.params[0]): r.params[1] for r in reqs}
    assert by_msg[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == 50_000.0  # µs
    assert by_msg[mavlink.MAVLINK_MSG_ID_SYS_STATUS] == 1_000_000.0
    assert all(r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for r in reqs)
    legacy = legacy_stream_requests(5, 1, 20.0)
    assert all(m.req_message_rate == 20 and m.start_stop == 1 for m in legacy)
