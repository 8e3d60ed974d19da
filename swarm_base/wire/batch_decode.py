"""MAVLink decode of many packets at once, in numpy: every good frame of a buffer, and the
fields of the fast message types as records (``swarm_base.wire.codec`` is the encode).

Byte-for-byte what pymavlink does: a frame is a start marker (0xFD, or 0xFE for MAVLink 1)
whose length fits in the buffer and whose CRC (with the CRC_EXTRA of a message id pymavlink
knows) is right; its payload is zero-extended to the full size (trimmed bytes and absent
extension fields read 0) and longer payloads are cut to it, as in ``MAVLink.decode``. Every
marker is a candidate, so a corrupt packet cannot hide the good ones behind it (like ``Link``'s
datagram resync). Signatures are not checked by ``decode``: ``signature_ok`` checks the HMAC,
and the replay policy stays ``swarm_base.wire.signature``'s.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire import event_messages  # noqa: F401  (the events protocol in the dialect first)
from swarm_base.wire.codec import (
    HEADER_V2,
    IFLAG_SIGNED,
    MAGIC_V2,
    SIGNATURE_LEN,
    TELEMETRY,
    MessageSpec,
)
from swarm_base.wire.crc import crc_spans

MAGIC_V1 = 0xFE
HEADER_V1 = 6

#: every message id the dialect knows, sorted, with its CRC_EXTRA (for checking any frame)
_KNOWN_IDS = np.array(sorted(mavlink.mavlink_map), dtype=np.int64)
_KNOWN_EXTRA = np.array([mavlink.mavlink_map[i].crc_extra for i in _KNOWN_IDS], dtype=np.uint8)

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
