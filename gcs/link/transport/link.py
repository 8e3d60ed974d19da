"""Asyncio MAVLink links: connection strings -> sockets/serial ports, bytes <-> messages.

One ``Link`` per connection string, each with its own pymavlink ``MAVLink`` object (its own
sequence numbers, signing state and parser), so a ground station can hold several links at once
and every link is its own sysid space. This module is a link's state, its send path (one
message, or many vehicles' setpoints in one encode) and its lifecycle; what arrives is taken by
its receive half, ``gcs.link.transport.receive``; the sockets are ``gcs.link.transport.sockets``.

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
from gcs.link.transport.receive import Address, LinkReceiver, TelemetryHandler
from gcs.link.transport.signing import (
    enable_signing,
    save_timestamp,
    signing_trouble,
    state_path_for,
    timestamp_now,
)
from gcs.link.wire.setpoints import setpoint_masks
from swarm_base.wire.codec import Encoded, Signing, encode_velocity_setpoints
from swarm_base.wire.signature import SignatureVerifier

log = logging.getLogger(__name__)

MessageHandler = Callable[["Link", Any], None]


#: Receive buffer asked for every UDP socket: the kernel default lost loopback datagrams at
#: 5-10 k msg/s whenever the process stalled for a few milliseconds.
UDP_RCVBUF_BYTES = 4 * 1024 * 1024
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
TCP_RECONNECT_S = 0.5
#: wall seconds between saves of the signing timestamp while a link sends
SIGNING_SAVE_PERIOD_S = 2.0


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


class Link(LinkReceiver):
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
        #: ``FrameBatch`` (positions and status as payload bytes, other messages as objects,
        #: all counted); ``on_message`` then gets only what the full parser decodes
        self.on_telemetry: TelemetryHandler | None = None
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

    # --------------------------------------------------------------------- send
    def encode(self, msg: Any) -> bytes:
        """Pack one message with this link's ids, sequence number and signing."""
        mav = self.mav
        if self.signed:  # the timestamp follows real time (never back), as the spec asks
            mav.signing.timestamp = max(mav.signing.timestamp, timestamp_now())
        buf: bytes = msg.pack(mav)  # pymavlink's pack is annotated -> bytes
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
        first: int = self.mav.seq  # pymavlink keeps it an int in 0..255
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
