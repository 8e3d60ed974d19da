"""The vectorised setpoint path sends what the per-message path sends (socket-free)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.link.session.setpoint_send import send_velocity_setpoints
from gcs.link.transport.connection_strings import parse_connection_string
from gcs.link.transport.link import Link
from gcs.link.transport.signing import timestamp_now
from gcs.link.transport.sockets import _datagrams, coalesce
from gcs.link.wire.setpoints import position_velocity_setpoint, velocity_setpoint


class CaptureLink(Link):
    """A link whose writes are kept instead of sent."""

    def __init__(self, link_id: int, **kwargs: object) -> None:
        super().__init__(parse_connection_string("udpout:127.0.0.1:14550"), link_id, **kwargs)  # type: ignore[arg-type]
        self.written: list[tuple[bytes, int | None]] = []

    def _write_packets(self, packets: list[tuple[bytes, int | None]]) -> None:
        self.written += packets


def _twins(signed: bool, tmp_path: Path) -> tuple[CaptureLink, CaptureLink]:
    links = []
    ahead = timestamp_now() + 10**9  # ahead of the clock: both take the same timestamps
    for name in ("slow", "fast"):
        link = CaptureLink(0)
        if signed:
            link.enable_signing(bytes(range(32)), tmp_path / f"{name}.txt")
            link.mav.signing.timestamp = ahead
        link.mav.seq = 250
        links.append(link)
    return links[0], links[1]


@pytest.mark.parametrize("signed", [False, True])
def test_position_velocity_setpoints_equal_send_many(signed: bool, tmp_path: Path) -> None:
    """Rows with a finite position target go out as position + velocity (type_mask 3520), the
    others as velocity only, byte for byte as pymavlink builds them."""
    slow, fast = _twins(signed, tmp_path)
    v = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [3.0, 0.0, -1.0]])
    p = np.array([[10.5, -3.25, -5.0], [np.nan, np.nan, np.nan], [0.0, 1.0, -2.5]])
    sysids = np.array([3, 7, 1])
    for _ in range(2):
        items = []
        for s, row, pos in zip(sysids.tolist(), v.tolist(), p.tolist(), strict=True):
            if np.isfinite(pos).all():
                items.append((position_velocity_setpoint(777, s, 0, tuple(pos), tuple(row)), s))
            else:
                items.append((velocity_setpoint(777, s, 0, *row), s))
        slow.send_many(items)
        send_velocity_setpoints([fast], np.zeros(3, dtype=np.int64), sysids, v, 777, p)
    assert fast.written == slow.written
    assert fast.mav.seq == slow.mav.seq


@pytest.mark.parametrize("signed", [False, True])
def test_fast_setpoints_equal_send_many(signed: bool, tmp_path: Path) -> None:
    slow, fast = _twins(signed, tmp_path)
    v = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [3.0, 0.0, -1.0], [0.25, 4.0, 0.0]])
    sysids = np.array([3, 7, 1, 200])
    for _ in range(3):  # several ticks: sequence and timestamp carry on
        slow.send_many(
            (velocity_setpoint(777, s, 0, *row), s)
            for s, row in zip(sysids.tolist(), v.tolist(), strict=True)
        )
        send_velocity_setpoints([fast], np.zeros(4, dtype=np.int64), sysids, v, 777)
    assert fast.written == slow.written
    assert fast.mav.seq == slow.mav.seq
    assert fast.mav.signing.timestamp == slow.mav.signing.timestamp
    assert fast.stats.as_dict() == slow.stats.as_dict()


def test_fast_setpoints_split_by_link() -> None:
    links = [CaptureLink(0), CaptureLink(1)]
    v = np.arange(15, dtype=np.float64).reshape(5, 3)
    send_velocity_setpoints(links, np.array([1, 0, 1, 0, 1]), np.array([1, 2, 3, 4, 5]), v, 0)
    assert [s for _, s in links[0].written] == [2, 4]
    assert [s for _, s in links[1].written] == [1, 3, 5]
    assert links[1].stats.tx_packets == 3


def test_coalesce_keeps_order_per_address_and_the_limit() -> None:
    a, b = ("127.0.0.1", 1), ("127.0.0.1", 2)
    packets = [(bytes([i]) * 40, a if i % 3 else b) for i in range(10)]
    out = coalesce(packets, 100)
    assert all(len(buf) <= 100 for buf, _ in out)
    for addr in (a, b):
        joined = b"".join(buf for buf, to in out if to == addr)
        assert joined == b"".join(buf for buf, to in packets if to == addr)
    assert coalesce([(bytes(300), a)], 100) == [(bytes(300), a)]  # too long: alone


@settings(max_examples=200, deadline=None)
@given(
    sizes=st.lists(st.integers(1, 300), min_size=1, max_size=40),
    to=st.lists(st.integers(0, 2), min_size=40, max_size=40),
    limit=st.sampled_from([0, 100, 280, 1400]),
)
def test_packets_back_to_back_leave_as_coalesce_joins_them(
    sizes: list[int], to: list[int], limit: int
) -> None:
    """A UDP link sends an encoded run of packets per address as ``coalesce`` would send
    the same packets one by one: same datagrams, same order."""
    offsets = [0]
    for n in sizes:
        offsets.append(offsets[-1] + n)
    buf = bytes(k % 251 for k in range(offsets[-1]))
    addrs = [("127.0.0.1", 1 + to[k]) for k in range(len(sizes))]
    packets = [(buf[offsets[k] : offsets[k + 1]], addrs[k]) for k in range(len(sizes))]
    expected = coalesce(packets, limit) if limit else packets
    got = []
    for addr in dict.fromkeys(addrs):
        ks = [k for k in range(len(sizes)) if addrs[k] == addr]
        got += [(d, addr) for d in _datagrams(buf, offsets, ks, limit)]
    for addr in set(addrs):  # per address the same datagrams in the same order
        assert [d for d, a in got if a == addr] == [d for d, a in expected if a == addr]


@pytest.mark.parametrize("signed_links", [(), (1,)])
def test_several_links_encoded_together_send_what_each_would_alone(
    signed_links: tuple[int, ...], tmp_path: Path
) -> None:
    """Three links (one signed, or none) over several ticks: the packets, sequence numbers
    and counters of each equal its own per-message stream."""
    pairs = [_twins(k in signed_links, tmp_path / str(k)) for k in range(3)]
    for k, (slow, fast) in enumerate(pairs):
        slow.mav.seq = fast.mav.seq = 240 + 5 * k  # each its own sequence, wrapping at 256
    link_ids = np.array([2, 0, 1, 0, 2, 2, 1, 0])
    sysids = np.array([5, 1, 9, 2, 6, 7, 3, 200])
    rng = np.random.default_rng(3)
    for _ in range(4):
        v = rng.normal(size=(8, 3))
        for k, (slow, _) in enumerate(pairs):
            rows = np.flatnonzero(link_ids == k)
            slow.send_many(
                (velocity_setpoint(777, int(sysids[i]), 0, *v[i].tolist()), int(sysids[i]))
                for i in rows
            )
        send_velocity_setpoints([f for _, f in pairs], link_ids, sysids, v, 777)
    for slow, fast in pairs:
        assert fast.written == slow.written
        assert fast.mav.seq == slow.mav.seq
        assert fast.stats.as_dict() == slow.stats.as_dict()
