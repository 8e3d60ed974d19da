"""The autopilot state machines without sockets: messages in, replies out, physics stepped here."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot import Autopilot, make_autopilot, px4_custom_mode
from sim_vehicle_stub.params import PX4_PARAMS, ParamStore
from sim_vehicle_stub.telemetry import TelemetryScheduler, battery_remaining_pct, build_message
from sim_vehicle_stub.world import GeoRef, World

HOME = (47.397742, 8.545594, 488.0)
GCS = (255, 190)


def _vehicle(flavour: str, boot_time_s: float = 0.0) -> tuple[Autopilot, World]:
    world = World(GeoRef(*HOME), np.array([HOME]), np.array([100.0]), np.array([0.0]))
    telemetry = TelemetryScheduler(1, flavour, 0.0)
    return make_autopilot(flavour, 0, 1, world, telemetry, 0.0, boot_time_s), world


def _cmd(ap: Autopilot, now: float, command: int, *params: float) -> tuple[int, list[str]]:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
    out = ap.handle(msg, now, GCS)
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command and acks[0].target_system == 255
    texts = [str(m.text) for m in out if m.get_type() == "STATUSTEXT"]
    return acks[0].result, texts


def _fly(ap: Autopilot, world: World, t0: float, seconds: float) -> float:
    t = t0
    for k in range(int(seconds * 100)):
        world.step(0.01)
        t += 0.01
        if k % 5 == 0:
            ap.tick(t)
    return t


ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE


def test_px4_arming_refused_while_booting_force_flag_honoured() -> None:
    ap, _ = _vehicle("px4", boot_time_s=8.0)
    result, texts = _cmd(ap, 1.0, ARM, 1)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and texts
    assert not ap.armed
    assert _cmd(ap, 1.0, ARM, 1, 21196)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert ap.armed
    assert _cmd(ap, 9.0, ARM, 0)[0] == mavlink.MAV_RESULT_ACCEPTED and not ap.armed
    assert _cmd(ap, 9.0, ARM, 1)[0] == mavlink.MAV_RESULT_ACCEPTED  # ready after boot


def test_px4_mode_numbers_and_takeoff_then_loiter() -> None:
    ap, world = _vehicle("px4")
    assert _cmd(ap, 0.1, SET_MODE, 1, 4, 3)[0] == 0
    assert ap.custom_mode == px4_custom_mode(4, 3) and ap.mode_name() == "AUTO.LOITER"
    assert _cmd(ap, 0.1, SET_MODE, 1, 3)[0] == 0 and ap.mode_name() == "POSCTL"
    # OFFBOARD without setpoints: ACKed but not entered while disarmed (PX4 1.15 SITL)
    assert _cmd(ap, 0.1, SET_MODE, 1, 6)[0] == 0 and ap.mode_name() == "POSCTL"
    assert _cmd(ap, 0.1, SET_MODE, 1, 1)[0] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no RC
    assert _cmd(ap, 0.1, SET_MODE, 1, 4, 4)[0] != 0  # AUTO.MISSION without a mission
    assert _cmd(ap, 0.1, 31000)[0] == mavlink.MAV_RESULT_UNSUPPORTED
    assert _cmd(ap, 0.1, ARM, 1)[0] == 0
    assert _cmd(ap, 0.1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan"))[0] == 0
    assert ap.mode_name() == "AUTO.TAKEOFF"
    _fly(ap, world, 0.1, 8.0)
    assert ap.mode_name() == "AUTO.LOITER"
    assert world.fleet.p[0, 2] == pytest.approx(ap.params["MIS_TAKEOFF_ALT"], abs=0.35)


def test_ardupilot_mode_numbers_and_guided_only_takeoff() -> None:
    ap, world = _vehicle("ardupilot")
    assert ap.mode_name() == "STABILIZE" and ap.custom_mode == 0
    for number, name in ((5, "LOITER"), (17, "BRAKE"), (2, "ALT_HOLD"), (4, "GUIDED")):
        assert _cmd(ap, 0.1, SET_MODE, 1, number)[0] == 0 and ap.mode_name() == name
    assert _cmd(ap, 0.1, SET_MODE, 1, 42)[0] == mavlink.MAV_RESULT_FAILED
    assert _cmd(ap, 0.1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)[0] == 4  # disarmed
    assert _cmd(ap, 0.1, ARM, 1)[0] == 0
    assert _cmd(ap, 0.1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)[0] == 0
    t = _fly(ap, world, 0.1, 10.0)
    assert world.fleet.p[0, 2] == pytest.approx(5.0, abs=0.35)
    assert _cmd(ap, t, SET_MODE, 1, 9)[0] == 0  # LAND: down, then disarm by itself
    _fly(ap, world, t, 15.0)
    assert not ap.armed and ap.landed


def test_param_store_bytewise_ints_for_px4() -> None:
    store = ParamStore(PX4_PARAMS, bytewise_ints=True)
    store.set("MAV_SYS_ID", 42)
    name, wire, ptype = store.entry(store.index_of("MAV_SYS_ID"))
    assert (name, ptype) == ("MAV_SYS_ID", mavlink.MAV_PARAM_TYPE_INT32)
    assert wire != 42.0 and store.from_wire(name, wire, ptype) == 42.0
    with pytest.raises(KeyError):
        store.set("NO_SUCH_PARAM", 1.0)


def test_scheduler_due_pairs_follow_intervals() -> None:
    sched = TelemetryScheduler(3, "ardupilot", 0.0)
    assert sched.set_interval(1, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0.1)
    assert not sched.set_interval(1, 9999, 0.1)
    sent = 0
    for k in range(1, 101):  # 1 s in 10 ms steps
        rows, cols = sched.due(k * 0.01)
        sent += int(np.sum((rows == 1) & (cols == 4)))  # ATTITUDE column of vehicle 1
    assert sent == 10
    assert sched.rate_hz(0, mavlink.MAVLINK_MSG_ID_ATTITUDE) == 0.0  # ArduPilot: not asked


def test_ardupilot_stream_rate_parameters_drive_telemetry() -> None:
    ap, _ = _vehicle("ardupilot")
    gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert ap.telemetry.rate_hz(0, gpi) == 0.0
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MAV1_POSITION", 5.0, 6)
    echo = ap.handle(msg, 0.1, GCS)
    assert echo[0].get_type() == "PARAM_VALUE" and echo[0].param_value == 5.0
    assert ap.telemetry.rate_hz(0, gpi) == pytest.approx(5.0)
    assert ap.telemetry.rate_hz(0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(5.0)
    stop = mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)
    ap.handle(stop, 0.2, GCS)
    assert ap.telemetry.rate_hz(0, gpi) == 0.0 and ap.params["MAV1_POSITION"] == 0


@pytest.mark.parametrize(
    ("flavour", "sys_status", "battery_status"),
    [("px4", 10, 10), ("ardupilot", 9, 9)],
)
def test_battery_remaining_rounds_like_each_firmware(
    flavour: str, sys_status: int, battery_status: int
) -> None:
    """A 10 % pack just after arming (9.99 % left): PX4 rounds up (SYS_STATUS ceilf) and to
    nearest (BATTERY_STATUS roundf), ArduPilot truncates into a uint8_t."""
    world = World(GeoRef(*HOME), np.array([HOME]), np.array([10.0]), np.array([0.0]))
    ap = make_autopilot(flavour, 0, 1, world, TelemetryScheduler(1, flavour, 0.0), 0.0, 0.0)
    assert _cmd(ap, 0.0, ARM, 1, 21196)[0] == mavlink.MAV_RESULT_ACCEPTED
    t = _fly(ap, world, 0.0, 0.5)
    assert 9.9 < world.fleet.battery[0] < 10.0
    sys_msg = build_message(ap, mavlink.MAVLINK_MSG_ID_SYS_STATUS, t)
    batt_msg = build_message(ap, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, t)
    assert sys_msg.battery_remaining == sys_status
    assert batt_msg.battery_remaining == battery_status


def test_px4_battery_status_rounds_to_nearest_and_sys_status_up() -> None:
    assert battery_remaining_pct("px4", mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 42.4) == 42
    assert battery_remaining_pct("px4", mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 42.5) == 43
    assert battery_remaining_pct("px4", mavlink.MAVLINK_MSG_ID_SYS_STATUS, 42.01) == 43
    assert battery_remaining_pct("px4", mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.0) == 0
    assert battery_remaining_pct("ardupilot", mavlink.MAVLINK_MSG_ID_SYS_STATUS, 42.99) == 42


def _setpoint(ap: Autopilot, now: float, vd: float = 0.0) -> None:
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 0.0, 0.0, vd, 0, 0, 0, 0, 0
    )
    ap.handle(msg, now, GCS)


def test_px4_keeps_an_offboard_request_until_setpoints_come() -> None:
    """As PX4 1.15 SITL does: OFFBOARD asked for without a stream is ACKed and the vehicle
    stays in its mode, with no text; the first setpoints then put it in OFFBOARD. Once armed
    and flying, a request without a stream is refused with PX4's text."""
    ap, world = _vehicle("px4")
    assert ap.mode_name() == "AUTO.LOITER"
    result, texts = _cmd(ap, 1.0, SET_MODE, 1, 6)
    assert result == mavlink.MAV_RESULT_ACCEPTED and texts == []
    assert ap.mode_name() == "AUTO.LOITER"
    _setpoint(ap, 1.5)
    assert ap.mode_name() == "OFFBOARD"
    # a later request for another mode replaces the standing one
    ap2, _ = _vehicle("px4")
    _cmd(ap2, 1.0, SET_MODE, 1, 6)
    _cmd(ap2, 1.1, SET_MODE, 1, 4, 3)
    _setpoint(ap2, 1.5)
    assert ap2.mode_name() == "AUTO.LOITER"
    # armed in flight, no stream for a while: refused, with the text
    for k in range(40):
        _setpoint(ap, 1.5 + 0.05 * k, vd=-1.0)
    assert _cmd(ap, 3.5, ARM, 1)[0] == 0
    t = 3.5
    for _ in range(60):
        _setpoint(ap, t, vd=-1.0)
        t = _fly(ap, world, t, 0.05)
    assert not ap.landed
    _cmd(ap, t, SET_MODE, 1, 4, 3)
    t = _fly(ap, world, t, 1.0)
    result, texts = _cmd(ap, t, SET_MODE, 1, 6)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts == ["Switching to Offboard is currently not available"]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("yaw_mask", [1024, 0])
def test_a_velocity_setpoint_leaves_the_same_guidance_on_the_short_path_and_the_general_one(
    flavour: str, yaw_mask: int
) -> None:
    """The velocity stream's short path (LOCAL_NED, velocity only) sets exactly the targets,
    heading and phase the general setpoint path does (reached here through BODY_NED at heading
    0, where the rotation is the identity)."""
    worlds = []
    for frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
        ap, world = _vehicle(flavour)
        ap.arm(0.0)
        ap.custom_mode = (
            px4_custom_mode(6) if flavour == "px4" else mavlink.COPTER_MODE_GUIDED  # OFFBOARD
        )
        ap.has_taken_off = True  # ArduPilot's GUIDED flies setpoints only once airborne
        assert ap.accepts_setpoints()
        world.fleet.p[0] = (3.0, -2.0, 7.5)
        world.heading[0] = 0.0
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, 0b110111000111 & ~1024 | yaw_mask,
            9, 9, 9, 1.5, -0.5, 0.25, 0, 0, 0, 0.0, 0,
        )  # fmt: skip
        assert ap.handle(msg, 1.0, GCS) == []
        worlds.append((world, ap.phase))
    (a, phase_a), (b, phase_b) = worlds
    assert phase_a == phase_b
    assert np.array_equal(a.hold_axis, b.hold_axis) and not a.hold_axis.any()
    assert np.array_equal(a.p_target, b.p_target) and np.array_equal(a.p_target[0], (3, -2, 7.5))
    assert np.array_equal(a.v_target, b.v_target) and np.array_equal(
        a.v_target[0], (-0.5, 1.5, -0.25)
    )
    assert np.array_equal(a.heading, b.heading)
    assert np.array_equal(a.max_xy, b.max_xy)
