"""MAVLink 2 signing that one packet cannot poison, at both ends, over real loopback sockets.

pymavlink 2.4.50 stores a stream's timestamp before comparing the HMAC: one wrongly signed
packet with a future timestamp on the genuine peer's (link id, sysid, compid) stream made every
later genuine packet look like a replay. Here forged future-timestamp packets, byte-for-byte
replays of genuine packets and a new stream with an old timestamp are thrown at the emulated
vehicle (by a pymavlink attacker, while a pymavlink GCS talks to it) and at the ground station
(while it talks to a signing emulator); after each the genuine peer must still be obeyed and
heard.
"""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.session.station import GroundStation
from gcs.link.transport.signing import timestamp_now
from sim_vehicle_stub import Emulator, VehicleSetup
from swarm_base.clock import SimClock
from tests.support.emulator_client import command, connect, recv
from tests.support.netutil import LOOPBACK, free_udp_port

HOME = (47.397742, 8.545594, 488.0)
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
FUTURE = 10**10  # ~28 hours of 10 µs units ahead
TWO_MINUTES = 2 * 60 * 100_000


def signer(key: bytes, sysid: int, compid: int, link_id: int, timestamp: int) -> Any:
    """A pymavlink object that signs with ``key`` on stream (link_id, sysid, compid)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return mav


def arm_packet(mav: Any, target: int, arm: int = 1) -> bytes:
    return bytes(
        mavlink.MAVLink_command_long_message(target, 1, ARM, 0, arm, 0, 0, 0, 0, 0, 0).pack(mav)
    )


def gcs_heartbeat_packet(mav: Any) -> bytes:
    msg = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
    return bytes(msg.pack(mav))


async def until(pred: Any, timeout_s: float = 5.0) -> bool:
    """Await until ``pred()`` holds (True) or ``timeout_s`` wall seconds pass (False)."""
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.01)
    return True


def attacker_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    return s


# --- the emulated vehicle end ---------------------------------------------------------------


def _armed_by_genuine(good: Any, emu: Emulator) -> bool:
    """The genuine GCS arms (ACK accepted), then disarms again; True if both were obeyed."""
    result, _ = command(good, 1, ARM, 1, timeout=1.0, attempts=3)
    if result != mavlink.MAV_RESULT_ACCEPTED or not emu.state(1).armed:
        return False
    result, _ = command(good, 1, ARM, 0, timeout=1.0, attempts=3)
    return result == mavlink.MAV_RESULT_ACCEPTED and not emu.state(1).armed


@pytest.mark.timeout(60)
def test_vehicle_forged_future_packet_replay_and_old_new_stream_do_not_lock_out_the_gcs() -> None:
    port = free_udp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=port, boot_time_s=0.0, signing_key=KEY)
    with emu.run_in_thread():
        link = emu.link(1)
        vehicle_addr = link.address
        good = connect(f"udpin:127.0.0.1:{port}", key=KEY)
        attacker = attacker_socket()
        try:
            assert recv(good, "HEARTBEAT", 5.0, sysid=1) is not None
            assert _armed_by_genuine(good, emu)
            stream = (good.mav.signing.link_id, good.mav.srcSystem, good.mav.srcComponent)
            verifier = link.verifier
            assert verifier is not None

            # 1. wrong key, far-future timestamp, on the genuine GCS's own stream
            forged = signer(WRONG_KEY, stream[1], stream[2], stream[0], timestamp_now() + FUTURE)
            for _ in range(3):
                attacker.sendto(arm_packet(forged, 1), vehicle_addr)
                attacker.sendto(gcs_heartbeat_packet(forged), vehicle_addr)
            assert recv(good, "COMMAND_ACK", 1.0, sysid=1) is None
            assert not emu.state(1).armed
            assert verifier.peers[stream[1]].bad_signature >= 3
            assert verifier.streams[stream] < timestamp_now() + FUTURE // 2  # not poisoned
            assert _armed_by_genuine(good, emu)

            # 2. a genuine signed ARM, captured and replayed byte for byte by the attacker
            captured = arm_packet(good.mav, 1)
            good.write(captured)
            assert recv(good, "COMMAND_ACK", 2.0, sysid=1) is not None and emu.state(1).armed
            result, _ = command(good, 1, ARM, 0, timeout=1.0, attempts=3)
            assert result == mavlink.MAV_RESULT_ACCEPTED and not emu.state(1).armed
            replayed_before = verifier.peers[stream[1]].replayed
            for _ in range(3):
                attacker.sendto(captured, vehicle_addr)
            assert recv(good, "COMMAND_ACK", 1.0, sysid=1) is None
            assert not emu.state(1).armed
            assert verifier.peers[stream[1]].replayed == replayed_before + 3
            assert _armed_by_genuine(good, emu)

            # 3. the right key on a stream never seen before, but two minutes old: refused
            old = signer(KEY, stream[1], stream[2], 7, timestamp_now() - TWO_MINUTES)
            attacker.sendto(arm_packet(old, 1), vehicle_addr)
            assert recv(good, "COMMAND_ACK", 1.0, sysid=1) is None
            assert not emu.state(1).armed
            assert verifier.peers[stream[1]].stale_new_stream == 1
            assert (7, stream[1], stream[2]) not in verifier.streams
            assert _armed_by_genuine(good, emu)
            # none of it moved where the vehicle sends: the genuine GCS heard every ACK above
            assert link.remote == (LOOPBACK, port)
        finally:
            attacker.close()
            good.close()


# --- the ground-station end -----------------------------------------------------------------


class Relay(asyncio.DatagramProtocol):
    """A loopback UDP hop between vehicle and GCS that keeps a copy of what the vehicle sent
    (so the test can replay genuine packets from the genuine source address)."""

    def __init__(self, gcs: tuple[str, int]) -> None:
        self.gcs = gcs
        self.vehicle: tuple[str, int] | None = None
        self.captured: list[bytes] = []
        self.transport: Any = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        if addr == self.gcs:
            if self.vehicle is not None:
                self.transport.sendto(data, self.vehicle)
            return
        self.vehicle = addr
        self.captured.append(data)
        del self.captured[:-50]
        self.transport.sendto(data, self.gcs)


def test_gcs_forged_future_packet_replay_and_old_new_stream_keep_the_vehicle_alive() -> None:
    async def run() -> None:
        clock = SimClock(5.0)
        relay_port, gcs_port = free_udp_port(), free_udp_port()
        loop = asyncio.get_running_loop()
        relay_tr, relay = await loop.create_datagram_endpoint(
            lambda: Relay((LOOPBACK, gcs_port)), local_addr=(LOOPBACK, relay_port)
        )
        emu = Emulator(
            [VehicleSetup(3, *HOME)],
            "px4",
            "udp",
            base_port=relay_port,
            clock=clock,
            signing_key=KEY,
            boot_time_s=0.0,
        )
        attacker = attacker_socket()
        try:
            async with emu, GroundStation(Origin(*HOME), clock=clock, signing_key=KEY) as station:
                link = await station.add_link(f"udpin:{LOOPBACK}:{gcs_port}")
                beats: list[float] = []
                dispatch = link.on_message
                assert dispatch is not None

                def observe(ln: Any, msg: Any) -> None:
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 3:
                        beats.append(time.monotonic())
                    dispatch(ln, msg)

                link.on_message = observe
                (veh,) = await station.wait_for_vehicles(sysids=[3], timeout_s=20)
                verifier = link.verifier
                assert verifier is not None

                async def genuine_still_works() -> None:
                    """Heartbeats keep being accepted and a signed command is ACKed."""
                    n = len(beats)
                    for _ in range(200):
                        if len(beats) >= n + 2:
                            break
                        await asyncio.sleep(0.05)
                    assert len(beats) >= n + 2, "vehicle 3's genuine heartbeats stopped"
                    assert not station.registry.is_lost(veh, clock.now())
                    assert (await station.command(veh, ARM, 1)).ok and emu.state(3).armed
                    assert (await station.command(veh, ARM, 0)).ok and not emu.state(3).armed

                await genuine_still_works()
                vehicle_stream = (0, 3, 1)  # the emulator signs on link id 0 as (3, 1)

                # 1. forged as vehicle 3 with a far-future timestamp, sent to the GCS's port
                forged = signer(WRONG_KEY, 3, 1, 0, timestamp_now() + FUTURE)
                for _ in range(5):
                    hb = mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3
                    )
                    attacker.sendto(bytes(hb.pack(forged)), (LOOPBACK, gcs_port))
                assert await until(lambda: verifier.peers[3].bad_signature >= 5)
                assert verifier.peers[3].heartbeats_bad_signature >= 5
                assert verifier.streams[vehicle_stream] < timestamp_now() + FUTURE // 2
                await genuine_still_works()

                # 2. genuine vehicle packets replayed from the genuine (relay's) address
                old_packets = list(relay.captured[:10])
                assert old_packets
                before = verifier.peers[3].replayed
                for data in old_packets:
                    relay_tr.sendto(data, (LOOPBACK, gcs_port))
                assert await until(lambda: verifier.peers[3].replayed >= before + len(old_packets))
                await genuine_still_works()

                # 3. the right key, a new stream (link id 9), two minutes old
                stale = signer(KEY, 3, 1, 9, timestamp_now() - TWO_MINUTES)
                hb = mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3
                )
                relay_tr.sendto(bytes(hb.pack(stale)), (LOOPBACK, gcs_port))
                assert await until(lambda: verifier.peers[3].stale_new_stream == 1)
                assert (9, 3, 1) not in verifier.streams
                await genuine_still_works()
                assert link.stats.foreign_source == 0  # the forger was refused by signature
        finally:
            attacker.close()
            relay_tr.close()

    asyncio.run(run())
