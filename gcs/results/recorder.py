"""One recorder of a run's samples, used alike by the offline simulator and the live swarm.

Both record one sample per control tick *before* the law steps (positions, velocities and
batteries as the law saw them), then who yielded that tick. Sharing the recorder keeps the two
records comparable sample for sample, which the paper's tables and the SITL checks rely on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.results.metrics import RunRecord
from gcs.scenario.model import Scenario


class RunRecorder:
    """Append-only samples of N vehicles; ``record`` turns them into a ``RunRecord``."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._t: list[float] = []
        self._p: list[NDArray[np.float64]] = []
        self._v: list[NDArray[np.float64]] = []
        self._b: list[NDArray[np.float64]] = []
        self._y: list[NDArray[np.bool_]] = []
        self._pairs: list[NDArray[np.int64]] = []
        self._clock: list[NDArray[np.float64]] = []

    def __len__(self) -> int:
        return len(self._t)

    def sample(
        self,
        t: float,
        p: NDArray[np.float64],
        v: NDArray[np.float64],
        battery: NDArray,
        vehicle_clock: NDArray[np.float64] | None = None,
    ) -> None:
        """The state at tick time ``t`` (copied: callers reuse their arrays); a live flight
        adds each vehicle's own clock (s) at its last position, an offline run has none."""
        if vehicle_clock is not None or self._clock:  # one row per sample, NaN: no clock
            while len(self._clock) < len(self._t):
                self._clock.append(np.full(self.n, np.nan))
            self._clock.append(
                np.full(self.n, np.nan)
                if vehicle_clock is None
                else np.array(vehicle_clock, dtype=float, copy=True)
            )
        self._t.append(float(t))
        self._p.append(np.array(p, dtype=float, copy=True))
        self._v.append(np.array(v, dtype=float, copy=True))
        self._b.append(np.array(battery, dtype=float, copy=True))

    def track(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """One vehicle's samples so far (times, positions, yield flags): the live map asks this
        for the vehicle a user clicked, without copying every other vehicle's samples."""
        t = np.array(self._t, dtype=float)
        p = np.array([x[i] for x in self._p], dtype=float).reshape(-1, 3)
        y = np.zeros(t.size, dtype=bool)
        for k, row in enumerate(self._y[: t.size]):
            y[k] = row[i]
        return t, p, y

    def yields(self, yielding: NDArray[np.bool_] | None, pairs: NDArray[np.intp] | None) -> None:
        """Who yielded at the last sample (None: nobody, the law did not run) and to whom:
        rows (i, j), drone i yielded to drone j."""
        self._y.append(
            np.zeros(self.n, dtype=bool) if yielding is None else np.array(yielding, dtype=bool)
        )
        if pairs is not None and len(pairs):
            k = len(self._t) - 1
            self._pairs.append(np.column_stack([np.full(len(pairs), k), pairs]))

    def record(
        self,
        scenario: Scenario,
        method: str,
        priority_rank: NDArray[np.int64],
        arrival_radius_m: float,
        extra: dict[str, Any],
        arrival_points: NDArray[np.float64] | None = None,
        *,
        part: tuple[slice, int, NDArray[np.float64]] | None = None,
    ) -> RunRecord:
        """The run so far as a ``RunRecord`` (``extra`` gains ``yield_pairs``: rows
        (sample, i, j)); ``arrival_points`` as the law measures arrival. ``part`` (columns,
        samples, offset) cuts one run out of many flown as one swarm (``gcs.evaluate.batch``):
        its vehicles' first samples, moved back by ``offset`` into the run's own frame."""
        cols, samples, offset = part or (slice(0, self.n), len(self._t), np.zeros(3))
        n = len(range(self.n)[cols])
        if samples:
            t = np.array(self._t[:samples])
            p, v, b = (
                np.stack([x[cols] for x in rows[:samples]]) for rows in (self._p, self._v, self._b)
            )
            p = p - offset
            y = (
                np.stack([row[cols] for row in self._y[:samples]]).astype(bool)
                if len(self._y) >= samples
                else _padded(self._y, samples, self.n)[:, cols]
            )
        else:
            t, p, v = np.zeros(0), np.zeros((0, n, 3)), np.zeros((0, n, 3))
            b, y = np.zeros((0, n)), np.zeros((0, n), dtype=bool)
        specs = scenario.vehicles
        pairs = np.concatenate(self._pairs) if self._pairs else np.zeros((0, 3), dtype=np.int64)
        if part is not None:  # pairs of this run's vehicles, in its own numbering
            lo, hi = cols.start, cols.stop
            mine = (pairs[:, 1] >= lo) & (pairs[:, 1] < hi) & (pairs[:, 0] < samples)
            pairs = pairs[mine] - np.array([0, lo, lo])
        clock: dict[str, Any] = {}
        if self._clock:  # once a clock came, ``sample`` keeps one row per sample
            clock["vehicle_clock_s"] = np.array(self._clock[:samples])[:, cols].reshape(len(t), n)
        return RunRecord(
            scenario=scenario.name,
            method=method,
            sysid=np.array([s.sysid for s in specs], dtype=np.int64),
            mission=[s.mission for s in specs],
            priority_rank=np.array(priority_rank, copy=True),
            route=[s.waypoints for s in specs],
            cruise_speed=np.array([s.cruise_speed_mps for s in specs]),
            t=t,
            p=p,
            v=v,
            battery=b,
            yielding=y,
            arrival_radius_m=arrival_radius_m,
            arrival_points=arrival_points,
            collision_distance_m=scenario.collision_distance_m,
            safe_distance_m=scenario.safe_distance_m,
            extra={"yield_pairs": pairs, **clock, **extra},
        )


def _padded(rows: Sequence[NDArray[np.bool_]], t: int, n: int) -> NDArray[np.bool_]:
    """Yield flags for every sample: a sample recorded without ``yields`` counts as none."""
    out = np.zeros((t, n), dtype=bool)
    for k, row in enumerate(rows[:t]):
        out[k] = row
    return out
