"""Read every datagram waiting on a UDP socket each time it is ready, not one per loop turn.

Why: asyncio's datagram transport reads one datagram per event-loop iteration; at hundreds of
vehicles a datagram's trip through the loop (select, callback, bookkeeping) cost more than
decoding it. This swaps the transport's reader for one that drains up to ``READ_BATCH``
datagrams per readiness event; the transport still sends, and its ``close()`` still removes
the reader. Used by the ground station's UDP links and the emulator's.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable

#: Datagrams read per readiness event at most, so one flooded socket cannot starve the loop.
READ_BATCH = 256


def read_in_batches(
    loop: asyncio.AbstractEventLoop,
    sock: socket.socket,
    on_datagrams: Callable[[list[tuple[bytes, tuple[str, int]]]], None],
    on_error: Callable[[], None],
    on_wakeup: Callable[[], None] | None = None,
) -> bool:
    """Serve ``sock``'s readiness events with a batch reader that hands ``on_datagrams`` the
    list of (data, address) read; False where the loop has no selector hooks (Windows'
    proactor, uvloop), which keep the transport's own reader.

    The public ``add_reader``/``remove_reader`` refuse a descriptor a transport owns
    (RuntimeError), so the selector loop's own hooks are used."""
    fd = sock.fileno()

    recvfrom = sock.recvfrom

    def drain() -> None:
        if on_wakeup is not None:
            on_wakeup()
        got: list[tuple[bytes, tuple[str, int]]] = []
        for _ in range(READ_BATCH):
            try:
                got.append(recvfrom(65536))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable for an earlier send
                on_error()
        if got:
            on_datagrams(got)

    remove = getattr(loop, "_remove_reader", None)
    add = getattr(loop, "_add_reader", None)
    if remove is None or add is None:
        return False
    try:
        remove(fd)
        add(fd, drain)
    except (NotImplementedError, RuntimeError):
        return False
    return True


__all__ = ["READ_BATCH", "read_in_batches"]
