"""The live side of the map: watches the current ``SwarmFlight`` and builds frames from it.

The flight calls ``attach`` once when it is made (``SwarmFlight(observer=...)``) and never calls
us again: the server's push task asks it for a ``FlightFrame`` between two ticks (one asyncio loop,
so a tick is never half-seen), which keeps the control tick free of any web work. One
``LiveFlights`` lives across the flights of a command (``gcs demo`` flies both methods).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gcs.results.metrics import RunRecord, summarize
from gcs.scenario.law import arrival_points_of
from gcs.swarm.frame import FlightFrame, ObservedFlight
from gcs.web.encode import finite_or_none, scenario_scene


class LiveFlights:
    """The flight being flown now (if any), its scene and how many flights came before."""

    def __init__(self, *, control: bool = False, tiles: str | None = None) -> None:
        self.control = control
        self.tiles = tiles
        self.flight: ObservedFlight | None = None
        self.scene: dict[str, Any] | None = None
        self.generation = 0  # bumped per attached flight: the page then redraws its scene

    def attach(self, flight: ObservedFlight) -> None:
        """Called by ``SwarmFlight.__init__``: from now on the map shows this flight."""
        self.flight = flight
        self.scene = scenario_scene(
            flight.scenario,
            flight.method,
            list(flight.frame().rank),
            control=self.control,
            tiles=self.tiles,
        )
        self.generation += 1

    def frame(self) -> FlightFrame | None:
        """The whole swarm now, or None before any flight was attached."""
        return None if self.flight is None else self.flight.frame()

    def vehicle_row(self, sysid: int) -> dict[str, Any] | None:
        """The paper's table row of one vehicle, from the samples recorded so far."""
        f = self.flight
        if f is None:
            return None
        specs = f.scenario.vehicles
        index = {s.sysid: i for i, s in enumerate(specs)}
        if sysid not in index:
            return None
        i = index[sysid]
        spec = specs[i]
        frame = f.frame()
        t, p, y = f.track(i)
        record = RunRecord(
            scenario=f.scenario.name,
            method=f.method,
            sysid=np.array([sysid], dtype=np.int64),
            mission=[spec.mission],
            priority_rank=np.array([int(frame.rank[i])], dtype=np.int64),
            route=[spec.waypoints],
            cruise_speed=np.array([spec.cruise_speed_mps]),
            t=t,
            p=p[:, None, :],
            v=np.zeros((t.size, 1, 3)),
            battery=np.full((t.size, 1), np.nan),
            yielding=y[:, None],
            arrival_radius_m=f.law.arrival_radius,
            arrival_points=arrival_points_of(f.scenario, f.law)[i : i + 1],
            collision_distance_m=f.scenario.collision_distance_m,
            safe_distance_m=f.scenario.safe_distance_m,
        )
        row = summarize(record)["vehicles"][0]
        row.pop("battery_start", None)
        row.pop("battery_end", None)
        row["method"] = f.method
        row["phase"] = frame.phase[i]
        row["flown_s"] = float(t[-1] - t[0]) if t.size else 0.0
        return finite_or_none(row)
