"""QGroundControl mission files (`.plan` JSON and `QGC WPL 110` `.waypoints`) read and written.

Items are held as exactly the fields of MAVLink MISSION_ITEM_INT (params and z rounded to
float32, x/y as integers), so a mission parsed from a file, uploaded, and downloaded again can be
compared item by item with ``==``. Every malformed file raises ``ScenarioError`` with one line
naming the file and the line (``.waypoints``) or the JSON item (``.plan``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.frames import Origin
from gcs.scenario.errors import ScenarioError

# --- MAVLink numbers -----------------------------------------------------------------------

MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2

FRAME_GLOBAL = 0  # altitude AMSL
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2  # no position: params 5..7 are plain values
FRAME_GLOBAL_RELATIVE_ALT = 3  # altitude above home
FRAME_LOCAL_ENU = 4
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
FRAME_GLOBAL_TERRAIN_ALT = 10
FRAME_GLOBAL_TERRAIN_ALT_INT = 11

GLOBAL_FRAMES = frozenset(
    {
        FRAME_GLOBAL,
        FRAME_GLOBAL_RELATIVE_ALT,
        FRAME_GLOBAL_INT,
        FRAME_GLOBAL_RELATIVE_ALT_INT,
        FRAME_GLOBAL_TERRAIN_ALT,
        FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
LOCAL_FRAMES = frozenset(
    {
        FRAME_LOCAL_NED,
        FRAME_LOCAL_ENU,
        FRAME_LOCAL_OFFSET_NED,
        FRAME_BODY_NED,
        FRAME_BODY_OFFSET_NED,
    }
)
KNOWN_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES | {FRAME_MISSION}
AMSL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
TERRAIN_FRAMES = frozenset({FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT})

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_LOITER_TURNS = 18
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LOITER_TO_ALT = 31
MAV_CMD_NAV_SPLINE_WAYPOINT = 82
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
MAV_CMD_NAV_RALLY_POINT = 5100

# Commands a mission file may hold (number -> MAVLink name). Anything else is rejected, so a
# typo in a hand-written file never reaches a vehicle as an unknown command.
MAV_CMD_NAMES: dict[int, str] = {
    16: "NAV_WAYPOINT",
    17: "NAV_LOITER_UNLIM",
    18: "NAV_LOITER_TURNS",
    19: "NAV_LOITER_TIME",
    20: "NAV_RETURN_TO_LAUNCH",
    21: "NAV_LAND",
    22: "NAV_TAKEOFF",
    23: "NAV_LAND_LOCAL",
    24: "NAV_TAKEOFF_LOCAL",
    30: "NAV_CONTINUE_AND_CHANGE_ALT",
    31: "NAV_LOITER_TO_ALT",
    82: "NAV_SPLINE_WAYPOINT",
    84: "NAV_VTOL_TAKEOFF",
    85: "NAV_VTOL_LAND",
    92: "NAV_GUIDED_ENABLE",
    93: "NAV_DELAY",
    94: "NAV_PAYLOAD_PLACE",
    112: "CONDITION_DELAY",
    113: "CONDITION_CHANGE_ALT",
    114: "CONDITION_DISTANCE",
    115: "CONDITION_YAW",
    176: "DO_SET_MODE",
    177: "DO_JUMP",
    178: "DO_CHANGE_SPEED",
    179: "DO_SET_HOME",
    181: "DO_SET_RELAY",
    182: "DO_REPEAT_RELAY",
    183: "DO_SET_SERVO",
    184: "DO_REPEAT_SERVO",
    189: "DO_LAND_START",
    195: "DO_SET_ROI_LOCATION",
    196: "DO_SET_ROI_WPNEXT_OFFSET",
    197: "DO_SET_ROI_NONE",
    201: "DO_SET_ROI",
    202: "DO_DIGICAM_CONFIGURE",
    203: "DO_DIGICAM_CONTROL",
    205: "DO_MOUNT_CONTROL",
    206: "DO_SET_CAM_TRIGG_DIST",
    207: "DO_FENCE_ENABLE",
    208: "DO_PARACHUTE",
    211: "DO_GRIPPER",
    212: "DO_AUTOTUNE_ENABLE",
    214: "DO_SET_CAM_TRIGG_INTERVAL",
    1000: "DO_GIMBAL_MANAGER_PITCHYAW",
    2000: "IMAGE_START_CAPTURE",
    2001: "IMAGE_STOP_CAPTURE",
    2500: "VIDEO_START_CAPTURE",
    2501: "VIDEO_STOP_CAPTURE",
    3000: "DO_VTOL_TRANSITION",
    5001: "NAV_FENCE_POLYGON_VERTEX_INCLUSION",
    5002: "NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
    5003: "NAV_FENCE_CIRCLE_INCLUSION",
    5004: "NAV_FENCE_CIRCLE_EXCLUSION",
    5100: "NAV_RALLY_POINT",
}

# Navigation commands whose params 5/6 are a position the vehicle flies to.
POSITION_COMMANDS = frozenset({16, 17, 18, 19, 31, 82})
# Take-off and landing: a zero latitude/longitude means "where the vehicle is".
POSITION_OPTIONAL_COMMANDS = frozenset({21, 22, 84, 85})
FENCE_COMMANDS = frozenset({5001, 5002, 5003, 5004})

WPL_HEADER = "QGC WPL 110"
WPL_FIELDS = 12
PLAN_FILE_VERSION = 1
PLAN_MISSION_VERSION = 2


FLOAT32_MAX = float(np.finfo(np.float32).max)
_FLOAT32_ROUNDS_TO_INF = 2.0**128 - 2.0**103  # the smallest double float32 rounds to inf
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


def _check_f32(where: str, name: str, value: float) -> None:
    """MISSION_ITEM_INT carries params and z as float32: a larger value would arrive as inf."""
    if math.isfinite(value) and abs(value) >= _FLOAT32_ROUNDS_TO_INF:
        raise ScenarioError(f"{where}: {name} {value:g} is beyond the float32 range")


def _check_xy_range(where: str, frame: int, x: int, y: int) -> None:
    """x/y travel as int32 (degE7, or metres x 1e4 in local frames)."""
    for name, v in (("param5/x", x), ("param6/y", y)):
        if not INT32_MIN <= v <= INT32_MAX:
            raise ScenarioError(
                f"{where}: {name} does not fit MISSION_ITEM_INT's int32 (frame {frame})"
            )


def _f32(value: float) -> float:
    """Round to float32 as MISSION_ITEM_INT carries params and z (NaN stays NaN)."""
    return float(np.float32(value))


def _f32_text(value: float) -> str:
    """Shortest text that reads back as the same float32."""
    if math.isnan(value):
        return "nan"
    return np.format_float_positional(np.float32(value), trim="-")


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One MISSION_ITEM_INT (without the target ids), as uploaded and as read back."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude degE7 for global frames
    y: int = 0  # longitude degE7 for global frames
    z: float = 0.0
    mission_type: int = MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, _f32(getattr(self, name)))
        for name in ("seq", "frame", "command", "current", "autocontinue", "x", "y"):
            object.__setattr__(self, name, int(getattr(self, name)))

    def __eq__(self, other: object) -> bool:
        """Field-by-field equality; NaN params (QGC's "unset") compare equal to each other."""
        if not isinstance(other, MissionItem):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, float):
                if not _same_float(a, b):
                    return False
            elif a != b:
                return False
        return True

    def __hash__(self) -> int:
        return hash((self.seq, self.frame, self.command, self.x, self.y, self.mission_type))

    @property
    def command_name(self) -> str:
        return MAV_CMD_NAMES.get(self.command, str(self.command))

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def params(self) -> list[float]:
        """The seven params in QGC order (param5/6 decoded from x/y, param7 = z)."""
        return [self.param1, self.param2, self.param3, self.param4, *_xy_to_params(self), self.z]

    def differences(self, other: MissionItem) -> list[str]:
        """Names of fields that differ (for a read-back check that says what went wrong)."""
        out = []
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            same = _same_float(a, b) if isinstance(a, float) else a == b
            if not same:
                out.append(f"{f.name}: {a!r} != {b!r}")
        return out


@dataclass
class MissionPlan:
    """A mission file's content: mission, fence and rally items plus file-level settings.

    For ``.waypoints`` files item 0 is, by the ArduPilot convention, the home position and stays
    in ``items`` (``home_is_item0`` is then True) so the file round-trips unchanged.
    """

    items: list[MissionItem]
    fence: list[MissionItem] = field(default_factory=list)
    rally: list[MissionItem] = field(default_factory=list)
    home: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
    home_is_item0: bool = False
    cruise_speed_mps: float | None = None
    hover_speed_mps: float | None = None
    source: Path | None = None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionPlan):
            return NotImplemented
        return (
            self.items == other.items
            and self.fence == other.fence
            and self.rally == other.rally
            and self.home_is_item0 == other.home_is_item0
            and _same_home(self.home, other.home)
            and self.cruise_speed_mps == other.cruise_speed_mps
            and self.hover_speed_mps == other.hover_speed_mps
        )

    @property
    def nav_items(self) -> list[MissionItem]:
        """Mission items without the home entry of a ``.waypoints`` file."""
        return self.items[1:] if self.home_is_item0 else list(self.items)


def _same_home(a: tuple | None, b: tuple | None) -> bool:
    if a is None or b is None:
        return a is b
    return all(abs(x - y) < 1e-9 for x, y in zip(a, b, strict=True))


# --- helpers shared by both formats --------------------------------------------------------


def _params_to_xy(frame: int, p5: float, p6: float) -> tuple[int, int]:
    """Params 5/6 -> MISSION_ITEM_INT x/y: degE7 for global frames, metres x 1e4 for local."""
    p5 = 0.0 if math.isnan(p5) else p5
    p6 = 0.0 if math.isnan(p6) else p6
    if frame in GLOBAL_FRAMES:
        return round(p5 * 1e7), round(p6 * 1e7)
    if frame in LOCAL_FRAMES:
        return round(p5 * 1e4), round(p6 * 1e4)
    return round(p5), round(p6)


def _xy_to_params(item: MissionItem) -> tuple[float, float]:
    if item.frame in GLOBAL_FRAMES:
        return item.x / 1e7, item.y / 1e7
    if item.frame in LOCAL_FRAMES:
        return item.x / 1e4, item.y / 1e4
    return float(item.x), float(item.y)


def _xy_text(item: MissionItem) -> tuple[str, str]:
    if item.frame in GLOBAL_FRAMES:
        return f"{item.x / 1e7:.7f}", f"{item.y / 1e7:.7f}"
    if item.frame in LOCAL_FRAMES:
        return f"{item.x / 1e4:.4f}", f"{item.y / 1e4:.4f}"
    return str(item.x), str(item.y)


def _clip_int(value: int) -> str:
    """An integer for an error line: a huge one is not printed in full."""
    return str(value) if abs(value) < 10**12 else "(a huge integer)"


def _check_item(
    where: str, command: int, frame: int, p5: float, p6: float, home_row: bool = False
) -> None:
    """Reject unknown commands/frames, navigation items without coordinates and coordinates
    that are not a place (|lat| > 90, |lon| > 180) wherever a global frame gives them."""
    if command not in MAV_CMD_NAMES:
        raise ScenarioError(f"{where}: unknown MAV_CMD {_clip_int(command)}")
    if frame not in KNOWN_FRAMES:
        raise ScenarioError(f"{where}: unknown MAV_FRAME {_clip_int(frame)}")
    needs_position = command in POSITION_COMMANDS or command in FENCE_COMMANDS
    if command == MAV_CMD_NAV_RALLY_POINT:
        needs_position = True
    if home_row:  # a .waypoints home row: (0, 0) is how QGC writes "home not known yet"
        needs_position = False
    if needs_position and (math.isnan(p5) or math.isnan(p6)):
        raise ScenarioError(f"{where}: {MAV_CMD_NAMES[command]} has no coordinates")
    # any latitude/longitude given in a global frame must be one (take-off and landing too)
    if frame in GLOBAL_FRAMES and (abs(p5) > 90.0 or abs(p6) > 180.0):
        raise ScenarioError(f"{where}: latitude/longitude {p5:g}, {p6:g} out of range")
    if needs_position and frame in GLOBAL_FRAMES and p5 == 0.0 and p6 == 0.0:
        raise ScenarioError(f"{where}: {MAV_CMD_NAMES[command]} has no coordinates (0, 0)")


def load_mission(path: str | Path) -> MissionPlan:
    """Read a ``.plan`` or ``.waypoints`` file (chosen by its suffix, else by its content)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: mission file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read mission file ({exc})") from None
    if path.suffix.lower() == ".plan":
        return parse_plan(text, path)
    if path.suffix.lower() in (".waypoints", ".txt", ".mission"):
        return parse_waypoints(text, path)
    if text.lstrip().startswith("{"):
        return parse_plan(text, path)
    return parse_waypoints(text, path)


def save_mission(plan: MissionPlan, path: str | Path) -> None:
    """Write ``plan`` as ``.plan`` or ``.waypoints`` according to the suffix of ``path``."""
    path = Path(path)
    if path.suffix.lower() == ".plan":
        path.write_text(format_plan(plan), encoding="utf-8")
    else:
        path.write_text(format_waypoints(plan), encoding="utf-8")


# --- QGC WPL 110 ---------------------------------------------------------------------------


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


def _reseq(item: MissionItem, seq: int) -> MissionItem:
    values = {f.name: getattr(item, f.name) for f in fields(item)}
    values["seq"] = seq
    return MissionItem(**values)


# --- QGroundControl .plan ------------------------------------------------------------------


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


# --- mission -> route in the shared frame --------------------------------------------------


def mission_route_enu(
    plan: MissionPlan,
    origin: Origin,
    start_enu: NDArray[np.float64] | None = None,
    where: str | None = None,
) -> NDArray[np.float64]:
    """The positions a mission flies through, as (K, 3) ENU metres from ``origin``.

    Relative-altitude frames are above the plan's home (or the origin when the file has no
    home); AMSL frames are converted through the origin altitude. Take-off/landing without
    coordinates happen above/below the previous point (the start for the first). Return to
    launch flies to above home at the current altitude, then down to home. Items that do not
    move the vehicle are skipped.
    """
    label = where or str(plan.source or "<mission>")
    home_alt = plan.home[2] if plan.home is not None else origin.alt_m
    prev = None if start_enu is None else np.asarray(start_enu, dtype=float)
    points: list[NDArray[np.float64]] = []
    for it in plan.nav_items:
        cmd = it.command
        if cmd not in POSITION_COMMANDS | POSITION_OPTIONAL_COMMANDS | {20}:
            continue
        item_where = f"{label}: item {it.seq}"
        if cmd != MAV_CMD_NAV_RETURN_TO_LAUNCH and it.frame in TERRAIN_FRAMES:
            raise ScenarioError(f"{item_where}: terrain-relative altitude is not supported")
        if cmd != MAV_CMD_NAV_RETURN_TO_LAUNCH and it.frame not in GLOBAL_FRAMES:
            raise ScenarioError(f"{item_where}: frame {it.frame} is not a global frame")
        if cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if plan.home is None:
                raise ScenarioError(f"{item_where}: RETURN_TO_LAUNCH without a home position")
            lat, lon, alt = plan.home
            point = origin.to_enu(lat, lon, alt)
            if prev is not None and prev[2] > point[2]:  # fly home at altitude, then descend
                above = np.array([point[0], point[1], prev[2]])
                if not np.allclose(above, prev, atol=1e-6):
                    points.append(above)
                prev = above
        else:
            alt = it.z + (home_alt if it.frame in RELATIVE_FRAMES else 0.0)
            if cmd == MAV_CMD_NAV_LAND:
                alt = home_alt if it.frame in RELATIVE_FRAMES else it.z
            if it.x == 0 and it.y == 0:
                if prev is None:
                    raise ScenarioError(f"{item_where}: {it.command_name} has no coordinates")
                point = np.array([prev[0], prev[1], alt - origin.alt_m])
            else:
                point = origin.to_enu(it.lat_deg, it.lon_deg, alt)
        point = np.asarray(point, dtype=float)
        if prev is None or not np.allclose(point, prev, atol=1e-6):
            points.append(point)
        prev = point
    if not points:
        raise ScenarioError(f"{label}: mission has no navigation items with a position")
    return np.vstack(points)


def fence_bounds_enu(
    plan: MissionPlan, origin: Origin, where: str | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Horizontal (x, y) bounding box in ENU of the plan's inclusion fences.

    Exclusion zones cannot be expressed as a box and are refused rather than silently dropped.
    """
    label = where or str(plan.source or "<mission>")
    if not plan.fence:
        raise ScenarioError(f"{label}: geoFence: no polygons or circles")
    corners = []
    for it in plan.fence:
        if it.command in (5002, 5004):
            raise ScenarioError(f"{label}: geoFence: exclusion zones are not supported")
        centre = origin.to_enu(it.lat_deg, it.lon_deg, origin.alt_m)[:2]
        r = it.param1 if it.command == 5003 else 0.0
        corners += [centre - r, centre + r]
    pts = np.vstack(corners)
    return pts.min(axis=0), pts.max(axis=0)
