"""What one received telemetry datagram costs the ground station's loop, per message type.

A UDP link wired to a registry as ``GroundStation`` wires it is fed pre-built datagrams of 100
vehicles (no socket: the cost measured is the parse and the registry update), once through the
full pymavlink path and once through the link's fast path (GLOBAL_POSITION_INT and
LOCAL_POSITION_NED taken as payload bytes into a ``FrameBatch`` and stored by the registry
for the whole read at once; ATTITUDE, which nothing here reads, only checked and counted),
with 1, 8, 64 and 256 datagrams per read. Prints microseconds per packet, best of five.

    python benchmarks/receive_path.py
"""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.endpoints import parse_connection_string
from gcs.link.links import UdpLink
from gcs.link.registry import VehicleRegistry
from gcs.link.station import undecoded_types

VEHICLES = 100
PER_VEHICLE = 50


def wired(fast: bool) -> UdpLink:
    reg = VehicleRegistry(Origin(47.397742, 8.545594, 488.0), capacity=2 * VEHICLES)

    def on_message(link: UdpLink, m: Any) -> None:
        reg.handle(link.link_id, m, 1.0, counted=link.batch_counted)

    link = UdpLink(parse_connection_string("udpin:127.0.0.1:14550"), 0, on_message=on_message)
    if fast:
        link.on_telemetry = lambda link_id, batch: reg.handle_batch(link_id, batch, 1.0)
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


def per_packet_us(kind: str, fast: bool, per_read: int = 1) -> float:
    """Best-of-five wall microseconds per packet, fed ``per_read`` datagrams per read."""
    packets, heartbeats = datagrams(kind)
    reads = [packets[k : k + per_read] for k in range(0, len(packets), per_read)]
    best = float("inf")
    for _ in range(5):
        link = wired(fast)
        for d, a in heartbeats:
            link.feed(d, a)
        t0 = time.perf_counter()
        for read in reads:
            link.feed_datagrams(read)
        best = min(best, (time.perf_counter() - t0) / len(packets))
        assert link.stats.rx_packets == len(packets) + len(heartbeats)
    return best * 1e6


READS = (1, 8, 64, 256)


def main() -> None:
    print("us per packet; a read = that many datagrams taken at one readiness event")
    print(f"{'message':<22} {'full path':>10}" + "".join(f" {f'fast x{r}':>10}" for r in READS))
    for kind in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE"):
        slow = per_packet_us(kind, False)
        fast = [per_packet_us(kind, True, r) for r in READS]
        print(f"{kind:<22} {slow:10.2f}" + "".join(f" {f:10.2f}" for f in fast))


if __name__ == "__main__":
    main()
