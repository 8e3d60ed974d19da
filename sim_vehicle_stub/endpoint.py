"""MAVLink endpoints of the emulator: bytes in and out, parsing, signing, fault injection.

A ``Link`` is one transport that carries one or more vehicles: PX4-style UDP (one socket per
vehicle, sending to 127.0.0.1:base+i and answering whoever talks to it), ArduPilot-style TCP
(one server port per vehicle, one client served per port) or a shared UDP link carrying every
vehicle, as behind a radio or a router. A link owns the parser of what arrives (and its
signing check); each vehicle owns an ``Encoder`` with its own sequence numbers and signing
timestamp for what it sends. Malformed input is counted and skipped, never fatal. The UDP and
TCP links themselves are ``sim_vehicle_stub.sockets``.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.faults import LinkFaults
from swarm_base.clock import SimClock
from swarm_base.wire.decode import frame_bounds, frame_fields, frame_message
from swarm_base.wire.signature import SignatureVerifier

SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01T00:00:00Z
UNSIGNED_ALLOWED = frozenset(
    {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS}
)
MAX_DATAGRAM = 1400  # keep batched telemetry datagrams under a typical MTU

Message = Any


#: below 256, so one id byte
SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


def join_datagrams(packets: list[bytes]) -> list[bytes]:
    """Packets back to back in datagrams of at most ``MAX_DATAGRAM`` bytes, in order (a packet
    longer than that goes alone); both autopilots read a datagram as a byte stream."""
    out: list[bytes] = []
    chunk = bytearray()
    for buf in packets:
        if chunk and len(chunk) + len(buf) > MAX_DATAGRAM:
            out.append(bytes(chunk))
            chunk = bytearray()
        chunk += buf
    if chunk:
        out.append(bytes(chunk))
    return out


Dispatch = Callable[["Link", Message], None]
Address = tuple[str, int]


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp: 10 microsecond units since 2015-01-01."""
    return int((time.time() - SIGNING_EPOCH_UNIX) * 100_000)


def parse_signing_key(text: str) -> bytes:
    """A 32-byte key given as 64 hex digits; ValueError with a readable reason otherwise."""
    cleaned = text.strip()
    try:
        key = bytes.fromhex(cleaned)
    except ValueError:
        raise ValueError("signing key must be hexadecimal (64 hex digits)") from None
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes (64 hex digits), got {len(key)} bytes")
    return key


class Encoder:
    """Outgoing MAVLink 2 state of one vehicle: sequence number and signing."""

    def __init__(self, sysid: int, compid: int, key: bytes | None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = signing_timestamp_now()

    def set_key(self, key: bytes | None, timestamp: int = 0) -> None:
        """Sign from now on with ``key`` (None: stop signing), starting at ``timestamp``."""
        sig = self.mav.signing
        sig.secret_key = key
        sig.sign_outgoing = key is not None
        sig.timestamp = max(sig.timestamp, int(timestamp))

    def pack(self, msg: Message) -> bytes:
        mav = self.mav
        if mav.signing.sign_outgoing:
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(buf)


@dataclass
class LinkCounters:
    """What a link saw; tests and the benchmark read these."""

    rx_bytes: int = 0
    rx_packets: int = 0
    rx_messages: int = 0
    rx_malformed: int = 0  # bad CRC, bad prefix, truncated, unknown id
    rx_rejected_signature: int = 0  # unsigned or wrongly signed, with a key configured
    rx_untrusted_source: int = 0  # valid datagrams that may not re-point where we send
    remote_moves: int = 0  # times a GCS packet from a new address re-pointed ``remote``
    rx_dropped_fault: int = 0
    rx_wakeups: int = 0  # UDP readiness events that read their datagrams in one batch
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_dropped_fault: int = 0
    tx_duplicated: int = 0
    malformed_reasons: dict[str, int] = field(default_factory=dict)


def _make_parser(key: bytes | None) -> Any:
    """A pymavlink parser; with a key it checks signatures HMAC first (``SignatureVerifier``),
    so a forged packet cannot lock the genuine ground station out."""
    mav = mavlink.MAVLink(None, srcSystem=0, srcComponent=0)
    mav.robust_parsing = True
    if key is not None:
        SignatureVerifier(key).install(mav)
        mav.signing.timestamp = signing_timestamp_now()
        mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in UNSIGNED_ALLOWED
    return mav


class Link:
    """A transport carrying the vehicles ``sysids``; subclasses do the socket part."""

    kind = "link"

    def __init__(
        self,
        index: int,
        sysids: list[int],
        clock: SimClock,
        faults: LinkFaults,
        key: bytes | None,
        dispatch: Dispatch,
    ) -> None:
        self.index = index
        self.sysids = sysids
        self.serves = frozenset(sysids)  # for membership: a shared link carries 250
        self.clock = clock
        self.faults = faults
        self.parser = _make_parser(key)
        self.verifier: SignatureVerifier | None = getattr(self.parser, "signature_verifier", None)
        self.dispatch = dispatch
        self.counters = LinkCounters()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.datagram_framing = False  # True: each on_bytes() call is one whole datagram
        #: ``(link, src_sysid, fields)`` -> taken: a SET_POSITION_TARGET_LOCAL_NED's wire
        #: fields straight from an unsigned datagram, before any message object is built (the
        #: 20 Hz stream of every vehicle); False hands the frame to the message path
        self.setpoint_fields: Callable[[Link, int, tuple[Any, ...]], bool] | None = None
        #: while not None, what is sent is held here and written by ``flush_batch`` in shared
        #: datagrams (a router or mesh radio that batches the packets of many vehicles)
        self._batch: list[bytes] | None = None

    def set_signing_key(self, key: bytes | None) -> None:
        """Check incoming signatures with ``key`` from now on (None: accept anything), as a
        vehicle does after SETUP_SIGNING; the streams' last timestamps are kept (ArduPilot
        keeps its stream table), so old packets stay replays under the new key too."""
        streams = dict(self.verifier.streams) if self.verifier is not None else {}
        self._reset_parser()
        self.parser = _make_parser(key)
        self.verifier = getattr(self.parser, "signature_verifier", None)
        if self.verifier is not None:
            self.verifier.streams.update(streams)

    # ---- receive side

    def on_bytes(self, data: bytes, addr: Address | None = None) -> None:
        """Bytes from the peer (``addr``: a datagram's source): apply incoming faults, parse."""
        now = self.clock.now()
        self.counters.rx_bytes += len(data)
        self.counters.rx_packets += 1
        if self.faults.drop_incoming(now, self.sysids[0] if len(self.sysids) == 1 else None):
            self.counters.rx_dropped_fault += 1
            return
        delay = self.faults.delay_s()
        if delay > 0 and self.loop is not None:
            self.loop.call_later(self.clock.wall_of(delay), self._parse, data, addr)
        else:
            self._parse(data, addr)

    def _parse(self, data: bytes, addr: Address | None = None) -> None:
        if self.datagram_framing and self.verifier is None:
            self._parse_frames(data, addr)
        else:
            self._parse_bytes(data, addr)

    def _parse_frames(self, data: bytes, addr: Address | None) -> None:
        """An unsigned datagram: the good frames it starts with built at once
        (``swarm_base.wire.decode``, the same objects pymavlink builds); from the first frame
        that is not one on, all of it through pymavlink, which resynchronises inside a corrupt
        frame as it always did."""
        frames, rest = frame_bounds(data)
        fast = self.setpoint_fields if self._source_known(addr) else None
        for off, end in frames:
            if fast is not None and data[off + 7] == SETPOINT_ID and not data[off + 8]:
                fields = frame_fields(data, off, end, SETPOINT_ID)
                if fields is not None and fast(self, data[off + 5], fields):
                    self.counters.rx_messages += 1
                    continue
            msg = frame_message(data, off, end)
            if msg is None:
                rest = off
                break
            self.counters.rx_messages += 1
            if addr is not None:
                self._note_source(msg, addr)
            self.dispatch(self, msg)
        if rest < len(data):
            self._parse_bytes(data[rest:] if rest else data, addr)

    def _parse_bytes(self, data: bytes, addr: Address | None = None) -> None:
        if self.datagram_framing:
            # a datagram never continues the previous one: a truncated packet must not
            # swallow the start of the next datagram
            self._reset_parser()
        try:
            msgs = self.parser.parse_buffer(data)
        except Exception as exc:  # pymavlink raises on a few corrupt inputs even when robust
            self._count_malformed(type(exc).__name__)
            self._reset_parser()
            return
        for msg in msgs or ():
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", "bad data"))
                if "signature" in reason.lower():
                    self.counters.rx_rejected_signature += 1
                    if self.verifier is not None:
                        self.verifier.note_unsigned(bytes(getattr(msg, "data", b"")))
                else:
                    self._count_malformed(reason.split(" ")[0] if reason else "bad")
                continue
            self.counters.rx_messages += 1
            if addr is not None:
                self._note_source(msg, addr)
            self.dispatch(self, msg)

    def from_ground_station(self, msg: Message) -> bool:
        """Whether a parsed message may speak for the ground station: sent by something other
        than our own vehicles, authenticated when a key is set (an unsigned HEARTBEAT is still
        accepted, like PX4, but proves nothing), and a GCS HEARTBEAT or addressed to one of
        our vehicles (or to all)."""
        if msg.get_srcSystem() in self.serves:
            return False
        if self.verifier is not None and not msg.get_signed():
            return False
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return msg.type == mavlink.MAV_TYPE_GCS
        target = getattr(msg, "target_system", None)
        return target is not None and (target == 0 or target in self.serves)

    def _note_source(self, msg: Message, addr: Address) -> None:
        """Datagram links: where a trusted message came from (UdpLink re-points ``remote``)."""

    def _source_known(self, addr: Address | None) -> bool:
        """Whether a datagram from ``addr`` needs no ``_note_source`` (the setpoint fast path
        is taken only then)."""
        return True

    def _reset_parser(self) -> None:
        """Drop any partial packet; unparsed leftover bytes count as one malformed packet."""
        if self.parser.buf_len() > 0:
            self._count_malformed("truncated")
        self.parser.buf = bytearray()
        self.parser.buf_index = 0
        self.parser.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _count_malformed(self, reason: str) -> None:
        self.counters.rx_malformed += 1
        key = reason[:40]
        self.counters.malformed_reasons[key] = self.counters.malformed_reasons.get(key, 0) + 1

    # ---- send side

    def send(self, sysid: int, data: bytes) -> None:
        """Bytes from vehicle ``sysid`` to the peer, through the outgoing faults."""
        if not data:
            return
        now = self.clock.now()
        if self.faults.drop_outgoing(now, sysid):
            self.counters.tx_dropped_fault += 1
            return
        copies = 2 if self.faults.duplicate() else 1
        if copies == 2:
            self.counters.tx_duplicated += 1
        delay = self.faults.delay_s()
        for _ in range(copies):
            if delay > 0 and self.loop is not None:
                self.loop.call_later(self.clock.wall_of(delay), self._write, data)
            elif self._batch is not None:
                self._batch.append(data)
            else:
                self._write(data)

    def begin_batch(self) -> None:
        """Hold what is sent until ``flush_batch`` (faults still apply per send)."""
        self._batch = []

    def flush_batch(self) -> None:
        """Write what was held, joined into datagrams of at most ``MAX_DATAGRAM`` bytes (each
        vehicle's part stays whole)."""
        held, self._batch = self._batch or [], None
        for datagram in join_datagrams(held):
            self._write(datagram)

    def _write(self, data: bytes) -> None:
        raise NotImplementedError

    async def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    async def aclose(self) -> None:
        """Close and wait for the link's own tasks to finish."""
        self.close()

    @property
    def address(self) -> tuple[str, int]:
        """The local address the link is bound to (or listens on)."""
        raise NotImplementedError
