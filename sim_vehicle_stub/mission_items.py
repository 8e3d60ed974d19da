"""Mission items: what one is, how it travels (MISSION_ITEM / MISSION_ITEM_INT), which ones
a real autopilot accepts, and how ArduCopter rewrites them when it stores them.

Shared by the protocol side (``sim_vehicle_stub.mission_server``, which validates and stores
items) and the flying side (``sim_vehicle_stub.mission_executor``, which reads their frames and
commands), so neither has to import the other for these definitions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

PX4 = "px4"
ARDUPILOT = "ardupilot"

MISSION = mav.MAV_MISSION_TYPE_MISSION
FENCE = mav.MAV_MISSION_TYPE_FENCE
RALLY = mav.MAV_MISSION_TYPE_RALLY
MISSION_TYPES = (MISSION, FENCE, RALLY)

# Frames
GLOBAL_ABS = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
_GLOBAL_REL = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_GLOBAL = GLOBAL_ABS | _GLOBAL_REL
_NO_POSITION_FRAMES = _GLOBAL | {mav.MAV_FRAME_MISSION}

# Commands
CMD_WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT
CMD_LOITER_UNLIM = mav.MAV_CMD_NAV_LOITER_UNLIM
CMD_LOITER_TIME = mav.MAV_CMD_NAV_LOITER_TIME
CMD_RTL = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_LAND = mav.MAV_CMD_NAV_LAND
CMD_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
CMD_CHANGE_SPEED = mav.MAV_CMD_DO_CHANGE_SPEED
CMD_SET_MISSION_CURRENT = mav.MAV_CMD_DO_SET_MISSION_CURRENT

_POSITION_COMMANDS = frozenset(
    {CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_LAND, CMD_TAKEOFF}
)
_POSITIONLESS_COMMANDS = frozenset({CMD_RTL, CMD_CHANGE_SPEED})
# Commands whose lat/lon may be 0 (or NaN in a legacy item) meaning "where the vehicle is".
CURRENT_POSITION_OK = frozenset({CMD_LAND, CMD_TAKEOFF, CMD_LOITER_UNLIM, CMD_LOITER_TIME})
_FENCE_COMMANDS = frozenset(
    {
        mav.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
_RALLY_COMMANDS = frozenset({mav.MAV_CMD_NAV_RALLY_POINT})
SUPPORTED_COMMANDS = {
    MISSION: _POSITION_COMMANDS | _POSITIONLESS_COMMANDS,
    FENCE: _FENCE_COMMANDS,
    RALLY: _RALLY_COMMANDS,
}

_INVALID_PARAM = (
    mav.MAV_MISSION_INVALID_PARAM1,
    mav.MAV_MISSION_INVALID_PARAM2,
    mav.MAV_MISSION_INVALID_PARAM3,
    mav.MAV_MISSION_INVALID_PARAM4,
    mav.MAV_MISSION_INVALID_PARAM5_X,
    mav.MAV_MISSION_INVALID_PARAM6_Y,
    mav.MAV_MISSION_INVALID_PARAM7,
)


@dataclass(frozen=True)
class MissionItem:
    """One stored item, in MISSION_ITEM_INT terms (x/y are degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


def _is_global_frame(frame: int) -> bool:
    return frame in _GLOBAL


def _int_xy_from_legacy(frame: int, v: float) -> int:
    """Legacy MISSION_ITEM carries degrees (global) or metres (local) as float."""
    if not math.isfinite(v):
        return 0
    return round(v * 1e7) if _is_global_frame(frame) else round(v * 1e4)


def _legacy_xy_from_int(frame: int, v: int) -> float:
    return v * 1e-7 if _is_global_frame(frame) else v * 1e-4


def item_from_message(msg: mav.MAVLink_message) -> tuple[MissionItem, int | None]:
    """Normalise MISSION_ITEM / MISSION_ITEM_INT into a MissionItem.

    Returns the item and, when a field is malformed, the MAV_MISSION_RESULT that rejects it.
    """
    legacy = msg.get_type() == "MISSION_ITEM"
    bad: int | None = None
    if legacy:
        if _is_global_frame(msg.frame) or msg.frame == mav.MAV_FRAME_MISSION:
            nan_ok = msg.command not in _POSITION_COMMANDS - CURRENT_POSITION_OK
            for index, value in ((4, msg.x), (5, msg.y)):
                if math.isinf(value) or (math.isnan(value) and not nan_ok):
                    bad = bad or _INVALID_PARAM[index]
        x = _int_xy_from_legacy(msg.frame, msg.x)
        y = _int_xy_from_legacy(msg.frame, msg.y)
    else:
        x, y = int(msg.x), int(msg.y)
    item = MissionItem(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        current=int(msg.current),
        autocontinue=int(msg.autocontinue),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=x,
        y=y,
        z=float(msg.z),
        mission_type=int(getattr(msg, "mission_type", MISSION) or 0),
    )
    return item, bad


def validate_item(item: MissionItem, mission_type: int) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED, or the reason a real autopilot would give."""
    if item.command not in SUPPORTED_COMMANDS.get(mission_type, frozenset()):
        return mav.MAV_MISSION_UNSUPPORTED
    positional = item.command not in _POSITIONLESS_COMMANDS
    allowed_frames = _GLOBAL if positional else _NO_POSITION_FRAMES
    if item.frame not in allowed_frames:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    # NaN in param1..4 means "use the default" in MAVLink; infinities are never valid.
    for index, value in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(value):
            return _INVALID_PARAM[index]
    if positional:
        if not math.isfinite(item.z):
            return mav.MAV_MISSION_INVALID_PARAM7
        zero_position = item.x == 0 and item.y == 0
        if not (zero_position and item.command in CURRENT_POSITION_OK):
            if abs(item.x) > 900_000_000:
                return mav.MAV_MISSION_INVALID_PARAM5_X
            if abs(item.y) > 1_800_000_000:
                return mav.MAV_MISSION_INVALID_PARAM6_Y
    if item.command in (CMD_WAYPOINT, CMD_LOITER_TIME) and item.param1 < 0:
        return mav.MAV_MISSION_INVALID_PARAM1
    if item.command == CMD_WAYPOINT and item.param2 < 0:
        return mav.MAV_MISSION_INVALID_PARAM2
    if item.command == CMD_CHANGE_SPEED and not (
        math.isnan(item.param1) or int(item.param1) in (0, 1, 2, 3)
    ):
        return mav.MAV_MISSION_INVALID_PARAM1
    return mav.MAV_MISSION_ACCEPTED


# --- ArduPilot's storage -------------------------------------------------------------------
# ArduCopter packs every item into its own storage format (AP_Mission) and rebuilds the item
# from that on download; what a client reads back is that, not what it sent. Seen on a real
# ArduCopter 4.7 SITL: only the params a command uses are kept, in ArduPilot's types (hold
# times as uint16: 2.7 -> 2), all others read 0; NaN is refused except in param4 of
# WAYPOINT / LAND / TAKEOFF; altitudes are whole centimetres (truncated); commands without a
# position come back in frame 0 with x = y = z = 0; autocontinue is 1 for mission items and 0
# for fence and rally items; fence items keep only x/y and param1; rally points keep x/y and
# whole metres of altitude.

_AP_NAN_PARAM4_OK = frozenset({CMD_WAYPOINT, CMD_LAND, CMD_TAKEOFF})
_AP_PLAIN_FRAME = {
    mav.MAV_FRAME_MISSION: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
}


def _c_int(v: float) -> int:
    """A C float -> integer conversion (toward zero); NaN as 0."""
    return int(v) if math.isfinite(v) else 0


def _uint16(v: float) -> float:
    return float(_c_int(v) & 0xFFFF)


def _ap_centimetres(z: float) -> float:
    return float(np.float32(_c_int(float(np.float32(z) * np.float32(100.0)))) / np.float32(100.0))


def ardupilot_nan_result(item: MissionItem) -> int:
    """ArduPilot's check of a mission item's params: NaN only where it means "unset"."""
    if item.mission_type != MISSION:
        return mav.MAV_MISSION_ACCEPTED
    params = (item.param1, item.param2, item.param3, item.param4)
    for index, value in enumerate(params):
        if math.isnan(value) and not (index == 3 and item.command in _AP_NAN_PARAM4_OK):
            return _INVALID_PARAM[index]
    return mav.MAV_MISSION_ACCEPTED


def ardupilot_stored(item: MissionItem) -> MissionItem:
    """The item as ArduCopter reports it after storing it (see the comment above)."""
    if item.mission_type == FENCE:
        circle = item.command in (
            mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        )
        p1 = float(np.float32(item.param1)) if circle else float(_c_int(item.param1) & 0xFF)
        return replace(
            item, frame=mav.MAV_FRAME_GLOBAL, autocontinue=0, z=0.0,
            param1=p1, param2=0.0, param3=0.0, param4=0.0,
        )  # fmt: skip
    if item.mission_type == RALLY:
        return replace(
            item, frame=_AP_PLAIN_FRAME.get(item.frame, item.frame), autocontinue=0,
            z=float(_c_int(item.z)), param1=0.0, param2=0.0, param3=0.0, param4=0.0,
        )  # fmt: skip
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    cmd = item.command
    if cmd in (CMD_WAYPOINT, CMD_TAKEOFF):
        params = (_uint16(p1), 0.0, 0.0, 0.0)
    elif cmd == CMD_LOITER_UNLIM:
        radius = _uint16(abs(p3)) if math.isfinite(p3) else 0.0
        params = (0.0, 0.0, -radius if p3 < 0 else radius, 0.0)
    elif cmd == CMD_LOITER_TIME:
        params = (_uint16(p1), 0.0, -1.0 if p3 < 0 else 1.0, 1.0 if p4 > 0 else 0.0)
    elif cmd == CMD_LAND:
        params = (_uint16(p1), 0.0, 0.0, -1.0 if p4 < 0 else 1.0)
    elif cmd == CMD_CHANGE_SPEED:
        params = (float(_c_int(p1) & 0xFF), float(np.float32(p2)), float(np.float32(p3)), 0.0)
    else:  # RTL and anything else without stored params
        params = (0.0, 0.0, 0.0, 0.0)
    out = replace(item, autocontinue=1, param1=params[0], param2=params[1],
                  param3=params[2], param4=params[3])  # fmt: skip
    if cmd in _POSITION_COMMANDS:
        return replace(
            out, frame=_AP_PLAIN_FRAME.get(item.frame, item.frame), z=_ap_centimetres(item.z)
        )
    return replace(out, frame=mav.MAV_FRAME_GLOBAL, x=0, y=0, z=0.0)


def item_message(item: MissionItem, partner: tuple[int, int], use_int: bool) -> mav.MAVLink_message:
    if use_int:
        return mav.MAVLink_mission_item_int_message(
            partner[0], partner[1], item.seq, item.frame, item.command, item.current,
            item.autocontinue, item.param1, item.param2, item.param3, item.param4,
            item.x, item.y, item.z, item.mission_type,
        )  # fmt: skip
    return mav.MAVLink_mission_item_message(
        partner[0], partner[1], item.seq, item.frame, item.command, item.current,
        item.autocontinue, item.param1, item.param2, item.param3, item.param4,
        _legacy_xy_from_int(item.frame, item.x), _legacy_xy_from_int(item.frame, item.y),
        item.z, item.mission_type,
    )  # fmt: skip


def statustext(severity: int, text: str) -> mav.MAVLink_statustext_message:
    return mav.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0)


def partner_of(msg: mav.MAVLink_message) -> tuple[int, int]:
    """The (sysid, compid) a mission message came from: where its answers go."""
    return (msg.get_srcSystem(), msg.get_srcComponent())


def mission_type_of(msg: mav.MAVLink_message) -> int:
    """A message's plan type (MISSION when the field is absent: MAVLink 1 clients)."""
    return int(getattr(msg, "mission_type", MISSION) or 0)


def mission_ack(partner: tuple[int, int], result: int, mission_type: int) -> mav.MAVLink_message:
    return mav.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)
