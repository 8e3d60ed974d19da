"""Synthetic runs for the report and tlog tests.

Straight-line flights of the paper's scenario 1 at the paper's cruise speeds, with an
optional sideways bump per drone so travel and real distances differ, and an optional hover
phase before departure as a real flight has after takeoff.
"""

from __future__ import annotations

import numpy as np

from gcs.frames import Origin
from gcs.results.metrics import RunRecord

ORIGIN = Origin(47.397742, 8.545594, 488.0)
PAPER_VEHICLES = [  # sysid, mission, rank, battery %, start, target, cruise speed (m/s)
    (1, "clothes", 3, 10.0, (1.5, 0.0, 0.5), (3.0, 4.0, 0.0), 4.3012 / 17.03),
    (2, "food", 3, 30.0, (0.0, 2.0, 0.5), (3.0, 1.5, 0.0), 3.0822 / 11.69),
    (3, "water", 1, 20.0, (3.0, 0.0, 0.5), (0.0, 1.0, 0.0), 3.2016 / 13.90),
    (4, "medicine", 2, 90.0, (0.0, 4.0, 0.5), (3.0, 0.0, 0.0), 5.0249 / 21.30),
    (5, "monitoring", 3, 40.0, (1.5, 4.0, 0.5), (0.0, 0.0, 0.0), 4.3012 / 13.51),
]


def straight_run(
    method: str = "priority",
    bumps: dict[int, float] | None = None,
    dt: float = 0.05,
    hover_s: float = 0.0,
    tail_s: float = 2.0,
    vehicles: list[tuple] | None = None,
) -> RunRecord:
    """Every drone flies its start -> target line at cruise speed from t = hover_s, with a
    sideways half-sine bump of ``bumps[sysid]`` metres; it hovers at the start before."""
    vehicles = vehicles or PAPER_VEHICLES
    bumps = bumps or {}
    t_fly = max(np.linalg.norm(np.subtract(v[5], v[4])) / v[6] for v in vehicles)
    t = np.arange(0.0, hover_s + t_fly * 1.3 + tail_s, dt)
    n = len(vehicles)
    p = np.zeros((t.size, n, 3))
    for i, (sysid, _m, _r, _b, start, target, speed) in enumerate(vehicles):
        start, target = np.asarray(start, float), np.asarray(target, float)
        line = target - start
        length = float(np.linalg.norm(line))
        side = np.array([-line[1], line[0], 0.0])
        side /= max(np.linalg.norm(side), 1e-12)
        s = np.clip((t - hover_s) * speed / length, 0.0, 1.0)  # progress along the line
        bump = bumps.get(sysid, 0.0) * np.sin(np.pi * s)
        p[:, i] = start + s[:, None] * line + bump[:, None] * side
    v = np.gradient(p, t, axis=0)
    battery = np.stack([v_[3] - 0.05 * t for v_ in vehicles], axis=1)
    return RunRecord(
        scenario="paper-scenario-1",
        method=method,
        sysid=np.array([v_[0] for v_ in vehicles], dtype=np.int64),
        mission=[v_[1] for v_ in vehicles],
        priority_rank=np.array([v_[2] for v_ in vehicles], dtype=np.int64),
        route=[np.array([v_[4], v_[5]], dtype=float) for v_ in vehicles],
        cruise_speed=np.array([v_[6] for v_ in vehicles], dtype=float),
        t=t,
        p=p,
        v=v,
        battery=battery,
        collision_distance_m=0.15,
        safe_distance_m=0.5,
    )


HEAD_ON = [  # two drones on one line at one altitude, meeting in the middle
    (1, "food", 3, 50.0, (0.0, 0.0, 1.0), (4.0, 0.0, 1.0), 0.5),
    (2, "water", 1, 50.0, (4.0, 0.0, 1.0), (0.0, 0.0, 1.0), 0.5),
]
