"""Position telemetry as a vehicle sends it, and a datagram link and registry wired as
``GroundStation`` wires them (fast path on or off), for the telemetry fast-path tests. The
link is never opened: datagrams are fed to it from a made-up peer address."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.session.registry import VehicleRegistry, undecoded_types
from gcs.link.transport.connection_strings import parse_connection_string
from gcs.link.transport.sockets import UdpLink
from gcs.link.wire.frame_batch import FrameBatch

ORIGIN = Origin(47.397742, 8.545594, 488.0)
PEER = ("127.0.0.1", 24001)


def station(fast: bool) -> tuple[UdpLink, VehicleRegistry, list[Any]]:
    """A link and registry wired as ``GroundStation`` wires them (fast path on or off)."""
    reg = VehicleRegistry(ORIGIN)
    seen: list[Any] = []

    def on_message(link: UdpLink, m: Any) -> None:
        seen.append(m.get_type())
        reg.handle(link.link_id, m, 5.0, counted=False)

    link = UdpLink(parse_connection_string("udpin:127.0.0.1:14550"), 0, on_message=on_message)
    if fast:

        def on_batch(link_id: int, batch: FrameBatch) -> None:  # as GroundStation applies it
            reg.handle_batch(link_id, batch, 5.0)
            for m in batch.messages:
                seen.append(m.get_type())
                reg.handle(link_id, m, 5.0, counted=True)

        link.on_telemetry = on_batch
        link.undecoded = undecoded_types(reg)
    return link, reg, seen


def sent_by(mav: mavlink.MAVLink, msg: Any) -> bytes:
    """``msg`` packed as ``mav.send`` would: its sequence number, then the next one."""
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def packets(sysid: int, values: list[tuple[int, ...]]) -> list[bytes]:
    """A heartbeat, then per value a GLOBAL_POSITION_INT, a LOCAL_POSITION_NED and an
    ATTITUDE (read by nobody here)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = [sent_by(mav, mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))]
    for v in values:
        out.append(sent_by(mav, mavlink.MAVLink_global_position_int_message(*v)))
        local = (v[0], v[1] * 1e-7, v[2] * 1e-7, v[3] * 1e-3, v[5] * 0.01, v[6] * 0.01, 0.0)
        out.append(sent_by(mav, mavlink.MAVLink_local_position_ned_message(*local)))
        att = (v[0], v[5] * 1e-4, v[6] * 1e-4, 0.0, 0.0, 0.0, 0.0)
        out.append(sent_by(mav, mavlink.MAVLink_attitude_message(*att)))
    return out
