"""Read every datagram waiting on a UDP socket each time it is ready, not one per loop turn;
and, while a flight asks for it, only as often as its control loop needs.

Why: asyncio's datagram transport reads one datagram per event-loop iteration; at hundreds of
vehicles a datagram's trip through the loop (select, callback, bookkeeping) cost more than
decoding it. ``BatchReader`` swaps the transport's reader for one that drains up to
``READ_BATCH`` datagrams per readiness event; the transport still sends, and its ``close()``
still removes the reader. Used by the ground station's UDP links and the emulator's.

A read has a fixed cost (the numpy steps of a ``FrameBatch``, the registry's update) that an
idle socket's reader pays ~100 times a second per link. With ``hold_s`` set (a flight sets it
to its tick period and reads at the start of each tick, ``read_now``) the reader rests between
reads, so a 250-vehicle link is read ~20 times a second in bigger batches. It rests only
while the socket's buffer cannot fill (at the arrival rate measured, a quarter of the
buffer and of ``READ_BATCH``), and only where each datagram carries the kernel's arrival
time (``stamped``: Linux's SO_TIMESTAMPNS), so that a position that waited in the buffer is
dated when it arrived, not when it was read.
"""

from __future__ import annotations

import asyncio
import socket
import struct
import sys
import time
from collections.abc import Callable

#: Datagrams read per readiness event at most, so one flooded socket cannot starve the loop.
READ_BATCH = 256
#: Linux's SO_TIMESTAMPNS (the socket module does not name it): each datagram's arrival time
SO_TIMESTAMPNS: int | None = getattr(
    socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None
)
#: kernel bookkeeping per queued datagram counted against the receive buffer (an estimate on
#: the high side: loopback's is ~700-900 bytes), for the rest limit
DATAGRAM_OVERHEAD_BYTES = 1024
#: a rest shorter than this is not worth the timer
MIN_REST_S = 0.002
#: how much of the last arrival-rate estimate a read keeps, if it measured less
RATE_MEMORY = 0.5

_TIMESPEC = struct.Struct("@qq")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0

Datagrams = list[tuple[bytes, tuple[str, int]]]
#: (datagrams, wall seconds each waited in the socket before this read, or None: not stamped);
#: what it returns is not used
DatagramHandler = Callable[[Datagrams, list[float] | None], object]


class BatchReader:
    """The batch reader of one socket (see the module doc). ``install`` puts it in place of
    the transport's reader; ``close`` before the socket closes stops a pending re-arm."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        sock: socket.socket,
        on_datagrams: DatagramHandler,
        on_error: Callable[[], None],
        on_wakeup: Callable[[], None] | None = None,
        *,
        stamped: bool = False,
        rcvbuf_bytes: int = 0,
    ) -> None:
        self._loop = loop
        self._sock = sock
        self._fd = sock.fileno()
        self._on_datagrams = on_datagrams
        self._on_error = on_error
        self._on_wakeup = on_wakeup
        self.stamped = stamped and self._enable_stamps(sock)
        self._rcvbuf = rcvbuf_bytes
        #: wall seconds the reader rests after each read (0: it reads whenever data comes)
        self.hold_s = 0.0
        self._last_read = time.monotonic()
        self._rest: asyncio.TimerHandle | None = None
        self._per_s = 0.0  # datagrams and queued bytes a second, as last measured
        self._bytes_per_s = 0.0
        self._armed = False
        self.closed = False

    @staticmethod
    def stamps_arrivals() -> bool:
        """Whether this platform dates datagrams (so that a reader may pace)."""
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            return BatchReader._enable_stamps(probe)
        finally:
            probe.close()

    @staticmethod
    def _enable_stamps(sock: socket.socket) -> bool:
        if SO_TIMESTAMPNS is None or not _ANCILLARY:
            return False
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            return False
        return True

    def install(self) -> bool:
        """Serve the socket's readiness events; False where the loop has no selector hooks
        (Windows' proactor, uvloop), which keep the transport's own reader.

        The public ``add_reader``/``remove_reader`` refuse a descriptor a transport owns
        (RuntimeError), so the selector loop's own hooks are used."""
        remove = getattr(self._loop, "_remove_reader", None)
        add = getattr(self._loop, "_add_reader", None)
        if remove is None or add is None:
            return False
        try:
            remove(self._fd)
            add(self._fd, self._on_ready)
        except (NotImplementedError, RuntimeError):
            return False
        self._armed = True
        return True

    def close(self) -> None:
        self.closed = True
        if self._rest is not None:
            self._rest.cancel()
            self._rest = None

    def pace(self, hold_s: float) -> bool:
        """Rest up to ``hold_s`` wall seconds after each read (0: read as data comes); False,
        and no pacing, where datagrams carry no arrival time."""
        if hold_s > 0 and not self.stamped:
            return False
        self.hold_s = max(0.0, hold_s)
        if self.hold_s == 0:
            self._rearm()
        return True

    def read_now(self) -> int:
        """Read what is waiting now (a tick about to use it); returns the datagrams read."""
        if self.closed or self._sock.fileno() < 0:
            return 0
        return self._read()

    # ------------------------------------------------------------------ internals
    def _on_ready(self) -> None:
        if self._on_wakeup is not None:
            self._on_wakeup()
        self._read()

    def _read(self) -> int:
        got: Datagrams = []
        size = 0
        stamps: list[float] = []
        dated = self.stamped and self.hold_s > 0  # unpaced, read time is arrival time enough
        if dated:
            recvmsg = self._sock.recvmsg
            unpack = _TIMESPEC.unpack
            for _ in range(READ_BATCH):
                try:
                    data, anc, _flags, addr = recvmsg(65536, _ANCILLARY)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable for an earlier send
                    self._on_error()
                    continue
                got.append((data, addr))
                size += len(data)
                if anc and len(anc[0][2]) >= _TIMESPEC.size:
                    sec, ns = unpack(anc[0][2][: _TIMESPEC.size])
                    stamps.append(sec + ns * 1e-9)
                else:
                    stamps.append(0.0)
        else:
            recvfrom = self._sock.recvfrom
            for _ in range(READ_BATCH):
                try:
                    got.append(recvfrom(65536))
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._on_error()
        now = time.monotonic()
        since, self._last_read = now - self._last_read, now
        if got:
            waited = None
            if dated:  # (on a virtual-time loop, which never paces, wall time must not leak in)
                wall = time.time()
                waited = [wall - t if 0.0 < t < wall else 0.0 for t in stamps]
            self._on_datagrams(got, waited)
        if self.hold_s > 0:
            self._rest_after(len(got), size, since)
        return len(got)

    def _rest_after(self, count: int, size: int, since: float) -> None:
        """Rest after a read, as long as the backlog the arrival rate would leave stays under
        a quarter of the buffer and of ``READ_BATCH``. The rate is the last interval's, or
        ``RATE_MEMORY`` of the one before where that was higher (a quiet read between two
        busy ones must not buy a long rest)."""
        rest = self.hold_s
        if since > 0:  # a busy link stays counted busy for a while after a quiet read
            self._per_s = max(count / since, self._per_s * RATE_MEMORY)
            queued = size + count * DATAGRAM_OVERHEAD_BYTES
            self._bytes_per_s = max(queued / since, self._bytes_per_s * RATE_MEMORY)
        if self._per_s > 0:
            rest = min(rest, READ_BATCH / 4 / self._per_s)
        if self._rcvbuf > 0 and self._bytes_per_s > 0:
            rest = min(rest, self._rcvbuf / 4 / self._bytes_per_s)
        if count >= READ_BATCH or rest < MIN_REST_S:  # more is waiting, or it would fill
            self._rearm()
            return
        if self._armed:
            try:
                self._loop._remove_reader(self._fd)  # type: ignore[attr-defined]
            except (NotImplementedError, RuntimeError, ValueError):
                return
            self._armed = False
        if self._rest is not None:
            self._rest.cancel()
        self._rest = self._loop.call_later(rest, self._rearm)

    def _rearm(self) -> None:
        if self._rest is not None:
            self._rest.cancel()
            self._rest = None
        if self._armed or self.closed or self._sock.fileno() < 0:
            return
        try:
            self._loop._add_reader(self._fd, self._on_ready)  # type: ignore[attr-defined]
        except (NotImplementedError, RuntimeError, ValueError):
            return
        self._armed = True


def read_in_batches(
    loop: asyncio.AbstractEventLoop,
    sock: socket.socket,
    on_datagrams: Callable[[Datagrams], None],
    on_error: Callable[[], None],
    on_wakeup: Callable[[], None] | None = None,
) -> bool:
    """A ``BatchReader`` without arrival times or pacing, handing ``on_datagrams`` the list
    of (data, address) read; False where the loop keeps the transport's own reader."""
    reader = BatchReader(loop, sock, lambda got, _waited: on_datagrams(got), on_error, on_wakeup)
    return reader.install()


__all__ = [
    "READ_BATCH",
    "SO_TIMESTAMPNS",
    "BatchReader",
    "DatagramHandler",
    "Datagrams",
    "read_in_batches",
]
