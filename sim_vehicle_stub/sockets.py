"""The emulator's sockets: the ``Link`` of ``sim_vehicle_stub.endpoint`` over UDP or TCP.

PX4-style UDP: one socket per vehicle (or one shared by all), sending to a fixed address until a
ground station talks to it from elsewhere, its datagrams read in batches per readiness event.
ArduPilot-style TCP: one server port per vehicle, the first client served, like SITL.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from typing import Any

from sim_vehicle_stub.endpoint import Address, Link, Message
from swarm_base.udp_reads import read_in_batches

#: Receive buffer of each vehicle socket, as the ground station's (the kernel default, 208 kB,
#: dropped loopback setpoints on a shared 100-vehicle link whenever the process stalled).
UDP_RCVBUF_BYTES = 4 * 1024 * 1024


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        # only a valid ground-station packet may move where we send (see UdpLink._note_source)
        self.link.on_bytes(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.link.send_errors += 1  # e.g. ICMP port unreachable while nobody listens yet


class UdpLink(Link):
    """UDP socket bound to ``bind``; sends to ``remote`` until a ground station talks to it
    from elsewhere. Garbage, other vehicles' traffic and (with a key) anything not signed with
    it never move ``remote``, so a fuzzer at the port cannot steal the telemetry."""

    kind = "udp"

    def __init__(
        self, *args: Any, bind: tuple[str, int], remote: tuple[str, int], **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.bind = bind
        self.remote = remote
        self.transport: asyncio.DatagramTransport | None = None
        self.send_errors = 0
        self.datagram_framing = True

    async def open(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.transport, _ = await self.loop.create_datagram_endpoint(
            lambda: _UdpProtocol(self), local_addr=self.bind
        )
        sock = self.transport.get_extra_info("socket")
        if sock is not None:  # a shared link takes a tick's setpoints for 100 vehicles at once
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            await asyncio.sleep(0)  # the transport registers its reader on the next iteration
            real = sock if isinstance(sock, socket.socket) else getattr(sock, "_sock", None)
            if real is not None:
                read_in_batches(
                    self.loop, real, self._on_datagrams, self._receive_error, self._wakeup
                )

    def _on_datagrams(self, datagrams: list[tuple[bytes, Address]]) -> None:
        for data, addr in datagrams:
            self.on_bytes(data, addr)

    def _wakeup(self) -> None:
        self.counters.rx_wakeups += 1

    def _receive_error(self) -> None:
        self.send_errors += 1  # e.g. ICMP port unreachable while nobody listens yet

    def _source_known(self, addr: Address | None) -> bool:
        return addr is None or addr == self.remote

    def _note_source(self, msg: Message, addr: Address) -> None:
        if addr == self.remote:
            return
        if not self.from_ground_station(msg):
            self.counters.rx_untrusted_source += 1
            return
        self.remote = addr  # answer the ground station where it talks from
        self.counters.remote_moves += 1

    def _write(self, data: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            return
        try:
            self.transport.sendto(data, self.remote)
        except OSError:
            self.send_errors += 1
            return
        self.counters.tx_packets += 1
        self.counters.tx_bytes += len(data)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    @property
    def address(self) -> tuple[str, int]:
        if self.transport is None:
            return self.bind
        return self.transport.get_extra_info("sockname")[:2]


class TcpLink(Link):
    """TCP server on one port; the first client is served, later ones get nothing (like SITL)."""

    kind = "tcp"

    def __init__(self, *args: Any, bind: tuple[str, int], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.bind = bind
        self.server: asyncio.base_events.Server | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.clients_refused = 0
        self._tasks: set[asyncio.Task[None]] = set()

    async def open(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.server = await asyncio.start_server(self._on_client, self.bind[0], self.bind[1])

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        served = self.writer is None
        if served:
            self.writer = writer
        else:
            self.clients_refused += 1
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                if served:
                    self.on_bytes(data)
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            if served:
                self.writer = None
                self._reset_parser()
            writer.close()

    def _write(self, data: bytes) -> None:
        w = self.writer
        if w is None or w.is_closing():
            return
        if w.transport.get_write_buffer_size() > 1_000_000:
            self.counters.tx_dropped_fault += 1  # peer not reading; drop rather than grow
            return
        w.write(data)
        self.counters.tx_packets += 1
        self.counters.tx_bytes += len(data)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        if self.server is not None:
            self.server.close()

    async def aclose(self) -> None:
        self.close()
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)

    @property
    def address(self) -> tuple[str, int]:
        if self.server is None or not self.server.sockets:
            return self.bind
        return self.server.sockets[0].getsockname()[:2]
