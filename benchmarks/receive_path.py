"""What one received telemetry datagram costs the ground station's loop, per message type.

A UDP link wired to a registry as ``GroundStation`` wires it is fed pre-built datagrams of 100
vehicles (no socket: the cost measured is the parse and the registry update), once through the
full pymavlink path and once through the link's fast path (GLOBAL_POSITION_INT and
LOCAL_POSITION_NED taken as payload bytes into a ``FrameBatch`` and stored by the registry
for the whole read at once; ATTITUDE, which nothing here reads, only checked and counted),
with 1, 8, 64 and 256 datagrams per read. Prints microseconds per packet, best of five.

The last row is a flight's mix as one shared link carries it (``sim-vehicle --coalesce``, a
router): per vehicle GLOBAL_POSITION_INT and LOCAL_POSITION_NED at 20 Hz and HEARTBEAT,
SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE and HOME_POSITION at 1 Hz, packed into datagrams
of up to 1400 bytes from one address; its "full path" column is one packet per datagram.

    python benchmarks/receive_path.py
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.session.registry import VehicleRegistry, undecoded_types
from gcs.link.transport.connection_strings import parse_connection_string
from gcs.link.transport.sockets import UdpLink
from gcs.link.wire.frame_batch import FrameBatch

VEHICLES = 100
PER_VEHICLE = 50


def wired(fast: bool) -> UdpLink:
    reg = VehicleRegistry(Origin(47.397742, 8.545594, 488.0), capacity=2 * VEHICLES)

    def on_message(link: UdpLink, m: Any) -> None:
        reg.handle(link.link_id, m, 1.0, counted=False)

    link = UdpLink(parse_connection_string("udpin:127.0.0.1:14550"), 0, on_message=on_message)
    if fast:

        def on_batch(link_id: int, batch: FrameBatch) -> None:  # as GroundStation applies it
            reg.handle_batch(link_id, batch, 1.0)
            for m in batch.messages:
                reg.handle(link_id, m, 1.0, counted=True)

        link.on_telemetry = on_batch
        link.undecoded = undecoded_types(reg)
    return link


def datagrams(kind: str) -> tuple[list[tuple[bytes, tuple[str, int]]], list]:
    heartbeats, out = [], []
    for s in range(1, VEHICLES + 1):
        mav = mavlink.MAVLink(None, srcSystem=s, srcComponent=1)
        addr = ("127.0.0.1", 20000 + s)
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
        heartbeats.append((bytes(hb.pack(mav)), addr))
        mav.seq += 1
        for k in range(PER_VEHICLE):
            if kind == "GLOBAL_POSITION_INT":
                msg: Any = mavlink.MAVLink_global_position_int_message(
                    k * 50, 473977420 + k, 85455940 + s, 493000, 5000, 120, -40, 5, 9000
                )
            elif kind == "LOCAL_POSITION_NED":
                msg = mavlink.MAVLink_local_position_ned_message(k * 50, 1.0, 2.0, -5.0, 1, 0, 0)
            else:
                msg = mavlink.MAVLink_attitude_message(k * 50, 0.01, 0.02, 1.0, 0.0, 0.0, 0.0)
            out.append((bytes(msg.pack(mav)), addr))
            mav.seq = (mav.seq + 1) % 256  # as MAVLink.send numbers them
    return out, heartbeats


def _status(k: int, s: int) -> list[Any]:
    """The 1 Hz messages of vehicle ``s`` at report ``k``."""
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 16000, 1200, 80, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_battery_status_message(
            0, 0, 1, 32767, [16000] + [65535] * 9, 1200, 40 * k, 12, 80
        ),
        mavlink.MAVLink_extended_sys_state_message(0, 2),
        mavlink.MAVLink_home_position_message(
            473977420 + s, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
        ),
    ]


def flight_mix(coalesce: int = 1400) -> tuple[list[tuple[bytes, tuple[str, int]]], list]:
    """A shared link's datagrams over one second of flight (see the module docstring)."""
    addr = ("127.0.0.1", 20000)
    mavs = [mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, VEHICLES + 1)]
    heartbeats, packets = [], []
    for s, mav in enumerate(mavs, 1):
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3)
        home = _status(0, s)[-1]  # known before: in flight it repeats unchanged
        for msg in (hb, home):
            heartbeats.append((bytes(msg.pack(mav)), addr))
            mav.seq += 1
    for k in range(20):
        for s, mav in enumerate(mavs, 1):
            msgs: list[Any] = [
                mavlink.MAVLink_global_position_int_message(
                    k * 50, 473977420 + k, 85455940 + s, 493000, 5000, 120, -40, 5, 9000
                ),
                mavlink.MAVLink_local_position_ned_message(k * 50, 1.0, 2.0, -5.0, 1, 0, 0),
            ]
            if k == s % 20:
                msgs += _status(k, s)
            for msg in msgs:
                packets.append(bytes(msg.pack(mav)))
                mav.seq = (mav.seq + 1) % 256
    out: list[tuple[bytes, tuple[str, int]]] = []
    cur = b""
    for p in packets:
        if cur and len(cur) + len(p) > coalesce:
            out.append((cur, addr))
            cur = b""
        cur += p
    out.append((cur, addr))
    return out, heartbeats


def per_packet_us(kind: str, fast: bool, per_read: int = 1) -> float:
    """Best-of-five wall microseconds per packet, fed ``per_read`` datagrams per read."""
    if kind == "flight mix":
        packets, heartbeats = flight_mix(1400 if fast else 0)
    else:
        packets, heartbeats = datagrams(kind)
    reads = [packets[k : k + per_read] for k in range(0, len(packets), per_read)]
    best = float("inf")
    count = 0
    for _ in range(5):
        link = wired(fast)
        for d, a in heartbeats:
            link.feed(d, a)
        t0 = time.perf_counter()
        for read in reads:
            link.feed_datagrams(read)
        count = link.stats.rx_packets - len(heartbeats)
        best = min(best, (time.perf_counter() - t0) / count)
        assert link.stats.bad_crc == link.stats.truncated == 0
        assert count >= len(packets)
    return best * 1e6


READS = (1, 8, 64, 256)


def main() -> None:
    print("us per packet; a read = that many datagrams taken at one readiness event")
    print(f"{'message':<22} {'full path':>10}" + "".join(f" {f'fast x{r}':>10}" for r in READS))
    for kind in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "flight mix"):
        slow = per_packet_us(kind, False)
        fast = [per_packet_us(kind, True, r) for r in READS]
        print(f"{kind:<22} {slow:10.2f}" + "".join(f" {f:10.2f}" for f in fast))


if __name__ == "__main__":
    main()
