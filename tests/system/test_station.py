"""GroundStation on a real loopback socket: one tick of setpoints for many vehicles behind one link,
and the GCS heartbeat on every link."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.session.station import GroundStation
from gcs.link.wire.setpoints import VELOCITY_ONLY_TYPE_MASK
from swarm_base.clock import SimClock
from tests.support.linkutil import VehicleSide, heartbeat
from tests.support.netutil import LOOPBACK, free_udp_port, udp_socket_on_loopback


def _drain(sock: socket.socket) -> list:
    parser = mavlink.MAVLink(None)
    out = []
    sock.settimeout(0.3)
    while True:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            return out
        out += parser.parse_buffer(data) or []


def test_one_tick_sends_one_velocity_setpoint_per_vehicle_in_ned() -> None:
    n = 120

    async def run() -> list:
        port = free_udp_port()
        router = udp_socket_on_loopback()  # many sysids, one address
        router.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        async with GroundStation(Origin(47.4, 8.5, 488.0), clock=SimClock(1.0)) as station:
            await station.add_link(f"udpin:{LOOPBACK}:{port}")
            for sysid in range(1, n + 1):
                router.sendto(VehicleSide(sysid=sysid).pack(heartbeat()), (LOOPBACK, port))
            found = await station.wait_for_vehicles(n, timeout_s=5)
            await asyncio.to_thread(_drain, router)  # GCS heartbeats so far
            by_sysid = sorted(found, key=lambda v: v.sysid)
            v_ned = np.array([[0.01 * s, -0.02 * s, 0.5] for s in range(1, n + 1)])
            station.send_velocity_ned(by_sysid, v_ned)
            got = await asyncio.to_thread(_drain, router)
            snap = station.snapshot()
            assert snap.n == n
        router.close()
        return got

    msgs = [m for m in asyncio.run(run()) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sorted(m.target_system for m in msgs) == list(range(1, n + 1))
    for m in msgs:
        s = m.target_system
        assert m.type_mask == VELOCITY_ONLY_TYPE_MASK and m.coordinate_frame == 1  # LOCAL_NED
        assert (m.vx, m.vy, m.vz) == tuple(np.float32([0.01 * s, -0.02 * s, 0.5]).tolist())
        assert m.get_srcSystem() == 255


def test_gcs_heartbeat_goes_out_on_every_link_at_1_hz_clock_time() -> None:
    async def run() -> list[list]:
        socks = []
        async with GroundStation(clock=SimClock(10.0)) as station:
            for _ in range(2):
                s = udp_socket_on_loopback()
                socks.append(s)
                await station.add_link(f"udpout:{LOOPBACK}:{s.getsockname()[1]}")
            t0 = station.now()
            while station.now() - t0 < 5.0:  # 5 simulated seconds, 0.5 s of wall time
                await asyncio.sleep(0.01)
        got = [await asyncio.to_thread(_drain, s) for s in socks]
        for s in socks:
            s.close()
        return got

    per_link = asyncio.run(run())
    for msgs in per_link:
        beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert 2 <= len(beats) <= 7  # periodic, and never faster than 1 Hz of clock time
        assert all(b.type == mavlink.MAV_TYPE_GCS for b in beats)


def test_telemetry_request_falls_back_to_request_data_stream_when_intervals_are_refused() -> None:
    """A scripted vehicle (real MAVLink on a socket) that refuses SET_MESSAGE_INTERVAL."""

    async def run() -> tuple[bool, set[int], list[int]]:
        vehicle = udp_socket_on_loopback()
        vehicle.setblocking(False)
        side = VehicleSide(sysid=1)
        parser = mavlink.MAVLink(None)
        streams: set[int] = set()
        refused: list[int] = []
        loop = asyncio.get_running_loop()
        async with GroundStation(clock=SimClock(1.0)) as station:
            port = free_udp_port()
            await station.add_link(f"udpin:{LOOPBACK}:{port}")
            vehicle.sendto(
                side.pack(heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)), (LOOPBACK, port)
            )
            (v,) = await station.wait_for_vehicles(1, timeout_s=5)
            task = asyncio.create_task(station.request_telemetry(v, 10.0))
            while True:  # until the request is over and nothing more arrives
                try:
                    data = await asyncio.wait_for(loop.sock_recv(vehicle, 4096), 0.3)
                except TimeoutError:
                    if task.done():
                        break
                    continue
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_LONG":
                        refused.append(int(m.param1))
                        ack = mavlink.MAVLink_command_ack_message(
                            m.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0, 255, 190
                        )
                        vehicle.sendto(side.pack(ack), (LOOPBACK, port))
                    elif m.get_type() == "REQUEST_DATA_STREAM":
                        assert m.req_message_rate == 10 and m.start_stop == 1
                        streams.add(m.req_stream_id)
            ok = await task
        vehicle.close()
        return ok, streams, refused

    ok, streams, refused = asyncio.run(run())
    assert not ok
    assert mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in refused
    assert mavlink.MAV_DATA_STREAM_POSITION in streams
    assert mavlink.MAV_DATA_STREAM_EXTENDED_STATUS in streams
