"""Runs the sans-IO protocol machines of ``gcs.link.protocol`` over real links.

One driver serves a whole ground station (``GroundStation`` and ``SwarmFlight`` each hold one).
Replies are fed to the machines straight from the link's message callback, so nothing is
queued and no task wakes per telemetry message; the task running a machine wakes only when a
reply arrived or the machine's own deadline passed. That keeps hundreds of transactions in
flight at once from starving a control loop that shares the event loop.

``walk_sequence`` walks a mode/arm/takeoff ``SequenceMachine`` the same way for both; its
commands go through the caller's own command path (locks, rounds of retries).

The time base is the caller's: ``now`` gives the machines' seconds and ``wall_of`` turns a span
of those into wall seconds to sleep (a ``SimClock`` at speedup, or plain monotonic time).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from gcs.link.protocol.command import CommandOutcome, CommandRequest, CommandTransaction
from gcs.link.protocol.sequences import (
    Finished,
    IssueCommand,
    SequenceMachine,
    VehicleStatus,
    WaitUntil,
)
from gcs.link.session.vehicle_state import VehicleKey
from gcs.link.transport.link import Link

#: Message types a protocol machine may be waiting for; everything else never reaches one.
ROUTED_TYPES = frozenset(
    {
        "COMMAND_ACK",
        "MISSION_REQUEST",
        "MISSION_REQUEST_INT",
        "MISSION_ACK",
        "MISSION_COUNT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "PARAM_VALUE",
    }
)
#: Wall seconds between polls of a machine that has no deadline.
IDLE_POLL_S = 0.05


class Machine(Protocol):
    """What the driver needs of a protocol machine (command, mission up/download)."""

    deadline: float | None

    @property
    def done(self) -> bool: ...

    def start(self, now: float) -> list[Any]: ...

    def receive(self, msg: Any, now: float) -> list[Any]: ...

    def poll(self, now: float) -> list[Any]: ...


def _unscaled(span_s: float) -> float:
    return span_s


class _Running:
    """One machine in flight: where its messages go and how its task is woken."""

    __slots__ = ("link", "machine", "sysid", "wake")

    def __init__(self, machine: Machine, link: Link, sysid: int) -> None:
        self.machine = machine
        self.link = link
        self.sysid = sysid
        self.wake = asyncio.Event()

    def send(self, out: list[Any]) -> None:
        if out:
            self.link.send_many((m, self.sysid) for m in out)


class MachineDriver:
    """Drive protocol machines: send what they say, feed them replies and time."""

    def __init__(
        self, now: Callable[[], float], wall_of: Callable[[float], float] = _unscaled
    ) -> None:
        self._now = now
        self._wall_of = wall_of
        # per vehicle, in start order (a dict, not a set: replies go out in one order every run)
        self._running: dict[VehicleKey, dict[_Running, None]] = {}

    def deliver(self, key: VehicleKey, msg: Any) -> None:
        """A message from vehicle ``key`` (call for ``ROUTED_TYPES`` from ``on_message``)."""
        running = self._running.get(key)
        if not running:
            return
        now = self._now()
        for entry in tuple(running):
            entry.send(entry.machine.receive(msg, now))
            entry.wake.set()

    async def command(
        self,
        link: Link,
        key: VehicleKey,
        request: CommandRequest,
        *,
        timeout_s: float,
        retries: int,
        own_system: int,
        own_component: int,
    ) -> CommandOutcome:
        """Send ``request`` until a final COMMAND_ACK or the retries run out; its outcome.

        ``timeout_s`` is per attempt, on the driver's clock; callers serialise as they need."""
        tx = CommandTransaction(
            request,
            timeout_s=timeout_s,
            retries=retries,
            own_system=own_system,
            own_component=own_component,
        )
        await self.run(link, key, tx)
        assert tx.outcome is not None
        return tx.outcome

    async def run(self, link: Link, key: VehicleKey, machine: Machine) -> None:
        """Run ``machine`` against vehicle ``key`` on ``link`` until it is done."""
        entry = _Running(machine, link, key[1])
        self._running.setdefault(key, {})[entry] = None
        try:
            entry.send(machine.start(self._now()))
            while not machine.done:
                deadline = machine.deadline
                wait = (
                    self._wall_of(deadline - self._now()) if deadline is not None else IDLE_POLL_S
                )
                due = wait <= 0
                if not due:
                    try:
                        await asyncio.wait_for(entry.wake.wait(), wait)
                    except TimeoutError:
                        due = True
                entry.wake.clear()
                now = self._now()
                if due and deadline is not None:
                    # the deadline has come; a clock that reads a hair short of it (rounding)
                    # must not leave the machine waiting for an interval too small to sleep
                    now = max(now, deadline)
                entry.send(machine.poll(now))
        finally:
            running = self._running.get(key)
            if running is not None:
                running.pop(entry, None)
                if not running:
                    del self._running[key]


async def walk_sequence(
    machine: SequenceMachine,
    now: Callable[[], float],
    status: Callable[[], VehicleStatus],
    issue: Callable[[CommandRequest], Awaitable[CommandOutcome]],
    sleep_until: Callable[[float], Awaitable[None]],
) -> str | None:
    """Walk ``machine`` to its end: None when it finished, else why it failed.

    ``status`` is the vehicle as telemetry shows it now, ``issue`` sends one command and
    returns its outcome (unchecked), ``sleep_until`` waits for a time on the ``now`` clock.
    """
    while True:
        action = machine.next_action(now(), status())
        if isinstance(action, IssueCommand):
            outcome = await issue(action.request)
            machine.on_outcome(outcome, now())
        elif isinstance(action, WaitUntil):
            await sleep_until(action.t)
        elif isinstance(action, Finished):
            return None
        else:
            return action.error
