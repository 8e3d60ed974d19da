"""How each autopilot stores mission items: what to send it, and what it will report back.

An autopilot does not keep a MISSION_ITEM_INT as sent. It packs each item into its own storage
format and rebuilds an item from that on download, so a faithful read-back differs from the
upload in predictable ways. A read-back check that ignores this either fails on every real
vehicle or has to ignore so much that it misses real corruption. So each flavour has one
``StorageRules``: ``prepare`` (the item as it must be sent) and ``stored`` (the item the vehicle
will report after storing it); the check compares ``stored(prepare(item))`` with the read-back,
field by field, and everything the vehicle does keep must match exactly.

ArduPilot (``AP_Mission`` and the fence / rally loaders, ArduCopter 4.7; every rule below was
seen on real SITL, see ``tests/system/test_upload_sitl.py``):

- seq 0 of the mission is home: the vehicle reports its own home there (all zeros before it
  has one), so it is not compared.
- Only the params a command uses are stored, in the type ArduPilot keeps them in; all others
  read back 0. E.g. NAV_WAYPOINT keeps param1 (hold time) as a 16-bit integer (2.7 -> 2,
  70000 -> 4464), DO_CHANGE_SPEED keeps params 1-3, NAV_LOITER_TIME reports param3 as the
  turn direction (+1 / -1) and param4 as 0/1.
- NaN is only accepted in param4 of NAV_WAYPOINT / NAV_LAND / NAV_TAKEOFF (params 3-4 of
  VTOL_LAND); anywhere else it is refused with MAV_MISSION_INVALID_PARAMn. ``prepare`` sends 0
  there instead, the value ArduPilot stores for an unused param anyway.
- Commands with a position keep x/y as sent and the altitude in whole centimetres, truncated
  toward zero (10.456 -> 10.45); the frame comes back as the plain variant (GLOBAL_INT -> GLOBAL,
  RELATIVE_ALT_INT -> RELATIVE_ALT, MISSION -> GLOBAL). Commands without a position (DO_*,
  CONDITION_*, NAV_RETURN_TO_LAUNCH) come back with frame 0 and x = y = z = 0.
- autocontinue reads back 1 for mission items and 0 for fence and rally items.
- Fence items keep x/y and param1 (vertex count as an integer, circle radius as a float);
  frame reads back 0, z and params 2-4 read back 0.
- Rally points keep x/y and the altitude in whole metres (truncated); frame is GLOBAL or
  RELATIVE_ALT (the INT variant comes back plain); params read back 0.

PX4 (measured on PX4 1.15 SITL with the example .plan and .waypoints): items are kept as sent,
the INT and float frame variants counting as equal, except that fence items read back with
autocontinue 0. Any other autopilot is compared as PX4.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from typing import TypedDict, Unpack

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.scenario.mission_items import MissionItem

#: INT and float frame variants mean the same; autopilots report either on read-back.
FRAME_CANON = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY


def _f32(v: float) -> float:
    return float(np.float32(v))


def _trunc(v: float) -> int:
    """C's float -> integer conversion (toward zero); NaN taken as 0."""
    return 0 if not math.isfinite(v) else int(v)


def _u8(v: float) -> float:
    return float(_trunc(v) % 256)


def _u16(v: float) -> float:
    return float(_trunc(v) % 65536)


def _i8(v: float) -> float:
    return float((_trunc(v) + 128) % 256 - 128)


def _i16(v: float) -> float:
    return float((_trunc(v) + 32768) % 65536 - 32768)


def _sign(v: float) -> float:
    """ArduPilot's loiter direction flag, reported as -1 (counter-clockwise) or +1."""
    return -1.0 if v < 0 else 1.0


def _flag(v: float) -> float:
    """A 0/1 flag stored as ``value > 0``."""
    return 1.0 if v > 0 else 0.0


def _signed_u16(v: float) -> float:
    """A radius kept as a 16-bit magnitude with the sign in the loiter direction flag."""
    mag = _u16(abs(v)) if math.isfinite(v) else 0.0
    return -mag if v < 0 else mag


_Params = tuple[float, float, float, float]
_ParamRule = Callable[[_Params], _Params]


def _p1_u16(p: _Params) -> _Params:
    return (_u16(p[0]), 0.0, 0.0, 0.0)


def _loiter_turns(p: _Params) -> _Params:
    turns = _u16(p[0]) % 256
    radius = _u16(abs(p[2])) % 256 if math.isfinite(p[2]) else 0.0
    return (turns, 0.0, -radius if p[2] < 0 else radius, _flag(p[3]))


#: ArduCopter: command -> params as read back (unused ones 0), from AP_Mission's packing.
_ARDUPILOT_PARAMS: dict[int, _ParamRule] = {
    16: _p1_u16,  # NAV_WAYPOINT: hold time (s), uint16
    17: lambda p: (0.0, 0.0, _signed_u16(p[2]), 0.0),  # LOITER_UNLIM: radius
    18: _loiter_turns,  # LOITER_TURNS: turns (low byte), radius (high byte), xtrack
    19: lambda p: (_u16(p[0]), 0.0, _sign(p[2]), _flag(p[3])),  # LOITER_TIME
    20: lambda p: (0.0, 0.0, 0.0, 0.0),  # RETURN_TO_LAUNCH
    21: lambda p: (_u16(p[0]), 0.0, 0.0, _sign(p[3])),  # LAND: abort alt, yaw direction
    22: _p1_u16,  # TAKEOFF: minimum pitch
    30: _p1_u16,  # CONTINUE_AND_CHANGE_ALT
    31: lambda p: (0.0, _signed_u16(p[1]), 0.0, _flag(p[3])),  # LOITER_TO_ALT
    82: _p1_u16,  # SPLINE_WAYPOINT: hold time
    92: _p1_u16,  # GUIDED_ENABLE
    93: lambda p: (_f32(p[0]), _u8(p[1]), _u8(p[2]), _u8(p[3])),  # NAV_DELAY
    112: lambda p: (_f32(p[0]), 0.0, 0.0, 0.0),  # CONDITION_DELAY
    114: lambda p: (_f32(p[0]), 0.0, 0.0, 0.0),  # CONDITION_DISTANCE
    115: lambda p: (_f32(p[0]), _f32(p[1]), _i8(p[2]), _u8(p[3])),  # CONDITION_YAW
    176: _p1_u16,  # DO_SET_MODE
    177: lambda p: (_u16(p[0]), _i16(p[1]), 0.0, 0.0),  # DO_JUMP: target, repeat
    178: lambda p: (_u8(p[0]), _f32(p[1]), _f32(p[2]), 0.0),  # DO_CHANGE_SPEED
    179: _p1_u16,  # DO_SET_HOME
    181: lambda p: (_u8(p[0]), _u8(p[1]), 0.0, 0.0),  # DO_SET_RELAY
    182: lambda p: (_u8(p[0]), _i16(p[1]), _f32(p[2]), 0.0),  # DO_REPEAT_RELAY
    183: lambda p: (_u8(p[0]), _u16(p[1]), 0.0, 0.0),  # DO_SET_SERVO: channel, PWM
    184: lambda p: (_u8(p[0]), _u16(p[1]), _i16(p[2]), _f32(p[3])),  # DO_REPEAT_SERVO
    189: lambda p: (0.0, 0.0, 0.0, 0.0),  # DO_LAND_START
    201: _p1_u16,  # DO_SET_ROI
    206: lambda p: (_f32(p[0]), 0.0, 0.0, 0.0),  # DO_SET_CAM_TRIGG_DIST
    207: _p1_u16,  # DO_FENCE_ENABLE
    208: _p1_u16,  # DO_PARACHUTE
    211: lambda p: (_u8(p[0]), _u8(p[1]), 0.0, 0.0),  # DO_GRIPPER
    212: _p1_u16,  # DO_AUTOTUNE_ENABLE
    3000: lambda p: (_u8(p[0]), 0.0, 0.0, 0.0),  # DO_VTOL_TRANSITION
}

#: Commands whose x/y/z are a position ArduPilot keeps (AP_Mission::stored_in_location).
_ARDUPILOT_LOCATION = frozenset(
    {16, 17, 18, 19, 21, 22, 30, 31, 82, 84, 85, 92, 179, 189, 191, 201}
)

#: Where ArduPilot accepts NaN ("unset"): command -> param indexes (0-based).
_ARDUPILOT_NAN_OK: dict[int, frozenset[int]] = {
    16: frozenset({3}),
    21: frozenset({3}),
    22: frozenset({3}),
    84: frozenset({3}),
    85: frozenset({2, 3}),
}

_ARDUPILOT_LOCATION_FRAME = {
    mavlink.MAV_FRAME_MISSION: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def _params(item: MissionItem) -> _Params:
    return (item.param1, item.param2, item.param3, item.param4)


class _OtherFields(TypedDict, total=False):
    """The fields besides the params that a stored item may change."""

    frame: int
    autocontinue: int
    x: int
    y: int
    z: float


def _with_params(item: MissionItem, p: _Params, **more: Unpack[_OtherFields]) -> MissionItem:
    return replace(item, param1=p[0], param2=p[1], param3=p[2], param4=p[3], **more)


def _centimetres(z: float) -> float:
    """``int32(z * 100.0f) / 100.0f``: ArduPilot's altitude in whole centimetres."""
    cm = np.float32(z) * np.float32(100.0)
    return float(np.float32(_trunc(float(cm))) / np.float32(100.0))


@dataclass(frozen=True)
class StorageRules:
    """One autopilot flavour's storage rules (see the module docstring)."""

    name: str
    prepare: Callable[[MissionItem], MissionItem]
    stored: Callable[[MissionItem], MissionItem]
    #: ArduPilot keeps home in mission seq 0 and reports its own there.
    home_in_seq0: bool = False


def _identity(item: MissionItem) -> MissionItem:
    return item


def _px4_stored(item: MissionItem) -> MissionItem:
    autocontinue = 0 if item.mission_type == FENCE else item.autocontinue
    return replace(item, frame=FRAME_CANON.get(item.frame, item.frame), autocontinue=autocontinue)


def _ardupilot_prepare(item: MissionItem) -> MissionItem:
    """Replace NaN by 0 where ArduPilot would refuse it (it has no 'unset' there)."""
    if item.mission_type != MISSION:
        ok: frozenset[int] = frozenset()
    else:
        ok = _ARDUPILOT_NAN_OK.get(item.command, frozenset())
    p = tuple(0.0 if (math.isnan(v) and k not in ok) else v for k, v in enumerate(_params(item)))
    z = 0.0 if math.isnan(item.z) else item.z
    if p == _params(item) and z == item.z:
        return item
    return _with_params(item, (p[0], p[1], p[2], p[3]), z=z)


def _ardupilot_stored(item: MissionItem) -> MissionItem:
    if item.mission_type == FENCE:
        p1 = _f32(item.param1) if item.command in (5003, 5004) else _u8(item.param1)
        return _with_params(
            item, (p1, 0.0, 0.0, 0.0), frame=mavlink.MAV_FRAME_GLOBAL, z=0.0, autocontinue=0
        )
    if item.mission_type == RALLY:
        frame = FRAME_CANON.get(item.frame, item.frame)
        return _with_params(
            item, (0.0, 0.0, 0.0, 0.0), frame=frame, z=float(_trunc(item.z)), autocontinue=0
        )
    rule = _ARDUPILOT_PARAMS.get(item.command)
    p = rule(_params(item)) if rule is not None else _params(item)
    if item.command in _ARDUPILOT_LOCATION:
        frame = _ARDUPILOT_LOCATION_FRAME.get(item.frame, item.frame)
        return _with_params(item, p, frame=frame, z=_centimetres(item.z), autocontinue=1)
    return _with_params(item, p, frame=0, x=0, y=0, z=0.0, autocontinue=1)


PX4_RULES = StorageRules("px4", prepare=_identity, stored=_px4_stored)
ARDUPILOT_RULES = StorageRules(
    "ardupilot", prepare=_ardupilot_prepare, stored=_ardupilot_stored, home_in_seq0=True
)
GENERIC_RULES = StorageRules("generic", prepare=_identity, stored=_px4_stored)


def _same_float(a: float, b: float) -> bool:
    fa, fb = _f32(a), _f32(b)
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


#: Fields that describe vehicle state rather than mission content: not compared.
_IGNORED_FIELDS = frozenset({"current"})


def compare_stored(
    uploaded: Sequence[MissionItem],
    downloaded: Sequence[MissionItem],
    rules: StorageRules = GENERIC_RULES,
) -> list[str]:
    """Differences between what the vehicle should hold after ``uploaded`` (as ``rules`` say
    it stores items) and what it reported; [] = equal. Values are named as sent and as read."""
    diffs: list[str] = []
    if len(uploaded) != len(downloaded):
        diffs.append(f"item count: uploaded {len(uploaded)}, read back {len(downloaded)}")
    for up, down in zip(uploaded, downloaded, strict=False):
        if rules.home_in_seq0 and up.mission_type == MISSION and up.seq == 0:
            continue
        expected = rules.stored(rules.prepare(up))
        for f in fields(MissionItem):
            if f.name in _IGNORED_FIELDS:
                continue
            want, got = getattr(expected, f.name), getattr(down, f.name)
            if f.name == "frame":
                same = FRAME_CANON.get(want, want) == FRAME_CANON.get(got, got)
            elif isinstance(want, float) or isinstance(got, float):
                same = _same_float(want, got)
            else:
                same = want == got
            if not same:
                sent = getattr(up, f.name)
                note = "" if _same_value(sent, want) else f" (stored as {want!r})"
                diffs.append(f"item {up.seq} {f.name}: uploaded {sent!r}{note}, read back {got!r}")
    return diffs


def _same_value(a: float | int, b: float | int) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return _same_float(float(a), float(b))
    return a == b
