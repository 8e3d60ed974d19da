"""Potential collision points: where the plan itself puts two drones too close.

The paper's "potential collision points" (its figs. 5-7 and 17-19) are the places where two
planned routes, flown at cruise speed without any avoidance, would bring two drones closer than
the safe distance. They depend only on the plan (routes, cruise speeds, a common start), so the
same points appear for every method, and the figures show how each method got past them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from gcs.results.metrics import RunRecord, pair_spells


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


_DENSE_MAX_N = 300  # above this many drones, pairs come from a KD-tree per sample


def _pairs_within(p: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """Every (tick, i, j, distance) with i < j closer than ``radius``; (T, N, 3) positions,
    NaN (unknown) never pairs. Dense in time chunks for small swarms, KD-tree for big ones."""
    t_count, n = p.shape[:2]
    found: list[tuple[np.ndarray, ...]] = []
    if n <= _DENSE_MAX_N:
        ii, jj = np.triu_indices(n, k=1)
        chunk = max(1, 2_000_000 // max(1, ii.size))
        for a in range(0, t_count, chunk):
            block = p[a : a + chunk]
            d = np.linalg.norm(block[:, ii] - block[:, jj], axis=2)
            tk, pk = np.nonzero(np.nan_to_num(d, nan=np.inf) < radius)
            found.append((tk + a, ii[pk], jj[pk], d[tk, pk]))
    else:
        for k in range(t_count):
            ok = np.flatnonzero(np.all(np.isfinite(p[k]), axis=1))
            if ok.size < 2:
                continue
            pairs = cKDTree(p[k, ok]).query_pairs(radius, output_type="ndarray")
            if pairs.size:
                i, j = ok[pairs[:, 0]], ok[pairs[:, 1]]
                d = np.linalg.norm(p[k, i] - p[k, j], axis=1)
                keep = d < radius
                found.append((np.full(int(keep.sum()), k), i[keep], j[keep], d[keep]))
    if not found:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty, np.zeros(0)
    tk, i, j, d = (np.concatenate(parts) for parts in zip(*found, strict=True))
    return tk.astype(np.int64), i.astype(np.int64), j.astype(np.int64), d


def potential_collisions(record: RunRecord, radius: float | None = None) -> list[dict[str, Any]]:
    """Pairs whose plans come closer than ``radius`` (default: the safe distance), one entry
    per spell, at its closest planned moment: ``t``, ``sysids`` [a, b],
    ``planned_distance_m``, ``point`` (the planned midpoint), and ``flown_min_distance_m``
    (the pair's closest approach in the record within the spell +- 5 s). Sorted by time."""
    radius = record.safe_distance_m if radius is None else float(radius)
    if record.n < 2 or record.t.size == 0:
        return []
    plan = planned_positions(record)
    out = []
    for spell in pair_spells(*_pairs_within(plan, radius)):
        k, i, j = spell.k, spell.i, spell.j
        window = (record.t >= record.t[spell.first_k] - 5.0) & (
            record.t <= record.t[spell.last_k] + 5.0
        )
        flown = np.linalg.norm(record.p[window, i] - record.p[window, j], axis=1)
        flown = flown[np.isfinite(flown)]
        out.append(
            {
                "t": float(record.t[k]),
                "sysids": [int(record.sysid[i]), int(record.sysid[j])],
                "planned_distance_m": spell.distance,
                "point": ((plan[k, i] + plan[k, j]) / 2.0).tolist(),
                "flown_min_distance_m": float(flown.min()) if flown.size else None,
            }
        )
    return sorted(out, key=lambda c: (c["t"], c["sysids"]))
