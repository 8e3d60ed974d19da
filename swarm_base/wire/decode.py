"""One MAVLink 2 frame to the pymavlink message object, without pymavlink's byte-by-byte parser.

Why: ``MAVLink.parse_char`` frames a packet one state-machine step at a time and costs ~40 us
of Python per message; a ground station hearing 1000 vehicles gets ~6 000 HEARTBEAT,
SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE and HOME_POSITION packets a second besides the
position stream, and a fleet emulator gets 20 000 setpoints. Here a frame whose bounds are
already known is checked (length, CRC with the id's CRC_EXTRA) and unpacked with the class's
own ``struct``, then built exactly as ``MAVLink.decode`` builds it: the same class, field
values (arrays as lists, strings cut at the first NUL run), header, buffer, payload and CRC.

Only unsigned MAVLink 2 frames of ids pymavlink knows are taken; anything else (signed frames,
whose signature the full parser checks; MAVLink 1; unknown ids; a bad CRC or length) returns
None, and the caller hands the bytes to the full parser, which counts and resynchronises.
``tests/unit/test_wire_decode.py`` holds the objects equal to pymavlink's for every message.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire import event_messages  # noqa: F401  (the events protocol in the dialect first)

HEADER = 10  # MAVLink 2 header, magic included
MAGIC_V2 = 0xFD

#: (start, length) of each field in the unpacked tuple, in constructor order; length 0 = scalar
FieldPlan = tuple[tuple[int, int], ...]


def _x25(buf: bytes, crc: int = 0xFFFF) -> int:
    x = mavlink.x25crc()
    x.crc = crc
    x.accumulate(buf)
    return int(x.crc)


#: pymavlink's C CRC where installed (its optional ``fastcrc``), same arguments
crc16: Callable[..., int] = getattr(mavlink, "mcrf4xx", None) or _x25


def _plan(cls: Any) -> FieldPlan | None:
    """Where each constructor argument sits in ``cls.unpacker.unpack``'s tuple, or None when
    the message has no arrays (the tuple is then reordered by ``cls.orders`` alone)."""
    lengths = cls.lengths
    if sum(lengths) == len(lengths):
        return None
    plan = []
    for order in cls.orders:
        tip = sum(lengths[:order])
        plan.append((tip, 0 if lengths[order] == 1 else lengths[order]))
    return tuple(plan)


#: message id -> its CRC_EXTRA byte, for every message of the dialect
CRC_EXTRA: dict[int, bytes] = {
    msg_id: bytes((cls.crc_extra,)) for msg_id, cls in mavlink.mavlink_map.items()
}
#: message id -> (class, CRC_EXTRA, unpacked size, field plan)
_SPECS: dict[int, tuple[Any, bytes, int, FieldPlan | None]] = {
    msg_id: (cls, CRC_EXTRA[msg_id], cls.unpacker.size, _plan(cls))
    for msg_id, cls in mavlink.mavlink_map.items()
}


def frame_bounds(data: bytes, off: int = 0) -> tuple[list[tuple[int, int]], int]:
    """The well-formed-looking MAVLink 2 frames from ``off`` on, as (start, end), and where the
    first thing that does not look like one begins (``len(data)`` if none)."""
    frames = []
    size = len(data)
    while size - off >= 12 and data[off] == MAGIC_V2 and not data[off + 2] & 0xFE:
        end = off + data[off + 1] + (25 if data[off + 2] else 12)
        if end > size:
            break
        frames.append((off, end))
        off = end
    return frames, off


def _checked_payload(
    data: bytes, off: int, end: int, spec: tuple[Any, bytes, int, FieldPlan | None]
) -> tuple[bytes, int] | None:
    """The payload of the frame in ``data[off:end]``, zero-extended to its class's size
    (MAVLink 2 drops trailing zero bytes), and its CRC; None for a bad length or CRC."""
    _, crc_extra, size, _ = spec
    plen = data[off + 1]
    if end - off != HEADER + plen + 2:
        return None
    crc = crc16(crc_extra, crc16(data[off + 1 : off + HEADER + plen]))
    if crc != data[end - 2] | data[end - 1] << 8:
        return None
    payload = data[off + HEADER : off + HEADER + min(plen, size)]
    if plen < size:
        payload += bytes(size - plen)
    return payload, crc


def frame_fields(data: bytes, off: int, end: int, msg_id: int) -> tuple[Any, ...] | None:
    """The payload fields, in wire order (``cls.unpacker``'s tuple), of the frame in
    ``data[off:end]`` if it is an unsigned MAVLink 2 ``msg_id`` with a good length and CRC;
    else None. For a receiver that reads a few fields of a frequent message without building
    its object (an emulated fleet's setpoints)."""
    if data[off] != MAGIC_V2 or data[off + 2]:
        return None
    if data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16 != msg_id:
        return None
    spec = _SPECS[msg_id]
    checked = _checked_payload(data, off, end, spec)
    if checked is None:
        return None
    return spec[0].unpacker.unpack(checked[0])  # type: ignore[no-any-return]


def frame_message(data: bytes, off: int, end: int, ids: Any = None) -> Any | None:
    """The message in ``data[off:end]`` if it is an unsigned MAVLink 2 frame with a good CRC of
    a known id (one of ``ids`` when given), built as ``MAVLink.decode`` builds it; else None."""
    if data[off] != MAGIC_V2 or data[off + 2]:
        return None
    msg_id = data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16
    if ids is not None and msg_id not in ids:
        return None
    spec = _SPECS.get(msg_id)
    if spec is None:
        return None
    checked = _checked_payload(data, off, end, spec)
    if checked is None:
        return None
    payload, crc = checked
    cls, _, _, plan = spec
    wire = cls.unpacker.unpack(payload)
    if plan is None:
        args = [wire[k] for k in cls.orders]
    else:
        args = [wire[tip] if not n or isinstance(wire[tip], bytes) else list(wire[tip : tip + n])
                for tip, n in plan]  # fmt: skip
    for k, value in enumerate(args):
        if isinstance(value, bytes):
            args[k] = value.rstrip(b"\x00")
    msg = cls(*args)
    msg._signed = False
    msg._msgbuf = bytearray(data[off:end])
    msg._payload = msg._msgbuf[6:-2]  # what pymavlink's decode stores (sic: 6, not 10)
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(
        msg_id, 0, data[off + 3], data[off + 1], data[off + 4], data[off + 5], data[off + 6]
    )
    return msg


__all__ = ["CRC_EXTRA", "crc16", "frame_bounds", "frame_fields", "frame_message"]
