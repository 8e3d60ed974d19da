"""Asyncio MAVLink links: connection strings -> sockets/serial ports, bytes <-> messages.

One ``Link`` per connection string, each with its own pymavlink ``MAVLink`` object (its own
sequence numbers, signing state and parser), so a ground station can hold several links at once
and every link is its own sysid space. Parsing is robust: garbage, bad CRCs, unknown message ids
and truncated packets are counted per link and skipped; nothing a peer sends can stop a link.

Supported strings (the forms pymavlink and MAVSDK users know; ``scheme://rest`` works as well):

- ``udpin:HOST:PORT`` (alias ``udp:``) listen; replies go to the address each sysid sent from,
  so one socket serves many vehicles at different source addresses.
- ``udpout:HOST:PORT`` send to a fixed address, accept replies from anywhere.
- ``tcp:HOST:PORT`` client that reconnects when the connection drops.
- ``serial:DEVICE:BAUD`` a serial port (pyserial, read and written in worker threads).
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.transport.connection_strings import Endpoint
from gcs.link.transport.signing import (
    enable_signing,
    save_timestamp,
    signing_trouble,
    state_path_for,
    timestamp_now,
)
from gcs.link.wire.frame_batch import PAYLOAD_SIZE, FrameBatch, ReadFrames
from gcs.link.wire.setpoints import setpoint_masks
from swarm_base.wire.codec import Encoded, Signing, encode_velocity_setpoints
from swarm_base.wire.decode import CRC_EXTRA, crc16, frame_bounds, frame_message
from swarm_base.wire.signature import SignatureVerifier, packet_header

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageHandler = Callable[["Link", Any], None]
#: (link id, the frames of one read): see ``gcs.link.wire.frame_batch``
TelemetryHandler = Callable[[int, FrameBatch], None]


#: Receive buffer asked for every UDP socket: the kernel default lost loopback datagrams at
#: 5-10 k msg/s whenever the process stalled for a few milliseconds.
UDP_RCVBUF_BYTES = 4 * 1024 * 1024
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
TCP_RECONNECT_S = 0.5
#: wall seconds between saves of the signing timestamp while a link sends
SIGNING_SAVE_PERIOD_S = 2.0
#: wall seconds a sysid's address must be silent before an unauthenticated packet from another
#: address may take over (a vehicle that restarted on a new port); until then it is ignored
PEER_STALE_S = 5.0
#: at most this many (sysid, address) second sources are listed (and warned about) per link
MAX_FOREIGN_SOURCES = 256


class LinkOpenError(OSError):
    """A well-formed connection string whose socket or port could not be opened."""


class TlogSink(Protocol):
    """Anything with ``write(packet_bytes)``, e.g. ``gcs.results.tlog.TlogWriter``."""

    def write(self, packet: bytes, t_us: int | None = None) -> None: ...


@dataclass
class LinkStats:
    """Counters of one link (all monotonically increasing)."""

    rx_packets: int = 0
    rx_bytes: int = 0
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0  # no peer known yet / not connected
    tx_errors: int = 0  # socket errors on send (e.g. ICMP port unreachable)
    bad_crc: int = 0
    bad_prefix_bytes: int = 0  # garbage between packets
    bad_length: int = 0
    unknown_msgid: int = 0
    truncated: int = 0  # a datagram ending in the middle of a packet
    unsigned_rejected: int = 0
    bad_signature: int = 0
    other_errors: int = 0
    handler_errors: int = 0  # exceptions raised by the on_message callback (counted, skipped)
    foreign_source: int = 0  # a known sysid from a second address, unauthenticated: ignored
    connects: int = 0
    connect_failures: int = 0
    rcvbuf_bytes: int = 0
    #: readiness events that read datagrams in one batch (UDP on a selector loop; stays 0 where
    #: the transport reads one datagram per loop iteration)
    rx_wakeups: int = 0

    @property
    def dropped_incoming(self) -> int:
        """Everything received that did not become a message."""
        return (
            self.bad_crc
            + self.bad_length
            + self.unknown_msgid
            + self.truncated
            + self.unsigned_rejected
            + self.bad_signature
            + self.other_errors
        )

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Link:
    """One MAVLink connection. Subclasses provide the I/O; this class does packets and stats."""

    is_datagram = False

    def __init__(
        self,
        endpoint: Endpoint,
        link_id: int = 0,
        *,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        signing_key: bytes | None = None,
        signing_state_path: str | Path | None = None,
        tlog: TlogSink | None = None,
        on_message: MessageHandler | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.link_id = link_id
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self.tlog = tlog
        self.on_message = on_message
        #: set by a ground station: what an unsigned datagram read brings goes here as one
        #: ``FrameBatch`` (positions and status as payload bytes, other messages as objects),
        #: and the batch's messages then to ``on_message`` with ``batch_counted`` set
        self.on_telemetry: TelemetryHandler | None = None
        #: True while ``on_message`` gets messages whose packets ``on_telemetry`` counted
        self.batch_counted = False
        self.undecoded = frozenset()
        self.signing_state_path = Path(signing_state_path) if signing_state_path else None
        self.signed = False
        self.verifier: SignatureVerifier | None = None
        #: signed heartbeats per sysid heard while this link has no key (it cannot check them)
        self.signed_unverified: dict[int, int] = {}
        self._last_signing_save = 0.0
        if signing_key is not None:
            self.enable_signing(signing_key, self.signing_state_path)
        #: sysid -> address its packets are taken from (datagram links route replies with this)
        self.peers: dict[int, Address] = {}
        #: monotonic time each sysid was last heard from its address (0: never), by sysid
        self._peer_seen = np.zeros(256)
        #: (sysid, address) pairs refused as a second source, each warned about once
        self.foreign_sources: dict[tuple[int, Address], int] = {}
        self.closed = False

    # ------------------------------------------------------------------ signing
    def enable_signing(self, key: bytes, state_path: str | Path | None = None) -> None:
        """Sign all we send with ``key`` and accept only packets signed with it, from now on.

        The timestamp continues above the one persisted at ``state_path`` (default: the
        per-user state file of this key and link id), and is saved there while we send.
        """
        path = Path(state_path) if state_path else state_path_for(key, self.link_id)
        self.signing_state_path = path
        self.verifier = enable_signing(self.mav, key, self.link_id, path)
        self.signed = True
        self.persist_signing_state()

    def signing_trouble(self, sysids: Iterable[int] | None = None) -> list[str]:
        """Phrases naming vehicles whose packets this link refused for their signatures."""
        return signing_trouble(self.verifier, self.signed_unverified, sysids)

    # ------------------------------------------------------------------ receive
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
        """Hand a read's batch to ``on_telemetry`` (counters, positions and status of all its
        frames), then its other messages to ``on_message``, in order, with
        ``batch_counted`` set."""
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
        if self.on_message is not None and batch.messages:
            self.batch_counted = True
            try:
                for m in batch.messages:
                    try:
                        self.on_message(self, m)
                    except Exception:
                        self.stats.handler_errors += 1
            finally:
                self.batch_counted = False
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
                self.on_message(self, m)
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

    # --------------------------------------------------------------------- send
    def encode(self, msg: Any) -> bytes:
        """Pack one message with this link's ids, sequence number and signing."""
        mav = self.mav
        if self.signed:  # the timestamp follows real time (never back), as the spec asks
            mav.signing.timestamp = max(mav.signing.timestamp, timestamp_now())
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self._note_sent((buf,))
        return buf

    def _note_sent(self, bufs: Iterable[bytes]) -> None:
        """Count and log packets this link encoded; save the signing timestamp now and then."""
        if self.signed and self.signing_state_path is not None:
            now = time.monotonic()
            if now - self._last_signing_save >= SIGNING_SAVE_PERIOD_S:
                self.persist_signing_state()
        for buf in bufs:
            self.stats.tx_packets += 1
            self.stats.tx_bytes += len(buf)
            if self.tlog is not None:
                self.tlog.write(buf)

    def take_sequence(self, count: int) -> int:
        """Reserve the next ``count`` sequence numbers for packets encoded in one batch with
        other links' (``gcs.link.session.setpoint_send``); returns the first."""
        first = self.mav.seq
        self.mav.seq = (first + count) & 0xFF
        return first

    def encode_setpoints(
        self,
        sysids: ArrayLike,
        v_ned: ArrayLike,
        time_boot_ms: int,
        p_ned: NDArray[np.floating] | None = None,
    ) -> Encoded:
        """Setpoints for many vehicles of this link in one vectorised encode, with its ids,
        next sequence numbers and signing, moving its state past them as ``encode`` does per
        packet. Rows of ``p_ned`` that are finite make position + velocity setpoints."""
        mav = self.mav
        signing = None
        if self.signed:  # the timestamp follows real time (never back), as ``encode`` does
            mav.signing.timestamp = max(mav.signing.timestamp, timestamp_now())
            signing = Signing(mav.signing.secret_key, mav.signing.link_id, mav.signing.timestamp)
        mask, p = setpoint_masks(p_ned)
        enc = encode_velocity_setpoints(
            time_boot_ms & 0xFFFFFFFF,
            sysids,
            0,
            v_ned,
            type_mask=mask,
            coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
            p_ned=p,
            seq=mav.seq,
            src_system=mav.srcSystem,
            src_component=mav.srcComponent,
            signing=signing,
        )
        mav.seq = enc.next_seq
        if enc.next_timestamp is not None:
            mav.signing.timestamp = enc.next_timestamp
        return enc

    def send_encoded(self, buf: bytes, offsets: list[int], sysids: list[int]) -> None:
        """Send packets encoded with this link's sequence numbers and signing state (packet i
        is ``buf[offsets[i]:offsets[i + 1]]``, for vehicle ``sysids[i]``), counted and logged as
        ``send_many`` does."""
        if self.signed and self.signing_state_path is not None:
            self._note_sent(())
        self.stats.tx_packets += len(sysids)
        self.stats.tx_bytes += offsets[-1] - offsets[0]
        if self.tlog is not None:
            for a, b in itertools.pairwise(offsets):
                self.tlog.write(buf[a:b])
        self._write_encoded(buf, offsets, sysids)

    def _write_encoded(self, buf: bytes, offsets: list[int], sysids: list[int]) -> None:
        """``_write_packets`` for packets back to back in one buffer (overridden by links
        that can send runs of it without cutting it into packets first)."""
        pairs = itertools.pairwise(offsets)
        self._write_packets([(buf[a:b], s) for (a, b), s in zip(pairs, sysids, strict=True)])

    def send(self, msg: Any, sysid: int | None = None) -> None:
        """Send one message to the vehicle ``sysid`` (or to every peer when None)."""
        self.send_many(((msg, sysid),))

    def send_many(self, items: Iterable[tuple[Any, int | None]]) -> None:
        """Encode and send many messages in as few writes as the medium allows."""
        self._write_packets([(self.encode(msg), sysid) for msg, sysid in items])

    def _write_packets(self, packets: list[tuple[bytes, int | None]]) -> None:
        raise NotImplementedError

    # ---------------------------------------------------------------- lifecycle
    async def open(self) -> None:
        raise NotImplementedError

    def pace_reads(self, hold_s: float) -> bool:
        """Read at most every ``hold_s`` wall seconds while the socket cannot fill, the rest
        by ``read_pending`` (``swarm_base.udp_reads``); False (reads as data comes) where
        the link cannot date what waited."""
        return False

    def read_pending(self) -> int:
        """Take what has arrived now; returns how many datagrams (0: a stream link, which
        reads as data comes)."""
        return 0

    async def close(self) -> None:
        self.closed = True
        self.persist_signing_state()

    def persist_signing_state(self) -> None:
        """Save the signing timestamp so a restarted GCS keeps it strictly rising (a full
        disk or a read-only home is counted, never fatal: the link must keep flying)."""
        if self.signed and self.signing_state_path is not None:
            self._last_signing_save = time.monotonic()
            try:
                save_timestamp(self.signing_state_path, self.mav.signing.timestamp)
            except OSError as exc:
                self.stats.other_errors += 1
                log.warning("%s: cannot save the signing timestamp: %s", self, exc)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.link_id} {self.endpoint}>"
