"""The emulator's ArduPilot flavour stores mission, fence and rally items the way ArduCopter
4.7 does (the read-back values below were measured on real SITL, see test_upload_sitl.py), and
the PX4 flavour keeps them as sent. Real pymavlink client over TCP / UDP on loopback."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support import mission_client as mc
from tests.support.netutil import free_port_block, free_tcp_port

HOME = (47.397742, 8.545594, 488.0)


def _ardupilot() -> tuple[Emulator, str]:
    port = free_tcp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], flavour="ardupilot", base_port=port,
                   clock=SimClock(5.0), boot_time_s=0.5)  # fmt: skip
    return emu, f"tcp:127.0.0.1:{port}"


@pytest.mark.timeout(60)
def test_ardupilot_flavour_normalises_like_arducopter() -> None:
    emu, url = _ardupilot()
    with emu.run_in_thread():
        conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        try:
            mc.wait_booted(conn, 1)
            got = {}
            for mtype, pairs in ((0, mc.ODD_MISSION), (1, mc.ODD_FENCE), (2, mc.ODD_RALLY)):
                sent = mc.items([row for row, _ in pairs], mtype)
                ack, _ = mc.upload(conn, sent)
                assert ack == 0, f"mission type {mtype} refused: {ack}"
                got[mtype] = mc.download(conn, mtype)
        finally:
            conn.close()
    for mtype, pairs in ((0, mc.ODD_MISSION), (1, mc.ODD_FENCE), (2, mc.ODD_RALLY)):
        rows = mc.as_rows(got[mtype])
        want = mc.expected_rows(pairs)
        assert len(rows) == len(want)
        for k, (r, w) in enumerate(zip(rows, want, strict=True)):
            if w is not None:  # item 0 is home
                assert r == w, f"type {mtype} item {k}"
        # ArduPilot reports autocontinue 1 on mission items, 0 on fence and rally items
        assert {it.autocontinue for it in got[mtype]} == {1 if mtype == 0 else 0}


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("row", "result"), mc.NAN_REFUSED)
def test_ardupilot_flavour_refuses_nan_where_arducopter_does(row: tuple, result: int) -> None:
    emu, url = _ardupilot()
    with emu.run_in_thread():
        conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        try:
            mc.wait_booted(conn, 1)
            ack, _ = mc.upload(conn, mc.items([mc.ODD_MISSION[0][0], row]))
        finally:
            conn.close()
    assert ack == result


@pytest.mark.timeout(60)
def test_px4_flavour_keeps_items_as_sent() -> None:
    base = free_port_block(1, "udp")
    emu = Emulator([VehicleSetup(1, *HOME)], "px4", "udp", base_port=base, clock=SimClock(5.0),
                   boot_time_s=0.5)  # fmt: skip
    rows = [(3, 22, (0, 0, 0, mc.NAN), mc.LAT, mc.LON, 10.456),
            (3, 16, (2.7, 0, 0, mc.NAN), mc.LAT + 1000, mc.LON, 12.345),
            (2, 178, (1, 3.3, -1, 0), 0, 0, 0), (2, 20, (0, 0, 0, 0), 0, 0, 0)]  # fmt: skip
    with emu.run_in_thread():
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=255)
        try:
            mc.wait_booted(conn, 1)
            ack, _ = mc.upload(conn, mc.items(rows))
            back = mc.download(conn, 0)
        finally:
            conn.close()
    assert ack == 0
    assert [it.frame for it in back] == [3, 3, 2, 2]
    assert math.isnan(back[0].param4) and math.isnan(back[1].param4)
    assert back[1].param1 == pytest.approx(2.7) and back[0].z == pytest.approx(10.456)


@pytest.mark.timeout(60)
def test_ardupilot_flavour_refuses_uploads_while_booting_like_sitl() -> None:
    """SITL heartbeats MAV_STATE_BOOT for ~1.5 s after its first client connects and answers
    MISSION_COUNT then with NO_SPACE and "Only 0 items are supported"; so does the emulator."""
    port = free_tcp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], flavour="ardupilot", base_port=port,
                   clock=SimClock(1.0), boot_time_s=5.0)  # fmt: skip
    mission = mc.items([row for row, _ in mc.ODD_MISSION[:3]])
    with emu.run_in_thread():
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
        try:
            ack, _ = mc.upload(conn, mission)
            booting = emu.autopilot(1).system_status()
            said = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=2.0)  # after the ACK
            mc.wait_booted(conn, 1)
            ack_after, _ = mc.upload(conn, mission)
        finally:
            conn.close()
    assert ack == mavutil.mavlink.MAV_MISSION_NO_SPACE
    assert said is not None and said.text == "Only 0 items are supported"
    assert booting == mavutil.mavlink.MAV_STATE_BOOT
    assert ack_after == mavutil.mavlink.MAV_MISSION_ACCEPTED
