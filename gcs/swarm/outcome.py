"""A flight's result: its run record (the shared recorder's samples) and the loop's own figures."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import numpy as np

from gcs.results.metrics import RunRecord, vehicle_clock
from gcs.scenario.law import arrival_points_of
from gcs.swarm.context import FlightContext
from gcs.swarm.options import (
    FlightResult,
)

#: a vehicle clock this far off the ground station's (as a fraction) is reported
CLOCK_RATE_TOLERANCE = 0.05
#: vehicles named one by one in a message about many; the rest are summed up
MAX_NAMED = 8


def note_slow_clocks(record: RunRecord, note: Callable[[str], None]) -> None:
    """Say which vehicles' own clocks ran off ours during the flight: a SITL on a loaded
    machine falls behind real time, and its flights then look longer than they were."""
    off: list[tuple[int, float]] = []
    for i in range(record.n):
        clock = vehicle_clock(record, i, -1)
        rate = None if clock is None else clock["rate"]
        if rate is not None and abs(rate - 1.0) > CLOCK_RATE_TOLERANCE:
            off.append((int(record.sysid[i]), rate))
    if off:
        named = ", ".join(f"{s}: {r:.2f}x" for s, r in off[:MAX_NAMED])
        if len(off) > MAX_NAMED:
            rates = [r for _, r in off]
            named += f" and {len(off) - MAX_NAMED} more; {min(rates):.2f}x to {max(rates):.2f}x"
        note(
            f"vehicle clocks ran off the ground station's during the flight ({named}"
            "; a simulator falling behind real time?): summary.json gives each travel time "
            "in the vehicle's own clock too (vehicle_clock)"
        )


class Outcome:
    """A flight's result from its context: the record and the loop's own figures."""

    def __init__(self, ctx: FlightContext) -> None:
        self.ctx = ctx

    def result(self) -> FlightResult:
        tick_ms = np.array(self.ctx.tick_ms)
        flight_ms = tick_ms[self.ctx.flight_tick0 : self.ctx.flight_tick0 + self.ctx.flight_ticks]
        flight = {
            "ticks": int(flight_ms.size),
            "late_ticks": self.ctx.flight_late,
            "tick_ms_p50": float(np.percentile(flight_ms, 50)) if flight_ms.size else None,
            "tick_ms_p99": float(np.percentile(flight_ms, 99)) if flight_ms.size else None,
            "tick_ms_max": float(flight_ms.max()) if flight_ms.size else None,
            "wall_s": self.ctx.flight_wall_s,
            "cpu_pct": 100.0 * self.ctx.flight_cpu_s / self.ctx.flight_wall_s
            if self.ctx.flight_wall_s
            else None,
            "setpoint_hz_per_vehicle": (
                self.ctx.setpoints_sent / self.ctx.active_vehicle_s
                if self.ctx.active_vehicle_s
                else None
            ),
            "setpoints_sent_total": self.ctx.setpoints_sent_total,
            # links read once a tick (the others as data came: see swarm_base.udp_reads)
            "paced_links": self.ctx.paced_links,
            # discovery, streams, arm and climb to the start points (wall s; None: never flew)
            "bringup_wall_s": self.ctx.flight_wall0 - self.ctx.run_wall0
            if self.ctx.flight_wall0
            else None,
        }
        link_stats = {str(ln.endpoint): ln.stats.as_dict() for ln in self.ctx.links}
        record = self.ctx.recorder.record(
            self.ctx.scenario,
            self.ctx.method,
            self.ctx.controller.rank,
            self.ctx.law.arrival_radius,
            {
                "source": "mavlink",
                "control_hz": self.ctx.options.rate_hz,
                "ticks": self.ctx.ticks,
                "late_ticks": self.ctx.late_ticks,
                "tick_ms_p50": float(np.percentile(tick_ms, 50)) if tick_ms.size else None,
                "tick_ms_p99": float(np.percentile(tick_ms, 99)) if tick_ms.size else None,
                "flight_phase": flight,
                # each vehicle's velocity-estimate bias at the end (east, north m/s; NaN: none)
                "velocity_trim_mps": {
                    str(spec.sysid): [round(float(x), 4) for x in b]
                    for spec, b in zip(self.ctx.specs, self.ctx.trim.raw, strict=True)
                },
                "lost": list(self.ctx.lost_ever),
                "fenced": list(self.ctx.fenced_ever),
                "stopped": self.ctx.stages.stop_requested,
                "timed_out": self.ctx.stages.timed_out,
                "end_states": list(self.ctx.end_states),
                "link_stats": link_stats,
                "options": asdict(self.ctx.options),
            },
            arrival_points_of(self.ctx.scenario, self.ctx.law),
        )
        note_slow_clocks(record, self.ctx.note)
        return FlightResult(
            record=record,
            ticks=self.ctx.ticks,
            late_ticks=self.ctx.late_ticks,
            tick_ms=tick_ms,
            lost=list(self.ctx.lost_ever),
            fenced=list(self.ctx.fenced_ever),
            stopped=self.ctx.stages.stop_requested,
            timed_out=self.ctx.stages.timed_out,
            messages=list(self.ctx.messages),
            end_states=list(self.ctx.end_states),
            error=self.ctx.error,
        )
