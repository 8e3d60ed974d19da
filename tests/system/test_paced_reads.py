"""Reads paced to the control tick (``swarm_base.udp_reads.BatchReader``) on real loopback
sockets: the reader rests between reads, a tick's ``read_now`` takes everything waiting, each
datagram is dated when it arrived rather than when it was read, a backlog cuts the rest
short, and the registry stores positions at their arrival time."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from swarm_base.udp_reads import READ_BATCH, BatchReader
from tests.support.position_telemetry import PEER, packets, station


@pytest.fixture
def pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    try:
        yield rx, tx
    finally:
        rx.close()
        tx.close()


class Reads:
    def __init__(self) -> None:
        self.batches: list[tuple[list[Any], list[float] | None]] = []

    def __call__(self, got: list[Any], waited: list[float] | None) -> None:
        self.batches.append((got, waited))

    @property
    def datagrams(self) -> list[bytes]:
        return [d for got, _ in self.batches for d, _ in got]


def _reader(rx: socket.socket, reads: Reads, **kwargs: Any) -> BatchReader:
    loop = asyncio.get_running_loop()
    reader = BatchReader(loop, rx, reads, lambda: None, stamped=True, **kwargs)
    assert reader.install()
    if not reader.stamped:
        pytest.skip("this platform gives datagrams no kernel arrival time (SO_TIMESTAMPNS)")
    return reader


def test_a_paced_reader_rests_and_a_tick_read_takes_all_dated_when_they_came(
    pair: tuple[socket.socket, socket.socket],
) -> None:
    rx, tx = pair

    async def scenario() -> None:
        reads = Reads()
        reader = _reader(rx, reads)
        assert reader.pace(30.0)  # far longer than the test: only read_now reads
        await asyncio.sleep(0.3)  # an arrival rate of one datagram in 0.3 s allows the rest
        tx.send(b"first")
        for _ in range(200):  # the readiness event reads it, then the reader rests
            await asyncio.sleep(0.005)
            if reads.batches:
                break
        assert reads.datagrams == [b"first"]
        tx.send(b"a")
        tx.send(b"b")
        await asyncio.sleep(0.2)
        assert reads.datagrams == [b"first"], "read while resting"
        tx.send(b"c")
        assert reader.read_now() == 3
        got, waited = reads.batches[-1]
        assert [d for d, _ in got] == [b"a", b"b", b"c"]
        assert waited is not None
        assert waited[0] >= 0.19 and waited[1] >= 0.19  # they sat 0.2 s in the socket
        assert waited[2] < waited[0]
        assert reader.pace(0.0)  # pacing off: read as data comes again
        tx.send(b"d")
        for _ in range(200):
            await asyncio.sleep(0.005)
            if reads.datagrams[-1] == b"d":
                break
        assert reads.datagrams[-1] == b"d"
        reader.close()

    asyncio.run(scenario())


def test_a_backlog_cuts_the_rest_short(pair: tuple[socket.socket, socket.socket]) -> None:
    """More waiting than one read takes: the reader does not rest, and the readiness events
    read the rest without a tick asking."""
    rx, tx = pair

    async def scenario() -> None:
        reads = Reads()
        reader = _reader(rx, reads)
        reader.pace(30.0)
        total = READ_BATCH + 44
        for k in range(total):
            tx.send(k.to_bytes(2, "little"))
        assert reader.read_now() == READ_BATCH
        for _ in range(200):
            await asyncio.sleep(0.005)
            if len(reads.datagrams) == total:
                break
        assert [int.from_bytes(d, "little") for d in reads.datagrams] == list(range(total))
        reader.close()

    asyncio.run(scenario())


def test_a_small_buffer_keeps_the_reader_reading(pair: tuple[socket.socket, socket.socket]) -> None:
    """With a socket buffer a rest could fill (1400-byte datagrams at ~200 a second and a
    4 kB buffer), the reader rests no longer than a few ms: what comes next is read by the
    readiness events, a quiet read in between notwithstanding, with no tick asking."""
    rx, tx = pair

    async def scenario() -> None:
        reads = Reads()
        reader = _reader(rx, reads, rcvbuf_bytes=4096)
        reader.pace(30.0)
        reader.read_now()  # starts the interval the arrival rate is measured over
        for _ in range(10):
            tx.send(bytes(1400))
            await asyncio.sleep(0.005)
        reader.read_now()  # measures ~200 datagrams a second
        reader.read_now()  # a quiet read: the link is still counted busy
        for _ in range(10):
            tx.send(bytes(1400))
            await asyncio.sleep(0.005)
        for _ in range(200):
            await asyncio.sleep(0.005)
            if len(reads.datagrams) == 20:
                break
        assert len(reads.datagrams) == 20
        reader.close()

    asyncio.run(scenario())


def test_an_unstamped_reader_refuses_to_pace(pair: tuple[socket.socket, socket.socket]) -> None:
    rx, _ = pair

    async def scenario() -> None:
        reader = BatchReader(asyncio.get_running_loop(), rx, Reads(), lambda: None)
        assert reader.install()
        assert not reader.pace(0.05)
        assert reader.hold_s == 0.0

    asyncio.run(scenario())


@pytest.mark.parametrize("vehicles", [1, 30])  # a list batch, and an array batch (>= 64 frames)
def test_positions_that_waited_are_stored_at_their_arrival(vehicles: int) -> None:
    """Now 5.0 s, a clock twice the wall clock: a datagram that waited 0.5 s of wall time holds
    positions of 4.0 s; one read as it came, of 5.0 s."""
    link, reg, _ = station(fast=True)
    link.on_telemetry = lambda link_id, batch: reg.handle_batch(link_id, batch, 5.0, 2.0)
    value = (1000, 473977420, 85455940, 500000, 2000, 150, -250, 10, 0)
    sysids = list(range(1, vehicles + 1))
    for sysid in sysids:  # heartbeats first: the vehicles are known before the timed read
        link.feed_datagrams([(packets(sysid, [])[0], (PEER[0], PEER[1] + sysid))])
    waited, late = [], []
    for sysid in sysids:
        frames = packets(sysid, [value])[1:]
        waited.append((b"".join(frames), (PEER[0], PEER[1] + sysid)))
        late.append(0.5 if sysid % 2 else 0.0)
    link.feed_datagrams(waited, late)
    snap = reg.snapshot(5.0)
    rows = []
    for s in sysids:
        veh = reg.get((0, s))
        assert veh is not None
        rows.append(veh.index)
    expect = np.array([4.0 if s % 2 else 5.0 for s in sysids])
    assert np.all(np.isfinite(snap.local_p[rows]))
    assert snap.position_time[rows] == pytest.approx(expect)
    assert snap.local_time[rows] == pytest.approx(expect)
