"""QGroundControl's text waypoint format (QGC WPL 110): one tab-separated item per line."""

from __future__ import annotations

import math
from pathlib import Path

from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_items import (
    FRAME_GLOBAL,
    MAV_CMD_NAV_WAYPOINT,
    MissionItem,
    MissionPlan,
    _check_f32,
    _check_item,
    _check_xy_range,
    _clip_int,
    _f32_text,
    _params_to_xy,
    _reseq,
    _xy_text,
)

WPL_HEADER = "QGC WPL 110"


WPL_FIELDS = 12


def parse_waypoints(text: str, path: str | Path = "<waypoints>") -> MissionPlan:
    """Parse a ``QGC WPL 110`` file: a header line, then 12 tab-separated fields per item."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        first = lines[0].strip() if lines else ""
        raise ScenarioError(f"{path}: line 1: expected '{WPL_HEADER}', found {first[:40]!r}")
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cols = line.split("\t") if "\t" in line else line.split()
        cols = [c.strip() for c in cols]
        if len(cols) != WPL_FIELDS:
            raise ScenarioError(
                f"{path}: line {lineno}: expected {WPL_FIELDS} fields, found {len(cols)}"
            )
        where = f"{path}: line {lineno}"
        try:
            seq, current, frame, command = (int(c) for c in cols[:4])
            autocontinue = int(cols[11])
        except ValueError:
            raise ScenarioError(
                f"{where}: seq, current, frame, command and autocontinue must be integers"
            ) from None
        try:
            p = [float(c) for c in cols[4:11]]
        except ValueError:
            raise ScenarioError(f"{where}: params and coordinates must be numbers") from None
        if any(math.isinf(v) for v in p):
            raise ScenarioError(f"{where}: infinite value")
        for k, v in enumerate(p):
            _check_f32(where, f"param{k + 1}", v)
        if seq != len(items):
            raise ScenarioError(f"{where}: seq {_clip_int(seq)}, expected {len(items)}")
        if current not in (0, 1) or autocontinue not in (0, 1):
            raise ScenarioError(f"{where}: current and autocontinue must be 0 or 1")
        home_row = seq == 0 and command == MAV_CMD_NAV_WAYPOINT
        if home_row and math.isnan(p[6]):
            raise ScenarioError(f"{where}: the home row's altitude is not a number (nan)")
        _check_item(where, command, frame, p[4], p[5], home_row=home_row)
        x, y = _params_to_xy(frame, p[4], p[5])
        _check_xy_range(where, frame, x, y)
        items.append(
            MissionItem(
                seq=seq,
                frame=frame,
                command=command,
                current=current,
                autocontinue=autocontinue,
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x=x,
                y=y,
                z=p[6],
            )
        )
    if not items:
        raise ScenarioError(f"{path}: no mission items")
    home = None
    first = items[0]
    home_is_item0 = first.seq == 0 and first.command == MAV_CMD_NAV_WAYPOINT and first.is_global
    if home_is_item0 and (first.x, first.y) != (0, 0):  # (0, 0): home not known
        home = (first.lat_deg, first.lon_deg, first.z)
    return MissionPlan(items=items, home=home, home_is_item0=home_is_item0, source=Path(str(path)))


def format_waypoints(plan: MissionPlan) -> str:
    """``QGC WPL 110`` text. Without a home item 0, one is written from ``plan.home``."""
    items = list(plan.items)
    if not plan.home_is_item0:
        lat, lon, alt = plan.home if plan.home is not None else (0.0, 0.0, 0.0)
        home = MissionItem(
            seq=0,
            frame=FRAME_GLOBAL,
            command=MAV_CMD_NAV_WAYPOINT,
            current=1,
            x=round(lat * 1e7),
            y=round(lon * 1e7),
            z=alt,
        )
        items = [home] + [_reseq(it, it.seq + 1) for it in items]
    rows = [WPL_HEADER]
    for it in items:
        x, y = _xy_text(it)
        cols = [
            str(it.seq),
            str(it.current),
            str(it.frame),
            str(it.command),
            _f32_text(it.param1),
            _f32_text(it.param2),
            _f32_text(it.param3),
            _f32_text(it.param4),
            x,
            y,
            _f32_text(it.z),
            str(it.autocontinue),
        ]
        rows.append("\t".join(cols))
    return "\n".join(rows) + "\n"
