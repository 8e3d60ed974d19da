"""The live side of the map: watches the current ``SwarmFlight`` and builds frames from it.

The flight calls ``attach`` once when it is made (``SwarmFlight(observer=...)``) and never calls
us again: the server's push task reads the flight's state between two ticks (one asyncio loop,
so a tick is never half-seen), which keeps the control tick free of any web work. One
``LiveFlights`` lives across the flights of a command (``gcs demo`` flies both methods).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.results.metrics import RunRecord, summarize
from gcs.scenario.law import arrival_points_of
from gcs.web.encode import SwarmFrame, finite_or_none, scenario_scene

if TYPE_CHECKING:
    from gcs.swarm.flight import SwarmFlight

MAV_STATE_CRITICAL = 5  # HEARTBEAT.system_status from here up: the autopilot is in a failsafe
FAILSAFE_PHASES = ("uncommanded", "fenced")  # phases the page marks FAILSAFE


class LiveFlights:
    """The flight being flown now (if any), its scene and how many flights came before."""

    def __init__(self, *, control: bool = False, tiles: str | None = None) -> None:
        self.control = control
        self.tiles = tiles
        self.flight: SwarmFlight | None = None
        self.scene: dict[str, Any] | None = None
        self.generation = 0  # bumped per attached flight: the page then redraws its scene

    def attach(self, flight: SwarmFlight) -> None:
        """Called by ``SwarmFlight.__init__``: from now on the map shows this flight."""
        self.flight = flight
        self.scene = scenario_scene(
            flight.scenario,
            flight.method,
            flight.controller.rank.tolist(),
            control=self.control,
            tiles=self.tiles,
        )
        self.generation += 1

    def frame(self) -> SwarmFrame | None:
        """The whole swarm now, or None before any flight was attached."""
        f = self.flight
        if f is None:
            return None
        n = f.n
        registry = f.registry
        mode, link, battery = ["-"] * n, np.full(n, np.nan), np.full(n, np.nan)
        armed, failsafe = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for i, key in enumerate(f.keys):
            veh = registry.by_key.get(key) if key is not None else None
            if veh is None:
                continue
            mode[i] = veh.mode or "-"
            link[i] = 100.0 * veh.link_quality
            battery[i] = registry.battery(veh)
            armed[i] = registry.armed(veh)
            failsafe[i] = veh.system_status >= MAV_STATE_CRITICAL
        phase = [ph.value for ph in f.phase]
        failsafe |= np.array([ph in FAILSAFE_PHASES for ph in phase], dtype=bool)
        cmd = f.last_command if f._flying else None
        order = np.empty(n, dtype=np.int64)
        ranked = (
            cmd.priority_order if cmd is not None else np.argsort(f.controller.rank, kind="stable")
        )
        order[np.asarray(ranked, dtype=np.intp)] = np.arange(n)
        return SwarmFrame(
            t=f.clock.now() - f._t_start if f._flying else 0.0,
            p=f._p_last,
            v=f._v_last,
            phase=phase,
            mode=mode,
            battery=battery,
            link_pct=link,
            armed=armed,
            order=order,
            yields=cmd.yield_pairs if cmd is not None else np.zeros((0, 2), dtype=np.intp),
            filter_active=None if cmd is None else cmd.diag.get("filter_active"),
            hard=None if cmd is None else cmd.hard,
            failsafe=failsafe,
            lost=np.array([ph == "lost" for ph in phase], dtype=bool),
            late_ticks=f.late_ticks,
            method=f.method,
        )

    def vehicle_row(self, sysid: int) -> dict[str, Any] | None:
        """The paper's table row of one vehicle, from the samples recorded so far."""
        f = self.flight
        if f is None:
            return None
        index = {s.sysid: i for i, s in enumerate(f.specs)}
        if sysid not in index:
            return None
        i = index[sysid]
        spec = f.specs[i]
        t, p, y = f._rec.track(i)
        record = RunRecord(
            scenario=f.scenario.name,
            method=f.method,
            sysid=np.array([sysid], dtype=np.int64),
            mission=[spec.mission],
            priority_rank=np.array([int(f.controller.rank[i])], dtype=np.int64),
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
        row["phase"] = f.phase[i].value
        row["flown_s"] = float(t[-1] - t[0]) if t.size else 0.0
        return finite_or_none(row)
