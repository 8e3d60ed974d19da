"""Mission items and plans as MAVLink carries them: frames, commands, and the checks every
file format shares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from gcs.scenario.errors import ScenarioError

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


FLOAT32_MAX = float(np.finfo(np.float32).max)


_FLOAT32_ROUNDS_TO_INF = 2.0**128 - 2.0**103  # the smallest double float32 rounds to inf


INT32_MIN = -(2**31)


INT32_MAX = 2**31 - 1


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


def _reseq(item: MissionItem, seq: int) -> MissionItem:
    values = {f.name: getattr(item, f.name) for f in fields(item)}
    values["seq"] = seq
    return MissionItem(**values)
