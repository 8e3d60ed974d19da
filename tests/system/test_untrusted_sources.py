"""Who may re-point a link: nothing but a genuine ground station (emulator) or the vehicle's own
first address (GCS), over real loopback sockets.

The emulator used to set its UDP ``remote`` from every datagram before parsing it, so a fuzzer
at a vehicle's port stole its telemetry; the GCS re-pointed ``peers[sysid]`` to the newest
source of a sysid. Here a fuzzer hammers the vehicles' ports while the GCS streams telemetry,
and a second source claims a sysid at the GCS.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import gcs.link.transport.receive as receive
from gcs.frames import Origin
from gcs.link.session.station import GroundStation
from gcs.link.transport.signing import timestamp_now
from gcs.link.transport.sockets import open_link
from sim_vehicle_stub import Emulator, VehicleSetup
from swarm_base.clock import SimClock
from tests.support.linkutil import heartbeat
from tests.support.netutil import LOOPBACK, free_port_block, free_udp_port

HOME = (47.397742, 8.545594, 488.0)
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))


def packer(sysid: int, compid: int, key: bytes | None = None, link_id: int = 0) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp_now()
    return mav


def pack(mav: Any, msg: Any) -> bytes:
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


def gcs_hb() -> Any:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


def fuzz_packets(sysids: list[int], signed_link: bool) -> list[bytes]:
    """What a fuzzer throws at a vehicle port: garbage, other systems' traffic, packets claiming
    the vehicles' own sysids and, on a signed link, unsigned / wrongly signed GCS traffic."""
    other = packer(77, 1)
    out = [os.urandom(n) for n in (1, 17, 64, 280)]
    out.append(b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00" + os.urandom(12))  # bad CRC
    out.append(pack(other, heartbeat()))  # a quadrotor's heartbeat, not a GCS's
    out.append(pack(other, mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0)))
    for s in sysids:
        out.append(pack(packer(s, 1), heartbeat()))  # claims to be the vehicle itself
        out.append(
            pack(other, mavlink.MAVLink_command_long_message(99, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        )
    if signed_link:
        plain, wrong = packer(255, 190), packer(255, 190, WRONG_KEY)
        for mav in (plain, wrong):
            out.append(pack(mav, gcs_hb()))
            for s in sysids:
                out.append(
                    pack(
                        mav, mavlink.MAVLink_command_long_message(s, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                    )
                )
    return out


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned-link", "signed-link"])
def test_fuzzer_at_the_vehicle_ports_does_not_steal_the_telemetry(signed: bool) -> None:
    key = KEY if signed else None

    async def run() -> None:
        clock = SimClock(5.0)
        base = free_port_block(2, "udp")
        sysids = [1, 2]
        emu = Emulator(
            [VehicleSetup(s, HOME[0] + 1e-4 * s, HOME[1], HOME[2]) for s in sysids],
            "px4",
            "udp",
            base_port=base,
            clock=clock,
            signing_key=key,
            boot_time_s=0.0,
        )
        fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fuzzer.bind((LOOPBACK, 0))
        fuzzer.setblocking(False)
        positions: dict[int, int] = {1: 0, 2: 0}
        try:
            async with emu, GroundStation(Origin(*HOME), clock=clock, signing_key=key) as station:
                links = [await station.add_link(f"udpin:{LOOPBACK}:{base + i}") for i in range(2)]
                for ln in links:
                    dispatch = ln.on_message
                    assert dispatch is not None

                    def observe(ln_: Any, m: Any, dispatch: Any = dispatch) -> None:
                        if m.get_type() == "GLOBAL_POSITION_INT":
                            positions[m.get_srcSystem()] += 1
                        dispatch(ln_, m)

                    ln.on_message = observe
                    fast = ln.on_telemetry  # unsigned positions arrive by the fast path
                    assert fast is not None

                    def observe_fast(link_id: int, batch: Any, fast: Any = fast) -> None:
                        frames, _ = batch.payloads.get(
                            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, ([], [])
                        )
                        for k in frames:
                            positions[batch.sysid[k]] += 1
                        fast(link_id, batch)

                    ln.on_telemetry = observe_fast
                vehicles = await station.wait_for_vehicles(sysids=sysids, timeout_s=20)
                for v in vehicles:
                    await station.request_telemetry(v, 10.0)
                remotes = {s: emu.link(s).remote for s in sysids}
                junk = fuzz_packets(sysids, signed)

                async def fuzz() -> None:
                    while True:
                        for s in sysids:
                            for data in junk:
                                fuzzer.sendto(data, emu.link(s).address)
                        await asyncio.sleep(0.005)

                # fuzz without pause; a stolen remote would stop the positions at once
                task = asyncio.create_task(fuzz())
                try:
                    for _ in range(3):
                        before = dict(positions)
                        await _until(lambda b=before: all(positions[s] > b[s] + 5 for s in sysids))
                        for s in sysids:
                            assert positions[s] > before[s] + 5, f"vehicle {s}'s telemetry stopped"
                finally:
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
                stolen = 0
                with contextlib.suppress(BlockingIOError):
                    while fuzzer.recv(4096):
                        stolen += 1
                assert stolen == 0, f"{stolen} vehicle datagram(s) went to the fuzzer"
                now = clock.now()
                for v in vehicles:
                    assert not station.registry.is_lost(v, now)
                for s in sysids:
                    link = emu.link(s)
                    assert link.remote == remotes[s]
                    assert link.counters.remote_moves == 0
                    assert link.counters.rx_untrusted_source > 0
                    assert link.counters.rx_malformed > 0
                    if signed:
                        assert link.counters.rx_rejected_signature > 0
                if signed:
                    # a genuine ground station (signed with the key) may still move it
                    mover = packer(255, 190, KEY, link_id=3)
                    fuzzer.sendto(pack(mover, gcs_hb()), emu.link(1).address)
                    for _ in range(100):
                        if emu.link(1).counters.remote_moves:
                            break
                        await asyncio.sleep(0.02)
                    assert emu.link(1).remote == fuzzer.getsockname()
        finally:
            fuzzer.close()

    asyncio.run(run())


# --- a second source for a sysid at the GCS --------------------------------------------------


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    s.settimeout(2.0)
    return s


async def _until(pred: Any, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return bool(pred())


def test_second_unauthenticated_source_for_a_sysid_is_warned_about_and_ignored(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    async def run() -> None:
        got: list[tuple[int, int]] = []
        port = free_udp_port()
        link = await open_link(
            f"udpin:{LOOPBACK}:{port}",
            on_message=lambda _l, m: got.append((m.get_srcSystem(), m.custom_mode)),
        )
        genuine, spoof = _sock(), _sock()
        vehicle, impostor = packer(5, 1), packer(5, 1)
        try:
            genuine.sendto(pack(vehicle, heartbeat(custom_mode=1)), (LOOPBACK, port))
            assert await _until(lambda: got == [(5, 1)])
            with caplog.at_level(logging.WARNING, logger="gcs.link.transport.receive"):
                for _ in range(3):
                    spoof.sendto(pack(impostor, heartbeat(custom_mode=2)), (LOOPBACK, port))
                assert await _until(lambda: link.stats.foreign_source == 3)
            assert got == [(5, 1)]  # none of the impostor's packets reached the GCS
            assert link.peers[5] == genuine.getsockname()
            warnings = [r for r in caplog.records if "sysid 5" in r.getMessage()]
            assert len(warnings) == 1 and str(spoof.getsockname()[1]) in warnings[0].getMessage()
            # replies still go to the genuine vehicle, not to the impostor
            link.send(heartbeat(mav_type=mavlink.MAV_TYPE_GCS), 5)
            assert genuine.recv(4096)
            spoof.settimeout(0.3)
            with pytest.raises(TimeoutError):
                spoof.recv(4096)
            # the genuine vehicle is still heard
            genuine.sendto(pack(vehicle, heartbeat(custom_mode=3)), (LOOPBACK, port))
            assert await _until(lambda: got[-1] == (5, 3))
            # a vehicle that went silent and came back from a new port is taken (after
            # PEER_STALE_S of silence; shortened here so the test does not sleep for it)
            monkeypatch.setattr(receive, "PEER_STALE_S", 0.2)
            await asyncio.sleep(0.4)
            spoof.sendto(pack(impostor, heartbeat(custom_mode=4)), (LOOPBACK, port))
            assert await _until(lambda: got[-1] == (5, 4))
            assert link.peers[5] == spoof.getsockname()
        finally:
            genuine.close()
            spoof.close()
            await link.close()

    asyncio.run(run())


def test_second_source_signed_with_our_key_is_taken_wrong_key_is_not(tmp_path: Any) -> None:
    async def run() -> None:
        got: list[int] = []
        port = free_udp_port()
        link = await open_link(
            f"udpin:{LOOPBACK}:{port}",
            signing_key=KEY,
            signing_state_path=tmp_path / "ts.txt",
            on_message=lambda _l, m: got.append(m.custom_mode),
        )
        first, second, third = _sock(), _sock(), _sock()
        try:
            first.sendto(pack(packer(5, 1, KEY), heartbeat(custom_mode=1)), (LOOPBACK, port))
            assert await _until(lambda: got == [1])
            # another key from another address: refused by its signature, peer unchanged
            third.sendto(pack(packer(5, 1, WRONG_KEY), heartbeat(custom_mode=9)), (LOOPBACK, port))
            assert await _until(lambda: link.stats.bad_signature == 1)
            assert link.peers[5] == first.getsockname()
            # authenticated with our key from a new address (e.g. the vehicle's other radio)
            second.sendto(
                pack(packer(5, 1, KEY, link_id=1), heartbeat(custom_mode=2)), (LOOPBACK, port)
            )
            assert await _until(lambda: got == [1, 2])
            assert link.peers[5] == second.getsockname()
            assert link.stats.foreign_source == 0
        finally:
            for s in (first, second, third):
                s.close()
            await link.close()

    asyncio.run(run())
