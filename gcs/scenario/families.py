"""Symmetric swap scenarios: the hard case where everyone meets at one place at one time.

``circle_swap`` puts N drones on a circle, each flying to the antipodal point; ``grid_swap``
puts them on a square grid, each flying to its point reflection through the grid centre. All
routes cross the centre and, with the default speeds, all drones get there at about the same
moment, so every pair is on a collision course at once (the random crossings and the paper's
scenario are gentle next to this). Pure functions of ``(n, seed)``: the seed draws missions,
batteries, cruise speeds (circle) and an optional jitter, so a Monte Carlo evaluator can draw
many of them. Scale and separation distances are the paper's (collision 0.15 m, safe 0.5 m).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gcs.frames import Origin
from gcs.scenario.model import Scenario, VehicleSpec
from gcs.scenario.random_crossings import _MISSION_WEIGHTS, PAPER_RANKS

_ORIGIN = Origin(47.397742, 8.545594, 488.0)


def _missions_and_batteries(
    rng: np.random.Generator, n: int, battery_pct: tuple[float, float]
) -> tuple[list[str], np.ndarray]:
    names = list(_MISSION_WEIGHTS)
    w = np.array([_MISSION_WEIGHTS[m] for m in names])
    chosen = rng.choice(len(names), size=n, p=w / w.sum())
    bat = np.round(rng.uniform(*battery_pct, n), 1)
    return [names[int(c)] for c in chosen], bat


def _scenario(
    name: str,
    starts: np.ndarray,
    targets: np.ndarray,
    cruise: np.ndarray,
    rng: np.random.Generator,
    battery_pct: tuple[float, float],
    extra: dict,
) -> Scenario:
    missions, bat = _missions_and_batteries(rng, starts.shape[0], battery_pct)
    vehicles = [
        VehicleSpec(
            sysid=k + 1,
            mission=missions[k],
            battery_pct=float(bat[k]),
            start=starts[k].copy(),
            route=targets[k][None, :].copy(),
            cruise_speed_mps=round(float(cruise[k]), 4),
        )
        for k in range(starts.shape[0])
    ]
    return Scenario(
        name=name,
        path=Path("."),
        origin=_ORIGIN,
        collision_distance_m=0.15,
        safe_distance_m=0.5,
        vehicles=vehicles,
        ranks=dict(PAPER_RANKS),
        extra=extra,
    )


def circle_swap(
    n: int,
    seed: int = 0,
    *,
    radius_m: float | None = None,
    spacing_m: float = 0.8,
    cruise_mps: tuple[float, float] = (0.2, 0.35),
    same_speed: bool = True,
    altitude_m: float = 1.0,
    jitter_m: float = 0.0,
    battery_pct: tuple[float, float] = (10.0, 100.0),
) -> Scenario:
    """``n`` drones evenly on a circle at ``altitude_m``, each to the antipodal point on the
    ground. The radius defaults to the larger of 2 m and ``n spacing_m / 2 pi``. With
    ``same_speed`` one cruise speed is drawn for all (they all reach the centre together);
    otherwise each drone draws its own. ``jitter_m`` moves starts at random in the plane."""
    if n < 2:
        raise ValueError("circle_swap needs n >= 2")
    rng = np.random.default_rng(seed)
    r = float(radius_m) if radius_m is not None else max(2.0, n * spacing_m / (2.0 * math.pi))
    ang = 2.0 * math.pi * np.arange(n) / n
    ring = np.column_stack([np.cos(ang), np.sin(ang)]) * r
    starts_xy = ring + (rng.normal(0.0, jitter_m, (n, 2)) if jitter_m > 0 else 0.0)
    starts = np.column_stack([starts_xy, np.full(n, altitude_m)])
    targets = np.column_stack([-ring, np.zeros(n)])
    cruise = np.full(n, rng.uniform(*cruise_mps)) if same_speed else rng.uniform(*cruise_mps, n)
    extra = {"generator": "circle_swap", "seed": seed, "radius_m": r}
    return _scenario(
        f"circle-swap-{n}-seed{seed}", starts, targets, cruise, rng, battery_pct, extra
    )


def grid_points(n: int, spacing_m: float) -> np.ndarray:
    """The ``n`` points nearest the centre of the smallest square grid holding them, the
    centre point itself left out (its mirror image is itself), centred on the origin."""
    k = 1
    while k * k - (k % 2) < n:
        k += 1
    idx = (np.arange(k) - (k - 1) / 2.0) * spacing_m
    xx, yy = np.meshgrid(idx, idx, indexing="xy")
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    d = np.hypot(pts[:, 0], pts[:, 1])
    keep = d > 1e-9
    pts, d = pts[keep], d[keep]
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]), np.round(d, 9)))
    return pts[order[:n]]


def grid_swap(
    n: int = 24,
    seed: int = 0,
    *,
    spacing_m: float = 1.0,
    cruise_mps: tuple[float, float] = (0.2, 0.35),
    altitude_m: float = 1.0,
    jitter_m: float = 0.0,
    battery_pct: tuple[float, float] = (10.0, 100.0),
) -> Scenario:
    """``n`` drones on a square grid (24 = a 5x5 grid without its centre), each flying to its
    point reflection through the centre, on the ground. A drone's cruise speed grows with its
    distance to the centre (fastest at the corners, clipped to ``cruise_mps``) so that most of
    them reach the centre at the same moment."""
    if n < 2:
        raise ValueError("grid_swap needs n >= 2")
    rng = np.random.default_rng(seed)
    xy = grid_points(n, spacing_m)
    xy = xy + (rng.normal(0.0, jitter_m, xy.shape) if jitter_m > 0 else 0.0)
    d = np.hypot(xy[:, 0], xy[:, 1])
    lo, hi = cruise_mps
    cruise = np.clip(hi * d / d.max(), lo, hi)
    starts = np.column_stack([xy, np.full(n, altitude_m)])
    targets = np.column_stack([-xy, np.zeros(n)])
    extra = {"generator": "grid_swap", "seed": seed, "spacing_m": spacing_m}
    return _scenario(f"grid-swap-{n}-seed{seed}", starts, targets, cruise, rng, battery_pct, extra)
