"""The emulator's vehicle loop: one asyncio task steps the shared ``World`` at the physics rate,
ticks every autopilot at its own rate, and packs the telemetry due at each simulated instant.

The loop wakes once per physics step of simulated time, but never more often than its wall
floor; above that it runs several physics steps per wake-up, and what the vehicles say during
one wake-up leaves as one batch each. A loop that falls behind gives up what it cannot
simulate (``MAX_CATCHUP_STEPS``) and, only when overloaded wake after wake, thins telemetry.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from sim_vehicle_stub.autopilot import Autopilot
from sim_vehicle_stub.emulator_io import COMPID, EmulatorIO
from sim_vehicle_stub.endpoint import Link
from sim_vehicle_stub.fast_telemetry import (
    GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED,
    global_position_int_fields,
    local_position_ned_fields,
    pack_rows,
)
from sim_vehicle_stub.telemetry import BUILDERS, HEARTBEAT, STREAMABLE, TelemetryScheduler
from sim_vehicle_stub.world import World

log = logging.getLogger("sim_vehicle_stub")
HEARTBEAT_COLUMN = STREAMABLE.index(HEARTBEAT)
#: the columns packed in numpy for all due vehicles at once (sim_vehicle_stub.fast_telemetry),
#: when at least FAST_MIN_ROWS of them fall due in one step (a small fleet packs one by one)
FAST_MIN_ROWS = 24
FAST_COLUMNS = (
    STREAMABLE.index(GLOBAL_POSITION_INT.msgid),
    STREAMABLE.index(LOCAL_POSITION_NED.msgid),
)
# An overloaded loop simulates at most this many steps in one wake-up, then gives up time.
MAX_CATCHUP_STEPS = 50
# A wake-up with more than this many times its usual steps is late; telemetry is thinned only
# when this many late wake-ups come in a row (a sustained overload), so a one-off stall (a GC
# pause, the scheduler) is caught up in full and no telemetry is lost to it.
OVERLOAD_FACTOR = 4
OVERLOAD_STREAK = 2


@dataclass
class EmulatorStats:
    """Loop performance figures (for the benchmark)."""

    physics_steps: int = 0
    autopilot_ticks: int = 0
    telemetry_messages: int = 0
    loop_iterations: int = 0
    skipped_sim_s: float = 0.0
    thinned_wakeups: int = 0  # overloaded wake-ups that built telemetry once, not every step
    #: SET_POSITION_TARGET_LOCAL_NED that reached a vehicle (after the sysid/compid checks):
    #: what a ground station's setpoint stream delivered, to set against what it sent
    setpoints_received: int = 0
    started_sim_s: float = 0.0
    started_wall_s: float = 0.0
    started_cpu_s: float = 0.0
    per_message: dict[str, int] = field(default_factory=dict)


class EmulatorLoop(EmulatorIO):
    """The main loop of ``Emulator`` (which builds the world, autopilots and links first)."""

    world: World | None
    telemetry: TelemetryScheduler | None
    autopilots: list[Autopilot]
    links: list[Link]
    physics_dt: float
    min_loop_wall_s: float
    autopilot_every: int
    coalesce: bool
    _running: bool
    _sysids: np.ndarray

    def loop_sim_period_s(self) -> float:
        """Simulated seconds between two wake-ups of the main loop at this clock's speedup."""
        return max(self.physics_dt, self.min_loop_wall_s * self.clock.speedup)

    async def _run(self) -> None:
        assert self.world is not None and self.telemetry is not None
        world = self.world
        clock = self.clock
        dt = self.physics_dt
        steps_per_wake = math.ceil(self.loop_sim_period_s() / dt - 1e-9)
        max_steps = max(MAX_CATCHUP_STEPS, 5 * steps_per_wake)
        steps_done = 0
        late_streak = 0
        while self._running:
            now = clock.now()
            steps = int((now - world.time_s) / dt + 1e-9)
            if steps > max_steps:
                skipped = (steps - max_steps) * dt
                world.time_s += skipped  # overloaded: give up the time we cannot simulate
                self.stats.skipped_sim_s += skipped
                steps = max_steps
            # overloaded (far behind, wake after wake): physics still runs every step, but
            # telemetry is built once for the whole wake-up (what fell due twice is dropped),
            # which sheds the load
            late_streak = late_streak + 1 if steps > OVERLOAD_FACTOR * steps_per_wake else 0
            thin = late_streak >= OVERLOAD_STREAK
            if thin:
                self._note_overload(steps)
            # what the vehicles say during this wake-up's steps, packed in order, one batch each
            outbox: dict[int, list[bytes]] = defaultdict(list)
            for k in range(steps):
                world.step(dt)
                steps_done += 1
                if steps_done % self.autopilot_every == 0:
                    self._tick_autopilots(world.time_s, outbox)
                if not thin or k == steps - 1:
                    self._collect_telemetry(world.time_s, outbox)
            if self.coalesce:
                for link in self.links:
                    link.begin_batch()
            for i, packets in outbox.items():
                self._send_packed(self.autopilots[i], packets)
            if self.coalesce:
                for link in self.links:
                    link.flush_batch()
            self.stats.physics_steps = steps_done
            self.stats.loop_iterations += 1
            # wake when the next physics step is due, but not sooner than the wall floor
            wait_s = (world.time_s + dt - clock.now()) / clock.speedup
            await asyncio.sleep(max(self.min_loop_wall_s, wait_s))

    def _note_overload(self, steps: int) -> None:
        self.stats.thinned_wakeups += 1
        if self.stats.thinned_wakeups == 1:
            log.warning(
                "the loop fell %d physics steps behind (CPU overloaded at speedup %g):"
                " telemetry is thinned below the asked rates while it catches up",
                steps,
                self.clock.speedup,
            )

    def _tick_autopilots(self, now: float, outbox: dict[int, list[bytes]]) -> None:
        self.stats.autopilot_ticks += 1
        for ap in self.autopilots:
            out = ap.tick(now)
            if out:
                outbox[ap.index].extend(self._pack(ap.index, out))

    def _collect_telemetry(self, now: float, batches: dict[int, list[bytes]]) -> None:
        """Pack the messages due at simulated time ``now`` into each vehicle's batch. Position
        messages take a numbered empty slot here and are packed together after the loop."""
        assert self.telemetry is not None
        rows, cols = self.telemetry.due(now)
        if rows.size == 0:
            return
        silent = self.faults.silent_sysids
        built = 0
        # per fast column: vehicle indices, sequence numbers, and where each packet goes
        fast: dict[int, tuple[list[int], list[int], list[tuple[list[bytes], int]]]] = {}
        # numpy's fixed cost per call beats pymavlink only from a few dozen rows on
        use_fast = int(np.isin(cols, FAST_COLUMNS).sum()) >= FAST_MIN_ROWS
        for i, k in zip(rows.tolist(), cols.tolist(), strict=True):
            ap = self.autopilots[i]
            if silent and ap.sysid in silent:
                continue
            if k != HEARTBEAT_COLUMN and not ap.initialised:
                continue  # still booting: ArduPilot sends only HEARTBEAT (MAV_STATE_BOOT)
            if use_fast and k in FAST_COLUMNS and self._packs_fast(ap, k):
                idx, seqs, slots = fast.setdefault(k, ([], [], []))
                mav = self.encoders[i].mav
                idx.append(i)
                seqs.append(mav.seq)
                mav.seq = (mav.seq + 1) % 256
                slots.append((batches[i], len(batches[i])))
                batches[i].append(b"")
                built += 1
                continue
            msg = BUILDERS[STREAMABLE[k]](ap, now)
            if msg is None:
                continue
            msgs = msg if isinstance(msg, list) else [msg]
            batches[i].extend(self._pack(i, msgs))
            built += len(msgs)
        for k, (idx, seqs, slots) in fast.items():
            for (batch, at), packet in zip(slots, self._pack_fast(k, idx, seqs, now), strict=True):
                batch[at] = packet
        self.stats.telemetry_messages += built

    def _packs_fast(self, ap: Autopilot, column: int) -> bool:
        """Whether this row can be packed in numpy: unsigned, and the message carries a
        position (ArduPilot's GLOBAL_POSITION_INT before its fix and LOCAL_POSITION_NED before
        its EKF uses GPS are the per-message builders' cases)."""
        if self.encoders[ap.index].mav.signing.sign_outgoing:
            return False
        if column == FAST_COLUMNS[0]:
            return ap.has_gps_fix
        return ap.flavour != "ardupilot" or ap.ready

    def _pack_fast(self, column: int, idx: list[int], seqs: list[int], now: float) -> list[bytes]:
        assert self.world is not None
        rows = np.array(idx, dtype=np.intp)
        boot_s = np.array([self.autopilots[i].boot_s for i in idx])
        sysids = self._sysids[rows]
        if column == FAST_COLUMNS[0]:
            fields = global_position_int_fields(self.world, rows, boot_s, now, self.flavour)
            return pack_rows(GLOBAL_POSITION_INT, fields, sysids, np.array(seqs), COMPID)
        fields = local_position_ned_fields(self.world, rows, boot_s, now)
        return pack_rows(LOCAL_POSITION_NED, fields, sysids, np.array(seqs), COMPID)
