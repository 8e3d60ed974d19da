"""The GLOBAL_POSITION_INT fast path of a datagram link leaves a registry exactly as the full
pymavlink path does, and refuses (to the full path) whatever that path would check."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.endpoints import parse_connection_string
from gcs.link.links import UdpLink
from gcs.link.registry import VehicleRegistry

ORIGIN = Origin(47.397742, 8.545594, 488.0)
PEER = ("127.0.0.1", 24001)


def station(fast: bool) -> tuple[UdpLink, VehicleRegistry, list[Any]]:
    """A link and registry wired as ``GroundStation`` wires them (fast path on or off)."""
    reg = VehicleRegistry(ORIGIN)
    seen: list[Any] = []

    def on_message(link: UdpLink, m: Any) -> None:
        seen.append(m.get_type())
        reg.handle(link.link_id, m, 5.0)

    link = UdpLink(parse_connection_string("udpin:127.0.0.1:14550"), 0, on_message=on_message)
    if fast:
        link.on_position = lambda *a: reg.handle_position(*a, now=5.0)  # type: ignore[misc]
    return link, reg, seen


def packets(sysid: int, values: list[tuple[int, ...]]) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = [bytes(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))]
    out += [bytes(mavlink.MAVLink_global_position_int_message(*v).pack(mav)) for v in values]
    return out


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
    (slow, reg_slow, _), (fast, reg_fast, seen) = station(False), station(True)
    data = packets(sysid, values)
    data.insert(2, data[1])  # a repeated packet: a sequence gap of 255, counted out of order
    for d in data:
        slow.feed(d, PEER)
        fast.feed(d, PEER)
    a, b = reg_slow.snapshot(6.0), reg_fast.snapshot(6.0)
    for name in ("p", "v", "position_time", "position_boot_s", "last_seen"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    va, vb = reg_slow.vehicles[0], reg_fast.vehicles[0]
    assert (va.packets, va.lost, va.out_of_order, va.no_fix_positions) == (
        vb.packets,
        vb.lost,
        vb.out_of_order,
        vb.no_fix_positions,
    )
    assert slow.stats.as_dict() == fast.stats.as_dict()
    assert seen == ["HEARTBEAT"]  # every position took the fast path


def test_what_the_fast_path_must_not_take_goes_the_full_way() -> None:
    link, reg, seen = station(True)
    hb, good = packets(7, [(1000, 473977420, 85455940, 490000, 2000, 10, 20, 30, 0)])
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
    link.feed(good + good, PEER)  # two packets in one datagram: the stream parser takes both
    assert seen.count("GLOBAL_POSITION_INT") == 1 + 2  # the one before the heartbeat too
    assert reg.snapshot(6.0).position_boot_s[0] == 1.0
