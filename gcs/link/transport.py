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

import asyncio
import contextlib
import ipaddress
import logging
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.signature import SignatureVerifier, packet_header
from gcs.link.signing import (
    enable_signing,
    save_timestamp,
    signing_trouble,
    state_path_for,
    timestamp_now,
)

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageHandler = Callable[["Link", Any], None]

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
_HOST_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?$")
_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp"}


class ConnectionStringError(ValueError):
    """A malformed connection string (one-line message naming what is wrong)."""


class LinkOpenError(OSError):
    """A well-formed connection string whose socket or port could not be opened."""


class TlogSink(Protocol):
    """Anything with ``write(packet_bytes)``, e.g. ``gcs.results.tlog.TlogWriter``."""

    def write(self, packet: bytes, t_us: int | None = None) -> None: ...


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # "udpin" | "udpout" | "tcp" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""

    def __str__(self) -> str:
        return self.text or (
            f"{self.kind}:{self.device}:{self.baud}"
            if self.kind == "serial"
            else f"{self.kind}:{self.host}:{self.port}"
        )


def _parse_port(text: str, field: str, original: str) -> int:
    if not text.isdigit():
        raise ConnectionStringError(f"connection {original!r}: {field} {text!r} is not a number")
    value = int(text)
    if field == "port" and not 1 <= value <= 65535:
        raise ConnectionStringError(f"connection {original!r}: port {value} is not in 1..65535")
    if field == "baud rate" and value <= 0:
        raise ConnectionStringError(f"connection {original!r}: baud rate must be positive")
    return value


def _check_host(host: str, original: str) -> str:
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not _HOST_RE.match(host):
        raise ConnectionStringError(f"connection {original!r}: {host!r} is not a host name or IP")
    return host


def parse_connection_string(text: str) -> Endpoint:
    """``udpin:0.0.0.0:14540`` etc. -> ``Endpoint``; ``ConnectionStringError`` when malformed."""
    original = text
    text = text.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, sep, rest = text.partition(":")
    if not sep or not scheme:
        raise ConnectionStringError(
            f"connection {original!r}: expected KIND:HOST:PORT or serial:DEVICE:BAUD "
            "(KIND is udpin, udpout or tcp)"
        )
    scheme = scheme.lower()
    if scheme == "serial":
        device, sep, baud = rest.rpartition(":")
        if not sep or not device:
            raise ConnectionStringError(
                f"connection {original!r}: expected serial:DEVICE:BAUD "
                "(e.g. serial:/dev/ttyUSB0:57600)"
            )
        return Endpoint(
            "serial", device=device, baud=_parse_port(baud, "baud rate", original), text=original
        )
    if scheme not in _KINDS:
        raise ConnectionStringError(
            f"connection {original!r}: unknown kind {scheme!r} (use udpin, udpout, tcp or serial)"
        )
    kind = _KINDS[scheme]
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise ConnectionStringError(f"connection {original!r}: missing ':PORT'")
    if not host:
        if kind != "udpin":
            raise ConnectionStringError(f"connection {original!r}: missing host before ':PORT'")
        host = "0.0.0.0"
    return Endpoint(
        kind,
        host=_check_host(host, original),
        port=_parse_port(port, "port", original),
        text=original,
    )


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
        self._peer_seen: dict[int, float] = {}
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
        """Parse received bytes, dispatch valid messages; returns how many were dispatched."""
        self.stats.rx_bytes += len(data)
        if self.is_datagram:
            return self._feed_datagram(data, addr)
        try:
            msgs = self.mav.parse_buffer(data) or ()
        except Exception:  # a peer must never be able to kill the link
            self.stats.other_errors += 1
            self._reset_parser()
            return 0
        return sum(self._accept(m, addr) for m in msgs)

    def _feed_datagram(self, data: bytes, addr: Address | None) -> int:
        """Every datagram stands alone. A packet that does not frame (bad CRC, bad length, cut
        short by the datagram's end) is counted, and the bytes after its start marker are
        scanned again, so one corrupt header cannot hide the valid packets behind it."""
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
        st = self.stats
        mid = m.get_msgId()
        if mid < 0:
            if mid == mavlink.MAVLINK_MSG_ID_UNKNOWN:
                st.unknown_msgid += 1
            else:
                self._count_bad(m)
            return 0
        if addr is not None and not self._from_peer(m, addr):
            return 0
        st.rx_packets += 1
        if self.tlog is not None:
            self.tlog.write(bytes(m.get_msgbuf()))
        if not self.signed and mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            head = packet_header(m.get_msgbuf())
            if head is not None and head.signed:
                sysid = m.get_srcSystem()
                self.signed_unverified[sysid] = self.signed_unverified.get(sysid, 0) + 1
        if self.on_message is not None:
            try:
                self.on_message(self, m)
            except Exception:  # a handler bug must not close the socket (asyncio would)
                st.handler_errors += 1
        return 1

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
        if authenticated or now - self._peer_seen.get(sysid, 0.0) > PEER_STALE_S:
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

    def send_encoded(self, packets: list[tuple[bytes, int | None]]) -> None:
        """Send packets encoded elsewhere with this link's sequence numbers and signing state
        (``gcs.link.fastsend``), counted and logged as ``send_many`` does."""
        self._note_sent(buf for buf, _ in packets)
        self._write_packets(packets)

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

    @property
    def connected(self) -> bool:
        return not self.closed

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.link_id} {self.endpoint}>"


def coalesce(packets: list[tuple[bytes, Address]], limit: int) -> list[tuple[bytes, Address]]:
    """Join packets to the same address, in order, into datagrams of at most ``limit`` bytes
    (a packet longer than that goes alone)."""
    per_addr: dict[Address, list[list[bytes]]] = {}
    size: dict[Address, int] = {}
    for buf, addr in packets:
        groups = per_addr.setdefault(addr, [[]])
        if groups[-1] and size[addr] + len(buf) > limit:
            groups.append([])
            size[addr] = 0
        groups[-1].append(buf)
        size[addr] = size.get(addr, 0) + len(buf)
    return [(b"".join(g), addr) for addr, groups in per_addr.items() for g in groups]


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.link.feed(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.link.stats.tx_errors += 1


class UdpLink(Link):
    """``udpin`` (listen, reply per sysid) and ``udpout`` (fixed remote address)."""

    is_datagram = True

    def __init__(self, endpoint: Endpoint, link_id: int = 0, **kwargs: Any) -> None:
        super().__init__(endpoint, link_id, **kwargs)
        self._transport: asyncio.DatagramTransport | None = None
        self.remote: Address | None = (
            (endpoint.host, endpoint.port) if endpoint.kind == "udpout" else None
        )

    async def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
                if opt is None:
                    continue
                try:
                    sock.setsockopt(socket.SOL_SOCKET, opt, UDP_RCVBUF_BYTES)
                    break
                except OSError:
                    continue
            self.stats.rcvbuf_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            if self.endpoint.kind == "udpin":
                sock.bind((self.endpoint.host, self.endpoint.port))
            else:  # resolve a host name once, not on every sendto
                self.remote = (socket.gethostbyname(self.endpoint.host), self.endpoint.port)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise LinkOpenError(f"connection {self.endpoint}: cannot open socket: {exc}") from None
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _DatagramProtocol(self), sock=sock
        )

    @property
    def local_address(self) -> Address:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")

    #: > 0: packets to one address in one write share datagrams of up to this many bytes (the
    #: autopilots parse a datagram as a byte stream); 0: one packet per datagram
    coalesce_bytes = 0

    def _write_packets(self, packets: list[tuple[bytes, int | None]]) -> None:
        tr = self._transport
        if tr is None or self.closed:
            self.stats.tx_dropped += len(packets)
            return
        out: list[tuple[bytes, Address]] = []
        for buf, sysid in packets:
            if self.remote is not None:
                targets: Iterable[Address] = (self.remote,)
            elif sysid is not None and sysid in self.peers:
                targets = (self.peers[sysid],)
            elif sysid is None and self.peers:
                targets = set(self.peers.values())
            else:
                self.stats.tx_dropped += 1
                continue
            out += ((buf, addr) for addr in targets)
        if self.coalesce_bytes > 0:
            out = coalesce(out, self.coalesce_bytes)
        for buf, addr in out:
            try:
                tr.sendto(buf, addr)
            except OSError:
                self.stats.tx_errors += 1

    async def close(self) -> None:
        await super().close()
        if self._transport is not None:
            self._transport.close()
            self._transport = None
            await asyncio.sleep(0)  # let asyncio release the socket, so the port can be reused


class TcpLink(Link):
    """TCP client that reconnects (every ``TCP_RECONNECT_S``) until closed."""

    def __init__(self, endpoint: Endpoint, link_id: int = 0, **kwargs: Any) -> None:
        super().__init__(endpoint, link_id, **kwargs)
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._connected_event = asyncio.Event()

    async def open(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"tcp-link-{self.link_id}")

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once connected (within ``timeout_s`` wall seconds)."""
        try:
            await asyncio.wait_for(self._connected_event.wait(), timeout_s)
            return True
        except TimeoutError:
            return False

    async def _run(self) -> None:
        ep = self.endpoint
        while not self.closed:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError:
                self.stats.connect_failures += 1
                await asyncio.sleep(TCP_RECONNECT_S)
                continue
            with contextlib.suppress(OSError):
                writer.get_extra_info("socket").setsockopt(
                    socket.IPPROTO_TCP, socket.TCP_NODELAY, 1
                )
            self.stats.connects += 1
            self._reset_parser()
            self._writer = writer
            self._connected_event.set()
            try:
                while data := await reader.read(65536):
                    self.feed(data)
            except (OSError, asyncio.IncompleteReadError):
                pass
            finally:
                self._writer = None
                self._connected_event.clear()
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
            if not self.closed:
                await asyncio.sleep(TCP_RECONNECT_S)

    @property
    def connected(self) -> bool:
        return self._writer is not None and not self.closed

    def _write_packets(self, packets: list[tuple[bytes, int | None]]) -> None:
        w = self._writer
        if w is None or self.closed:
            self.stats.tx_dropped += len(packets)
            return
        try:
            w.write(b"".join(buf for buf, _ in packets))
        except (OSError, RuntimeError):
            self.stats.tx_errors += 1

    async def close(self) -> None:
        await super().close()
        if self._writer is not None:
            self._writer.close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task


class SerialLink(Link):
    """A serial port, read and written by two worker threads so the event loop never blocks."""

    def __init__(self, endpoint: Endpoint, link_id: int = 0, **kwargs: Any) -> None:
        super().__init__(endpoint, link_id, **kwargs)
        self._port: Any = None
        self._out: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []

    async def open(self) -> None:
        import serial  # pyserial; imported here so UDP/TCP users never pay for it

        try:
            self._port = serial.serial_for_url(
                self.endpoint.device, baudrate=self.endpoint.baud, timeout=0.1, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkOpenError(
                f"connection {self.endpoint}: cannot open serial port: {exc}"
            ) from None
        loop = asyncio.get_running_loop()
        self.stats.connects += 1
        self._threads = [
            threading.Thread(target=self._reader, args=(loop,), daemon=True),
            threading.Thread(target=self._writer_thread, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _reader(self, loop: asyncio.AbstractEventLoop) -> None:
        port = self._port
        while not self.closed:
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception:  # port gone; stop reading
                self.stats.other_errors += 1
                return
            if data and not self.closed:
                loop.call_soon_threadsafe(self.feed, bytes(data))

    def _writer_thread(self) -> None:
        while True:
            data = self._out.get()
            if data is None:
                return
            try:
                self._port.write(data)
            except Exception:  # count and keep going
                self.stats.tx_errors += 1

    def _write_packets(self, packets: list[tuple[bytes, int | None]]) -> None:
        if self._port is None or self.closed:
            self.stats.tx_dropped += len(packets)
            return
        self._out.put(b"".join(buf for buf, _ in packets))

    async def close(self) -> None:
        await super().close()
        self._out.put(None)
        for t in self._threads:
            await asyncio.to_thread(t.join, 1.0)
        if self._port is not None:
            self._port.close()


def make_link(endpoint: Endpoint | str, link_id: int = 0, **kwargs: Any) -> Link:
    """The right ``Link`` subclass for a connection string (not yet opened)."""
    ep = parse_connection_string(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.kind in ("udpin", "udpout"):
        return UdpLink(ep, link_id, **kwargs)
    if ep.kind == "tcp":
        return TcpLink(ep, link_id, **kwargs)
    return SerialLink(ep, link_id, **kwargs)


async def open_link(endpoint: Endpoint | str, link_id: int = 0, **kwargs: Any) -> Link:
    """Create and open a link."""
    link = make_link(endpoint, link_id, **kwargs)
    await link.open()
    return link
