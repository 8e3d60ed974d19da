"""What the controller of an offline run sees: true state plus noise, latency and loss.

The offline simulator hands the law the fleet's true state; a real link does not. This is the
simplest honest model of one: every tick each vehicle sends its position (plus Gaussian noise)
and velocity; the sample reaches the ground station ``latency_ticks`` ticks later, or is lost
with probability ``loss_p``, in which case the station keeps the last sample it had (and its
age grows). The law gets each sample's age, as it does live.

Random draws come from one generator per run, in a fixed order (noise, then loss), so a run is
repeatable from its seed and a batch of runs (one generator per slice of vehicles) draws exactly
what the same runs would draw one by one.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LinkModel:
    """How the state reaches the controller: ``noise_m`` (position sigma, metres),
    ``latency_ticks`` (control ticks of delay), ``loss_p`` (chance a sample is lost)."""

    noise_m: float = 0.0
    latency_ticks: int = 0
    loss_p: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_m) and self.noise_m >= 0):
            raise ValueError(f"noise_m must be finite and >= 0, got {self.noise_m}")
        if int(self.latency_ticks) != self.latency_ticks or not 0 <= self.latency_ticks <= 1000:
            raise ValueError(
                f"latency_ticks must be an integer in [0, 1000], got {self.latency_ticks}"
            )
        if not 0.0 <= self.loss_p < 1.0:
            raise ValueError(f"loss_p must be in [0, 1), got {self.loss_p}")

    @property
    def perfect(self) -> bool:
        """No noise, no delay, no loss: the controller sees the true state."""
        return self.noise_m == 0 and self.latency_ticks == 0 and self.loss_p == 0


class Telemetry:
    """The station's view of N vehicles, tick by tick.

    ``runs`` lists ``(rows, rng)``: the vehicles (a slice) whose draws come from ``rng``; one
    entry for a single run, one per run for a batch.
    """

    def __init__(
        self, model: LinkModel, dt: float, runs: Sequence[tuple[slice, np.random.Generator]]
    ) -> None:
        self.model = model
        self.dt = float(dt)
        self.runs = list(runs)
        self._queue: deque[tuple[Array, Array]] = deque()
        self._held: tuple[Array, Array] | None = None
        self._age: Array | None = None

    def observe(self, p: Array, v: Array) -> tuple[Array, Array, Array | None]:
        """This tick's (positions, velocities, ages) as the controller sees them; ages is None
        when the link is perfect (the law then takes every sample as fresh)."""
        m = self.model
        if m.perfect:
            return p.copy(), v.copy(), None
        sent = p.copy()
        if m.noise_m > 0:
            for rows, rng in self.runs:
                sent[rows] += rng.normal(0.0, m.noise_m, sent[rows].shape)
        if not self._queue:  # before the first sample arrives: the vehicles hovered at start
            self._queue.extend([(sent, v.copy())] * m.latency_ticks)
        self._queue.append((sent, v.copy()))
        arrived_p, arrived_v = self._queue.popleft()
        fresh = np.ones(p.shape[0], dtype=bool)
        if m.loss_p > 0:
            for rows, rng in self.runs:
                fresh[rows] = rng.random(fresh[rows].shape[0]) >= m.loss_p
        if self._held is None or self._age is None:
            fresh[:] = True  # the station starts with one sample of everyone
            self._held = (arrived_p.copy(), arrived_v.copy())
            self._age = np.zeros(p.shape[0])
        held_p, held_v = self._held
        held_p[fresh] = arrived_p[fresh]
        held_v[fresh] = arrived_v[fresh]
        self._age = np.where(fresh, m.latency_ticks * self.dt, self._age + self.dt)
        return held_p.copy(), held_v.copy(), self._age.copy()
