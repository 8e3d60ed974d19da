"""The one classic-vs-priority comparison (the paper's Tables 7 and 8), for tables and figures."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def finite(value: Any) -> float | None:
    """A finite float, or None for missing, non-numeric or non-finite values."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def comparison_rows(
    classic: Sequence[Mapping[str, Any]], priority: Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """Per drone present in both runs (matched by sysid, in classic's order): travel distance
    and time of both and what priority saved (classic minus priority, positive = priority
    shorter / faster). None where a run has no finite value (e.g. the drone did not arrive)."""
    by_sysid = {int(v["sysid"]): v for v in priority}
    rows = []
    for c in classic:
        p = by_sysid.get(int(c["sysid"]))
        if p is None:
            continue
        cd, pd = finite(c.get("travel_distance_m")), finite(p.get("travel_distance_m"))
        ct, pt = finite(c.get("travel_time_s")), finite(p.get("travel_time_s"))
        rows.append(
            {
                "sysid": int(c["sysid"]),
                "mission": c.get("mission") or p.get("mission") or "",
                "real_distance_m": finite(c.get("real_distance_m")),
                "classic_distance_m": cd,
                "priority_distance_m": pd,
                "distance_saved_m": None if cd is None or pd is None else cd - pd,
                "classic_time_s": ct,
                "priority_time_s": pt,
                "time_saved_s": None if ct is None or pt is None else ct - pt,
            }
        )
    return rows
