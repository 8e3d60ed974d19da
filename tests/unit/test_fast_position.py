"""The telemetry fast path of a datagram link (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, SYS_STATUS,
BATTERY_STATUS, EXTENDED_SYS_STATE and HOME_POSITION decoded from their bytes; ATTITUDE and the
other unread ones only counted) leaves a registry and the link's counters
exactly as the full pymavlink path does, for single packets,
several packets in one datagram and garbage between them, and refuses (to the full path)
whatever that path would check."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.session.registry import VehicleRegistry
from gcs.link.transport.sockets import UdpLink
from tests.support.position_telemetry import PEER, packets, sent_by, station


def same_state(
    a: tuple[UdpLink, VehicleRegistry, list], b: tuple[UdpLink, VehicleRegistry, list]
) -> None:
    sa, sb = a[1].snapshot(6.0), b[1].snapshot(6.0)
    for name in (
        *("p", "v", "position_time", "position_boot_s", "last_seen", "local_p", "local_v"),
        *("battery", "landed_state", "home_local", "home_enu"),
    ):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name), err_msg=name)
    for va, vb in zip(a[1].vehicles, b[1].vehicles, strict=True):
        for k in ("packets", "lost", "out_of_order", "no_fix_positions", "local_ned"):
            assert getattr(va, k) == getattr(vb, k), k
    assert a[0].stats.as_dict() == b[0].stats.as_dict()


gpi_values = st.tuples(
    st.integers(0, 2**32 - 1),
    st.integers(-900_000_000, 900_000_000),
    st.integers(-1_800_000_000, 1_800_000_000),
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-(2**15), 2**15 - 1),
    st.integers(-(2**15), 2**15 - 1),
    st.integers(-(2**15), 2**15 - 1),
    st.sampled_from([0, 1, 35999, 65535]),  # 0: MAVLink 2 cuts the trailing zero bytes
)


@settings(max_examples=60, deadline=None)
@given(st.lists(gpi_values, min_size=1, max_size=6), st.integers(1, 254))
def test_fast_and_full_paths_leave_the_same_registry(values: list, sysid: int) -> None:
    slow, fast = station(False), station(True)
    data = packets(sysid, values)
    data.insert(2, data[1])  # a repeated packet: a sequence gap of 255, counted out of order
    for d in data:
        slow[0].feed(d, PEER)
        fast[0].feed(d, PEER)
    same_state(slow, fast)
    assert fast[2] == ["HEARTBEAT"]  # every position took the fast path


@settings(max_examples=60, deadline=None)
@given(
    st.lists(gpi_values, min_size=1, max_size=4),
    st.lists(st.integers(0, 7), max_size=6),
    st.binary(max_size=8),
)
def test_packets_sharing_a_datagram_with_garbage_between_give_the_same_state(
    values: list, cuts: list[int], junk: bytes
) -> None:
    """A router packs several packets in a datagram; a noisy radio adds bytes: the fast path
    takes the good frames one by one and leaves everything else to the full parser."""
    slow, fast = station(False), station(True)
    data = packets(9, values)
    for link in (slow[0], fast[0]):
        link.feed(data[0], PEER)
    body = data[1:]
    for k in sorted(set(c % (len(body) + 1) for c in cuts), reverse=True):
        body.insert(k, junk)
    blob = b"".join(body)
    for link in (slow[0], fast[0]):
        link.feed(blob, PEER)
        link.feed(blob[: max(1, len(blob) - 5)], PEER)  # and the same cut short
    same_state(slow, fast)


def test_what_the_fast_path_must_not_take_goes_the_full_way() -> None:
    link, reg, seen = station(True)
    hb, good, _local, _att = packets(7, [(1000, 473977420, 85455940, 490000, 2000, 10, 20, 30, 0)])
    link.feed(good, PEER)  # before the heartbeat: no peer known, the full path ignores it
    assert reg.ignored_messages == 1 and link.stats.rx_packets == 1
    link.feed(hb, PEER)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    link.feed(bytes(bad), PEER)  # bad CRC: counted by the full path, nothing stored
    assert link.stats.bad_crc == 1
    link.feed(good, ("127.0.0.1", 24999))  # another source claiming sysid 7: refused
    assert link.stats.foreign_source == 1
    assert np.isnan(reg.snapshot(6.0).position_boot_s[0])
    before = link.stats.rx_packets
    link.feed(good + good, PEER)  # two packets in one datagram: both taken, the fast way
    assert link.stats.rx_packets == before + 2
    assert seen.count("GLOBAL_POSITION_INT") == 1  # only the one before the heartbeat
    assert reg.snapshot(6.0).position_boot_s[0] == 1.0


STATUS = ("SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION")


def statuses(k: int, v: tuple[int, ...]) -> list[Any]:
    """Report ``k``'s status messages: battery from SYS_STATUS and from BATTERY_STATUS (of
    the first battery, -1 unknown, and of another one, not read), the landed state, and a home
    that moves now and then (0, 0: none yet; a zero tail, which MAVLink 2 cuts)."""
    out: list[Any] = []
    if k % 4 == 1:
        out.append(mavlink.MAVLink_sys_status_message(1, 1, 1, 0, 16000, 100, k % 101, *[0] * 6))
    if k % 4 == 2:
        remaining = -1 if k % 8 == 2 else (k * 7) % 101
        volts = [16000] + [65535] * 9
        out.append(
            mavlink.MAVLink_battery_status_message(
                k % 3 == 0, 0, 1, 32767, volts, 1200, 0, 0, remaining
            )
        )
    if k % 5 == 3:
        out.append(mavlink.MAVLink_extended_sys_state_message(0, k % 5))
    if k % 6 == 4:
        lat, lon = (0, 0) if k < 6 else (v[1] // 1000 * 1000, v[2] // 1000 * 1000)
        q = [1.0, 0.0, 0.0, 0.0]
        out.append(
            mavlink.MAVLink_home_position_message(
                lat, lon, 488000 + k % 12, 0.5 * (k % 7), 0.0, -0.1 * (k % 2), q, 0, 0, 0
            )
        )
    return out


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.tuples(st.integers(1, 6), gpi_values), min_size=1, max_size=40),
    st.lists(st.integers(0, 39), max_size=4),
    st.sampled_from([1, 3, 7, 40, 64, 200]),  # reads below and above BATCH_MIN_FRAMES
    st.lists(st.tuples(st.integers(6, 300), st.booleans()), max_size=3),
)
@example(  # losses inside one big read, a vehicle with several frames in it
    [(1 + k % 6, (1000 + k, 473977420, 85455940, 490000, 2000, 10, 20, 30, 0)) for k in range(40)],
    [20, 21],
    64,
    [(30, True), (41, False)],
)
def test_a_read_of_many_datagrams_as_one_batch_leaves_the_state_of_one_by_one(
    sent: list[tuple[int, tuple[int, ...]]],
    skips: list[int],
    per_read: int,
    damaged: list[tuple[int, bool]],
) -> None:
    """Six vehicles' heartbeats, positions (some before any fix), status and unread messages,
    a repeated and a late packet, sequence gaps and a few damaged datagrams (cut short, or a
    byte flipped), read ``per_read`` datagrams at a time as one batch: the registry and
    counters end as the full path leaves them datagram by datagram."""
    mavs = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, 7)}
    stream: list[tuple[bytes, tuple[str, int]]] = []
    for s, mav in mavs.items():
        hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
        stream.append((sent_by(mav, hb), ("127.0.0.1", 24000 + s)))
    for k, (s, v) in enumerate(sent):
        mav, addr = mavs[s], ("127.0.0.1", 24000 + s)
        if k in skips:
            mav.seq = (mav.seq + 3) % 256  # three packets lost on the way
        gpi = v if k % 5 else (v[0], 0, 0, *v[3:])  # every fifth before the GPS fix
        stream.append((sent_by(mav, mavlink.MAVLink_global_position_int_message(*gpi)), addr))
        local = (v[0], v[1] * 1e-7, v[2] * 1e-7, v[3] * 1e-3, v[5] * 0.01, v[6] * 0.01, 0.0)
        stream.append((sent_by(mav, mavlink.MAVLink_local_position_ned_message(*local)), addr))
        if k % 3 == 0:
            att = mavlink.MAVLink_attitude_message(v[0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            stream.append((sent_by(mav, att), addr))
        for status in statuses(k, v):
            stream.append((sent_by(mav, status), addr))
        if k % 7 == 5:  # a message object amid the bytes of a big read
            hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
            stream.append((sent_by(mav, hb), addr))
    if len(stream) > 10:  # after the heartbeats (a read that discovers a vehicle takes all
        stream.insert(9, stream[8])  # of it: see handle_batch): a duplicate
        stream.insert(7, stream[10])  # and a late one
    for at, cut in damaged:
        if at < len(stream):
            d, a = stream[at]
            stream[at] = (d[:-3], a) if cut else (d[:-5] + bytes([d[-5] ^ 0x40]) + d[-4:], a)
    slow, fast = station(False), station(True)
    for d, a in stream:
        slow[0].feed(d, a)
    for k in range(0, len(stream), per_read):
        fast[0].feed_datagrams(stream[k : k + per_read])
    same_state(slow, fast)
    assert slow[1].ignored_messages == fast[1].ignored_messages
    np.testing.assert_array_equal(slow[1].snapshot(6.0).battery, fast[1].snapshot(6.0).battery)
    taken_fast = {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", *STATUS}
    assert fast[2] == [t for t in slow[2] if t not in taken_fast]  # the rest, in order
    assert slow[1].vehicles[0].packets > 0
    assert len(stream) - len(damaged) <= fast[0].stats.rx_packets <= len(stream)
