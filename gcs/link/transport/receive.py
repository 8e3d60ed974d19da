"""A link's receive path: bytes to messages, robustly, and a UDP read's frames as one batch.

``LinkReceiver`` is the half of ``gcs.link.transport.link.Link`` that takes what arrives:
stream bytes or datagrams are framed (the ids kept as bytes only checked and noted in a
``FrameBatch``, the rest built as pymavlink builds them), whatever does not frame goes to the
full parser, which counts and resynchronises, and every message is admitted only from the
address that speaks for its sysid. Garbage, bad CRCs, unknown message ids and truncated
packets are counted per link and skipped; nothing a peer sends can stop a link.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.wire.frame_batch import PAYLOAD_SIZE, FrameBatch, ReadFrames
from swarm_base.wire.decode import CRC_EXTRA, crc16, frame_bounds, frame_message
from swarm_base.wire.signature import SignatureVerifier, packet_header

if TYPE_CHECKING:
    from gcs.link.transport.link import Link, LinkStats, MessageHandler, TlogSink

log = logging.getLogger(__name__)

Address = tuple[str, int]
#: (link id, the frames of one read): see ``gcs.link.wire.frame_batch``
TelemetryHandler = Callable[[int, FrameBatch], None]

#: wall seconds a sysid's address must be silent before an unauthenticated packet from another
#: address may take over (a vehicle that restarted on a new port); until then it is ignored
PEER_STALE_S = 5.0
#: at most this many (sysid, address) second sources are listed (and warned about) per link
MAX_FOREIGN_SOURCES = 256


class LinkReceiver:
    """The receive half of a ``Link`` (which sets up the state below in its ``__init__``)."""

    is_datagram: bool
    link_id: int
    mav: Any  # pymavlink's MAVLink: parser, signing state
    stats: LinkStats
    tlog: TlogSink | None
    on_message: MessageHandler | None
    on_telemetry: TelemetryHandler | None
    signed: bool
    verifier: SignatureVerifier | None
    signed_unverified: dict[int, int]
    peers: dict[int, Address]
    _peer_seen: NDArray[np.float64]
    foreign_sources: dict[tuple[int, Address], int]

    #: how often one datagram is re-scanned after a packet that failed to frame (bad CRC or
    #: length, or cut short); each pass starts one byte after that packet's start marker
    MAX_RESYNC_PASSES = 8

    def feed(self, data: bytes, addr: Address | None = None) -> int:
        """Parse received bytes, dispatch valid messages; returns how many were taken."""
        if self.is_datagram:
            return self.feed_datagrams([(data, addr)])
        self.stats.rx_bytes += len(data)
        try:
            msgs = self.mav.parse_buffer(data) or ()
        except Exception:  # a peer must never be able to kill the link
            self.stats.other_errors += 1
            self._reset_parser()
            return 0
        return sum(self._accept(m, addr) for m in msgs)

    def feed_datagrams(
        self,
        datagrams: Iterable[tuple[bytes, Address | None]],
        waited: list[float] | None = None,
    ) -> int:
        """Datagrams read together, each standing alone. Unsigned, with ``on_telemetry`` set,
        their frames become one ``FrameBatch`` (``_collect``; ``waited``, the wall seconds
        each datagram sat in the socket, dates its positions); otherwise each is parsed by
        itself. Returns how many messages were taken."""
        if self.on_telemetry is not None and not self.signed:
            return self._collect(datagrams, waited)
        n = 0
        for data, addr in datagrams:
            self.stats.rx_bytes += len(data)
            if self.signed:
                n += self._parse_datagram(data, addr)
                continue
            rest = self._take_frames(data, addr)
            if rest < len(data):
                n += self._parse_datagram(data[rest:] if rest else data, addr)
        return n

    @property
    def undecoded(self) -> frozenset[int]:
        """Message ids nobody here reads (an autopilot's default ATTITUDE, VFR_HUD, ...): with
        ``on_telemetry`` set they are checked and counted but never decoded."""
        return self._undecoded

    @undecoded.setter
    def undecoded(self, ids: frozenset[int]) -> None:
        self._undecoded = frozenset(ids)
        self._byte_ids = frozenset(PAYLOAD_SIZE) | self._undecoded

    def _collect(
        self, datagrams: Iterable[tuple[bytes, Address | None]], waited: list[float] | None = None
    ) -> int:
        """One read as one batch. The unsigned frames of the ids kept as bytes
        (``PAYLOAD_SIZE``, ``undecoded``) from their sysid's known address are only checked
        (length, CRC) and noted in ``ReadFrames``; every other good frame is built as pymavlink
        builds it (``frame_message``) and rides along. What does not frame (a bad CRC, a header
        that lies about its length, a signed or unknown packet) goes, from there to the end of
        its datagram, to the full parser, which counts and resynchronises; what came before
        it is dispatched first, keeping the order. (This loop runs for every packet heard.)"""
        frames = ReadFrames(waited is not None)
        chunks, starts, waits = frames.chunks, frames.starts, frames.waited
        byte_ids = self._byte_ids
        peer = self.peers.get
        tlog = self.tlog
        base = received = n = 0
        for k, (data, addr) in enumerate(datagrams):
            size = len(data)
            received += size
            chunks.append(data)
            if waited is not None:
                waits.append(waited[k])
            if addr is not None:
                frames.addressed = True
            off = 0
            while size - off >= 12 and data[off] == 0xFD and not data[off + 2] & 0xFE:
                end = off + data[off + 1] + (25 if data[off + 2] else 12)
                if end > size:
                    break
                if not data[off + 2]:
                    msgid = data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16
                    if (
                        msgid in byte_ids
                        and (addr is None or peer(data[off + 5]) == addr)
                        and crc16(CRC_EXTRA[msgid], crc16(data[off + 1 : end - 2]))
                        == data[end - 2] | data[end - 1] << 8
                    ):
                        starts.append(base + off)
                        if tlog is not None:
                            tlog.write(data[off:end])
                        off = end
                        continue
                m = frame_message(data, off, end)
                if m is None:
                    break
                if self._admit(m, addr):
                    frames.add_message(m)
                off = end
            base += size
            if off < size:
                n += self._flush(frames)
                frames = ReadFrames(waited is not None)
                chunks, starts, waits = frames.chunks, frames.starts, frames.waited
                base = 0
                n += self._parse_datagram(data[off:] if off else data, addr)
        self.stats.rx_bytes += received
        return n + self._flush(frames)

    def _take_frames(self, data: bytes, addr: Address | None) -> int:
        """Dispatch the well-formed unsigned MAVLink 2 frames at the start of ``data`` one by
        one (``frame_message``, no full parser); returns where the first one not taken begins
        (``len(data)``: all were)."""
        bounds, rest = frame_bounds(data)
        for off, end in bounds:
            m = frame_message(data, off, end)
            if m is None:
                return off
            self._accept(m, addr)
        return rest

    def _flush(self, frames: ReadFrames) -> int:
        """Hand a read's batch to ``on_telemetry``: its frames (counters, positions and
        status of all of them) and, in order, its other messages, whose packets the batch
        has counted already; the handler applies both (one receive path)."""
        if not frames.starts and not frames.messages:
            return 0
        batch = frames.batch()
        if frames.starts:
            self.stats.rx_packets += len(frames.starts)
            if frames.addressed:  # the sysids' addresses were heard from now
                self._peer_seen[batch.sysid] = time.monotonic()
        try:
            self.on_telemetry(self.link_id, batch)  # type: ignore[misc]
        except Exception:  # a handler bug must not close the socket
            self.stats.handler_errors += 1
        return len(batch)

    def _parse_datagram(self, data: bytes, addr: Address | None) -> int:
        """Every packet in ``data`` through pymavlink, resynchronising after bad ones."""
        mav = self.mav
        n = 0
        view = data
        cut = False
        for _ in range(self.MAX_RESYNC_PASSES + 1):
            self._reset_parser()
            consumed = 0
            restart: int | None = None
            try:
                m = mav.parse_char(view)
                while m is not None:
                    size = len(m.get_msgbuf())
                    consumed += size
                    if self._misframed(m):
                        self._accept(m, addr)  # counts it
                        restart = consumed - size + 1
                        break
                    n += self._accept(m, addr)
                    m = mav.parse_char(b"")
            except Exception:  # a peer must never be able to kill the link
                self.stats.other_errors += 1
                break
            if restart is None:
                if mav.buf_len() == 0:
                    break
                if not cut:  # one cut-short datagram counts once, however often re-scanned
                    self.stats.truncated += 1
                    cut = True
                restart = consumed + 1
            view = view[restart:]
            if not view:
                break
        self._reset_parser()
        return n

    @staticmethod
    def _misframed(m: Any) -> bool:
        """Bytes that may hide the start of a real packet: a bad CRC or length, or an unknown
        message id (pymavlink checks no CRC for those, so a stray marker byte inside another
        packet looks like one). Not garbage, not a well-framed packet with a bad signature."""
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_UNKNOWN:
            return True
        if mid != mavlink.MAVLINK_MSG_ID_BAD_DATA:
            return False
        reason = str(getattr(m, "reason", ""))
        return "prefix" not in reason and "signature" not in reason

    def _accept(self, m: Any, addr: Address | None) -> int:
        """Count, log and dispatch one parsed item; 1 if it was a valid message."""
        if not self._admit(m, addr):
            return 0
        if self.on_message is not None:
            try:
                self.on_message(cast("Link", self), m)  # the receive half of a Link
            except Exception:  # a handler bug must not close the socket (asyncio would)
                self.stats.handler_errors += 1
        return 1

    def _admit(self, m: Any, addr: Address | None) -> bool:
        """Count and log one parsed item; True if it is a valid message to dispatch."""
        st = self.stats
        mid = m.get_msgId()
        if mid < 0:
            if mid == mavlink.MAVLINK_MSG_ID_UNKNOWN:
                st.unknown_msgid += 1
            else:
                self._count_bad(m)
            return False
        if addr is not None and not self._from_peer(m, addr):
            return False
        st.rx_packets += 1
        if self.tlog is not None:
            self.tlog.write(bytes(m.get_msgbuf()))
        if not self.signed and mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            head = packet_header(m.get_msgbuf())
            if head is not None and head.signed:
                sysid = m.get_srcSystem()
                self.signed_unverified[sysid] = self.signed_unverified.get(sysid, 0) + 1
        return True

    def _from_peer(self, m: Any, addr: Address) -> bool:
        """Whether a datagram's source may speak for its sysid. The first address heard for a
        sysid is its; another address is ignored (with one warning) unless the packet is
        authenticated with our key, or the known address has been silent ``PEER_STALE_S``."""
        sysid = m.get_srcSystem()
        known = self.peers.get(sysid)
        now = time.monotonic()
        if known is None or known == addr:
            self.peers[sysid] = addr
            self._peer_seen[sysid] = now
            return True
        authenticated = self.signed and m.get_signed()
        if authenticated or now - self._peer_seen[sysid] > PEER_STALE_S:
            log.info("%s: sysid %d now at %s:%d (was %s:%d)", self, sysid, *addr, *known)
            self.peers[sysid] = addr
            self._peer_seen[sysid] = now
            return True
        self.stats.foreign_source += 1
        pair = (sysid, addr)
        if pair not in self.foreign_sources:
            if len(self.foreign_sources) >= MAX_FOREIGN_SOURCES:
                return False  # a spray from many ports: counted, no longer listed or logged
            log.warning(
                "%s: ignoring unauthenticated packets claiming sysid %d from %s:%d "
                "(sysid %d is at %s:%d)",
                self,
                sysid,
                *addr,
                sysid,
                *known,
            )
        self.foreign_sources[pair] = self.foreign_sources.get(pair, 0) + 1
        return False

    def _count_bad(self, m: Any) -> None:
        st = self.stats
        reason = str(getattr(m, "reason", ""))
        data = bytes(getattr(m, "data", b""))
        if "prefix" in reason:
            st.bad_prefix_bytes += len(data)
        elif "CRC" in reason:
            st.bad_crc += 1
        elif "signature" in reason:
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & 1
            if signed:
                st.bad_signature += 1
            else:
                st.unsigned_rejected += 1
                if self.verifier is not None:
                    self.verifier.note_unsigned(data)
        elif "length" in reason:
            st.bad_length += 1
        else:
            st.other_errors += 1

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
