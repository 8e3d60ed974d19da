"""pymavlink (mavutil + mavwp, the MAVProxy way) against the emulated ArduCopter over TCP.

A QGC WPL 110 file is loaded with ``mavwp.MAVWPLoader``, uploaded item by item as the vehicle
requests them, downloaded back with legacy MISSION_REQUEST, and compared; then the vehicle
flies it in AUTO after MAV_CMD_MISSION_START and lands at the last item.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from pymavlink import mavutil, mavwp

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support import mission_client
from tests.support.netutil import free_tcp_port

HOME = (-35.363262, 149.165237, 584.0)
SPEEDUP = 5.0
M_PER_DEG_LAT = 111_195.0
mavlink = mavutil.mavlink


def _latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat = HOME[0] + north_m / M_PER_DEG_LAT
    lon = HOME[1] + east_m / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0])))
    return lat, lon


def _wpl_text() -> str:
    a = _latlon(20.0, 0.0)
    b = _latlon(20.0, 10.0)
    rows = [
        (0, 1, 0, 16, 0, 0, 0, 0, HOME[0], HOME[1], HOME[2]),
        (1, 0, 3, 22, 0, 0, 0, 0, 0.0, 0.0, 6.0),
        (2, 0, 3, 16, 0, 0, 0, 0, a[0], a[1], 6.0),
        (3, 0, 3, 16, 1.0, 0, 0, 0, b[0], b[1], 8.0),
        (4, 0, 3, 21, 0, 0, 0, 0, b[0], b[1], 0.0),
    ]
    lines = ["QGC WPL 110"]
    for r in rows:
        head = "\t".join(str(v) for v in r[:4])
        params = "\t".join(f"{v:.8f}" for v in r[4:])
        lines.append(f"{head}\t{params}\t1")
    return "\n".join(lines) + "\n"


def _recv(conn, types: list[str], timeout_s: float = 5.0):
    return conn.recv_match(type=types, blocking=True, timeout=timeout_s)


def _upload(conn, loader: mavwp.MAVWPLoader) -> int:
    """Answer MISSION_REQUEST(_INT) with the loader's items until the vehicle ACKs."""
    conn.waypoint_count_send(loader.count())
    asked: list[int] = []
    while True:
        m = _recv(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        assert m is not None, f"upload stalled after requests {asked}"
        if m.get_type() == "MISSION_ACK":
            assert asked == list(range(loader.count()))
            return m.type
        asked.append(m.seq)
        conn.mav.send(loader.wp(m.seq))


def _download(conn) -> list:
    conn.waypoint_request_list_send()
    count = _recv(conn, ["MISSION_COUNT"])
    assert count is not None
    items = []
    for seq in range(count.count):
        conn.waypoint_request_send(seq)  # legacy MISSION_REQUEST -> MISSION_ITEM
        item = _recv(conn, ["MISSION_ITEM"])
        assert item is not None and item.seq == seq
        items.append(item)
    conn.mav.mission_ack_send(conn.target_system, conn.target_component, 0)
    return items


def _command(conn, command: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    for _ in range(5):
        conn.mav.command_long_send(conn.target_system, conn.target_component, command, 0, *p)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        if ack is not None and ack.command == command:
            return ack.result
    raise AssertionError(f"no COMMAND_ACK for {command}")


def _until_accepted(conn, command: int, *params: float, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while (result := _command(conn, command, *params)) != mavlink.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < deadline, f"command {command} refused: {result}"
        time.sleep(0.2)


@pytest.mark.timeout(90)
def test_mavwp_upload_download_equal_and_auto_flight_on_ardupilot(tmp_path: Path) -> None:
    path = tmp_path / "mission.waypoints"
    path.write_text(_wpl_text())
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 5

    port = free_tcp_port()
    emulator = Emulator(
        [VehicleSetup(1, *HOME)],
        flavour="ardupilot",
        base_port=port,
        clock=SimClock(SPEEDUP),
        boot_time_s=0.5,
    )
    with emulator.run_in_thread():
        conn = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{port}", source_system=255, source_component=190
        )
        try:
            hb = conn.wait_heartbeat(timeout=10)
            assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            mission_client.wait_booted(conn, 1)  # ArduPilot refuses uploads while booting
            assert _upload(conn, loader) == mavlink.MAV_MISSION_ACCEPTED
            back = _download(conn)
            assert len(back) == loader.count()
            for got in back:
                want = loader.wp(got.seq)
                assert (got.command, got.frame, got.autocontinue) == (
                    want.command, want.frame, want.autocontinue,
                )  # fmt: skip
                for name in ("param1", "param2", "param3", "param4", "z"):
                    expected = getattr(want, name)
                    if got.command == mavlink.MAV_CMD_NAV_LAND and name == "param4":
                        expected = 1.0  # ArduCopter reports LAND's yaw direction flag as +1
                    assert getattr(got, name) == pytest.approx(expected, abs=1e-4)
                # degrees travel as float32 in MISSION_ITEM: ~1e-5 deg
                assert got.x == pytest.approx(want.x, abs=2e-5)
                assert got.y == pytest.approx(want.y, abs=2e-5)

            # fly it: GUIDED, arm, MISSION_START (ArduCopter starts AUTO from the ground so);
            # like a GCS, retry while the vehicle still waits for its position estimate
            _until_accepted(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
            _until_accepted(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert _command(conn, mavlink.MAV_CMD_MISSION_START, 0, 0) == 0
            reached: list[int] = []
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline and 4 not in reached:
                m = _recv(conn, ["MISSION_ITEM_REACHED"], timeout_s=1.0)
                if m is not None:
                    reached.append(m.seq)
            assert reached == [1, 2, 3, 4]
            # lands at the last item and disarms by itself
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and emulator.state(1).armed:
                time.sleep(0.1)
            state = emulator.state(1)
        finally:
            conn.close()
    assert not state.armed and state.landed
    lat, lon = _latlon(20.0, 10.0)
    north = (state.lat_deg - lat) * M_PER_DEG_LAT
    east = (state.lon_deg - lon) * M_PER_DEG_LAT * math.cos(math.radians(HOME[0]))
    assert math.hypot(north, east) < 1.0
