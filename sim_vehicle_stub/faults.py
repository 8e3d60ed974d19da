"""Fault injection for emulated links and vehicles: loss, latency, duplication, cuts, silence.

Faults are expressed in simulated seconds so a run at ``--speedup S`` sees the same faults as a
real-time run. Each link owns one ``LinkFaults`` decision object (seeded, so a run can be
repeated); the emulator changes the settings at run time through ``FaultConfig`` fields.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field


@dataclass
class LinkCut:
    """Both directions of the link(s) of ``sysid`` (None = every link) are dead in [start, end)."""

    start_s: float
    duration_s: float
    sysid: int | None = None

    def active(self, now: float, sysid: int | None) -> bool:
        hit = self.sysid is None or sysid is None or self.sysid == sysid
        return hit and self.start_s <= now < self.start_s + self.duration_s


@dataclass
class FaultConfig:
    """What goes wrong on the links; all percentages 0-100, times in simulated seconds."""

    loss_in_pct: float = 0.0  # GCS -> vehicle packets dropped
    loss_out_pct: float = 0.0  # vehicle -> GCS packets dropped
    latency_s: float = 0.0  # one-way delay added to outgoing and incoming packets
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s]
    duplicate_pct: float = 0.0  # outgoing packets sent twice
    cuts: list[LinkCut] = field(default_factory=list)
    silent_sysids: set[int] = field(default_factory=set)  # vehicles that stop answering
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("loss_in_pct", "loss_out_pct", "duplicate_pct"):
            value = getattr(self, name)
            if not 0.0 <= value <= 100.0:
                raise ValueError(f"{name} must be within 0..100, got {value}")
        for name in ("latency_s", "jitter_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class LinkFaults:
    """Per-link decisions drawn from a ``FaultConfig`` (shared, so run-time edits apply)."""

    def __init__(self, config: FaultConfig, link_index: int) -> None:
        self.config = config
        self._rng = random.Random(config.seed * 7919 + link_index)

    def is_cut(self, now: float, sysid: int | None) -> bool:
        return any(cut.active(now, sysid) for cut in self.config.cuts)

    def drop_incoming(self, now: float, sysid: int | None = None) -> bool:
        if self.is_cut(now, sysid):
            return True
        p = self.config.loss_in_pct
        return p > 0.0 and self._rng.random() * 100.0 < p

    def drop_outgoing(self, now: float, sysid: int | None = None) -> bool:
        if self.is_cut(now, sysid):
            return True
        p = self.config.loss_out_pct
        return p > 0.0 and self._rng.random() * 100.0 < p

    def duplicate(self) -> bool:
        p = self.config.duplicate_pct
        return p > 0.0 and self._rng.random() * 100.0 < p

    def delay_s(self) -> float:
        """Simulated-seconds delay for one packet (0 when no latency is configured)."""
        c = self.config
        if c.latency_s <= 0.0 and c.jitter_s <= 0.0:
            return 0.0
        return c.latency_s + self._rng.random() * c.jitter_s
