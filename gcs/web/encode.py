"""The page's two messages: a scene (once per flight) and a frame (the whole swarm, often).

A frame is ONE compact JSON text for every vehicle: columns instead of one object per vehicle
(the keys are sent once, not N times), positions and velocities as integer centimetres, repeated
strings (modes, phases) as indices into a small table carried in the same message, booleans
packed into one flag integer. At 200 vehicles that is about 10 kB, so a 15 Hz push costs the
loop well under a millisecond. Pure: arrays in, text out (tests read it back with ``json``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs.scenario.model import Scenario
from gcs.swarm.frame import FlightFrame

#: flag bits of a frame's ``f`` column
ARMED, FILTER, HARD, FAILSAFE, LOST = 1, 2, 4, 8, 16


def scaled_ints(values: NDArray[np.float64], scale: float) -> list[int | None]:
    """Scaled, rounded integers; None where the value is unknown."""
    scaled = np.round(np.asarray(values, dtype=float).ravel() * scale)
    finite = np.isfinite(scaled)
    if finite.all():
        return scaled.astype(np.int64).tolist()
    out: list[int | None] = np.where(finite, scaled, 0).astype(np.int64).tolist()
    for k in np.flatnonzero(~finite):
        out[k] = None
    return out


def _interned(names: Sequence[str]) -> tuple[list[str], list[int]]:
    """A small table of distinct strings and each row's index into it."""
    table: dict[str, int] = {}
    idx = [table.setdefault(str(s), len(table)) for s in names]
    return list(table), idx


def closest_pair(p: NDArray[np.float64]) -> tuple[float, int, int] | None:
    """Smallest distance between two vehicles with known positions, and the pair (rows).

    A k-d tree keeps this O(N log N), so it stays cheap at hundreds of vehicles."""
    known = np.flatnonzero(np.isfinite(p).all(axis=1))
    if known.size < 2:
        return None
    d, j = cKDTree(p[known]).query(p[known], k=2)
    a = int(np.argmin(d[:, 1]))
    i, b = int(known[a]), int(known[int(j[a, 1])])
    return float(d[a, 1]), min(i, b), max(i, b)


def _flags(frame: FlightFrame) -> list[int]:
    n = len(frame.phase)
    f = np.where(np.asarray(frame.armed, dtype=bool), ARMED, 0)
    for bit, col in (
        (FILTER, frame.filter_active),
        (HARD, frame.hard),
        (FAILSAFE, frame.failsafe),
        (LOST, frame.lost),
    ):
        if col is not None and len(col) == n:
            f = f | np.where(np.asarray(col, dtype=bool), bit, 0)
    return np.asarray(f, dtype=np.int64).tolist()


def frame_dict(frame: FlightFrame, seq: int = 0) -> dict[str, Any]:
    """The frame as plain JSON data (``encode_frame`` is its text)."""
    modes, mode_idx = _interned(frame.mode)
    phases, phase_idx = _interned(frame.phase)
    pair = closest_pair(frame.p)
    yields = np.asarray(frame.yields, dtype=np.int64).reshape(-1, 2)
    return {
        "k": "f",
        "seq": seq,
        "m": frame.method,
        "t": round(float(frame.t), 3),
        "p": scaled_ints(frame.p, 100.0),
        "v": scaled_ints(frame.v, 100.0),
        "b": scaled_ints(frame.battery, 1.0),
        "lq": scaled_ints(frame.link_pct, 1.0),
        "f": _flags(frame),
        "o": np.asarray(frame.order, dtype=np.int64).tolist(),
        "ph": phase_idx,
        "phs": phases,
        "mo": mode_idx,
        "mos": modes,
        "y": yields.ravel().tolist(),
        "sep": None if pair is None else [round(pair[0], 3), pair[1], pair[2]],
        "late": int(frame.late_ticks),
    }


def encode_frame(frame: FlightFrame, seq: int = 0) -> str:
    """One compact JSON text for the whole swarm (no spaces, no per-vehicle keys)."""
    return json.dumps(frame_dict(frame, seq), separators=(",", ":"), allow_nan=False)


def decode_frame(text: str) -> list[dict[str, Any]]:
    """Per-vehicle rows back from a frame's text (for tests and tools, not the page)."""
    msg = json.loads(text)
    n = len(msg["ph"])
    rows = []
    for i in range(n):
        p = msg["p"][3 * i : 3 * i + 3]
        rows.append(
            {
                "p": [None if c is None else c / 100.0 for c in p],
                "v": [None if c is None else c / 100.0 for c in msg["v"][3 * i : 3 * i + 3]],
                "phase": msg["phs"][msg["ph"][i]],
                "mode": msg["mos"][msg["mo"][i]],
                "battery": msg["b"][i],
                "link": msg["lq"][i],
                "flags": msg["f"][i],
                "order": msg["o"][i],
                "yields_to": [
                    msg["y"][k + 1] for k in range(0, len(msg["y"]), 2) if msg["y"][k] == i
                ],
            }
        )
    return rows


def _m(values: Any) -> list[float]:
    return [round(float(x), 3) for x in np.asarray(values, dtype=float).ravel()]


def scene_dict(
    *,
    name: str,
    methods: Sequence[str],
    sysids: Sequence[int],
    missions: Sequence[str],
    ranks: Sequence[int],
    routes: Sequence[NDArray[np.float64]],
    geofence: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    safe_m: float,
    collision_m: float,
    origin: tuple[float, float] | None,
    mode: str,
    control: bool = False,
    tiles: str | None = None,
) -> dict[str, Any]:
    """What does not change during a flight: vehicles, routes, fence, distances, page mode."""
    return {
        "k": "scene",
        "name": name,
        "methods": list(methods),
        "mode": mode,  # "live" | "replay"
        "control": control,
        "tiles": tiles,
        "origin": None if origin is None else [float(origin[0]), float(origin[1])],
        "safe_m": float(safe_m),
        "collision_m": float(collision_m),
        "fence": None if geofence is None else [_m(geofence[0]), _m(geofence[1])],
        "vehicles": [
            {"sysid": int(s), "mission": str(m), "rank": int(r), "route": _m(route)}
            for s, m, r, route in zip(sysids, missions, ranks, routes, strict=True)
        ],
    }


def scenario_scene(
    scenario: Scenario,
    method: str,
    ranks: Sequence[int],
    *,
    control: bool = False,
    tiles: str | None = None,
) -> dict[str, Any]:
    """The scene of a live flight of ``scenario`` (routes start at each start point)."""
    fence = scenario.geofence
    return scene_dict(
        name=scenario.name,
        methods=[method],
        sysids=[s.sysid for s in scenario.vehicles],
        missions=[s.mission for s in scenario.vehicles],
        ranks=ranks,
        routes=[s.waypoints for s in scenario.vehicles],
        geofence=None if fence is None else (fence.min_xyz, fence.max_xyz),
        safe_m=scenario.safe_distance_m,
        collision_m=scenario.collision_distance_m,
        origin=(scenario.origin.lat_deg, scenario.origin.lon_deg),
        mode="live",
        control=control,
        tiles=tiles,
    )


def finite_or_none(x: Any) -> Any:
    """JSON has no NaN: unknown numbers become null (recursively through lists and dicts)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    return x
