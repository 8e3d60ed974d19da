"""Finding every scenario vehicle among the heartbeats: by sysid, on whichever link carries it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from gcs.link.session.registry import VehicleKey
from gcs.scenario.model import VehicleSpec
from gcs.swarm.options import FlightError


def split_global_sysid(sysid: int) -> tuple[int, int]:
    """Scenario sysids above 255 name vehicles on later links: (link index, sysid on it).

    Link k carries scenario sysids 255*k + 1 .. 255*k + 255, so a 500-vehicle scenario
    flies over two links with the sysids each autopilot really has.
    """
    return (sysid - 1) // 255, (sysid - 1) % 255 + 1


def match_vehicles(
    specs: Sequence[VehicleSpec],
    keys: list[VehicleKey | None],
    seen: Mapping[VehicleKey, Any],
    n_links: int,
) -> list[int]:
    """Fill ``keys[i]`` for each scenario vehicle seen so far; returns the indices missing.

    A scenario with any sysid above 255 numbers vehicles globally: sysid s is vehicle
    (s-1)%255+1 on link (s-1)//255. Otherwise a scenario sysid is found on whichever link
    carries it; the same sysid on two links is refused as ambiguous once all are seen.
    """
    missing: list[int] = []
    by_sysid: dict[int, list[VehicleKey]] = {}
    for heard in seen:
        by_sysid.setdefault(heard[1], []).append(heard)
    global_numbering = any(s.sysid > 255 for s in specs)
    for i, spec in enumerate(specs):
        if keys[i] is not None:
            continue
        key: VehicleKey | None = None
        if global_numbering:
            k, local = split_global_sysid(spec.sysid)
            key = (k, local) if k < n_links and (k, local) in seen else None
        elif spec.sysid in by_sysid:
            key = by_sysid[spec.sysid][0]
        if key is None:
            missing.append(i)
            continue
        keys[i] = key
    if not missing and not global_numbering:
        twice = sorted(s for s, found in by_sysid.items() if len(found) > 1)
        wanted = [s for s in twice if any(v.sysid == s for v in specs)]
        if wanted:
            raise FlightError(
                f"sysid(s) {', '.join(map(str, wanted))} answer on more than one link; "
                "number the scenario globally (link k carries sysids 255*k+1..255*k+255)"
            )
    return missing
