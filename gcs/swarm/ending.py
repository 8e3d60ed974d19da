"""How a swarm flight ends, on every exit path: hold, land, wait for the disarm, restore.

Also the in-flight hand-overs that end a vehicle's part: an empty battery lands it, a mode the
ground station did not set (a pilot, the autopilot's own failsafe) makes it uncommanded."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from gcs.control import Status
from gcs.link.protocol.params import ParamWrite
from gcs.link.session.autopilots import profile
from gcs.swarm.commands import VehicleCommands
from gcs.swarm.context import FlightContext
from gcs.swarm.flight_stages import EndCause
from gcs.swarm.states import Event, Phase


class Ending:
    """The end of a flight on every exit path: hold or land what is up, wait, restore."""

    def __init__(self, ctx: FlightContext, commands: VehicleCommands) -> None:
        self.ctx = ctx
        self.commands = commands

    async def _restore_failsafes(self) -> None:
        """Put back the failsafe parameters changed at bring-up (vehicles still in touch)."""
        jobs = []
        for i, saved in self.ctx.failsafe_saved.items():
            if saved and self.ctx.phase[i] is not Phase.LOST:
                key = self.ctx.key(i)
                write = ParamWrite(
                    saved,
                    key[1],
                    timeout_s=self.ctx.options.command_timeout_wall_s,
                    bytewise=self.ctx.profile(i).bytewise_params,
                )
                jobs.append((i, write, self.ctx.station.run_machine(key, write)))
        await asyncio.gather(*(job for _, _, job in jobs), return_exceptions=True)
        self.ctx.failsafe_ledger.restored_many(
            (
                str(self.ctx.flavour(i)),
                self.ctx.specs[i].sysid,
                [name for name in self.ctx.failsafe_saved[i] if name not in write.missing],
            )
            for i, write, _ in jobs
        )
        for i, write, _ in jobs:
            if write.missing:
                self.ctx.note(
                    f"vehicle {self.ctx.specs[i].sysid}: could not restore "
                    f"{', '.join(write.missing)}; it still lands on ground-station loss"
                )

    async def finish(self) -> None:
        """Let pending land/hold commands complete; on a stop or timeout hold, then land."""
        self.ctx.station.pace_reads(0.0)  # answers to the ending's commands are read as they come
        if self.ctx.stages.started:
            self.ctx.flight_wall_s = time.monotonic() - self.ctx.flight_wall0
            self.ctx.flight_cpu_s = time.process_time() - self.ctx.flight_cpu0
            self.ctx.flight_ticks = len(self.ctx.tick_ms) - self.ctx.flight_tick0
            self.ctx.flight_late = self.ctx.late_ticks - self.ctx.flight_late0
        stop = self.ctx.stages.stop_requested or self.ctx.stages.cause is not EndCause.COMPLETED
        snap = self.ctx.registry.snapshot(self.ctx.clock.now())
        armed = snap.armed[self.ctx.rows]
        if stop:
            land = self.ctx.stages.aborted or self.ctx.options.on_stop == "land"
            targets = [
                i
                for i in range(self.ctx.n)
                if self.ctx.keys[i] is not None
                and self.ctx.phase[i] not in (Phase.LANDING, Phase.LANDED, Phase.LOST)
                and (bool(armed[i]) or i in self.ctx.armed_by_us)
                and not self._landing_by_itself(i)
            ]
        else:
            # the end: one still up outside our mode (taken by a pilot, or never taken back)
            # is not left flying on either
            land = True
            targets = [
                i
                for i in self.ctx.state.where(Phase.UNCOMMANDED, Phase.REACQUIRING)
                if armed[i] and not self._landing_by_itself(i)
            ]
        if targets:
            self.ctx.note(
                f"stopping: vehicle(s) {', '.join(str(self.ctx.specs[i].sysid) for i in targets)}"
                " told to hold" + (", then land" if land else "")
            )
        for i in targets:
            self.ctx.state.fire(i, Event.HOLD)  # out of the law from here
        # the tick loop streams zero velocity to these while the mode changes go out
        self.ctx.stopping_vehicles = targets
        await asyncio.gather(*(self.commands.hold(i) for i in targets), return_exceptions=True)
        if land and targets:
            await self.ctx.clock.sleep(self.ctx.options.hold_before_land_s)
            await asyncio.gather(*(self.commands.land(i) for i in targets), return_exceptions=True)
            for i in targets:
                self.ctx.state.fire(i, Event.LAND)
        if self.ctx.background:
            await asyncio.wait(
                list(self.ctx.background), timeout=self.ctx.clock.wall_of(10.0) + 5.0
            )
        await self._wait_disarmed()
        await self._restore_failsafes()
        self._record_end_states()

    def _landing_by_itself(self, i: int) -> bool:
        """An uncommanded vehicle already landing or returning on its own is left to it."""
        key = self.ctx.keys[i]
        veh = self.ctx.registry.by_key.get(key) if key is not None else None
        if self.ctx.phase[i] is not Phase.UNCOMMANDED or veh is None:
            return False
        return profile(veh.flavour).landing_by_itself(veh.mode)

    async def _wait_disarmed(self) -> None:
        """Bounded wait until every vehicle told to land, and every one landing or returning
        on its own (its failsafe took it), has disarmed (autopilots disarm a few seconds
        after touchdown): the ground station stays in touch until they are down, and the end
        states say where they ended, not where they were on the way. Whoever does not
        disarm in time is named."""
        deadline = self.ctx.clock.now() + self.ctx.options.disarm_wait_s
        while True:
            snap = self.ctx.registry.snapshot(self.ctx.clock.now())
            armed = snap.armed[self.ctx.rows]
            self.ctx.mark_touchdowns(armed)
            waiting = [
                i
                for i in range(self.ctx.n)
                if self.ctx.phase[i] is Phase.LANDING or (armed[i] and self._landing_by_itself(i))
            ]
            if not waiting:
                return
            if self.ctx.clock.now() > deadline:
                self.ctx.note(
                    f"vehicle(s) {', '.join(str(self.ctx.specs[i].sysid) for i in waiting)} still "
                    f"armed {self.ctx.options.disarm_wait_s:g} s into the wait for their landing"
                )
                return
            await self.ctx.clock.sleep(0.2)

    def _record_end_states(self) -> None:
        """Each vehicle's mode, armed state and position as the flight leaves it."""
        snap = self.ctx.registry.snapshot(self.ctx.clock.now())
        self.ctx.end_states = []
        for i, spec in enumerate(self.ctx.specs):
            key = self.ctx.keys[i]
            veh = self.ctx.registry.by_key.get(key) if key is not None else None
            row = self.ctx.rows[i]
            p = snap.p[row] if veh is not None else np.full(3, np.nan)
            state = {
                "sysid": int(spec.sysid),
                "mode": veh.mode if veh is not None else None,
                "armed": bool(snap.armed[row]) if veh is not None else None,
                "position_m": [round(float(x), 3) for x in p] if np.isfinite(p).all() else None,
                "phase": self.ctx.phase[i].value,
                "lost": bool(self.ctx.status[i] == Status.LOST),
            }
            self.ctx.end_states.append(state)
            where = state["position_m"] if state["position_m"] is not None else "unknown"
            self.ctx.say(
                f"end: vehicle {spec.sysid} {state['phase']}, mode {state['mode']}, "
                f"{'ARMED' if state['armed'] else 'disarmed'}, at {where}"
            )
