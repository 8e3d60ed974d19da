"""Transport on real loopback sockets: garbage is counted and skipped, replies are routed per
sysid, signing is enforced both ways, every packet lands in the tlog, TCP reconnects."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.transport.connection_strings import ConnectionStringError, parse_connection_string
from gcs.link.transport.link import UDP_RCVBUF_BYTES, Link
from gcs.link.transport.signing import SigningKeyError, load_timestamp, parse_signing_key
from gcs.link.transport.sockets import open_link
from gcs.results.tlog_writer import TlogWriter
from tests.support.linkutil import VehicleSide, heartbeat
from tests.support.netutil import LOOPBACK, free_tcp_port, free_udp_port, udp_socket_on_loopback

KEY = bytes(range(32))


def _udp_sender() -> socket.socket:
    return udp_socket_on_loopback(timeout_s=2.0)


async def _until(cond: object, timeout_s: float = 3.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not cond():  # type: ignore[operator]
        if loop.time() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


def _status(vehicle: VehicleSide, text: str) -> bytes:
    return vehicle.pack(mavlink.MAVLink_statustext_message(6, text.encode()))


@pytest.mark.parametrize("fast_telemetry", [False, True], ids=["plain", "fast-telemetry"])
def test_garbage_bad_crc_unknown_and_truncated_packets_are_counted_and_skipped(
    fast_telemetry: bool,
) -> None:
    """Also with the ground station's position fast path on (``on_telemetry``), which frames
    the datagram itself before the full parser sees it."""

    async def run() -> None:
        got: list[str] = []
        port = free_udp_port()
        link = await open_link(
            f"udpin:{LOOPBACK}:{port}", on_message=lambda _l, m: got.append(m.get_type())
        )
        if fast_telemetry:
            # one receive path: a read's batch carries its decoded messages to the handler
            link.on_telemetry = lambda _id, batch: got.extend(m.get_type() for m in batch.messages)
        v = VehicleSide(sysid=9)
        tx = _udp_sender()
        dest = (LOOPBACK, port)
        try:
            good = v.pack(heartbeat())
            bad_crc = bytearray(v.pack(heartbeat()))
            bad_crc[-1] ^= 0xFF
            truncated = v.pack(mavlink.MAVLink_statustext_message(6, b"cut short"))[:-6]
            # a MAVLink 2 frame with a message id no dialect knows (id 0xABCDEF)
            unknown = bytes([0xFD, 2, 0, 0, 0, 9, 1, 0xEF, 0xCD, 0xAB, 1, 2, 0, 0])
            for datagram in [
                b"\x00\x01garbage\xff\x13\x37",
                bytes(bad_crc),
                truncated,
                unknown,
                good,
                b"\x55\xaa" * 20 + _status(v, "after garbage"),  # garbage, then a packet
                truncated + _status(v, "after a cut packet"),  # the header lies about length
                _status(v, "still alive"),
            ]:
                tx.sendto(datagram, dest)
            await _until(lambda: len(got) >= 4)
            await asyncio.sleep(0.05)
        finally:
            tx.close()
            await link.close()
        st = link.stats
        assert got == ["HEARTBEAT", "STATUSTEXT", "STATUSTEXT", "STATUSTEXT"]
        assert st.rx_packets == 4
        # the cut packet followed by a good one in one datagram frames into it (a bad CRC),
        # and a stray marker byte inside it reads as an unknown id: both are counted, and
        # the scan resumes after each, so the good packet behind them still arrives
        assert st.bad_crc == 2 and st.truncated == 1 and st.unknown_msgid == 2
        assert st.bad_prefix_bytes >= 12 + 40  # every garbage byte (and the cut packet's rest)
        assert st.dropped_incoming >= 3

    asyncio.run(run())


def test_udpin_replies_to_the_address_each_sysid_sent_from() -> None:
    async def run() -> None:
        port = free_udp_port()
        link = await open_link(f"udpin:{LOOPBACK}:{port}")
        socks = {1: _udp_sender(), 2: _udp_sender()}
        try:
            for sysid, s in socks.items():
                s.sendto(VehicleSide(sysid=sysid).pack(heartbeat()), (LOOPBACK, port))
            await _until(lambda: set(link.peers) == {1, 2})
            link.send(mavlink.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 2)
            link.send(heartbeat(), None)  # to every peer
            parser = mavlink.MAVLink(None)
            data2 = await asyncio.to_thread(socks[2].recv, 4096)
            first2 = parser.parse_buffer(data2)[0]
            assert first2.get_type() == "COMMAND_LONG" and first2.target_system == 2
            data1 = await asyncio.to_thread(socks[1].recv, 4096)
            assert parser.parse_buffer(data1)[0].get_type() == "HEARTBEAT"  # not the command
        finally:
            for s in socks.values():
                s.close()
            await link.close()
        assert link.stats.rcvbuf_bytes >= min(UDP_RCVBUF_BYTES, 200_000)

    asyncio.run(run())


def test_a_burst_of_datagrams_is_read_in_a_few_wakeups_and_every_packet_dispatched() -> None:
    """300 datagrams arriving while the loop is busy are read in batches (up to 256 per
    readiness event), not one per loop iteration, and none is lost or skipped."""

    async def run() -> tuple[int, int, int]:
        port = free_udp_port()
        got: list[int] = []
        link = await open_link(
            f"udpin:{LOOPBACK}:{port}", on_message=lambda _l, m: got.append(m.get_seq())
        )
        sender = _udp_sender()
        vehicle = VehicleSide(sysid=7)
        try:
            for _ in range(300):  # the loop is not running: all 300 wait in the socket
                sender.sendto(vehicle.pack(heartbeat()), (LOOPBACK, port))
            await _until(lambda: len(got) == 300)
        finally:
            sender.close()
            await link.close()
        return len(got), len(set(got)), link.stats.rx_wakeups

    received, distinct, wakeups = asyncio.run(run())
    assert received == 300 and distinct == 256  # every packet, sequence numbers wrap at 256
    assert 1 <= wakeups <= 10


def test_signing_drops_unsigned_and_wrongly_signed_and_signs_what_it_sends(
    tmp_path: Path,
) -> None:
    async def run() -> Link:
        port = free_udp_port()
        got: list[str] = []
        state = tmp_path / "ts.txt"
        link = await open_link(
            f"udpin:{LOOPBACK}:{port}",
            signing_key=KEY,
            signing_state_path=state,
            on_message=lambda _l, m: got.append(m.get_type()),
        )
        unsigned = VehicleSide(sysid=3)
        wrong = VehicleSide(sysid=3)
        wrong.mav.signing.secret_key = bytes(32)
        wrong.mav.signing.sign_outgoing = True
        right = VehicleSide(sysid=3)
        right.mav.signing.secret_key = KEY
        right.mav.signing.sign_outgoing = True
        right.mav.signing.timestamp = link.mav.signing.timestamp
        s = _udp_sender()
        try:
            s.sendto(unsigned.pack(heartbeat()), (LOOPBACK, port))
            s.sendto(wrong.pack(heartbeat()), (LOOPBACK, port))
            s.sendto(right.pack(heartbeat()), (LOOPBACK, port))
            await _until(lambda: got == ["HEARTBEAT"])
            link.send(heartbeat(mav_type=mavlink.MAV_TYPE_GCS), 3)
            data = await asyncio.to_thread(s.recv, 4096)
        finally:
            s.close()
            await link.close()
        assert link.stats.unsigned_rejected == 1 and link.stats.bad_signature == 1
        # what the GCS sent is signed with the key: a parser that knows it accepts it...
        checker = mavlink.MAVLink(None)
        checker.signing.secret_key = KEY
        checker.robust_parsing = True
        (m,) = checker.parse_buffer(data)
        assert m.get_type() == "HEARTBEAT" and m._signed
        # ...and one with another key refuses it
        other = mavlink.MAVLink(None)
        other.signing.secret_key = bytes(32)
        other.robust_parsing = True
        assert other.parse_buffer(data)[0].get_type() == "BAD_DATA"
        return link

    link = asyncio.run(run())
    saved = load_timestamp(tmp_path / "ts.txt")
    assert saved == link.mav.signing.timestamp > 0

    async def reopen() -> int:
        again = await open_link(
            f"udpin:{LOOPBACK}:{free_udp_port()}",
            signing_key=KEY,
            signing_state_path=tmp_path / "ts.txt",
        )
        await again.close()
        return again.mav.signing.timestamp

    assert asyncio.run(reopen()) > saved  # strictly rising across restarts


def test_tlog_holds_every_packet_both_ways(tmp_path: Path) -> None:
    path = tmp_path / "run.tlog"

    async def run() -> None:
        port = free_udp_port()
        with TlogWriter(path) as tlog:
            link = await open_link(f"udpin:{LOOPBACK}:{port}", tlog=tlog)
            s = _udp_sender()
            v = VehicleSide(sysid=4)
            try:
                for _ in range(3):
                    s.sendto(v.pack(heartbeat()), (LOOPBACK, port))
                await _until(lambda: link.stats.rx_packets == 3)
                link.send(heartbeat(mav_type=mavlink.MAV_TYPE_GCS), 4)
                link.send(heartbeat(mav_type=mavlink.MAV_TYPE_GCS), 4)
            finally:
                s.close()
                await link.close()

    asyncio.run(run())
    log = mavutil.mavlink_connection(str(path))
    senders = []
    while (m := log.recv_match()) is not None:
        senders.append(m.get_srcSystem())
    assert sorted(senders) == [4, 4, 4, 255, 255]


def test_tcp_client_reconnects_after_the_server_drops_it() -> None:
    async def run() -> None:
        port = free_tcp_port()
        connections = 0
        v = VehicleSide(sysid=6)

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            nonlocal connections
            connections += 1
            writer.write(v.pack(heartbeat()))
            await writer.drain()
            if connections == 1:
                writer.close()  # drop the first client
                return
            await reader.read(100)  # keep the second one open
            writer.close()

        server = await asyncio.start_server(serve, LOOPBACK, port)
        got: list[int] = []
        link = await open_link(
            f"tcp:{LOOPBACK}:{port}", on_message=lambda _l, m: got.append(m.get_srcSystem())
        )
        try:
            await _until(lambda: len(got) >= 2, timeout_s=5.0)
        finally:
            await link.close()
            server.close()
        assert got[:2] == [6, 6] and link.stats.connects >= 2

    asyncio.run(run())


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("", "expected KIND:HOST:PORT"),
        ("udpin", "expected KIND:HOST:PORT"),
        ("bogus:127.0.0.1:14550", "unknown kind 'bogus'"),
        ("udpin:127.0.0.1", "missing ':PORT'"),
        ("udpout:127.0.0.1:99999", "not in 1..65535"),
        ("tcp::5760", "missing host"),
        ("tcp:127.0.0.1:abc", "'abc' is not a number"),
        ("udpout:bad host!:14550", "is not a host name"),
        ("tcp:999.1.1.1:5760", "not an IPv4 address"),
        ("serial:/dev/ttyUSB0", "expected serial:DEVICE:BAUD"),
        ("serial:/dev/ttyUSB0:fast", "baud rate 'fast'"),
        ("udpin:0.0.0.0:14550?batch=1", "unknown option 'batch=1'"),
        ("udpin:0.0.0.0:14550?coalesce=big", "coalesce='big' is not a byte count"),
        ("udpout:127.0.0.1:14550?coalesce=70000", "not a byte count 0..65507"),
        ("tcp:127.0.0.1:5760?coalesce=1400", "apply to UDP links only"),
    ],
)
def test_bad_connection_strings_are_one_line_errors(text: str, fragment: str) -> None:
    with pytest.raises(ConnectionStringError) as info:
        parse_connection_string(text)
    msg = str(info.value)
    assert fragment in msg and "\n" not in msg and repr(text) in msg


def test_good_connection_strings() -> None:
    assert parse_connection_string("udpin:0.0.0.0:14540").port == 14540
    assert parse_connection_string("udp://:14540").host == "0.0.0.0"
    ep = parse_connection_string("serial:/dev/ttyUSB0:57600")
    assert (ep.kind, ep.device, ep.baud) == ("serial", "/dev/ttyUSB0", 57600)
    assert parse_connection_string("tcp:localhost:5760").kind == "tcp"
    ep = parse_connection_string("udpin:0.0.0.0:14550?coalesce=1400")
    assert (ep.kind, ep.port, ep.coalesce_bytes) == ("udpin", 14550, 1400)
    assert parse_connection_string("udpin:0.0.0.0:14550").coalesce_bytes == 0


def test_signing_key_must_be_32_hex_bytes() -> None:
    assert parse_signing_key("00" * 32) == bytes(32)
    for bad in ("zz" * 32, "00" * 31):
        with pytest.raises(SigningKeyError):
            parse_signing_key(bad)


def test_a_failing_message_handler_is_counted_and_the_socket_stays_open() -> None:
    async def run() -> None:
        calls = 0

        def handler(_link: Link, _msg: object) -> None:
            nonlocal calls
            calls += 1
            if calls == 1:
                raise RuntimeError("bug in a consumer")

        port = free_udp_port()
        link = await open_link(f"udpin:{LOOPBACK}:{port}", on_message=handler)
        s = _udp_sender()
        v = VehicleSide(sysid=2)
        try:
            s.sendto(v.pack(heartbeat()), (LOOPBACK, port))
            await _until(lambda: calls == 1)
            s.sendto(v.pack(heartbeat()), (LOOPBACK, port))
            await _until(lambda: calls == 2)
        finally:
            s.close()
            await link.close()
        assert link.stats.handler_errors == 1 and link.stats.rx_packets == 2

    asyncio.run(run())


def test_serial_link_over_a_pseudo_terminal() -> None:
    import os
    import pty

    async def run() -> None:
        master, slave = pty.openpty()
        got: list[int] = []
        link = await open_link(
            f"serial:{os.ttyname(slave)}:57600",
            on_message=lambda _l, m: got.append(m.get_srcSystem()),
        )
        try:
            os.write(master, VehicleSide(sysid=8).pack(heartbeat()))
            await _until(lambda: got == [8])
            link.send(heartbeat(mav_type=mavlink.MAV_TYPE_GCS))
            data = await asyncio.to_thread(os.read, master, 4096)
            (m,) = mavlink.MAVLink(None).parse_buffer(data)
            assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255
        finally:
            await link.close()
            os.close(master)
            os.close(slave)

    asyncio.run(run())
