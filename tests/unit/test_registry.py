"""Vehicle registry: discovery by heartbeat, shared-frame positions, modes, loss, snapshot."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.modes import Flavour
from gcs.link.session.registry import VehicleRegistry
from tests.support.linkutil import VehicleSide, heartbeat

ORIGIN = Origin(47.397742, 8.545594, 488.0)


def gpi(enu: tuple[float, float, float], vel_enu=(0.0, 0.0, 0.0)) -> mavlink.MAVLink_message:
    lat, lon, alt = ORIGIN.to_geodetic(np.array(enu))
    ve, vn, vu = vel_enu
    return mavlink.MAVLink_global_position_int_message(
        1000,
        round(float(lat) * 1e7),
        round(float(lon) * 1e7),
        round(float(alt) * 1000),
        round(enu[2] * 1000),
        round(vn * 100),
        round(ve * 100),
        round(-vu * 100),
        0,
    )


def home_at(enu: tuple[float, float, float], amsl_offset_m: float = 0.0) -> mavlink.MAVLink_message:
    """HOME_POSITION at a shared-frame point, its AMSL altitude ``amsl_offset_m`` off."""
    lat, lon, alt = ORIGIN.to_geodetic(np.array(enu))
    return mavlink.MAVLink_home_position_message(
        round(float(lat) * 1e7),
        round(float(lon) * 1e7),
        round((float(alt) + amsl_offset_m) * 1000),
        0,
        0,
        0,
        [1, 0, 0, 0],
        0,
        0,
        0,
    )


def test_only_autopilot_heartbeats_make_vehicles_and_identity_includes_the_link() -> None:
    reg = VehicleRegistry(ORIGIN)
    gcs = VehicleSide(sysid=250, compid=190)
    reg.handle(0, gcs.recv(heartbeat(mavlink.MAV_AUTOPILOT_INVALID, mavlink.MAV_TYPE_GCS)), 0.0)
    companion = VehicleSide(sysid=40, compid=191)
    reg.handle(
        0,
        companion.recv(
            heartbeat(mavlink.MAV_AUTOPILOT_GENERIC, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        ),
        0.0,
    )
    assert len(reg) == 0 and reg.ignored_heartbeats == 2
    # telemetry before a heartbeat does not create a vehicle
    early = VehicleSide(sysid=1)
    reg.handle(0, early.recv(gpi((0, 0, 0))), 0.0)
    assert len(reg) == 0 and reg.ignored_messages == 1
    # sysid 1 on link 0 and sysid 1 on link 1 are two vehicles
    reg.handle(0, VehicleSide(sysid=1).recv(heartbeat(mavlink.MAV_AUTOPILOT_PX4)), 0.1)
    reg.handle(1, VehicleSide(sysid=1).recv(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)), 0.1)
    assert [v.key for v in reg.vehicles] == [(0, 1), (1, 1)]
    assert [v.flavour for v in reg.vehicles] == [Flavour.PX4, Flavour.ARDUPILOT]


def test_position_comes_from_global_position_in_the_shared_frame() -> None:
    reg = VehicleRegistry(ORIGIN)
    a, b = VehicleSide(sysid=1), VehicleSide(sysid=2)
    for v in (a, b):
        reg.handle(0, v.recv(heartbeat()), 0.0)
    reg.handle(0, a.recv(home_at((10.0, -20.0, 0.0))), 0.0)
    reg.handle(0, b.recv(home_at((-3.0, 4.0, 0.0))), 0.0)
    # each vehicle's LOCAL_POSITION_NED is relative to its own home: (0, 0, 0) for both
    for v in (a, b):
        reg.handle(0, v.recv(mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0)), 0.1)
    reg.handle(0, a.recv(gpi((10.0, -20.0, 5.0), vel_enu=(1.0, 2.0, -0.5))), 0.2)
    reg.handle(0, b.recv(gpi((-3.0, 4.0, 0.5))), 0.2)
    snap = reg.snapshot(0.3)
    np.testing.assert_allclose(snap.p, [[10.0, -20.0, 5.0], [-3.0, 4.0, 0.5]], atol=0.02)
    np.testing.assert_allclose(snap.v[0], [1.0, 2.0, -0.5], atol=1e-9)
    assert reg.altitude_above_home(reg.vehicles[0]) == 5.0
    # the snapshot is a copy: later telemetry does not change it
    reg.handle(0, a.recv(gpi((50.0, 0.0, 5.0))), 0.4)
    assert abs(snap.p[0, 0] - 10.0) < 0.02


def test_a_zero_fix_or_an_unknown_home_is_no_position() -> None:
    """Before the GPS fix ArduPilot sends GLOBAL_POSITION_INT with lat = lon = alt = 0;
    taken as a position it put the ground 488 m down. Heights above home need the home."""
    reg = VehicleRegistry(ORIGIN)
    a = VehicleSide(sysid=1)
    reg.handle(0, a.recv(heartbeat()), 0.0)
    veh = reg.vehicles[0]
    zero = mavlink.MAVLink_global_position_int_message(1000, 0, 0, 0, 0, 0, 0, 0, 0)
    reg.handle(0, a.recv(zero), 0.1)
    assert not reg.has_position(veh) and veh.no_fix_positions == 1
    reg.handle(0, a.recv(gpi((1.0, 2.0, 0.1))), 0.2)
    assert not reg.has_position(veh)  # a fix, but no home yet
    assert np.isnan(reg.snapshot(0.2).p).all()
    reg.handle(0, a.recv(home_at((1.0, 2.0, 0.0))), 0.3)
    assert reg.has_position(veh)
    np.testing.assert_allclose(reg.position(veh), [1.0, 2.0, 0.1], atol=0.02)


def test_heights_are_above_home_unless_amsl_is_asked() -> None:
    """A home 30 m above the origin's altitude (real GPS is off by that much): ground-relative
    heights stay right, AMSL heights carry the offset and the registry says how large it is."""
    for ref, z in (("ground", 5.0), ("amsl", 35.0)):
        reg = VehicleRegistry(ORIGIN, altitude_ref=ref)
        a = VehicleSide(sysid=1)
        reg.handle(0, a.recv(heartbeat()), 0.0)
        reg.handle(0, a.recv(home_at((0.0, 0.0, 0.0), amsl_offset_m=30.0)), 0.0)
        msg = gpi((4.0, 3.0, 35.0))
        msg.relative_alt = 5000  # 5 m above its home
        reg.handle(0, a.recv(msg), 0.1)
        veh = reg.vehicles[0]
        np.testing.assert_allclose(reg.position(veh), [4.0, 3.0, z], atol=0.02)
        np.testing.assert_allclose(reg.snapshot(0.1).p[0], [4.0, 3.0, z], atol=0.02)
        assert reg.home_offset_m(veh) == pytest.approx(30.0, abs=0.01)
        assert reg.home_enu(veh)[2] == pytest.approx(0.0 if ref == "ground" else 30.0, abs=0.01)


def test_modes_armed_battery_landed_home_and_statustext() -> None:
    reg = VehicleRegistry(ORIGIN)
    px4, apm = VehicleSide(sysid=1), VehicleSide(sysid=2)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    reg.handle(0, px4.recv(heartbeat(base_mode=custom | armed, custom_mode=6 << 16)), 0.0)
    reg.handle(0, apm.recv(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=4)), 0.0)
    v1, v2 = reg.vehicles
    assert (v1.mode, reg.armed(v1)) == ("OFFBOARD", True)
    assert (v2.mode, reg.armed(v2)) == ("GUIDED", False)
    loiter = heartbeat(base_mode=custom, custom_mode=(4 << 16) | (3 << 24))
    reg.handle(0, px4.recv(loiter), 1.0)
    assert (v1.mode, reg.armed(v1)) == ("OFFBOARD", True)  # one heartbeat is not enough
    reg.handle(0, px4.recv(loiter), 2.0)
    assert (v1.mode, reg.armed(v1)) == ("AUTO.LOITER", False)
    sys_status = mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 12000, -1, 73, 0, 0, 0, 0, 0, 0)
    reg.handle(0, px4.recv(sys_status), 1.0)
    assert reg.battery(v1) == 73.0
    reg.handle(
        0,
        px4.recv(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR)),
        1,
    )
    assert reg.landed_state(v1) == mavlink.MAV_LANDED_STATE_IN_AIR
    home = mavlink.MAVLink_home_position_message(
        473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
    )
    reg.handle(0, px4.recv(home), 1.0)
    assert reg.home_enu(v1) is not None
    np.testing.assert_allclose(reg.home_enu(v1), [0.0, 0.0, 0.0], atol=0.02)
    reg.handle(0, apm.recv(mavlink.MAVLink_statustext_message(4, b"AHRS: waiting for home")), 1)
    assert v2.statustext[-1][2] == "AHRS: waiting for home"


def test_chunked_statustext_is_joined_and_warnings_are_quoted_from_a_time_on() -> None:
    """PX4 sends a long text in 50-character chunks sharing an id, and ends texts with a
    tab; what a vehicle said as a warning or worse since a time is quoted whole for an error
    line, and its info texts and older warnings are not."""
    reg = VehicleRegistry(ORIGIN)
    px4 = VehicleSide(sysid=1)
    reg.handle(0, px4.recv(heartbeat(base_mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)), 0.0)
    (veh,) = reg.vehicles

    def text(t: float, severity: int, body: bytes, chunk_id: int = 0, seq: int = 0) -> None:
        msg = mavlink.MAVLink_statustext_message(severity, body, chunk_id, seq)
        reg.handle(0, px4.recv(msg), t)

    text(1.0, mavlink.MAV_SEVERITY_CRITICAL, b"Preflight Fail: vertical velocity unstable\t")
    text(5.0, mavlink.MAV_SEVERITY_WARNING, b"Preflight Fail: No connection to the ground ", 7, 0)
    text(5.0, mavlink.MAV_SEVERITY_WARNING, b"control station\t", 7, 1)
    text(6.0, mavlink.MAV_SEVERITY_INFO, b"Armed by external command\t")
    text(7.0, mavlink.MAV_SEVERITY_CRITICAL, b"Failsafe activated\t", 8, 0)
    text(8.0, mavlink.MAV_SEVERITY_CRITICAL, b"Failsafe activated\t", 9, 0)
    assert [t for _, _, t in veh.statustext][1] == (
        "Preflight Fail: No connection to the ground control station\t"
    )
    assert veh.said_since(4.0) == (
        '; vehicle says "Preflight Fail: No connection to the ground control station"; '
        '"Failsafe activated"'
    )
    assert veh.said_since(7.5) == '; vehicle says "Failsafe activated"'
    assert veh.said_since(9.0) == ""


def test_one_odd_heartbeat_changes_neither_armed_state_nor_mode() -> None:
    """A single disarmed heartbeat among armed ones (a stray sender reusing the sysid) used
    to drop a vehicle from the flight for good; now a change needs two in a row."""
    reg = VehicleRegistry(ORIGIN)
    v = VehicleSide(sysid=3)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    armed = heartbeat(base_mode=custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode=6 << 16)
    disarmed = heartbeat(base_mode=custom, custom_mode=3 << 16)
    reg.handle(0, v.recv(armed), 0.0)
    veh = reg.vehicles[0]
    for t, hb in ((1.0, disarmed), (2.0, armed), (3.0, disarmed), (4.0, armed)):
        reg.handle(0, v.recv(hb), t)
        assert (reg.armed(veh), veh.mode) == (True, "OFFBOARD"), t
    reg.handle(0, v.recv(disarmed), 5.0)
    reg.handle(0, v.recv(disarmed), 6.0)
    assert (reg.armed(veh), veh.mode) == (False, "POSCTL")


def test_lost_packets_counted_from_sequence_gaps_and_heartbeat_timeout() -> None:
    reg = VehicleRegistry(ORIGIN, heartbeat_timeout_s=3.0)
    v = VehicleSide(sysid=5)
    reg.handle(0, v.recv(heartbeat()), 0.0)
    for i in range(20):
        buf = v.pack(gpi((float(i), 0.0, 1.0)))
        if i % 4 == 0:
            continue  # lost on the way
        reg.handle(0, v.parser.parse_buffer(buf)[0], 0.1 * i)
    veh = reg.vehicles[0]
    assert veh.lost == 5 and veh.packets == 16  # 15 positions + the heartbeat arrived
    assert abs(veh.link_quality - 16 / 21) < 1e-9
    assert not reg.snapshot(2.9).lost[0]
    assert reg.snapshot(3.5).lost[0] and reg.is_lost(veh, 3.5)


def test_setpoint_stream_duration_tracks_gaps() -> None:
    reg = VehicleRegistry(ORIGIN)
    reg.handle(0, VehicleSide(sysid=1).recv(heartbeat()), 0.0)
    veh = reg.vehicles[0]
    for k in range(11):
        reg.note_setpoints([0], 0.1 * k)
    assert abs(reg.setpoint_stream_s(veh, 1.0) - 1.0) < 1e-9
    reg.note_setpoints([0], 2.0)  # a 1 s gap breaks the stream
    assert reg.setpoint_stream_s(veh, 2.0) == 0.0
    assert reg.setpoint_stream_s(veh, 3.0) == 0.0  # nothing sent for 1 s
