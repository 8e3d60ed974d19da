"""The MAVLink events protocol's four messages, added to pymavlink's ardupilotmega dialect.

Why: PX4 says why it refuses to arm ("No valid attitude estimate") only in EVENT messages
(id 410) and keeps announcing its event sequence in CURRENT_EVENT_SEQUENCE (411), once a
second. pymavlink's dialects come from ArduPilot's message set, which does not have them, so
without this every one of those packets counted as an unknown message id on a PX4 link and
its text was lost. The layouts and CRC_EXTRA bytes are those of MAVLink's common.xml; the
classes are built the way pymavlink's generator builds its own, and registered in the
dialect's ``mavlink_map`` on import, so its parser, ``fastmessage`` and ``fastcodec`` all
know them. Import this module before reading ``mavlink_map`` (the link modules do).
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_STRUCT = {"uint8_t": "B", "uint16_t": "H", "uint32_t": "I"}

MAVLINK_MSG_ID_EVENT = 410
MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE = 411
MAVLINK_MSG_ID_REQUEST_EVENT = 412
MAVLINK_MSG_ID_RESPONSE_EVENT_ERROR = 413


def crc_extra(name: str, wire: list[tuple[str, str, int]]) -> int:
    """MAVLink's CRC_EXTRA of a message: the X.25 CRC of its name and wire-ordered fields."""
    text = bytearray(f"{name} ".encode())
    for fname, ftype, count in wire:
        text += f"{ftype} {fname} ".encode()
        if count:
            text.append(count)
    crc = mavlink.x25crc(bytes(text)).crc
    return (crc & 0xFF) ^ (crc >> 8)


def _message_class(
    msgid: int, name: str, fields: list[str], wire: list[tuple[str, str, int]]
) -> type[Any]:
    """A pymavlink message class: ``fields`` in constructor (XML) order, ``wire`` as
    (name, type, array length or 0) in the order they are packed."""
    wire_names = [w[0] for w in wire]
    fmt = "<" + "".join(f"{count or ''}{_STRUCT[ftype]}" for _, ftype, count in wire)
    arrays = {fname for fname, _, count in wire if count}

    def init(self: Any, *args: Any) -> None:
        mavlink.MAVLink_message.__init__(self, msgid, name)
        self._fieldnames = fields
        self._instance_field = None
        self._instance_offset = -1
        for fname, value in zip(fields, args, strict=True):
            setattr(self, fname, list(value) if fname in arrays else value)

    def pack(self: Any, mav: Any, force_mavlink1: bool = False) -> bytes:
        values: list[int] = []
        for fname in wire_names:
            value = getattr(self, fname)
            values.extend(value) if fname in arrays else values.append(value)
        return bytes(self._pack(mav, self.crc_extra, self.unpacker.pack(*values), force_mavlink1))

    types = {fname: ftype for fname, ftype, _ in wire}
    attrs: dict[str, Any] = {
        "id": msgid,
        "msgname": name,
        "fieldnames": fields,
        "ordered_fieldnames": wire_names,
        "fieldtypes": [types[f] for f in fields],
        "fielddisplays_by_name": {},
        "fieldenums_by_name": {},
        "fieldunits_by_name": {},
        "native_format": bytearray(("<" + "".join(_STRUCT[t] for _, t, _ in wire)).encode()),
        "orders": [wire_names.index(f) for f in fields],
        "lengths": [count or 1 for _, _, count in wire],
        "array_lengths": [count for _, _, count in wire],
        "crc_extra": crc_extra(name, wire),
        "unpacker": struct.Struct(fmt),
        "instance_field": None,
        "instance_offset": -1,
        "__init__": init,
        "pack": pack,
        "__doc__": f"MAVLink {name} ({msgid}), from common.xml's events protocol.",
    }
    return type(f"MAVLink_{name.lower()}_message", (mavlink.MAVLink_message,), attrs)


MAVLink_event_message = _message_class(
    MAVLINK_MSG_ID_EVENT,
    "EVENT",
    ["destination_component", "destination_system", "id", "event_time_boot_ms", "sequence",
     "log_levels", "arguments"],
    [("id", "uint32_t", 0), ("event_time_boot_ms", "uint32_t", 0), ("sequence", "uint16_t", 0),
     ("destination_component", "uint8_t", 0), ("destination_system", "uint8_t", 0),
     ("log_levels", "uint8_t", 0), ("arguments", "uint8_t", 40)],
)  # fmt: skip
MAVLink_current_event_sequence_message = _message_class(
    MAVLINK_MSG_ID_CURRENT_EVENT_SEQUENCE,
    "CURRENT_EVENT_SEQUENCE",
    ["sequence", "flags"],
    [("sequence", "uint16_t", 0), ("flags", "uint8_t", 0)],
)
MAVLink_request_event_message = _message_class(
    MAVLINK_MSG_ID_REQUEST_EVENT,
    "REQUEST_EVENT",
    ["target_system", "target_component", "first_sequence", "last_sequence"],
    [("first_sequence", "uint16_t", 0), ("last_sequence", "uint16_t", 0),
     ("target_system", "uint8_t", 0), ("target_component", "uint8_t", 0)],
)  # fmt: skip
MAVLink_response_event_error_message = _message_class(
    MAVLINK_MSG_ID_RESPONSE_EVENT_ERROR,
    "RESPONSE_EVENT_ERROR",
    ["target_system", "target_component", "sequence", "sequence_oldest_available", "reason"],
    [("sequence", "uint16_t", 0), ("sequence_oldest_available", "uint16_t", 0),
     ("target_system", "uint8_t", 0), ("target_component", "uint8_t", 0),
     ("reason", "uint8_t", 0)],
)  # fmt: skip

EVENT_CLASSES = (
    MAVLink_event_message,
    MAVLink_current_event_sequence_message,
    MAVLink_request_event_message,
    MAVLink_response_event_error_message,
)


def register() -> None:
    """Put the four classes (and their MAVLINK_MSG_ID_ names) into the dialect; idempotent."""
    for cls in EVENT_CLASSES:
        mavlink.mavlink_map.setdefault(cls.id, cls)
        setattr(mavlink, f"MAVLINK_MSG_ID_{cls.msgname}", cls.id)
        setattr(mavlink, cls.__name__, cls)


register()
