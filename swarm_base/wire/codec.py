"""MAVLink 2 encode of many packets at once, in numpy (no I/O, no per-field Python), and the
message layouts it shares with ``swarm_base.wire.batch_decode``, its decode.

Why: at 1000 vehicles x 20 Hz the ground station sends 20 000 setpoints and reads ~80 000
telemetry packets a second; pymavlink spends 4-12 µs of Python on each. Here a whole tick's
packets are one structured array: payloads are laid out by a numpy dtype built from pymavlink's
own message class (so the wire layout cannot drift from pymavlink's), the X.25 CRC runs over
all rows at once (one numpy step per byte column, rows sorted by length so each step touches
only the rows still that long), and the MAVLink 2 trailing-zero trim is computed per row.

Byte-for-byte what pymavlink does: payload trimmed of trailing zero bytes, but at least one
byte kept; CRC over header (without the magic) + trimmed payload + CRC_EXTRA; when signing,
link id + 48-bit timestamp (the first packet's, then +1 per packet, as ``sign_packet`` counts)
and the first 6 bytes of SHA-256(key + packet up to the signature). SHA-256 is the one
per-packet Python call.
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire import event_messages  # noqa: F401  (the events protocol in the dialect first)
from swarm_base.wire.crc import ROW_CRC_MAX, crc_columns, crc_rows, crc_spans

MAGIC_V2 = 0xFD
HEADER_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01


# ---------------------------------------------------------------------------- message layouts
_STRUCT_TO_NUMPY = {
    "b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
    "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8", "c": "S1",
}  # fmt: skip


@dataclass(frozen=True)
class MessageSpec:
    """One message's wire layout, read off pymavlink's class (order, types, CRC_EXTRA)."""

    name: str
    msgid: int
    crc_extra: int
    dtype: np.dtype[Any]  # the full (untrimmed) payload, fields in wire order
    fields: tuple[str, ...]  # field names in pymavlink's constructor order

    @property
    def size(self) -> int:
        return int(self.dtype.itemsize)


def message_spec(name: str) -> MessageSpec:
    """The layout of message ``name`` (e.g. "GLOBAL_POSITION_INT") in the ardupilotmega dialect."""
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"{name}: cannot map {cls.unpacker.format} onto its fields")
    parts: list[tuple[Any, ...]] = []
    for fname, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        if code == "s":
            parts.append((fname, f"S{int(count or 1)}"))
        elif count and int(count) > 1:
            parts.append((fname, _STRUCT_TO_NUMPY[code], (int(count),)))
        else:
            parts.append((fname, _STRUCT_TO_NUMPY[code]))
    dtype = np.dtype(parts)
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(f"{name}: dtype size {dtype.itemsize} != {cls.unpacker.size}")
    return MessageSpec(name, int(cls.id), int(cls.crc_extra), dtype, tuple(cls.fieldnames))


SET_POSITION_TARGET_LOCAL_NED = message_spec("SET_POSITION_TARGET_LOCAL_NED")
#: what the ground station reads at a high rate from every vehicle
TELEMETRY: tuple[MessageSpec, ...] = tuple(
    message_spec(n)
    for n in (
        "HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SYS_STATUS", "BATTERY_STATUS"
    )
)  # fmt: skip


# ------------------------------------------------------------------------------------- encode
@dataclass(frozen=True)
class Signing:
    """The signing state a batch starts from (a link's ``mav.signing``)."""

    key: bytes
    link_id: int
    timestamp: int  # the first packet's; each further packet +1


@dataclass(frozen=True)
class Encoded:
    """A batch of packets back to back: packet i is ``buf[offsets[i]:offsets[i + 1]]``."""

    buf: bytes
    offsets: NDArray[np.int64]
    next_seq: int
    next_timestamp: int | None  # None when unsigned

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def packets(self) -> list[bytes]:
        """One ``bytes`` per packet (for a datagram per vehicle)."""
        buf, off = self.buf, self.offsets.tolist()
        return [buf[a:b] for a, b in itertools.pairwise(off)]


def encode(
    spec: MessageSpec,
    values: Mapping[str, ArrayLike],
    n: int,
    *,
    seq: int,
    src_system: int,
    src_component: int,
    signing: Signing | None = None,
) -> Encoded:
    """``n`` packets of one message type; ``values`` maps field names to scalars or (n,) arrays
    (missing fields are 0). Sequence numbers run from ``seq``, as a link's ``mav.seq`` would."""
    seqs = (seq + np.arange(n)) & 0xFF
    return _encode(spec, values, seqs, (seq + n) & 0xFF, src_system, src_component, signing)


def encode_rows(
    spec: MessageSpec,
    values: Mapping[str, ArrayLike],
    seqs: ArrayLike,
    src_systems: ArrayLike,
    src_component: int,
) -> Encoded:
    """Unsigned packets of one message type from many senders (an emulated fleet): packet i
    has sequence number ``seqs[i]`` and system id ``src_systems[i]`` (``next_seq``: the last
    row's + 1, which means little with many senders)."""
    rows = np.asarray(seqs, dtype=np.int64) & 0xFF
    after = int(rows[-1] + 1) & 0xFF if len(rows) else 0
    return _encode(spec, values, rows, after, src_systems, src_component, None)


def _encode(
    spec: MessageSpec,
    values: Mapping[str, ArrayLike],
    seqs: NDArray[np.int64],
    next_seq: int,
    src_system: ArrayLike,
    src_component: int,
    signing: Signing | None,
) -> Encoded:
    n = len(seqs)
    payload = np.zeros(n, dtype=spec.dtype)
    for name, value in values.items():
        payload[name] = value
    raw = payload.view(np.uint8).reshape(n, spec.size)
    nonzero = raw != 0
    last = spec.size - np.argmax(nonzero[:, ::-1], axis=1)
    plen = np.where(nonzero.any(axis=1), last, 1).astype(np.int64)  # pymavlink keeps >= 1 byte
    signed = signing is not None
    tail = 2 + (SIGNATURE_LEN if signed else 0)
    width = HEADER_V2 + spec.size + 2 + SIGNATURE_LEN
    mat = np.zeros((n, width), dtype=np.uint8)
    mat[:, 0] = MAGIC_V2
    mat[:, 1] = plen
    mat[:, 2] = IFLAG_SIGNED if signed else 0
    mat[:, 4] = seqs
    mat[:, 5] = src_system
    mat[:, 6] = src_component
    mat[:, 7:10] = np.array([spec.msgid >> s & 0xFF for s in (0, 8, 16)], dtype=np.uint8)
    mat[:, HEADER_V2 : HEADER_V2 + spec.size] = raw  # bytes past plen are zero by definition
    rows = np.arange(n)
    end = HEADER_V2 + plen  # where the CRC goes
    # CRC over bytes 1 .. end-1, then CRC_EXTRA; longest packets first for crc_columns
    if n <= ROW_CRC_MAX:
        crc = crc_rows(mat, 1, end, spec.crc_extra)
    else:
        order = np.argsort(-plen, kind="stable")
        cols = np.ascontiguousarray(mat[order, 1 : HEADER_V2 + spec.size].T)
        crc = np.empty(n, dtype=np.uint16)
        crc[order] = crc_columns(cols, end[order] - 1, spec.crc_extra)
    mat[rows, end] = crc & 0xFF
    mat[rows, end + 1] = crc >> 8
    next_ts: int | None = None
    if signing is not None:
        ts = np.uint64(signing.timestamp) + np.arange(n, dtype=np.uint64)
        mat[rows, end + 2] = signing.link_id & 0xFF
        shifts = np.arange(6, dtype=np.uint64) * np.uint64(8)
        mat[rows[:, None], (end + 3)[:, None] + np.arange(6)] = (ts[:, None] >> shifts) & 0xFF
        next_ts = signing.timestamp + n
    total = end + tail
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(total, out=offsets[1:])
    flat = mat[np.arange(width) < total[:, None]]  # row-major: the packets back to back
    if signing is None:
        return Encoded(flat.tobytes(), offsets, next_seq, None)
    out = bytearray(flat.tobytes())
    _sign_in_place(out, offsets, signing.key)
    return Encoded(bytes(out), offsets, next_seq, next_ts)


def _sign_in_place(out: bytearray, offsets: NDArray[np.int64], key: bytes) -> None:
    """Write each packet's 6-byte HMAC (SHA-256 cannot be vectorised: one hashlib call each;
    the hash of the key is taken once and copied, which is cheaper than hashing it again)."""
    view = memoryview(out)
    keyed = hashlib.sha256(bytes(key))
    for a, b in itertools.pairwise(offsets.tolist()):
        h = keyed.copy()
        h.update(view[a : b - 6])
        view[b - 6 : b] = h.digest()[:6]


def velocity_setpoint_values(
    time_boot_ms: int,
    target_system: ArrayLike,
    target_component: ArrayLike,
    v_ned: ArrayLike,
    type_mask: ArrayLike,
    coordinate_frame: int,
    p_ned: ArrayLike | None = None,
) -> dict[str, Any]:
    """The fields of SET_POSITION_TARGET_LOCAL_NED for ``encode`` / ``encode_rows``: velocity
    (n, 3), and with ``p_ned`` a position target per row too (``type_mask`` per row or one)."""
    v = np.asarray(v_ned, dtype=np.float64).reshape(-1, 3)
    values: dict[str, Any] = {
        "time_boot_ms": time_boot_ms,
        "target_system": target_system,
        "target_component": target_component,
        "coordinate_frame": coordinate_frame,
        "type_mask": type_mask,
        "vx": v[:, 0],
        "vy": v[:, 1],
        "vz": v[:, 2],
    }
    if p_ned is not None:
        p = np.asarray(p_ned, dtype=np.float64).reshape(-1, 3)
        values |= {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}
    return values


def encode_velocity_setpoints(
    time_boot_ms: int,
    target_system: ArrayLike,
    target_component: ArrayLike,
    v_ned: ArrayLike,
    *,
    type_mask: ArrayLike,
    coordinate_frame: int,
    seq: int,
    src_system: int,
    src_component: int,
    signing: Signing | None = None,
    p_ned: ArrayLike | None = None,
) -> Encoded:
    """SET_POSITION_TARGET_LOCAL_NED for a tick's vehicles; ``v_ned`` (and ``p_ned``, for
    position + velocity setpoints) is (n, 3)."""
    values = velocity_setpoint_values(
        time_boot_ms, target_system, target_component, v_ned, type_mask, coordinate_frame, p_ned
    )
    return encode(
        SET_POSITION_TARGET_LOCAL_NED,
        values,
        len(values["vx"]),
        seq=seq,
        src_system=src_system,
        src_component=src_component,
        signing=signing,
    )


__all__ = [
    "SET_POSITION_TARGET_LOCAL_NED",
    "TELEMETRY",
    "Encoded",
    "MessageSpec",
    "Signing",
    "crc_columns",
    "crc_spans",
    "encode",
    "encode_velocity_setpoints",
    "message_spec",
]
