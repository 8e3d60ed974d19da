"""The setpoint stream decoded without pymavlink's parser: a frame's fields by one ``struct``
unpack, the same message object ``MAVLink.decode`` would build.

Why: a flying ground station sends each vehicle SET_POSITION_TARGET_LOCAL_NED at 20 Hz, most
of what an emulated fleet receives, and pymavlink's byte-by-byte framing costs ~20 us of Python
per packet; at 1000 vehicles that is 0.4 of a core. Only unsigned MAVLink 2 frames of the ids
in ``FAST_IDS`` with a good CRC are taken here; anything else (signed links, other messages,
whatever does not frame) goes through the full parser, which counts and resynchronises.
``tests/unit/test_fast_receive.py`` holds the objects equal to pymavlink's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

HEADER = 10  # MAVLink 2 header, magic included
#: message id -> pymavlink class, for the messages decoded here (all fields scalar)
FAST_IDS: dict[int, Any] = {
    cls.id: cls for cls in (mavlink.MAVLink_set_position_target_local_ned_message,)
}


def _x25(buf: bytes, crc: int = 0xFFFF) -> int:
    x = mavlink.x25crc()
    x.crc = crc
    x.accumulate(buf)
    return int(x.crc)


#: pymavlink's C CRC where installed (its optional ``fastcrc``), same arguments
crc16: Callable[..., int] = getattr(mavlink, "mcrf4xx", None) or _x25


def split_frames(data: bytes) -> tuple[list[tuple[int, int]], int]:
    """The well-formed-looking MAVLink 2 frames at the start of a datagram, as (start, end), and
    where the first thing that does not look like one begins (``len(data)`` if none)."""
    frames = []
    off, size = 0, len(data)
    while size - off >= 12 and data[off] == 0xFD and not data[off + 2] & 0xFE:
        end = off + data[off + 1] + (25 if data[off + 2] else 12)
        if end > size:
            break
        frames.append((off, end))
        off = end
    return frames, off


def fast_message(data: bytes, off: int, end: int) -> Any | None:
    """The message in ``data[off:end]`` if it is an unsigned frame of a ``FAST_IDS`` message with
    a good CRC, built as ``MAVLink.decode`` builds it; otherwise None (for the full parser)."""
    if data[off + 2]:
        return None
    cls = FAST_IDS.get(data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16)
    plen = data[off + 1]
    if cls is None or plen > cls.unpacker.size or end - off != HEADER + plen + 2:
        return None
    crc = crc16(bytes((cls.crc_extra,)), crc16(data[off + 1 : off + HEADER + plen]))
    if crc != data[end - 2] | data[end - 1] << 8:
        return None
    payload = data[off + HEADER : off + HEADER + plen]
    if plen < cls.unpacker.size:  # MAVLink 2 drops trailing zero bytes
        payload += bytes(cls.unpacker.size - plen)
    wire = cls.unpacker.unpack(payload)
    msg = cls(*(wire[k] for k in cls.orders))
    msg._signed = False
    msg._msgbuf = bytearray(data[off:end])
    msg._payload = msg._msgbuf[6:-2]  # what pymavlink's decode stores (sic: 6, not 10)
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(
        cls.id, 0, data[off + 3], plen, data[off + 4], data[off + 5], data[off + 6]
    )
    return msg


__all__ = ["FAST_IDS", "fast_message", "split_frames"]
