"""A GCS protocol machine and an emulated autopilot talking in memory on a virtual clock.

The idea of h11's ``ConnectionPair``: both ends are sans-IO, so a test can wire them together
without sockets and decide itself what the "link" does. Every message still goes through real
MAVLink 2 framing (packed by one pymavlink instance, parsed by another), loss is a seeded
random choice per packet and direction, and time is a number the pair advances: lossy-link
and refusal cases are deterministic and take milliseconds.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot import Autopilot, make_autopilot
from sim_vehicle_stub.telemetry import TelemetryScheduler
from sim_vehicle_stub.world import GeoRef, World

HOME = (47.397742, 8.545594, 488.0)
GCS_SYSID, GCS_COMPID = 255, 190
SYSID = 1


class _Wire:
    """One direction: pack with the sender's pymavlink, parse with the receiver's."""

    def __init__(self, src_system: int, src_component: int) -> None:
        self.tx = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True

    def carry(self, msg: Any) -> list[Any]:
        return self.rx.parse_buffer(msg.pack(self.tx)) or []


@dataclass
class MachinePair:
    """``machine`` (start / receive / poll / done / deadline) against one emulated vehicle."""

    flavour: str = "px4"
    loss_up: float = 0.0  # fraction of GCS -> vehicle packets lost
    loss_down: float = 0.0  # fraction of vehicle -> GCS packets lost
    seed: int = 0
    boot_time_s: float = 0.0
    now: float = 0.0
    sent_up: int = 0
    lost_up: int = 0
    sent_down: int = 0
    lost_down: int = 0
    log: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.world = World(GeoRef(*HOME), np.array([HOME]), np.array([100.0]), np.array([0.0]))
        telemetry = TelemetryScheduler(SYSID, self.flavour, 0.0)
        self.vehicle: Autopilot = make_autopilot(
            self.flavour, 0, SYSID, self.world, telemetry, 0.0, self.boot_time_s
        )
        self.up = _Wire(GCS_SYSID, GCS_COMPID)
        self.down = _Wire(SYSID, 1)

    def _to_gcs(self, msgs: list[Any]) -> list[Any]:
        """The vehicle's messages that survive the way down."""
        out: list[Any] = []
        for msg in msgs:
            self.sent_down += 1
            if self.rng.random() < self.loss_down:
                self.lost_down += 1
                continue
            out.extend(self.down.carry(msg))
        return out

    def _to_vehicle(self, msgs: list[Any]) -> list[Any]:
        """Deliver GCS messages; the vehicle's replies that survive the way back."""
        replies: list[Any] = []
        for msg in msgs:
            self.sent_up += 1
            if self.rng.random() < self.loss_up:
                self.lost_up += 1
                continue
            for arrived in self.up.carry(msg):
                src = (GCS_SYSID, GCS_COMPID)
                replies.extend(self._to_gcs(self.vehicle.handle(arrived, self.now, src)))
        return replies

    def run(self, machine: Any, *, limit_s: float = 120.0, step_s: float = 0.01) -> Any:
        """Drive ``machine`` to its end (or ``limit_s`` of virtual time); returns it."""
        pending = self._to_vehicle(machine.start(self.now))
        end = self.now + limit_s
        while not machine.done and self.now < end:
            while pending and not machine.done:
                pending = pending[1:] + self._to_vehicle(machine.receive(pending[0], self.now))
            if machine.done:
                break
            # small steps: the vehicle has its own timeouts (it re-requests what it lost)
            self.now += step_s
            pending = self._to_gcs(self.vehicle.tick(self.now))
            pending += self._to_vehicle(machine.poll(self.now))
        return machine
