"""The scenario families the evaluator draws from, by name, and the ones not generated elsewhere.

Each family is a pure function ``(n, seed) -> Scenario`` at the paper's scale (collision
0.15 m, safe 0.5 m, cruise 0.2-0.35 m/s), so one law fits all of them. Random crossings and the
two swaps live in ``gcs.scenario``; opposing streams, overtaking, multi-waypoint routes and
all-equal priorities are here because only the evaluator needs them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from gcs.scenario.families import _scenario, circle_swap, grid_swap
from gcs.scenario.model import Scenario
from gcs.scenario.random_crossings import random_crossing

#: fastest cruise speed any family draws: the law of every family is scaled to it
CRUISE_TOP_MPS = 0.35
_CRUISE = (0.2, CRUISE_TOP_MPS)
_BATTERY = (10.0, 100.0)


def opposing_streams(
    n: int, seed: int = 0, *, gap_m: float = 1.0, length_m: float = 6.0
) -> Scenario:
    """Two blocks of drones flying head-on through each other on shared lanes: half start
    west and fly east, half start east and fly west, ``gap_m`` apart in both directions;
    each lands where its opposite number started (on the ground)."""
    if n < 2:
        raise ValueError("opposing_streams needs n >= 2")
    rng = np.random.default_rng(seed)
    half = n - n // 2
    lanes = max(1, math.ceil(math.sqrt(half)))
    k = np.arange(n)
    west = k < half
    idx = np.where(west, k, k - half)
    lane, depth = idx % lanes, idx // lanes
    y = (lane - (lanes - 1) / 2.0) * gap_m
    x = length_m / 2.0 + depth * gap_m
    sign = np.where(west, -1.0, 1.0)
    starts = np.column_stack([sign * x, y, np.full(n, 1.0)])
    starts[:, :2] += rng.normal(0.0, 0.05 * gap_m, (n, 2))
    targets = np.column_stack([-sign * x, y, np.zeros(n)])
    cruise = rng.uniform(*_CRUISE, n)
    extra = {"generator": "opposing_streams", "seed": seed}
    return _scenario(f"streams-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def overtaking(n: int, seed: int = 0, *, gap_m: float = 1.0, lane_m: float = 1.5) -> Scenario:
    """Lanes of four drones in line astern, slowest in front and fastest behind, all flying
    the same distance along their lane: every faster drone has to overtake the slower ones."""
    if n < 2:
        raise ValueError("overtaking needs n >= 2")
    rng = np.random.default_rng(seed)
    per_lane = 4
    k = np.arange(n)
    lane, place = k // per_lane, k % per_lane  # place 0 leads
    lanes = int(lane.max()) + 1
    y = (lane - (lanes - 1) / 2.0) * lane_m
    x0 = -place * gap_m
    distance = 8.0
    starts = np.column_stack([x0, y, np.full(n, 1.0)])
    targets = np.column_stack([x0 + distance, y, np.zeros(n)])
    lo, hi = _CRUISE
    frac = place / (per_lane - 1)
    cruise = np.clip(lo + (hi - lo) * frac + rng.normal(0.0, 0.01, n), lo, hi)
    extra = {"generator": "overtaking", "seed": seed}
    return _scenario(f"overtaking-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def multi_waypoint(n: int, seed: int = 0, *, via: int = 2) -> Scenario:
    """Random crossings whose routes pass ``via`` random points inside the square first, so
    drones turn, meet each other on several legs and follow routes, not straight lines."""
    sc = random_crossing(n, seed)
    side = float(sc.extra["side_m"])
    rng = np.random.default_rng([seed, 7])
    vehicles = []
    for v in sc.vehicles:
        pts = rng.uniform(0.2 * side, 0.8 * side, (via, 2))
        mids = np.column_stack([pts, rng.uniform(0.8, 1.5, via)])
        vehicles.append(dataclasses.replace(v, route=np.vstack([mids, v.route])))
    extra = {**sc.extra, "generator": "multi_waypoint", "via": via}
    return dataclasses.replace(sc, name=f"waypoints-{n}-seed{seed}", vehicles=vehicles, extra=extra)


def equal_priority(n: int, seed: int = 0) -> Scenario:
    """Random crossings where every mission has rank 1: the order falls to battery and sysid."""
    sc = random_crossing(n, seed)
    ranks = dict.fromkeys(sc.ranks, 1)
    extra = {**sc.extra, "generator": "equal_priority"}
    return dataclasses.replace(sc, name=f"equal-{n}-seed{seed}", ranks=ranks, extra=extra)


Family = Callable[[int, int], Scenario]

#: family name -> generator; the names `gcs evaluate --family` accepts
FAMILIES: dict[str, Family] = {
    "crossing": random_crossing,
    "circle": circle_swap,
    "grid": grid_swap,
    "streams": opposing_streams,
    "overtaking": overtaking,
    "waypoints": multi_waypoint,
    "equal": equal_priority,
}

MIN_N, MAX_N = 2, 2000


def family_scenario(family: str, n: int, seed: int) -> Scenario:
    """The scenario of ``family`` with ``n`` drones drawn from ``seed``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (known: {', '.join(FAMILIES)})")
    if not MIN_N <= n <= MAX_N:
        raise ValueError(f"size must be in [{MIN_N}, {MAX_N}], got {n}")
    return FAMILIES[family](n, seed)
