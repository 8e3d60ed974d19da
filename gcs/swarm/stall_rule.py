"""The control loop's own stalls, and the link-loss rule they feed (pure: no I/O, no clock).

Why: when the ground station itself stalls (a loaded or suspended machine), the vehicles'
packets pile up unread; judging them by that silence would lose every vehicle at once. A
vehicle is judged only on time the loop was listening, and a loop that keeps stalling is told
so in one line per ``STALL_SAY_EVERY_S``, not one per stall.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from gcs.swarm.options import FRESH_AFTER_STALL_S

#: a gap of this many tick periods between two ticks is the loop's own stall
STALL_TICKS = 5
STALL_SAY_EVERY_S = 10.0  # sim seconds between two lines about stalls


class StallRule:
    """When the loop last ran and listened, and what that means for link loss."""

    def __init__(
        self, heartbeat_timeout_s: float, rate_hz: float, note: Callable[[str], None]
    ) -> None:
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.rate_hz = rate_hz
        self.note = note
        # silence is counted only while this loop listens: from the end of its own last stall
        self._listening_since = -math.inf
        self._last_tick_at: float | None = None
        self._stall_said_at = -math.inf
        self._stalls_unsaid = 0

    def note_stall(self, now: float, dt: float) -> None:
        """A gap between two ticks far longer than the period is this loop's own stall (a
        loaded or suspended machine), not the vehicles': what they sent meanwhile may not be
        read yet, so their silence is counted again from here (``link_lost``)."""
        last, self._last_tick_at = self._last_tick_at, now
        if last is None or now - last <= STALL_TICKS * dt:
            return
        self._listening_since = now
        gap = now - last
        if gap <= min(1.0, self.heartbeat_timeout_s):
            return
        self._stalls_unsaid += 1
        if now - self._stall_said_at < STALL_SAY_EVERY_S:
            return  # a machine that keeps stalling gets a line every STALL_SAY_EVERY_S
        more = self._stalls_unsaid - 1
        self._stall_said_at, self._stalls_unsaid = now, 0
        self.note(
            f"the ground station itself stalled for {gap:.1f} s (a loaded or suspended "
            "machine?): no setpoints went out; link loss is judged from what comes in now"
            + (f" ({more} more such stalls since the last line)" if more else "")
        )

    def fresh(self, now: float) -> bool:
        """Whether what the registry holds may be taken as the vehicles' state now: not while
        this loop is stalled or has just been (the first tick after a stall not run yet, or
        less than ``FRESH_AFTER_STALL_S`` since it ran), as the backlog is read oldest first."""
        last = self._last_tick_at
        if last is not None and now - last > STALL_TICKS / self.rate_hz:
            return False
        return now - self._listening_since >= FRESH_AFTER_STALL_S

    def link_lost(
        self, now: float, last_heartbeat: NDArray[np.float64], last_seen: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Heartbeat timeout, confirmed by silence: a lossy link that still delivers telemetry
        (20 Hz) is not lost because three 1 Hz heartbeats in a row were dropped; a vehicle that
        sends telemetry but no heartbeat at all for three timeouts is lost regardless. Only
        time this loop was listening counts (``note_stall``)."""
        t = self.heartbeat_timeout_s
        heard = np.maximum(last_heartbeat, self._listening_since)
        seen = np.maximum(last_seen, self._listening_since)
        no_heartbeat = now - heard > t
        silent = now - seen > min(1.0, t)
        return (no_heartbeat & silent) | (now - heard > 3.0 * t)
