"""An asyncio event loop whose clock only moves when every task waits: runs that do not depend
on how busy the machine is.

With the wall clock, a run of the emulator and the ground station in one process (``gcs demo``)
changes with CPU load: a late wake-up makes the emulator integrate a longer stretch before the
ground station sees the telemetry, commands land later in simulated time, and a busy machine
flies a different swarm. Here ``loop.time()`` is virtual: when no callback is ready and no
socket has data, the loop jumps to its next timer instead of sleeping through wall time that
the CPU may or may not give back. Everything in the process (emulator physics and telemetry,
the control loop, link timeouts) then sees the same time sequence on an idle or a loaded
machine. Datagrams and TCP data on loopback are in the receiver's socket buffer when the
sender's call returns, so "no socket has data" is known exactly by polling without waiting.

The loop is paced: virtual time never runs ahead of the wall clock since the loop started (it
waits for the wall clock when it is early), so a run takes as long as before on an idle machine
and longer, with the same result, on a loaded one. A ``SimClock`` reads it through
``time_source=loop.time``; its speedup then scales virtual seconds as before.
"""

from __future__ import annotations

import asyncio
import selectors
import time
from collections.abc import Callable, Mapping
from typing import Any


class _VirtualSelector(selectors.BaseSelector):
    """Wraps the real selector; a select with nothing ready advances virtual time instead of
    blocking (after waiting, in wall time, until the wall clock has caught up)."""

    def __init__(self, wall: Callable[[], float] = time.monotonic) -> None:
        self._real = selectors.DefaultSelector()
        self._wall = wall
        self._wall0 = wall()
        self.now = 0.0  # virtual seconds since the loop was made

    def _wall_elapsed(self) -> float:
        return self._wall() - self._wall0

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.modify(fileobj, events, data)

    def get_map(self) -> Mapping[Any, selectors.SelectorKey]:
        return self._real.get_map()

    def close(self) -> None:
        self._real.close()

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = self._real.select(0)
        if ready or (timeout is not None and timeout <= 0):
            return ready
        if timeout is None:  # no timer at all: only outside events (a signal, a thread) remain
            ready = self._real.select(None)
            self.now = max(self.now, self._wall_elapsed())
            return ready
        target = self.now + timeout
        early = target - self._wall_elapsed()
        if early > 0:  # pace: do not run ahead of the wall clock
            ready = self._real.select(early)
            if ready:  # an outside event during the wait: it happens now
                self.now = min(target, max(self.now, self._wall_elapsed()))
                return ready
        self.now = target
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop on virtual time (see the module docstring)."""

    def __init__(self) -> None:
        self._vselector = _VirtualSelector()
        super().__init__(self._vselector)

    def time(self) -> float:
        return self._vselector.now


def new_virtual_time_loop() -> VirtualTimeLoop:
    """Loop factory for ``asyncio.Runner(loop_factory=...)``."""
    return VirtualTimeLoop()
