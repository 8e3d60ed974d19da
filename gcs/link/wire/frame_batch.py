"""The frames one read of a datagram link took, in arrival order, for the registry to apply at
once (sans-IO: ``ReadFrames`` is filled by ``Link``, its ``FrameBatch`` read by
``VehicleRegistry.handle_batch``).

Why: at 1000 vehicles a ground station hears ~45 000 packets a second, and a chain of Python
calls and per-field array stores for each one cost the loop more than everything else it does.
A read of up to 256 datagrams becomes one batch. The link's loop over the frames only finds
them and checks each (length, CRC, source); ``ReadFrames.batch`` then reads the header fields
and position payloads of all of them with a few numpy operations (frame by frame below
``VECTOR_MIN_FRAMES``, where numpy's fixed cost is the larger), and the registry counts
sequence numbers and stores positions the same way. The 1 Hz status messages the registry
reads (``STATUS_LAYOUTS``) ride along as payload bytes, in order, and other messages as
pymavlink objects, so that every frame's sequence number counts in the same pass.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from swarm_base.wire.codec import message_spec

#: the high-rate telemetry stored for a whole read at once: msgid -> payload layout
POSITION_LAYOUTS: dict[int, np.dtype[Any]] = {
    spec.msgid: spec.dtype
    for spec in (message_spec("GLOBAL_POSITION_INT"), message_spec("LOCAL_POSITION_NED"))
}


def _structs(*classes: Any) -> dict[int, struct.Struct]:
    """msgid -> the payload's ``struct`` (fields in wire order) of each pymavlink class."""
    return {cls.id: struct.Struct(cls.unpacker.format) for cls in classes}


#: the positions' payloads as ``struct``s, for a list batch's bytes
POSITION_STRUCTS = _structs(
    mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_local_position_ned_message
)
#: the status messages the registry reads from their bytes, frame by frame (no message object)
STATUS_LAYOUTS = _structs(
    mavlink.MAVLink_sys_status_message,
    mavlink.MAVLink_battery_status_message,
    mavlink.MAVLink_extended_sys_state_message,
    mavlink.MAVLink_home_position_message,
)
#: full payload size of every message kept as bytes
PAYLOAD_SIZE: dict[int, int] = {
    **{k: int(d.itemsize) for k, d in POSITION_LAYOUTS.items()},
    **{k: s.size for k, s in STATUS_LAYOUTS.items()},
}
#: from this many frames on, a batch's header fields and positions are arrays (below it, lists).
#: The numpy route costs ~150 us a read on both sides (here and in the registry): a single
#: 1400-byte datagram of 39 frames took 9.3 us a frame with 32 here, 5.5 with 64
#: (benchmarks/receive_path.py, "flight mix" at one datagram a read); 64 frames cost the same
#: either way.
VECTOR_MIN_FRAMES = 64
_PAD = bytes(max(PAYLOAD_SIZE.values()))  # so a payload read past the last frame stays inside


#: one value per frame: a list below ``VECTOR_MIN_FRAMES`` frames, else an array
IntColumn = list[int] | NDArray[np.integer[Any]]
FloatColumn = list[float] | NDArray[np.float64]


@dataclass
class FrameBatch:
    """Every frame of one read that a link took, in arrival order: its source and sequence
    number (lists, or arrays from ``VECTOR_MIN_FRAMES`` frames on); the positions (records of
    ``POSITION_LAYOUTS``, or payload bytes zero-extended to the full layout in a list batch);
    the status payloads, in order; the message object of each other one (``messages``, at
    frame ``message_frames``)."""

    sysid: IntColumn = field(default_factory=list)
    compid: IntColumn = field(default_factory=list)
    seq: IntColumn = field(default_factory=list)
    #: msgid -> (frame numbers, payloads) of the position messages
    payloads: dict[int, tuple[IntColumn, Any]] = field(default_factory=dict)
    #: (frame number, msgid, payload zero-extended to the full size) of each status message
    status: list[tuple[int, int, bytes]] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)
    message_frames: list[int] = field(default_factory=list)
    #: msgid -> wall seconds each position of ``payloads`` waited in the socket before it was
    #: read (a paced read, ``swarm_base.udp_reads``); absent: read as it came
    waited: dict[int, FloatColumn] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.seq)


class ReadFrames:
    """What ``Link`` collects over one read: the datagrams, where each frame it took as bytes
    starts (``starts``, offsets into the datagrams joined), and the message objects of the
    others with their place in the order. ``batch`` turns that into a ``FrameBatch``."""

    __slots__ = ("addressed", "chunks", "message_frames", "messages", "stamped", "starts", "waited")

    def __init__(self, stamped: bool = False) -> None:
        self.chunks: list[bytes] = []  # the datagrams, in order
        self.starts: list[int] = []
        self.messages: list[Any] = []
        self.message_frames: list[int] = []
        self.addressed = False  # a datagram came with a source address
        #: per datagram, the wall seconds it waited in the socket (``stamped``: else empty)
        self.waited: list[float] = []
        self.stamped = stamped

    def __len__(self) -> int:
        return len(self.starts) + len(self.messages)

    def add_message(self, msg: Any) -> None:
        self.message_frames.append(len(self))
        self.messages.append(msg)

    def _buf(self) -> bytes:
        if len(self.chunks) != 1:
            self.chunks = [b"".join(self.chunks)]
        return self.chunks[0]

    def batch(self) -> FrameBatch:
        out = FrameBatch(messages=self.messages, message_frames=self.message_frames)
        waits = self._start_waits()
        if len(self) < VECTOR_MIN_FRAMES:
            self._fill_lists(out, self._buf() if self.starts else b"", waits)
        else:
            self._fill_arrays(out, self._buf() + _PAD, waits)
        return out

    def _start_waits(self) -> NDArray[np.float64] | None:
        """For each frame of ``starts``, the wait of the datagram it came in (None: not
        stamped). Before ``_buf`` joins the datagrams: their sizes place the frames."""
        if not self.stamped or not self.starts:
            return None
        ends = np.cumsum([len(c) for c in self.chunks])
        return np.asarray(self.waited)[np.searchsorted(ends, self.starts, side="right")]

    def _fill_lists(self, out: FrameBatch, buf: bytes, waits: NDArray[np.float64] | None) -> None:
        starts = self.starts
        sysid = [buf[s + 5] for s in starts]
        compid = [buf[s + 6] for s in starts]
        seq = [buf[s + 4] for s in starts]
        places: list[int] | range = range(len(starts))
        if self.messages:  # each at its place: ascending, so each insert lands where it says
            for k, m in zip(self.message_frames, self.messages, strict=True):
                h = m.get_header()
                sysid.insert(k, h.srcSystem)
                compid.insert(k, h.srcComponent)
                seq.insert(k, h.seq)
            taken = set(self.message_frames)
            places = [k for k in range(len(seq)) if k not in taken]
        sizes = PAYLOAD_SIZE
        payloads: dict[int, tuple[list[int], list[bytes]]] = {}
        waited: dict[int, list[float]] = {}
        for j, (k, s) in enumerate(zip(places, starts, strict=True)):
            msgid = buf[s + 7] | buf[s + 8] << 8 | buf[s + 9] << 16
            size = sizes.get(msgid)
            if size is None:
                continue  # counted only
            payload = _payload(buf, s, buf[s + 1], size)
            if msgid in STATUS_LAYOUTS:
                out.status.append((k, msgid, payload))
                continue
            entry = payloads.get(msgid)
            if entry is None:
                entry = payloads[msgid] = ([], [])
            entry[0].append(k)
            entry[1].append(payload)
            if waits is not None:
                waited.setdefault(msgid, []).append(float(waits[j]))
        out.payloads.update(payloads)
        out.waited.update(waited)
        out.sysid, out.compid, out.seq = sysid, compid, seq

    def _fill_arrays(self, out: FrameBatch, buf: bytes, waits: NDArray[np.float64] | None) -> None:
        a = np.frombuffer(buf, dtype=np.uint8)
        s = np.array(self.starts, dtype=np.int64)
        head = a[s[:, None] + _HEAD]  # (k, 9): header bytes 1..9 of every frame
        plen, seq, sysid, compid = head[:, 0], head[:, 3], head[:, 4], head[:, 5]
        msgid = head[:, 6].astype(np.int64)
        wide = head[:, 7] | head[:, 8]
        if wide.any():
            msgid |= head[:, 7].astype(np.int64) << 8 | head[:, 8].astype(np.int64) << 16
        n = len(self)
        if self.messages:
            bytes_at = np.ones(n, dtype=bool)
            bytes_at[self.message_frames] = False
            frames = np.flatnonzero(bytes_at)
            cols = []
            for col in (sysid, compid, seq):
                full = np.empty(n, dtype=np.int64)
                full[frames] = col
                cols.append(full)
            for k, m in zip(self.message_frames, self.messages, strict=True):
                h = m.get_header()
                cols[0][k], cols[1][k], cols[2][k] = h.srcSystem, h.srcComponent, h.seq
            out.sysid, out.compid, out.seq = cols
        else:
            frames = np.arange(n)
            out.sysid, out.compid, out.seq = sysid, compid, seq
        positions = np.zeros(len(s), dtype=bool)
        for mid, dtype in POSITION_LAYOUTS.items():
            hit = msgid == mid
            sel = np.flatnonzero(hit)
            if not sel.size:
                continue
            positions |= hit
            size = dtype.itemsize
            rows = a[(s[sel] + 10)[:, None] + _COLS[:size]]  # a copy, (k, size)
            cut = plen[sel]
            if (cut < size).any():  # MAVLink 2 cuts trailing zero bytes: they read 0
                rows[_COLS[None, :size] >= cut[:, None]] = 0
            out.payloads[mid] = (frames[sel], rows.view(dtype).reshape(sel.size))
            if waits is not None:
                out.waited[mid] = waits[sel]
        if positions.all():
            return
        for j in np.flatnonzero(~positions).tolist():
            mid = int(msgid[j])
            if mid not in STATUS_LAYOUTS:
                continue  # counted only
            payload = _payload(buf, int(s[j]), int(plen[j]), PAYLOAD_SIZE[mid])
            out.status.append((int(frames[j]), mid, payload))


def _payload(buf: bytes, start: int, plen: int, size: int) -> bytes:
    """The payload of the frame at ``start``, cut or zero-extended to ``size`` bytes (MAVLink 2
    drops trailing zeros; a newer dialect's longer payload is cut, as pymavlink cuts it)."""
    if plen < size:
        return buf[start + 10 : start + 10 + plen] + bytes(size - plen)
    return buf[start + 10 : start + 10 + size]


_HEAD = np.arange(1, 10)
_COLS = np.arange(max(PAYLOAD_SIZE.values()))


__all__ = [
    "PAYLOAD_SIZE",
    "POSITION_LAYOUTS",
    "POSITION_STRUCTS",
    "STATUS_LAYOUTS",
    "VECTOR_MIN_FRAMES",
    "FrameBatch",
    "ReadFrames",
]
