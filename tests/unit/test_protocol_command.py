"""Command client (sans-IO): ACK matching, retries, timeout, IN_PROGRESS, refusals."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.command import CommandRequest, CommandStatus, CommandTransaction
from tests.support.linkutil import VehicleSide

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def ack(command: int, result: int, progress: int = 0) -> mavlink.MAVLink_command_ack_message:
    return mavlink.MAVLink_command_ack_message(command, result, progress, 0, 255, 190)


def arm_request(sysid: int = 1) -> CommandRequest:
    return CommandRequest.make(ARM, 1.0, target_system=sysid, target_component=1)


def test_accepted_on_first_ack() -> None:
    v = VehicleSide(sysid=1)
    tx = CommandTransaction(arm_request(), own_system=255, own_component=190)
    (sent,) = tx.start(0.0)
    assert sent.get_type() == "COMMAND_LONG"
    assert (sent.command, sent.param1, sent.confirmation) == (ARM, 1.0, 0)
    assert (sent.target_system, sent.target_component) == (1, 1)
    tx.receive(v.recv(ack(ARM, mavlink.MAV_RESULT_ACCEPTED)), 0.2)
    assert tx.done and tx.outcome is not None and tx.outcome.ok
    assert tx.outcome.attempts == 1


def test_retries_with_rising_confirmation_then_times_out_loudly() -> None:
    tx = CommandTransaction(arm_request(), timeout_s=1.0, retries=3)
    sent = tx.start(0.0)
    t = 0.0
    assert tx.poll(0.5) == []  # not yet due
    while not tx.done:
        t += 1.0
        sent += tx.poll(t)
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]
    assert tx.outcome is not None and tx.outcome.status is CommandStatus.TIMED_OUT
    assert tx.outcome.result is None and tx.outcome.attempts == 4
    assert "MAV_CMD_COMPONENT_ARM_DISARM" in tx.outcome.describe()
    assert "no ACK after 4 attempt" in tx.outcome.describe()


def test_ack_for_other_command_or_other_vehicle_is_ignored() -> None:
    other_vehicle = VehicleSide(sysid=2)
    same_vehicle = VehicleSide(sysid=1)
    tx = CommandTransaction(arm_request(sysid=1))
    tx.start(0.0)
    tx.receive(other_vehicle.recv(ack(ARM, mavlink.MAV_RESULT_ACCEPTED)), 0.1)
    tx.receive(
        same_vehicle.recv(ack(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_ACCEPTED)), 0.1
    )
    assert not tx.done
    tx.receive(same_vehicle.recv(ack(ARM, mavlink.MAV_RESULT_ACCEPTED)), 0.2)
    assert tx.outcome is not None and tx.outcome.ok


def test_ack_addressed_to_another_gcs_is_ignored() -> None:
    v = VehicleSide(sysid=1)
    tx = CommandTransaction(arm_request(), own_system=255, own_component=190)
    tx.start(0.0)
    other_gcs_ack = mavlink.MAVLink_command_ack_message(ARM, 0, 0, 0, 254, 190)
    tx.receive(v.recv(other_gcs_ack), 0.1)
    assert not tx.done


def test_in_progress_stops_retries_and_extends_the_wait() -> None:
    v = VehicleSide()
    tx = CommandTransaction(arm_request(), timeout_s=1.0, retries=3, in_progress_timeout_s=5.0)
    tx.start(0.0)
    tx.receive(v.recv(ack(ARM, mavlink.MAV_RESULT_IN_PROGRESS, progress=40)), 0.5)
    assert tx.status is CommandStatus.IN_PROGRESS
    # well past the normal 1 s timeout: no retry is sent while the vehicle works on it
    assert tx.poll(1.5) == [] and tx.poll(5.0) == []
    assert not tx.done
    tx.receive(v.recv(ack(ARM, mavlink.MAV_RESULT_ACCEPTED)), 5.2)
    assert tx.outcome is not None and tx.outcome.ok and tx.outcome.progress == 40
    assert tx.attempts == 1


def test_in_progress_that_never_finishes_times_out() -> None:
    v = VehicleSide()
    tx = CommandTransaction(arm_request(), in_progress_timeout_s=3.0)
    tx.start(0.0)
    tx.receive(v.recv(ack(ARM, mavlink.MAV_RESULT_IN_PROGRESS)), 0.2)
    tx.poll(3.3)
    assert tx.outcome is not None and tx.outcome.status is CommandStatus.TIMED_OUT


def test_refusal_reports_the_result_code() -> None:
    v = VehicleSide()
    tx = CommandTransaction(arm_request())
    tx.start(0.0)
    tx.poll(1.0)  # one retry
    tx.receive(v.recv(ack(ARM, mavlink.MAV_RESULT_DENIED)), 1.1)
    out = tx.outcome
    assert out is not None and not out.ok and out.status is CommandStatus.REFUSED
    assert out.result == mavlink.MAV_RESULT_DENIED and out.attempts == 2
    assert "MAV_RESULT_DENIED" in out.describe()


def test_command_int_carries_frame_and_integer_coordinates() -> None:
    req = CommandRequest.make(
        mavlink.MAV_CMD_DO_REPOSITION,
        -1,
        0,
        0,
        0,
        473977420,
        85455940,
        10.0,
        target_system=3,
        use_int=True,
    )
    (msg,) = CommandTransaction(req).start(0.0)
    assert msg.get_type() == "COMMAND_INT"
    assert (msg.x, msg.y, msg.z) == (473977420, 85455940, 10.0)
    assert msg.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
