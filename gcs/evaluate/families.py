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


def four_way(n: int, seed: int = 0, *, gap_m: float = 1.0, length_m: float = 6.0) -> Scenario:
    """A four-way intersection: a quarter of the drones in each of four blocks (west, south,
    east, north of the centre, ``gap_m`` apart), each block flying straight across to land
    where the opposite block started; the four streams meet in the middle at once."""
    if n < 4:
        raise ValueError("four_way needs n >= 4")
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    arm = k % 4
    idx = k // 4
    per_arm = math.ceil(n / 4)
    lanes = max(1, math.ceil(math.sqrt(per_arm)))
    lane, depth = idx % lanes, idx // lanes
    across = (lane - (lanes - 1) / 2.0) * gap_m
    along = length_m / 2.0 + depth * gap_m
    angle = arm * (math.pi / 2.0)
    out = np.column_stack([np.cos(angle), np.sin(angle)])  # from the centre to the block
    side = np.column_stack([-np.sin(angle), np.cos(angle)])
    start_xy = out * along[:, None] + side * across[:, None]
    start_xy += rng.normal(0.0, 0.05 * gap_m, (n, 2))
    target_xy = -out * along[:, None] + side * across[:, None]
    starts = np.column_stack([start_xy, np.full(n, 1.0)])
    targets = np.column_stack([target_xy, np.zeros(n)])
    cruise = rng.uniform(*_CRUISE, n)
    extra = {"generator": "four_way", "seed": seed}
    return _scenario(f"four-way-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def pad_grid(
    n: int, seed: int = 0, *, pad_spacing_m: float = 0.6, ring_spacing_m: float = 0.8
) -> Scenario:
    """Congestion onto a tight landing grid: ``n`` drones on a ring fly inwards, each to a
    pad of a square grid whose pads sit ``pad_spacing_m`` apart, closer than the law's
    avoidance radius (1 m) but farther than the safe distance (0.5 m), so every pad is
    reachable. Pads are handed out around the ring (the seed turns the hand-out), so drones
    cross little, and everyone converges on one small area at once."""
    if n < 2:
        raise ValueError("pad_grid needs n >= 2")
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    cells = np.array([(i, j) for i in range(side) for j in range(side)], float)[:n]
    pads = (cells - cells.mean(axis=0)) * pad_spacing_m
    extent = float(np.abs(pads).max()) if n > 1 else 0.0
    r = max(extent + 3.0, n * ring_spacing_m / (2.0 * math.pi))
    ang = 2.0 * math.pi * np.arange(n) / n
    starts = np.column_stack([np.cos(ang) * r, np.sin(ang) * r, np.full(n, 1.0)])
    by_angle = np.argsort(np.arctan2(pads[:, 1], pads[:, 0]), kind="stable")
    pads = pads[np.roll(by_angle, int(rng.integers(n)))]
    targets = np.column_stack([pads, np.zeros(n)])
    cruise = rng.uniform(*_CRUISE, n)
    extra = {"generator": "pad_grid", "seed": seed, "pad_spacing_m": pad_spacing_m}
    return _scenario(f"pads-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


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
    "four-way": four_way,
    "pads": pad_grid,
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
