"""How a swarm flight ends, on every exit path: hold, land, wait for the disarm, restore.

Also the in-flight hand-overs that end a vehicle's part: an empty battery lands it, a mode the
ground station did not set (a pilot, the autopilot's own failsafe) makes it uncommanded."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import Status
from gcs.link.protocol.params import ParamWrite
from gcs.link.session.autopilots import profile
from gcs.link.session.registry import Vehicle
from gcs.swarm.flight_stages import EndCause
from gcs.swarm.options import (
    FlightError,
)
from gcs.swarm.states import Event, Phase

#: How far back (sim seconds) a vehicle's warnings are quoted when it leaves our mode: a
#: failsafe says why a moment before it switches (PX4: "Failsafe activated")
SAID_BEFORE_MODE_CHANGE_S = 5.0


class Ending:
    """The ending part of ``SwarmFlight`` (a mixin: it works on the flight's state)."""

    async def _restore_failsafes(self) -> None:
        """Put back the failsafe parameters changed at bring-up (vehicles still in touch)."""
        jobs = []
        for i, saved in self._failsafe_saved.items():
            if saved and self.phase[i] is not Phase.LOST:
                key = self._key(i)
                write = ParamWrite(
                    saved,
                    key[1],
                    timeout_s=self.options.command_timeout_wall_s,
                    bytewise=self._profile(i).bytewise_params,
                )
                jobs.append((i, write, self.station.run_machine(key, write)))
        await asyncio.gather(*(job for _, _, job in jobs), return_exceptions=True)
        self.failsafe_ledger.restored_many(
            (
                str(self._flavour(i)),
                self.specs[i].sysid,
                [name for name in self._failsafe_saved[i] if name not in write.missing],
            )
            for i, write, _ in jobs
        )
        for i, write, _ in jobs:
            if write.missing:
                self.note(
                    f"vehicle {self.specs[i].sysid}: could not restore "
                    f"{', '.join(write.missing)}; it still lands on ground-station loss"
                )

    # ------------------------------------------------------------------ mode commands
    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _mode_sequence(self, i: int, what: str, steps: Sequence[Any]) -> bool:
        started = self.clock.now()
        try:
            await self._run_sequence(i, steps)
            return True
        except FlightError as exc:
            key = self.keys[i]
            veh = self.registry.by_key.get(key) if key is not None else None
            why = ""
            if veh is not None:  # the autopilot's reason, and what it does instead
                why = veh.said_since(started)
                if profile(veh.flavour).landing_by_itself(veh.mode):
                    why += f"; it is landing by itself ({veh.mode}), which is waited for"
            self.note(f"{what} FAILED for vehicle {self.specs[i].sysid}: {exc}{why}")
            return False

    async def _hold(self, i: int) -> bool:
        return await self._mode_sequence(i, "HOLD", self._profile(i).hold())

    async def _land(self, i: int) -> bool:
        return await self._mode_sequence(i, "LAND", self._profile(i).land())

    async def _rtl(self, i: int) -> bool:
        return await self._mode_sequence(i, "RTL", self._profile(i).rtl())

    # ------------------------------------------------------------------ stop
    async def _finish(self) -> None:
        """Let pending land/hold commands complete; on a stop or timeout hold, then land."""
        self.station.pace_reads(0.0)  # answers to the ending's commands are read as they come
        if self.stages.started:
            self._flight_wall_s = time.monotonic() - self._flight_wall0
            self._flight_cpu_s = time.process_time() - self._flight_cpu0
            self._flight_ticks = len(self._tick_ms) - self._flight_tick0
            self._flight_late = self.late_ticks - self._flight_late0
        stop = self.stages.stop_requested or self.stages.cause is not EndCause.COMPLETED
        snap = self.registry.snapshot(self.clock.now())
        armed = snap.armed[self.rows]
        if stop:
            land = self.stages.aborted or self.options.on_stop == "land"
            targets = [
                i
                for i in range(self.n)
                if self.keys[i] is not None
                and self.phase[i] not in (Phase.LANDING, Phase.LANDED, Phase.LOST)
                and (bool(armed[i]) or i in self._armed_by_us)
                and not self._landing_by_itself(i)
            ]
        else:
            # the end: one still up outside our mode (taken by a pilot, or never taken back)
            # is not left flying on either
            land = True
            targets = [
                i
                for i in self.state.where(Phase.UNCOMMANDED, Phase.REACQUIRING)
                if armed[i] and not self._landing_by_itself(i)
            ]
        if targets:
            self.note(
                f"stopping: vehicle(s) {', '.join(str(self.specs[i].sysid) for i in targets)}"
                " told to hold" + (", then land" if land else "")
            )
        for i in targets:
            self.state.fire(i, Event.HOLD)  # out of the law from here
        # the tick loop streams zero velocity to these while the mode changes go out
        self._stopping = targets
        await asyncio.gather(*(self._hold(i) for i in targets), return_exceptions=True)
        if land and targets:
            await self.clock.sleep(self.options.hold_before_land_s)
            await asyncio.gather(*(self._land(i) for i in targets), return_exceptions=True)
            for i in targets:
                self.state.fire(i, Event.LAND)
        if self._background:
            await asyncio.wait(list(self._background), timeout=self.clock.wall_of(10.0) + 5.0)
        await self._wait_disarmed()
        await self._restore_failsafes()
        self._record_end_states()

    def _land_empty_batteries(self, battery: NDArray[np.float64]) -> None:
        """A drone about to run out of energy lands where it is and becomes an obstacle: its
        mission is lost either way, falling out of the sky is worse."""
        floor = self.options.battery_land_pct
        if floor <= 0:
            return
        empty = np.isfinite(battery) & (battery <= floor) & (self.status == Status.ACTIVE)
        for i in np.flatnonzero(empty):
            self.state.fire(i, Event.LAND)
            self.note(
                f"LOW BATTERY: vehicle {self.specs[i].sysid} at {battery[i]:.0f} % "
                f"(<= {floor:g} %); landing it where it is, an obstacle from now on"
            )
            self._spawn(self._land(i))

    def _mode_changed_since_ours(self, *phases: Phase) -> NDArray[np.intp]:
        """The vehicles in ``phases`` whose confirmed mode changed since they were last found
        in our mode (``_mode_seen``; all of them before that): the only ones whose mode needs
        a look this tick, so a swarm that keeps its modes costs one array comparison."""
        idx = self.state.among(*phases)
        return idx[self.registry.mode_changes(self.rows[idx]) != self._mode_seen[idx]]

    def _check_modes(self) -> None:
        """A flown vehicle seen in another mode than ours (a pilot took it, or its own
        failsafe) is no longer commanded: an obstacle, said once; back in our mode it is
        flown again. Modes are debounced by the registry, so one odd packet changes nothing."""
        # flown vehicles whose mode changed since they were last found in ours, and all the
        # uncommanded ones (their armed state matters too)
        stale = self._mode_changed_since_ours(Phase.FLYING).tolist()
        for i in stale + self.state.where(Phase.UNCOMMANDED):
            veh = self.registry.vehicles[self.rows[i]]
            ours = profile(veh.flavour).control_mode
            if ours is None or not veh.mode:
                continue
            if self.phase[i] is Phase.FLYING and veh.mode == ours:
                self._mode_seen[i] = self.registry.mode_changes([self.rows[i]])[0]
                continue
            sysid = self.specs[i].sysid
            if self.phase[i] is Phase.FLYING and veh.mode != ours:
                self.state.fire(i, Event.MODE_LEFT)
                self.note(
                    f"vehicle {sysid} left {ours} (now {veh.mode}: its pilot or its own "
                    f"failsafe{self._said_lately(veh)}); no longer commanded, avoided as an "
                    "obstacle"
                )
            elif (
                self.phase[i] is Phase.UNCOMMANDED and veh.mode == ours and self.registry.armed(veh)
            ):
                self.state.fire(i, Event.REACQUIRED)
                self.note(f"vehicle {sysid} is back in {ours}; flying it again")

    def _said_lately(self, veh: Vehicle) -> str:
        """The vehicle's own warnings of the last moments, quoted ("" when none)."""
        return veh.said_since(self.clock.now() - SAID_BEFORE_MODE_CHANGE_S)

    def _landing_by_itself(self, i: int) -> bool:
        """An uncommanded vehicle already landing or returning on its own is left to it."""
        key = self.keys[i]
        veh = self.registry.by_key.get(key) if key is not None else None
        if self.phase[i] is not Phase.UNCOMMANDED or veh is None:
            return False
        return profile(veh.flavour).landing_by_itself(veh.mode)

    def _mark_touchdowns(self, armed: NDArray[np.bool_]) -> None:
        """A landing vehicle is LANDED once its autopilot disarmed it (landed and idle)."""
        for i in np.flatnonzero(~armed):
            # (a flying one is named by the caller; a waiting one was never armed)
            if self.phase[i] not in (Phase.FLYING, Phase.WAITING):
                self.state.fire(int(i), Event.DISARMED)

    async def _wait_disarmed(self) -> None:
        """Bounded wait until every vehicle told to land, and every one landing or returning
        on its own (its failsafe took it), has disarmed (autopilots disarm a few seconds
        after touchdown): the ground station stays in touch until they are down, and the end
        states say where they ended, not where they were on the way. Whoever does not
        disarm in time is named."""
        deadline = self.clock.now() + self.options.disarm_wait_s
        while True:
            snap = self.registry.snapshot(self.clock.now())
            armed = snap.armed[self.rows]
            self._mark_touchdowns(armed)
            waiting = [
                i
                for i in range(self.n)
                if self.phase[i] is Phase.LANDING or (armed[i] and self._landing_by_itself(i))
            ]
            if not waiting:
                return
            if self.clock.now() > deadline:
                self.note(
                    f"vehicle(s) {', '.join(str(self.specs[i].sysid) for i in waiting)} still "
                    f"armed {self.options.disarm_wait_s:g} s into the wait for their landing"
                )
                return
            await self.clock.sleep(0.2)

    def _record_end_states(self) -> None:
        """Each vehicle's mode, armed state and position as the flight leaves it."""
        snap = self.registry.snapshot(self.clock.now())
        self.end_states = []
        for i, spec in enumerate(self.specs):
            key = self.keys[i]
            veh = self.registry.by_key.get(key) if key is not None else None
            row = self.rows[i]
            p = snap.p[row] if veh is not None else np.full(3, np.nan)
            state = {
                "sysid": int(spec.sysid),
                "mode": veh.mode if veh is not None else None,
                "armed": bool(snap.armed[row]) if veh is not None else None,
                "position_m": [round(float(x), 3) for x in p] if np.isfinite(p).all() else None,
                "phase": self.phase[i].value,
                "lost": bool(self.status[i] == Status.LOST),
            }
            self.end_states.append(state)
            where = state["position_m"] if state["position_m"] is not None else "unknown"
            self._say(
                f"end: vehicle {spec.sysid} {state['phase']}, mode {state['mode']}, "
                f"{'ARMED' if state['armed'] else 'disarmed'}, at {where}"
            )
