"""Random crossing scenarios: N drones flying across one shared square area at once.

Starts lie on the edge of a square, targets (on the ground) on the edge of a smaller square
with the same centre, each target on a different side than its start, so the routes cross
inside the area. Starts are spaced at least ``min_gap_m`` apart along the edge and so are
targets. Missions and batteries are random; everything is fixed by ``seed``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs.frames import Origin
from gcs.scenario.model import Scenario, VehicleSpec

#: mission type -> rank of the paper's priority file (1 = most urgent)
PAPER_RANKS: dict[str, int] = {
    "water": 1,
    "medicine": 2,
    "food": 3,
    "clothes": 3,
    "monitoring": 3,
}
_MISSION_WEIGHTS = {"water": 0.1, "medicine": 0.1, "food": 0.8 / 3, "clothes": 0.8 / 3}
_MISSION_WEIGHTS["monitoring"] = 1.0 - sum(_MISSION_WEIGHTS.values())


def _spaced_on_perimeter(rng: np.random.Generator, n: int, perimeter: float, gap: float):
    """n sorted positions along a closed loop, every neighbouring pair >= gap apart."""
    free = perimeter - n * gap
    if free <= 0:
        raise ValueError(f"cannot place {n} points {gap} m apart on a {perimeter:.1f} m edge")
    u = np.sort(rng.uniform(0.0, free, n))
    return (u + np.arange(n) * gap + rng.uniform(0.0, perimeter)) % perimeter


def _perimeter_point(s: np.ndarray, side: float, centre: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) and side index (0 south, 1 east, 2 north, 3 west) of loop positions s."""
    k = np.floor(s / side).astype(int) % 4
    a = s - np.floor(s / side) * side
    half = side / 2.0
    x = np.select([k == 0, k == 1, k == 2, k == 3], [a - half, half, half - a, -half])
    y = np.select([k == 0, k == 1, k == 2, k == 3], [-half, a - half, half, half - a])
    return np.stack([x + centre, y + centre], axis=1), k


def random_crossing(
    n: int,
    seed: int = 0,
    *,
    side_m: float | None = None,
    min_gap_m: float = 1.0,
    cruise_mps: tuple[float, float] = (0.2, 0.35),
    start_alt_m: tuple[float, float] = (0.5, 1.5),
    battery_pct: tuple[float, float] = (10.0, 100.0),
    origin: Origin | None = None,
) -> Scenario:
    """A scenario of ``n`` drones crossing a square of ``side_m`` (default grows with n).

    Scale and separation distances match the paper's scenario (collision 0.15 m, safe 0.5 m),
    so the default law constants apply unchanged.
    """
    if n < 1:
        raise ValueError("random_crossing needs n >= 1")
    rng = np.random.default_rng(seed)
    side = float(side_m) if side_m is not None else max(6.0, 0.4 * n * min_gap_m)
    inner = 0.8 * side
    centre = side / 2.0
    s_start = _spaced_on_perimeter(rng, n, 4.0 * side, min_gap_m)
    s_target = _spaced_on_perimeter(rng, n, 4.0 * inner, min_gap_m)
    xy_s, side_s = _perimeter_point(s_start, side, centre)
    xy_t, side_t = _perimeter_point(s_target, inner, centre)
    perm = rng.permutation(n)
    for _ in range(100 * n):  # repair: no target on its start's side
        same = np.flatnonzero(side_s == side_t[perm])
        if same.size == 0 or n == 1:
            break
        a = same[0]
        b = int(rng.integers(n))
        perm[a], perm[b] = perm[b], perm[a]
    missions = list(_MISSION_WEIGHTS)
    weights = np.array([_MISSION_WEIGHTS[m] for m in missions])
    chosen = rng.choice(len(missions), size=n, p=weights / weights.sum())
    vehicles = []
    for i in range(n):
        z0 = float(rng.uniform(*start_alt_m))
        start = np.array([xy_s[i, 0], xy_s[i, 1], z0])
        target = np.array([xy_t[perm[i], 0], xy_t[perm[i], 1], 0.0])
        vehicles.append(
            VehicleSpec(
                sysid=i + 1,
                mission=missions[int(chosen[i])],
                battery_pct=round(float(rng.uniform(*battery_pct)), 1),
                start=start,
                route=target[None, :],
                cruise_speed_mps=round(float(rng.uniform(*cruise_mps)), 4),
            )
        )
    return Scenario(
        name=f"random-crossing-{n}-seed{seed}",
        path=Path("."),
        origin=origin or Origin(47.397742, 8.545594, 488.0),
        collision_distance_m=0.15,
        safe_distance_m=0.5,
        vehicles=vehicles,
        ranks=dict(PAPER_RANKS),
        extra={"generator": "random_crossing", "seed": seed, "side_m": side},
    )
