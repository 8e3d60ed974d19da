"""QGroundControl's JSON .plan format: mission, geofence and rally points in one file."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_items import (
    AMSL_FRAMES,
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MAV_CMD_NAV_RALLY_POINT,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_RALLY,
    MissionItem,
    MissionPlan,
    _check_f32,
    _check_item,
    _check_xy_range,
    _f32_text,
    _params_to_xy,
    _xy_to_params,
)

PLAN_FILE_VERSION = 1


PLAN_MISSION_VERSION = 2


def _expect(cond: bool, message: str) -> None:
    if not cond:
        raise ScenarioError(message)


def _number(value: Any, where: str, *, allow_null: bool = False) -> float:
    if value is None and allow_null:
        return math.nan
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    _expect(ok, f"{where}: expected a number, found {_json_snippet(value)}")
    try:
        number = float(value)
    except OverflowError:  # an integer with hundreds of digits
        raise ScenarioError(f"{where}: number out of range") from None
    if math.isinf(number) or (math.isnan(number) and not allow_null):
        raise ScenarioError(f"{where}: not a finite number")
    return number


def _json_snippet(value: Any) -> str:
    """The start of a JSON value for an error line (never fails, whatever the value)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**40:
        return "a huge integer"
    return json.dumps(value)[:40]


#: Longer integers than any field needs become inf, so the field's own check names it.
_JSON_INT_MAX_DIGITS = 400


def _json_int(digits: str) -> int | float:
    """JSON integer literal -> int; an absurdly long one -> +-inf (Python would refuse
    more than 4300 digits with a ValueError that cannot say which field it was)."""
    if len(digits.lstrip("-")) > _JSON_INT_MAX_DIGITS:
        return -math.inf if digits.startswith("-") else math.inf
    return int(digits)


def parse_plan(text: str, path: str | Path = "<plan>") -> MissionPlan:
    """Parse a QGroundControl ``.plan`` (JSON, fileType "Plan", version 1, mission version 2)."""
    try:
        doc = json.loads(text, parse_int=_json_int)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: line {exc.lineno}: invalid JSON ({exc.msg})") from None
    except RecursionError:
        raise ScenarioError(f"{path}: JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit
        raise ScenarioError(f"{path}: invalid JSON ({' '.join(str(exc).split())[:80]})") from None
    _expect(isinstance(doc, dict), f"{path}: top level must be a JSON object")
    _expect(doc.get("fileType") == "Plan", f'{path}: fileType: expected "Plan"')
    _expect_version(doc.get("version"), PLAN_FILE_VERSION, f"{path}: version")
    mission = doc.get("mission")
    _expect(isinstance(mission, dict), f"{path}: mission: missing or not an object")
    _expect_version(mission.get("version"), PLAN_MISSION_VERSION, f"{path}: mission.version")
    raw_items = mission.get("items")
    _expect(isinstance(raw_items, list), f"{path}: mission.items: missing or not a list")
    items = [
        _plan_item(raw, f"{path}: mission.items[{i}]", seq=i) for i, raw in enumerate(raw_items)
    ]
    home_raw = mission.get("plannedHomePosition")
    home = None
    if home_raw is not None:
        where = f"{path}: mission.plannedHomePosition"
        _expect(
            isinstance(home_raw, list) and len(home_raw) == 3, f"{where}: expected [lat, lon, alt]"
        )
        lat, lon, alt = (_number(v, where) for v in home_raw)
        _expect(
            abs(lat) <= 90.0 and abs(lon) <= 180.0,
            f"{where}: latitude/longitude {lat:g}, {lon:g} out of range",
        )
        _check_f32(where, "altitude", alt)
        home = (lat, lon, alt)
    cruise = mission.get("cruiseSpeed")
    hover = mission.get("hoverSpeed")
    cruise_v = None if cruise is None else _number(cruise, f"{path}: mission.cruiseSpeed")
    hover_v = None if hover is None else _number(hover, f"{path}: mission.hoverSpeed")
    fence = _plan_fence(doc.get("geoFence"), f"{path}: geoFence")
    rally = _plan_rally(doc.get("rallyPoints"), f"{path}: rallyPoints")
    return MissionPlan(
        items=items,
        fence=fence,
        rally=rally,
        home=home,
        cruise_speed_mps=cruise_v,
        hover_speed_mps=hover_v,
        source=Path(str(path)),
    )


def _expect_version(found: Any, expected: int, where: str) -> None:
    """A format version this reader knows, or an error saying which one it found."""
    _expect(found == expected, f"{where}: expected {expected}, found {_json_snippet(found)}")


def _plan_item(raw: Any, where: str, seq: int) -> MissionItem:
    _expect(isinstance(raw, dict), f"{where}: expected an object")
    kind = raw.get("type")
    if kind == "ComplexItem":
        pattern = raw.get("complexItemType", "?")
        pattern = pattern[:40] if isinstance(pattern, str) else _json_snippet(pattern)
        raise ScenarioError(
            f"{where}: ComplexItem '{pattern}' is not supported; "
            "convert it to simple waypoints in QGroundControl first"
        )
    _expect(
        kind == "SimpleItem", f'{where}: type: expected "SimpleItem", found {_json_snippet(kind)}'
    )
    for key in ("command", "frame", "params"):
        _expect(key in raw, f"{where}: {key}: missing")
    command = raw["command"]
    frame = raw["frame"]
    _expect(
        isinstance(command, int) and not isinstance(command, bool),
        f"{where}: command: not an integer",
    )
    _expect(
        isinstance(frame, int) and not isinstance(frame, bool), f"{where}: frame: not an integer"
    )
    params = raw["params"]
    _expect(
        isinstance(params, list) and len(params) == 7,
        f"{where}: params: expected a list of 7 values",
    )
    p = [_number(v, f"{where}: params[{k}]", allow_null=True) for k, v in enumerate(params)]
    for k, v in enumerate(p):
        _check_f32(where, f"params[{k}]", v)
    _check_item(where, command, frame, p[4], p[5])
    auto = raw.get("autoContinue", True)
    _expect(isinstance(auto, bool), f"{where}: autoContinue: expected true or false")
    x, y = _params_to_xy(frame, p[4], p[5])
    _check_xy_range(where, frame, x, y)
    z = p[6]
    return MissionItem(
        seq=seq,
        frame=frame,
        command=command,
        current=0,
        autocontinue=int(auto),
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        x=x,
        y=y,
        z=0.0 if math.isnan(z) else z,
    )


def _latlon(value: Any, where: str) -> tuple[float, float]:
    _expect(isinstance(value, list) and len(value) >= 2, f"{where}: expected [lat, lon]")
    lat, lon = _number(value[0], where), _number(value[1], where)
    _expect(abs(lat) <= 90.0 and abs(lon) <= 180.0, f"{where}: latitude/longitude out of range")
    return lat, lon


def _plan_fence(raw: Any, where: str) -> list[MissionItem]:
    """geoFence polygons and circles -> fence items (mission_type 1), in file order."""
    if raw is None:
        return []
    _expect(isinstance(raw, dict), f"{where}: expected an object")
    out: list[MissionItem] = []
    polygons = raw.get("polygons", [])
    circles = raw.get("circles", [])
    _expect(isinstance(polygons, list), f"{where}.polygons: expected a list")
    _expect(isinstance(circles, list), f"{where}.circles: expected a list")
    for i, poly in enumerate(polygons):
        w = f"{where}.polygons[{i}]"
        _expect(isinstance(poly, dict), f"{w}: expected an object")
        vertices = poly.get("polygon")
        _expect(isinstance(vertices, list) and len(vertices) >= 3, f"{w}.polygon: need >= 3 points")
        inclusion = poly.get("inclusion", True)
        _expect(isinstance(inclusion, bool), f"{w}.inclusion: expected true or false")
        cmd = (
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            if inclusion
            else MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        )
        for k, vertex in enumerate(vertices):
            lat, lon = _latlon(vertex, f"{w}.polygon[{k}]")
            out.append(
                MissionItem(
                    seq=len(out),
                    frame=FRAME_GLOBAL,
                    command=cmd,
                    param1=len(vertices),
                    x=round(lat * 1e7),
                    y=round(lon * 1e7),
                    mission_type=MISSION_TYPE_FENCE,
                )
            )
    for i, circ in enumerate(circles):
        w = f"{where}.circles[{i}]"
        _expect(isinstance(circ, dict), f"{w}: expected an object")
        body = circ.get("circle")
        _expect(isinstance(body, dict), f"{w}.circle: expected an object")
        lat, lon = _latlon(body.get("center"), f"{w}.circle.center")
        radius = _number(body.get("radius"), f"{w}.circle.radius")
        _check_f32(f"{w}.circle", "radius", radius)
        _expect(radius > 0, f"{w}.circle.radius: must be > 0")
        inclusion = circ.get("inclusion", True)
        _expect(isinstance(inclusion, bool), f"{w}.inclusion: expected true or false")
        cmd = (
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inclusion else MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        )
        out.append(
            MissionItem(
                seq=len(out),
                frame=FRAME_GLOBAL,
                command=cmd,
                param1=radius,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                mission_type=MISSION_TYPE_FENCE,
            )
        )
    return out


def _plan_rally(raw: Any, where: str) -> list[MissionItem]:
    if raw is None:
        return []
    _expect(isinstance(raw, dict), f"{where}: expected an object")
    points = raw.get("points", [])
    _expect(isinstance(points, list), f"{where}.points: expected a list")
    out = []
    for i, pt in enumerate(points):
        w = f"{where}.points[{i}]"
        _expect(isinstance(pt, list) and len(pt) == 3, f"{w}: expected [lat, lon, alt]")
        lat, lon = _latlon(pt, w)
        alt = _number(pt[2], w)
        _check_f32(w, "altitude", alt)
        out.append(
            MissionItem(
                seq=i,
                frame=FRAME_GLOBAL_RELATIVE_ALT,
                command=MAV_CMD_NAV_RALLY_POINT,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=alt,
                mission_type=MISSION_TYPE_RALLY,
            )
        )
    return out


def _json_float(value: float) -> float | None:
    """float32 value -> the shortest JSON number that reads back the same; NaN -> null."""
    if math.isnan(value):
        return None
    number = float(_f32_text(value))
    return int(number) if number.is_integer() else number


def format_plan(plan: MissionPlan) -> str:
    """QGroundControl ``.plan`` JSON for ``plan`` (a ``.waypoints`` home item becomes the home)."""
    items = plan.nav_items
    base = 1 if plan.home_is_item0 else 0
    json_items = []
    for it in items:
        p5, p6 = _xy_to_params(it)
        params = [_json_float(v) for v in (it.param1, it.param2, it.param3, it.param4)]
        if it.is_global:
            params += [round(p5, 7), round(p6, 7)]
        else:
            params += [p5, p6]
        params.append(_json_float(it.z))
        alt_mode = 2 if it.frame in AMSL_FRAMES else 1
        json_items.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": _json_float(it.z),
                "AltitudeMode": alt_mode,
                "autoContinue": bool(it.autocontinue),
                "command": it.command,
                "doJumpId": it.seq - base + 1,
                "frame": it.frame,
                "params": params,
                "type": "SimpleItem",
            }
        )
    home = list(plan.home) if plan.home is not None else [0.0, 0.0, 0.0]
    mission: dict[str, Any] = {
        "firmwareType": 0,
        "globalPlanAltitudeMode": 1,
        "items": json_items,
        "plannedHomePosition": home,
        "vehicleType": 2,
        "version": PLAN_MISSION_VERSION,
    }
    if plan.cruise_speed_mps is not None:
        mission["cruiseSpeed"] = plan.cruise_speed_mps
    if plan.hover_speed_mps is not None:
        mission["hoverSpeed"] = plan.hover_speed_mps
    doc = {
        "fileType": "Plan",
        "geoFence": _fence_json(plan.fence),
        "groundStation": "swarm-gcs",
        "mission": mission,
        "rallyPoints": {
            "points": [[it.lat_deg, it.lon_deg, _json_float(it.z)] for it in plan.rally],
            "version": 2,
        },
        "version": PLAN_FILE_VERSION,
    }
    return json.dumps(doc, indent=4) + "\n"


def _fence_json(fence: Iterable[MissionItem]) -> dict[str, Any]:
    polygons: list[dict[str, Any]] = []
    circles: list[dict[str, Any]] = []
    pending: list[MissionItem] = []
    for it in fence:
        if it.command in (5001, 5002):
            pending.append(it)
            if len(pending) >= int(it.param1):
                polygons.append(
                    {
                        "inclusion": it.command == 5001,
                        "polygon": [[p.lat_deg, p.lon_deg] for p in pending],
                        "version": 1,
                    }
                )
                pending = []
        elif it.command in (5003, 5004):
            circles.append(
                {
                    "circle": {"center": [it.lat_deg, it.lon_deg], "radius": it.param1},
                    "inclusion": it.command == 5003,
                    "version": 1,
                }
            )
    return {"circles": circles, "polygons": polygons, "version": 2}
