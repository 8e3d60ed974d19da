"""MAVLink 2 encode and decode for many packets at once, in numpy (no I/O, no per-field Python).

Why: at 1000 vehicles x 20 Hz the ground station sends 20 000 setpoints and reads ~80 000
telemetry packets a second; pymavlink spends 4-12 µs of Python on each. Here a whole tick's
packets are one structured array: payloads are laid out by a numpy dtype built from pymavlink's
own message class (so the wire layout cannot drift from pymavlink's), the X.25 CRC runs over
all rows at once (one numpy step per byte column, rows sorted by length so each step touches
only the rows still that long), and the MAVLink 2 trailing-zero trim is computed per row.

Byte-for-byte what pymavlink does:

- encode: payload trimmed of trailing zero bytes, but at least one byte kept; CRC over header
  (without the magic) + trimmed payload + CRC_EXTRA; when signing, link id + 48-bit timestamp
  (the first packet's, then +1 per packet, as ``sign_packet`` counts) and the first 6 bytes of
  SHA-256(key + packet up to the signature). SHA-256 is the one per-packet Python call.
- decode: a frame is a start marker (0xFD, or 0xFE for MAVLink 1) whose length fits in the
  buffer and whose CRC (with the CRC_EXTRA of a message id pymavlink knows) is right; its
  payload is zero-extended to the full size (trimmed bytes and absent extension fields read 0)
  and longer payloads are cut to it, as in ``MAVLink.decode``. Every marker is a candidate, so
  a corrupt packet cannot hide the good ones behind it (like ``Link``'s datagram resync).
  Signatures are not checked by ``decode``: ``signature_ok`` checks the HMAC, and the replay
  policy stays ``swarm_base.wire.signature``'s.
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire import event_messages  # noqa: F401  (the events protocol in the dialect first)
from swarm_base.wire.crc import ROW_CRC_MAX, crc_columns, crc_rows, crc_spans

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_V2 = 10
HEADER_V1 = 6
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

#: every message id the dialect knows, sorted, with its CRC_EXTRA (for checking any frame)
_KNOWN_IDS = np.array(sorted(mavlink.mavlink_map), dtype=np.int64)
_KNOWN_EXTRA = np.array([mavlink.mavlink_map[i].crc_extra for i in _KNOWN_IDS], dtype=np.uint8)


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


# ------------------------------------------------------------------------------------- decode
FRAME_DTYPE = np.dtype(
    [
        ("start", "<i8"),
        ("length", "<i4"),
        ("msgid", "<u4"),
        ("sysid", "u1"),
        ("compid", "u1"),
        ("seq", "u1"),
        ("version", "u1"),  # 1 or 2
        ("signed", "?"),
        ("link_id", "u1"),  # signed frames only
        ("timestamp", "<u8"),  # signed frames only
    ]
)
_SOURCE_FIELDS: list[Any] = [("sysid", "u1"), ("compid", "u1"), ("seq", "u1"), ("frame", "<i4")]
#: zeros after the buffer: any header, CRC window or payload read past its end reads zeros
_PAD = HEADER_V2 + 255 + 2 + SIGNATURE_LEN + 8


@dataclass
class DecodeStats:
    """What a buffer held besides good frames (the counts ``LinkStats`` keeps)."""

    frames: int = 0
    bad_crc: int = 0  # a complete candidate frame of a known id whose CRC is wrong
    unknown_msgid: int = 0  # a complete candidate frame of an id the dialect does not know
    truncated: int = 0  # 1 if the buffer ends inside a frame that started after the last good
    garbage_bytes: int = 0  # bytes not inside any good frame


@dataclass
class Decoded:
    """Good frames of one buffer, and the decoded fields of the fast message types."""

    frames: NDArray[Any]  # FRAME_DTYPE, in buffer order
    #: message name -> one record per frame: sysid, compid, seq, frame (index into ``frames``)
    #: and the payload fields (pymavlink's names; arrays as sub-arrays)
    messages: dict[str, NDArray[Any]]
    #: indices into ``frames`` of good frames of other message types (for pymavlink)
    others: NDArray[np.intp]
    stats: DecodeStats = field(default_factory=DecodeStats)
    #: where an unfinished frame starts (a stream link keeps ``buf[tail:]`` for the next read)
    tail: int = 0

    def frame_bytes(self, buf: bytes, i: int) -> bytes:
        f = self.frames[i]
        return bytes(buf[int(f["start"]) : int(f["start"]) + int(f["length"])])


def _gather(a: NDArray[np.uint8], at: NDArray[np.int64]) -> NDArray[np.int64]:
    return a[at].astype(np.int64)


def _candidates(a: NDArray[np.uint8]) -> dict[str, NDArray[Any]]:
    """Header fields of every start marker (``a`` is the buffer padded with zeros)."""
    n = len(a) - _PAD
    s = np.flatnonzero((a[:n] == MAGIC_V2) | (a[:n] == MAGIC_V1)).astype(np.int64)
    v2 = a[s] == MAGIC_V2
    hdr = np.where(v2, HEADER_V2, HEADER_V1)
    mlen = _gather(a, s + 1)
    incompat = np.where(v2, _gather(a, s + 2), 0)
    signed = v2 & ((incompat & IFLAG_SIGNED) != 0)
    msgid = np.where(
        v2, _gather(a, s + 7) | _gather(a, s + 8) << 8 | _gather(a, s + 9) << 16, _gather(a, s + 5)
    )
    total = hdr + mlen + 2 + np.where(signed, SIGNATURE_LEN, 0)
    return {
        "start": s,
        "v2": v2,
        "hdr": hdr,
        "mlen": mlen,
        "signed": signed,
        "msgid": msgid,
        "total": total,
        "complete": s + total <= n,
    }


def _covered(n: int, start: NDArray[np.int64], end: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which of n bytes lie inside one of the spans [start, end)."""
    depth = np.bincount(start, minlength=n + 1) - np.bincount(end, minlength=n + 1)
    return np.cumsum(depth[:n]) > 0


#: candidates whose CRC covers at most this many bytes are checked first: real telemetry is
#: short, and a long candidate inside a good short frame need not be checked at all
_SHORT = 80


def _check_crc(a: NDArray[np.uint8], c: dict[str, NDArray[Any]]) -> tuple[NDArray, NDArray]:
    """(known id, CRC right) per candidate, for complete candidates (False otherwise)."""
    pos = np.minimum(np.searchsorted(_KNOWN_IDS, c["msgid"]), len(_KNOWN_IDS) - 1)
    known = _KNOWN_IDS[pos] == c["msgid"]
    todo = np.flatnonzero(known & c["complete"])
    ok = np.zeros(len(c["start"]), dtype=bool)
    span = c["hdr"] - 1 + c["mlen"]  # bytes 1 .. hdr+mlen-1, then CRC_EXTRA

    def check(idx: NDArray[np.intp]) -> None:
        s = c["start"][idx]
        crc = crc_spans(a, s + 1, span[idx], _KNOWN_EXTRA[pos[idx]])
        at = s + 1 + span[idx]
        ok[idx] = crc == (_gather(a, at) | _gather(a, at + 1) << 8)

    short = todo[span[todo] <= _SHORT]
    check(short)
    long = todo[span[todo] > _SHORT]
    if long.size:  # spurious markers inside good frames are most long candidates: skip those
        good = short[ok[short]]
        inside = _covered(len(a), c["start"][good], c["start"][good] + c["total"][good])
        check(long[~inside[c["start"][long]]])
    return known, ok


def _choose(start: NDArray[np.int64], end: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Of good candidates (in start order), those not inside an earlier chosen frame."""
    if start.size == 0:
        return np.zeros(0, dtype=bool)
    reach = np.maximum.accumulate(end)
    inside = np.zeros(start.size, dtype=bool)
    inside[1:] = start[1:] < reach[:-1]
    if not inside.any():
        return ~inside
    # a good CRC inside a good frame (rare): walk the chain exactly, earliest frame first
    keep = np.zeros(start.size, dtype=bool)
    edge = -1
    for i, (s, e) in enumerate(zip(start.tolist(), end.tolist(), strict=True)):
        if s >= edge:
            keep[i] = True
            edge = e
    return keep


def decode(
    buf: bytes | bytearray | memoryview, specs: Iterable[MessageSpec] = TELEMETRY
) -> Decoded:
    """Every good frame in ``buf``; the fields of ``specs``' messages decoded. Never raises on
    bad input: what is not a good frame is counted in ``stats`` and skipped."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    n = raw.size
    a = np.zeros(n + _PAD, dtype=np.uint8)  # zero padding: windows near the end read safely
    a[:n] = raw
    c = _candidates(a)
    known, ok = _check_crc(a, c)
    good = np.flatnonzero(ok)
    chosen = good[_choose(c["start"][good], c["start"][good] + c["total"][good])]
    stats = DecodeStats(frames=int(chosen.size))
    start, total = c["start"][chosen], c["total"][chosen]
    inside = _covered(n, start, start + total)
    stats.garbage_bytes = int(n - np.count_nonzero(inside))
    loose = ~inside[c["start"]]  # candidates not inside a good frame
    stats.bad_crc = int(np.count_nonzero(loose & known & c["complete"] & ~ok))
    stats.unknown_msgid = int(np.count_nonzero(loose & ~known & c["complete"]))
    last_end = int((start + total).max()) if chosen.size else 0
    cut = np.flatnonzero(loose & ~c["complete"] & (c["start"] >= last_end))
    stats.truncated = int(cut.size > 0)
    tail = int(c["start"][cut[0]]) if cut.size else n
    frames = _frame_table(a, c, chosen)
    messages: dict[str, NDArray[Any]] = {}
    fast = np.zeros(chosen.size, dtype=bool)
    for spec in specs:
        sel = np.flatnonzero(frames["msgid"] == spec.msgid)
        fast[sel] = True
        messages[spec.name] = _records(a, spec, frames, sel, c["hdr"][chosen][sel])
    return Decoded(frames, messages, np.flatnonzero(~fast), stats, tail)


def _frame_table(a: NDArray[np.uint8], c: dict[str, NDArray[Any]], idx: NDArray) -> NDArray:
    s, v2 = c["start"][idx], c["v2"][idx]
    out = np.zeros(idx.size, dtype=FRAME_DTYPE)
    out["start"] = s
    out["length"] = c["total"][idx]
    out["msgid"] = c["msgid"][idx]
    out["seq"] = a[np.where(v2, s + 4, s + 2)]
    out["sysid"] = a[np.where(v2, s + 5, s + 3)]
    out["compid"] = a[np.where(v2, s + 6, s + 4)]
    out["version"] = np.where(v2, 2, 1)
    signed = c["signed"][idx]
    out["signed"] = signed
    sig = (s + out["length"] - SIGNATURE_LEN)[signed]
    out["link_id"][signed] = a[sig]
    ts = np.zeros(sig.size, dtype=np.uint64)
    for b in range(6):
        ts |= a[sig + 1 + b].astype(np.uint64) << np.uint64(8 * b)
    out["timestamp"][signed] = ts
    return out


def _records(
    a: NDArray[np.uint8], spec: MessageSpec, frames: NDArray, sel: NDArray, hdr: NDArray
) -> NDArray[Any]:
    """Payloads of the frames ``sel``, zero-extended (or cut) to the full size, as records."""
    f = frames[sel]
    mlen = f["length"].astype(np.int64) - hdr - 2 - np.where(f["signed"], SIGNATURE_LEN, 0)
    payload = sliding_window_view(a, spec.size)[f["start"] + hdr]  # a copy, (n, size)
    payload[np.arange(spec.size)[None, :] >= mlen[:, None]] = 0  # absent bytes read 0
    fields = payload.view(spec.dtype).reshape(sel.size)
    out = np.zeros(sel.size, dtype=np.dtype(_SOURCE_FIELDS + spec.dtype.descr))
    for k in ("sysid", "compid", "seq"):
        out[k] = f[k]
    out["frame"] = sel
    for k in spec.dtype.names or ():
        out[k] = fields[k]
    return out


def latest_by_source(records: NDArray[Any]) -> NDArray[Any]:
    """The last record of each (sysid, compid) in a buffer, in buffer order: what a registry
    keeps (older ones of the same tick would be overwritten anyway)."""
    if records.size == 0:
        return records
    key = records["sysid"].astype(np.int64) << 8 | records["compid"]
    _, first_from_end = np.unique(key[::-1], return_index=True)
    return records[np.sort(records.size - 1 - first_from_end)]


def signature_ok(buf: bytes | bytearray | memoryview, frames: NDArray[Any], key: bytes) -> NDArray:
    """Whether each signed frame's HMAC is that of ``key`` (False for unsigned frames)."""
    ok = np.zeros(frames.size, dtype=bool)
    view = memoryview(buf).cast("B")
    keyed = hashlib.sha256(bytes(key))
    signed = np.flatnonzero(frames["signed"])
    starts = frames["start"][signed].tolist()
    ends = (frames["start"][signed] + frames["length"][signed]).tolist()
    good = []
    for s, e in zip(starts, ends, strict=True):
        h = keyed.copy()
        h.update(view[s : e - 6])
        good.append(h.digest()[:6] == view[e - 6 : e])
    ok[signed] = good
    return ok


__all__ = [
    "FRAME_DTYPE",
    "SET_POSITION_TARGET_LOCAL_NED",
    "TELEMETRY",
    "DecodeStats",
    "Decoded",
    "Encoded",
    "MessageSpec",
    "Signing",
    "crc_columns",
    "crc_spans",
    "decode",
    "encode",
    "encode_velocity_setpoints",
    "latest_by_source",
    "message_spec",
    "signature_ok",
]
