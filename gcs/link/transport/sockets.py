"""The concrete links: UDP (listen or send), TCP (reconnecting client) and serial ports."""

from __future__ import annotations

import asyncio
import contextlib
import queue
import socket
import threading
from collections.abc import Iterable
from typing import Any

from gcs.link.transport.connection_strings import Endpoint, parse_connection_string
from gcs.link.transport.link import TCP_RECONNECT_S, UDP_RCVBUF_BYTES, Link, LinkOpenError
from gcs.link.transport.receive import Address
from swarm_base.udp_reads import BatchReader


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


def _datagrams(buf: bytes, offsets: list[int], ks: list[int], limit: int) -> list[bytes]:
    """Packets ``ks`` of ``buf`` (in order) as datagrams: one each when ``limit`` is 0, else
    joined up to ``limit`` bytes (a longer packet alone), as ``coalesce`` joins them."""
    if limit <= 0:
        return [buf[offsets[k] : offsets[k + 1]] for k in ks]
    if ks and ks[-1] - ks[0] == len(ks) - 1:  # one contiguous run (one address): cut it
        cuts: list[bytes] = []
        start = offsets[ks[0]]
        for k in ks[1:]:
            if offsets[k + 1] - start > limit:
                cuts.append(buf[start : offsets[k]])
                start = offsets[k]
        cuts.append(buf[start : offsets[ks[-1] + 1]])
        return cuts
    out: list[bytes] = []
    runs: list[list[int]] = []  # contiguous [start, end) runs of buf in the datagram being built
    size = 0
    for k in ks:
        a, b = offsets[k], offsets[k + 1]
        if runs and size + b - a > limit:
            out.append(b"".join(buf[x:y] for x, y in runs))
            runs, size = [], 0
        if runs and runs[-1][1] == a:
            runs[-1][1] = b
        else:
            runs.append([a, b])
        size += b - a
    if runs:
        out.append(b"".join(buf[x:y] for x, y in runs))
    return out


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
        self._reader: BatchReader | None = None
        self.remote: Address | None = (
            (endpoint.host, endpoint.port) if endpoint.kind == "udpout" else None
        )
        self.coalesce_bytes = endpoint.coalesce_bytes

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
        await asyncio.sleep(0)  # the transport registers its reader on the next iteration
        self._read_in_batches(loop, sock)

    def _read_in_batches(self, loop: asyncio.AbstractEventLoop, sock: socket.socket) -> None:
        def error() -> None:
            self.stats.tx_errors += 1

        def wakeup() -> None:
            self.stats.rx_wakeups += 1

        reader = BatchReader(
            loop,
            sock,
            self.feed_datagrams,
            error,
            wakeup,
            stamped=True,
            rcvbuf_bytes=self.stats.rcvbuf_bytes,
        )
        if reader.install():
            self._reader = reader

    def pace_reads(self, hold_s: float) -> bool:
        reader = self._reader
        if reader is None:
            return False
        if hold_s > 0 and (self.signed or self.on_telemetry is None):
            return False  # its messages are dated when parsed: they must be read when they come
        return reader.pace(hold_s)

    def read_pending(self) -> int:
        reader = self._reader
        return 0 if reader is None else reader.read_now()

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

    def _write_encoded(self, buf: bytes, offsets: list[int], sysids: list[int]) -> None:
        """Packets back to back in ``buf``: grouped per address in order; coalesced, each
        address's packets leave in datagrams of up to ``coalesce_bytes``, adjacent ones as one
        slice of ``buf`` (what ``coalesce`` makes of them, without a bytes object per packet)."""
        tr = self._transport
        if tr is None or self.closed:
            self.stats.tx_dropped += len(sysids)
            return
        per_addr: dict[Address, list[int]] = {}
        addrs = [self.remote] * len(sysids) if self.remote else list(map(self.peers.get, sysids))
        if addrs and addrs[0] is not None and addrs.count(addrs[0]) == len(addrs):
            per_addr[addrs[0]] = list(range(len(sysids)))  # one router / shared link: one run
        else:
            for k, addr in enumerate(addrs):
                if addr is None:
                    self.stats.tx_dropped += 1
                    continue
                per_addr.setdefault(addr, []).append(k)
        limit = self.coalesce_bytes
        for addr, ks in per_addr.items():
            for datagram in _datagrams(buf, offsets, ks, limit):
                try:
                    tr.sendto(datagram, addr)
                except OSError:
                    self.stats.tx_errors += 1

    async def close(self) -> None:
        await super().close()
        if self._reader is not None:
            self._reader.close()
            self._reader = None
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
