"""The mission protocol over a bad real link: loss both ways and duplicated packets.

The client below is deliberately simple (like a minimal GCS): after MISSION_COUNT it only
answers requests, so every lost item must be recovered by the vehicle re-requesting it on its
own timer; a lost final ACK is recovered by repeating the last item. The emulated PX4 runs on
loopback UDP with the emulator's fault injection.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.faults import FaultConfig
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import free_udp_port

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)
N_ITEMS = 12


def _items(target: tuple[int, int]) -> list:
    """Items as mavutil builds them (MAVLink 1 or 2 dialect): mission_type left at its default."""
    out = []
    for seq in range(N_ITEMS):
        cmd = mavlink.MAV_CMD_NAV_TAKEOFF if seq == 0 else mavlink.MAV_CMD_NAV_WAYPOINT
        lat = round((HOME[0] + 0.00005 * seq) * 1e7)
        lon = round((HOME[1] + 0.00003 * (seq % 3)) * 1e7)
        out.append(
            mavlink.MAVLink_mission_item_int_message(
                target[0],
                target[1],
                seq,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                cmd,
                int(seq == 0),
                1,
                float(seq % 2),
                0.0,
                0.0,
                math.nan,
                lat,
                lon,
                5.0 + seq,
            )
        )
    return out


def _upload(conn, items: list, deadline: float) -> int:
    conn.mav.mission_count_send(1, 1, len(items))
    requested = False
    last_sent = -1
    while time.monotonic() < deadline:
        m = conn.recv_match(
            type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
            blocking=True,
            timeout=0.4,
        )
        if m is None:
            if not requested:
                conn.mav.mission_count_send(1, 1, len(items))  # COUNT itself was lost
            elif last_sent == len(items) - 1:
                conn.mav.send(items[last_sent])  # our last item or its ACK was lost
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        requested = True
        last_sent = m.seq
        conn.mav.send(items[m.seq])
    raise AssertionError("upload did not finish")


def _download(conn, deadline: float) -> list:
    count = None
    while count is None and time.monotonic() < deadline:
        conn.mav.mission_request_list_send(1, 1)
        count = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.4)
    assert count is not None
    got: dict[int, object] = {}
    while len(got) < count.count and time.monotonic() < deadline:
        seq = min(set(range(count.count)) - set(got))
        conn.mav.mission_request_int_send(1, 1, seq)
        m = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=0.4)
        if m is not None:
            got[m.seq] = m
    conn.mav.mission_ack_send(1, 1, 0)
    return [got[i] for i in sorted(got)]


@pytest.mark.timeout(90)
def test_upload_survives_loss_and_duplicates_through_vehicle_re_requests() -> None:
    port = free_udp_port()
    faults = FaultConfig(loss_in_pct=25.0, loss_out_pct=25.0, duplicate_pct=20.0, seed=3)
    emulator = Emulator(
        [VehicleSetup(1, *HOME)],
        flavour="px4",
        base_port=port,
        clock=SimClock(2.0),
        faults=faults,
        boot_time_s=0.5,
    )
    with emulator.run_in_thread():
        conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        try:
            assert conn.wait_heartbeat(timeout=10) is not None
            items = _items((1, 1))
            deadline = time.monotonic() + 40
            assert _upload(conn, items, deadline) == mavlink.MAV_MISSION_ACCEPTED
            back = _download(conn, deadline)
        finally:
            conn.close()
    server = emulator.autopilot(1).mission.server
    fields = ("seq", "frame", "command", "autocontinue", "param1", "x", "y", "z")
    assert len(back) == N_ITEMS
    for got, want in zip(back, items, strict=True):
        assert [getattr(got, f) for f in fields] == [getattr(want, f) for f in fields]
        assert math.isnan(got.param4)
    assert len(server.items()) == N_ITEMS
    assert server.counters["uploads_accepted"] == 1
    # with a quarter of the packets lost, the vehicle must have re-requested items itself
    assert server.counters["requests_resent"] > 0
