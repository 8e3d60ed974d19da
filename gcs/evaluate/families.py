"""The scenario families the evaluator draws from, by name, and the ones not generated elsewhere.

Each family is a pure function ``(n, seed) -> Scenario`` at the paper's scale (collision
0.15 m, safe 0.5 m, cruise 0.2-0.35 m/s), so one law fits all of them. Random crossings and the
two swaps live in ``gcs.scenario``; opposing streams, overtaking, multi-waypoint routes,
all-equal priorities, the sphere swap, head-on lanes, dense boxes and the crossed lattice are
here because only the evaluator needs them. A drone whose target is in the air descends
straight below it after arriving, and the separation filter does not move a landing drone
aside, so the families with targets in the air keep every landing column apart from the rest.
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


def sphere_swap(n: int, seed: int = 0, *, spacing_m: float = 1.0) -> Scenario:
    """The circle swap in 3D: ``n`` drones on a sphere fly straight through its centre to
    their antipodes, in the air, then land below them. One cruise speed for all, so every
    drone reaches the centre at the same moment.

    Seen from above the drones stand on a square grid (turned and shifted by the seed), one
    checkerboard colour on the upper half of the sphere and the other on the lower half: a
    drone lands straight below its antipode once there, so two antipodes one above the other
    would land one drone on the other; on the grid every landing column is its own. The grid
    is ``spacing_m / sqrt 2`` wide, so drones on one half start at least ``spacing_m`` apart
    (the two halves meet at the equator, ``spacing_m / sqrt 2`` apart); the radius is the
    reach of the ``n`` grid points nearest the axis (at least 2 m), and the centre sits one
    radius plus 1 m up, so the lowest drone starts 1 m above the ground."""
    if n < 2:
        raise ValueError("sphere_swap needs n >= 2")
    rng = np.random.default_rng(seed)
    xy, upper = _checkerboard_disc(rng, n, spacing_m / math.sqrt(2.0))
    reach = float(np.hypot(xy[:, 0], xy[:, 1]).max())
    radius = max(2.0, reach)
    xy = xy * (radius / reach)
    rho2 = np.minimum(np.einsum("ij,ij->i", xy, xy), radius * radius)
    up = np.sqrt(radius * radius - rho2) * np.where(upper, 1.0, -1.0)
    centre = np.array([0.0, 0.0, radius + 1.0])
    offsets = np.column_stack([xy, up])
    starts, targets = centre + offsets, centre - offsets
    cruise = np.full(n, rng.uniform(*_CRUISE))
    extra = {"generator": "sphere_swap", "seed": seed, "radius_m": radius}
    return _scenario(f"sphere-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def _checkerboard_disc(
    rng: np.random.Generator, n: int, cell: float
) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` points of a square grid of ``cell`` (randomly shifted and turned) nearest
    the origin (n, 2), and which of them are one colour of its checkerboard (n,)."""
    side = math.ceil(math.sqrt(n / math.pi) * 2.0) + 4
    ij = np.stack(np.meshgrid(np.arange(-side, side + 1), np.arange(-side, side + 1)), -1)
    ij = ij.reshape(-1, 2)
    pts = (ij + rng.uniform(0.0, 1.0, 2)) * cell
    angle = rng.uniform(0.0, 2.0 * math.pi)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    pts = pts @ rot.T
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]), np.round(np.hypot(*pts.T), 9)))[:n]
    colour = (ij[order].sum(axis=1) + int(rng.integers(2))) % 2 == 0
    return pts[order], colour


def head_on_lanes(n: int, seed: int = 0, *, gap_m: float = 1.0, length_m: float = 6.0) -> Scenario:
    """Two files of drones in one single lane (the x axis, one height), nose to nose: half
    start west of the centre and fly east, half start east and fly west, ``gap_m`` apart
    within a file (jittered along the lane only); each flies level to where its opposite
    number started and lands below it. Everyone has to pass everyone coming the other way,
    and the leaders stop first, in the way of their own files. (``streams`` flies the same
    on many parallel lanes, down to the ground.)"""
    if n < 2:
        raise ValueError("head_on_lanes needs n >= 2")
    rng = np.random.default_rng(seed)
    half = n - n // 2
    k = np.arange(n)
    west = k < half
    depth = np.where(west, k, k - half)
    x = length_m / 2.0 + depth * gap_m
    sign = np.where(west, -1.0, 1.0)
    starts = np.column_stack([sign * x, np.zeros(n), np.full(n, 1.0)])
    starts[:, 0] += np.clip(rng.normal(0.0, 0.05 * gap_m, n), -0.15 * gap_m, 0.15 * gap_m)
    targets = np.column_stack([-sign * x, np.zeros(n), np.full(n, 1.0)])
    cruise = rng.uniform(*_CRUISE, n)
    extra = {"generator": "head_on_lanes", "seed": seed}
    return _scenario(f"lanes-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def dense_box(
    n: int, seed: int = 0, *, volume_m3: float = 1.5, height_m: float = 2.0, gap_m: float = 0.6
) -> Scenario:
    """``n`` random starts and ``n`` random targets in one box in the air (``height_m`` tall
    from 1 m up, ``volume_m3`` per drone), each drone flying to a target drawn for it, so
    routes cross in every direction and height. Starts keep ``gap_m`` from each other in
    space; targets keep it horizontally (a drone lands below its target after arriving, so
    two targets one above the other would land one drone on the other)."""
    if n < 2:
        raise ValueError("dense_box needs n >= 2")
    rng = np.random.default_rng(seed)
    side = math.sqrt(n * volume_m3 / height_m)
    lo, hi = np.array([-side / 2, -side / 2, 1.0]), np.array([side / 2, side / 2, 1.0 + height_m])
    starts = _spaced_in_box(rng, n, lo, hi, gap_m, dims=3)
    targets = _spaced_in_box(rng, n, lo, hi, gap_m, dims=2)
    cruise = rng.uniform(*_CRUISE, n)
    extra = {"generator": "dense_box", "seed": seed, "side_m": side, "height_m": height_m}
    return _scenario(f"box-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)


def _spaced_in_box(
    rng: np.random.Generator, n: int, lo: np.ndarray, hi: np.ndarray, gap: float, dims: int
) -> np.ndarray:
    """``n`` points uniform in the box [lo, hi] (3,), each at least ``gap`` from the others
    in its first ``dims`` coordinates (random sequential addition: a draw too close to one
    already kept is drawn again)."""
    pts = np.empty((n, 3))
    kept = 0
    for _ in range(1000 * n):
        p = rng.uniform(lo, hi)
        d = pts[:kept, :dims] - p[:dims]
        if kept == 0 or np.einsum("ij,ij->i", d, d).min() >= gap * gap:
            pts[kept] = p
            kept += 1
            if kept == n:
                return pts
    raise ValueError(f"cannot place {n} points {gap} m apart in the box")


def crossed_lattice(
    n: int, seed: int = 0, *, gap_m: float = 1.0, approach_m: float = 4.0
) -> Scenario:
    """A moving lattice crossed by an urgent drone: ``n - 1`` drones of rank 3 or more fly
    east as one square block ``gap_m`` apart, all at one cruise speed (one velocity), while
    one drone on a water mission (rank 1, the most urgent) with a low battery (10-20 %)
    flies north straight through them, timed to reach the block's path when the block's
    centre does (the seed shifts where it passes by up to half a gap either way). Everyone
    starts at 1 m and lands as far beyond the crossing as it started before it, so the block
    keeps its shape and one height all the way down."""
    if n < 2:
        raise ValueError("crossed_lattice needs n >= 2")
    rng = np.random.default_rng(seed)
    m = n - 1
    rows = max(1, math.ceil(math.sqrt(m)))
    k = np.arange(m)
    depth, row = k // rows, k % rows
    cols = int(depth.max()) + 1
    block = np.column_stack([-(depth - (cols - 1) / 2.0), row - (rows - 1) / 2.0]) * gap_m
    v_block, v_urgent = rng.uniform(*_CRUISE), rng.uniform(*_CRUISE)
    reach = approach_m + rows * gap_m / 2.0  # the urgent drone's way to the crossing
    lead = reach * v_block / v_urgent  # the block's way there in the same time
    offset = rng.uniform(-0.5, 0.5) * gap_m
    starts = np.vstack([np.column_stack([block[:, 0] - lead, block[:, 1]]), [offset, -reach]])
    ends = np.vstack([np.column_stack([block[:, 0] + lead, block[:, 1]]), [offset, reach]])
    starts = np.column_stack([starts, np.full(n, 1.0)])
    targets = np.column_stack([ends, np.zeros(n)])
    cruise = np.append(np.full(m, v_block), v_urgent)
    extra = {"generator": "crossed_lattice", "seed": seed, "urgent_sysid": n}
    sc = _scenario(f"lattice-{n}-seed{seed}", starts, targets, cruise, rng, _BATTERY, extra)
    return _with_urgent_last(sc, rng)


def _with_urgent_last(sc: Scenario, rng: np.random.Generator) -> Scenario:
    """The scenario with its last drone on the rank-1 mission and a low battery (10-20 %),
    every other drone on a mission of rank 3 or more (drawn)."""
    urgent = next(m for m, r in sc.ranks.items() if r == 1)
    rest = [m for m, r in sc.ranks.items() if r >= 3]
    vehicles = [
        dataclasses.replace(v, mission=rest[int(rng.integers(len(rest)))]) for v in sc.vehicles[:-1]
    ]
    low = round(float(rng.uniform(10.0, 20.0)), 1)
    vehicles.append(dataclasses.replace(sc.vehicles[-1], mission=urgent, battery_pct=low))
    return dataclasses.replace(sc, vehicles=vehicles)


Family = Callable[[int, int], Scenario]

#: the families whose drones start or end at many heights: a peer that flies in the plane
#: (ORCA) would stack drones of two heights on one spot, so it does not fly these
VOLUMETRIC = frozenset({"sphere", "box"})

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
    "sphere": sphere_swap,
    "lanes": head_on_lanes,
    "box": dense_box,
    "lattice": crossed_lattice,
}

MIN_N, MAX_N = 2, 2000


def family_scenario(family: str, n: int, seed: int) -> Scenario:
    """The scenario of ``family`` with ``n`` drones drawn from ``seed``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (known: {', '.join(FAMILIES)})")
    if not MIN_N <= n <= MAX_N:
        raise ValueError(f"size must be in [{MIN_N}, {MAX_N}], got {n}")
    return FAMILIES[family](n, seed)
