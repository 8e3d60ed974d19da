"""Commands to one vehicle of a flight: the autopilot's own sequences (arm, mode, land) driven
through the station, retried as a lossy link needs, failures said in the autopilot's words."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gcs.link.protocol.command import (
    CommandOutcome,
    CommandRequest,
    CommandStatus,
)
from gcs.link.protocol.sequences import (
    SequenceMachine,
    VehicleStatus,
)
from gcs.link.session.autopilots import profile
from gcs.link.session.registry import VehicleKey
from gcs.link.session.runner import walk_sequence
from gcs.swarm.context import FlightContext
from gcs.swarm.options import (
    FlightError,
)


class VehicleCommands:
    """The flight's way to command one vehicle (bring-up, the loop and the ending use it)."""

    def __init__(self, ctx: FlightContext) -> None:
        self.ctx = ctx

    async def send_command(self, key: VehicleKey, request: CommandRequest) -> CommandOutcome:
        """One command transaction on the station (wall-second timeouts, one at a time per
        vehicle)."""
        return await self.ctx.station.send_command(
            key,
            request,
            timeout_wall_s=self.ctx.options.command_timeout_wall_s,
            retries=self.ctx.options.command_retries,
        )

    def vehicle_status(self, i: int) -> VehicleStatus:
        """What the link layer's sequence machines look at, from live telemetry."""
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        p = self.ctx.registry.position(veh)
        ground = self.ctx.ground_z.get(i, float("nan"))
        return VehicleStatus(
            armed=self.ctx.registry.armed(veh),
            mode=veh.mode,
            altitude_m=float(p[2] - ground),
            landed_state=self.ctx.registry.landed_state(veh),
            setpoint_stream_s=self.ctx.registry.setpoint_stream_s(veh, self.ctx.clock.now()),
        )

    async def run_sequence(self, i: int, steps: Sequence[Any]) -> None:
        """Drive one of the link layer's sans-IO sequences against vehicle ``i``."""
        key = self.ctx.key(i)

        async def issue(request: CommandRequest) -> CommandOutcome:
            # a busy or lossy link may swallow every retry of one transaction: try again a
            # few times before the sequence gives up (these commands are idempotent)
            for _ in range(self.ctx.options.command_rounds):
                outcome = await self.send_command(key, request)
                if outcome.status is not CommandStatus.TIMED_OUT:
                    break
            return outcome

        machine = SequenceMachine(
            steps, target_system=key[1], retry_refusals=self.ctx.profile(i).retry_refusals
        )
        error = await walk_sequence(
            machine,
            self.ctx.clock.now,
            lambda: self.vehicle_status(i),
            issue,
            self.ctx.clock.sleep_until,
        )
        if error is not None:
            raise FlightError(error)

    async def mode_sequence(self, i: int, what: str, steps: Sequence[Any]) -> bool:
        started = self.ctx.clock.now()
        try:
            await self.run_sequence(i, steps)
            return True
        except FlightError as exc:
            key = self.ctx.keys[i]
            veh = self.ctx.registry.by_key.get(key) if key is not None else None
            why = ""
            if veh is not None:  # the autopilot's reason, and what it does instead
                why = veh.said_since(started)
                if profile(veh.flavour).landing_by_itself(veh.mode):
                    why += f"; it is landing by itself ({veh.mode}), which is waited for"
            self.ctx.note(f"{what} FAILED for vehicle {self.ctx.specs[i].sysid}: {exc}{why}")
            return False

    async def hold(self, i: int) -> bool:
        return await self.mode_sequence(i, "HOLD", self.ctx.profile(i).hold())

    async def land(self, i: int) -> bool:
        return await self.mode_sequence(i, "LAND", self.ctx.profile(i).land())

    async def rtl(self, i: int) -> bool:
        return await self.mode_sequence(i, "RTL", self.ctx.profile(i).rtl())
