"""One notion of time for the emulator and the GCS, optionally running faster than real time.

Simulated seconds advance ``speedup`` times faster than the wall clock. The in-process demo
hands the same ``SimClock`` to the emulator and to the ground station so both agree on time.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

#: ``sleep_until`` sleeps this much longer (wall seconds), so the clock has passed its target
#: when the sleeper wakes: scaled time rounds, and a wake-up a hair short of a deadline would
#: ask for a sleep below the resolution of the loop's clock (on a virtual-time loop, where
#: time only moves when everything waits, such a sleep never ends).
OVERSHOOT_S = 1e-6


class SimClock:
    """Simulated time = speedup x (wall time since start), starting at ``t0`` seconds."""

    def __init__(
        self,
        speedup: float = 1.0,
        t0: float = 0.0,
        time_source: Callable[[], float] = time.monotonic,
    ) -> None:
        """``time_source`` is the clock that ``sleep`` waits on: the event loop's ``loop.time``
        (``time.monotonic`` on a standard loop, virtual time on a ``VirtualTimeLoop``)."""
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._t0 = float(t0)
        self._source = time_source
        self._wall0 = time_source()
        #: it runs on the wall clock (``time.monotonic``), not on a virtual-time loop's
        self.follows_wall_clock = time_source is time.monotonic

    def now(self) -> float:
        """Simulated seconds since the clock started (plus t0)."""
        return self._t0 + (self._source() - self._wall0) * self.speedup

    def wall_of(self, sim_seconds: float) -> float:
        """Wall-clock duration of a simulated interval."""
        return sim_seconds / self.speedup

    async def sleep(self, sim_seconds: float) -> None:
        """Sleep for a simulated interval."""
        await asyncio.sleep(max(0.0, sim_seconds) / self.speedup)

    async def sleep_until(self, sim_time: float) -> None:
        """Sleep until the simulated clock reads ``sim_time`` or later (at once if past)."""
        left = sim_time - self.now()
        if left > 0:
            await asyncio.sleep(left / self.speedup + OVERSHOOT_S)
