"""Potential collision points: where the plan itself puts two drones too close.

The paper's "potential collision points" (its figs. 5-7 and 17-19) are the places where two
planned routes, flown at cruise speed without any avoidance, would bring two drones closer than
the safe distance. They depend only on the plan (routes, cruise speeds, a common start), so the
same points appear for every method, and the figures show how each method got past them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gcs.metrics import RunRecord


def planned_positions(record: RunRecord) -> np.ndarray:
    """(T, N, 3) where each drone would be at the record's sample times had it flown its route
    at cruise speed from the first sample on, then waited at the target."""
    t = np.asarray(record.t, dtype=float) - (float(record.t[0]) if record.t.size else 0.0)
    out = np.full((t.size, record.n, 3), np.nan)
    for i in range(record.n):
        route = np.asarray(record.route[i], dtype=float).reshape(-1, 3)
        speed = float(record.cruise_speed[i])
        if route.shape[0] == 0 or not np.all(np.isfinite(route)):
            continue
        if route.shape[0] == 1 or not np.isfinite(speed) or speed <= 0:
            out[:, i] = route[0]
            continue
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
        s = np.minimum(speed * t, along[-1])
        for d in range(3):
            out[:, i, d] = np.interp(s, along, route[:, d])
    return out


def potential_collisions(record: RunRecord, radius: float | None = None) -> list[dict[str, Any]]:
    """Pairs whose plans come closer than ``radius`` (default: the safe distance), one entry
    per spell, at its closest planned moment: ``t``, ``sysids`` [a, b],
    ``planned_distance_m``, ``point`` (the planned midpoint), and ``flown_min_distance_m``
    (the pair's closest approach in the record within the spell +- 5 s). Sorted by time."""
    radius = record.safe_distance_m if radius is None else float(radius)
    plan = planned_positions(record)
    n = record.n
    if n < 2 or record.t.size == 0:
        return []
    ii, jj = np.triu_indices(n, k=1)
    d_plan = np.linalg.norm(plan[:, ii] - plan[:, jj], axis=2)  # (T, P)
    d_flown = np.linalg.norm(record.p[:, ii] - record.p[:, jj], axis=2)
    below = np.nan_to_num(d_plan, nan=np.inf) < radius
    out = []
    for k in np.flatnonzero(below.any(axis=0)):
        edges = np.diff(np.concatenate([[0], below[:, k].astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            m = a + int(np.argmin(d_plan[a:b, k]))
            window = (record.t >= record.t[a] - 5.0) & (record.t <= record.t[b - 1] + 5.0)
            flown = d_flown[window, k]
            flown = flown[np.isfinite(flown)]
            i, j = int(ii[k]), int(jj[k])
            out.append(
                {
                    "t": float(record.t[m]),
                    "sysids": [int(record.sysid[i]), int(record.sysid[j])],
                    "planned_distance_m": float(d_plan[m, k]),
                    "point": ((plan[m, i] + plan[m, j]) / 2.0).tolist(),
                    "flown_min_distance_m": float(flown.min()) if flown.size else None,
                }
            )
    return sorted(out, key=lambda c: (c["t"], c["sysids"]))
