"""Autopilot flavours and their flight modes: the one place mode numbers are written."""

from __future__ import annotations

from enum import StrEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class Flavour(StrEnum):
    """Which autopilot a vehicle runs; it decides modes and command sequences."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    GENERIC = "generic"


PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}


PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}


ARDUCOPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
}


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """PX4 packs (main mode, sub mode) into bits 16-23 and 24-31 of custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(flavour: Flavour, base_mode: int, custom_mode: int) -> str:
    """Human mode name: ``OFFBOARD``, ``AUTO.LOITER`` (PX4), ``GUIDED`` (ArduCopter)."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"BASE({base_mode})"
    if flavour is Flavour.PX4:
        main, sub = px4_mode_parts(custom_mode)
        name = PX4_MAIN_MODES.get(main, f"MAIN{main}")
        if main == 4:
            name += "." + PX4_AUTO_SUB_MODES.get(sub, f"SUB{sub}")
        return name
    if flavour is Flavour.ARDUPILOT:
        return ARDUCOPTER_MODES.get(custom_mode, f"MODE{custom_mode}")
    return f"CUSTOM({custom_mode})"


def flavour_of(autopilot: int) -> Flavour:
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    return Flavour.GENERIC


CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

#: What the ground station asks for, by role, in each autopilot's own mode names.
ROLE_MODES: dict[Flavour, dict[str, str]] = {
    Flavour.PX4: {
        "CONTROL": "OFFBOARD",
        "HOLD": "AUTO.LOITER",
        "LAND": "AUTO.LAND",
        "RTL": "AUTO.RTL",
    },
    Flavour.ARDUPILOT: {"CONTROL": "GUIDED", "HOLD": "LOITER", "LAND": "LAND", "RTL": "RTL"},
}
#: Modes in which a vehicle is landing or returning on its own (its failsafe, or a pilot).
LANDING_MODES = frozenset({"AUTO.LAND", "AUTO.RTL", "AUTO.PRECLAND", "LAND", "RTL", "SMART_RTL"})


def _number(table: dict[int, str], name: str) -> int:
    for number, known in table.items():
        if known == name:
            return number
    raise KeyError(name)


def mode_params(flavour: Flavour, mode: str) -> tuple[float, ...]:
    """MAV_CMD_DO_SET_MODE params for a mode, named as the autopilot names it or by role
    (CONTROL, HOLD, LAND, RTL); derived from the tables above, so numbers live only there."""
    mode = ROLE_MODES.get(flavour, {}).get(mode, mode)
    try:
        if flavour is Flavour.PX4:
            main, _, sub = mode.partition(".")
            main_n = _number(PX4_MAIN_MODES, main)
            sub_n = _number(PX4_AUTO_SUB_MODES, sub) if sub else 0
            return (CUSTOM, float(main_n), float(sub_n))
        if flavour is Flavour.ARDUPILOT:
            return (CUSTOM, float(_number(ARDUCOPTER_MODES, mode)))
    except KeyError:
        pass
    raise ValueError(f"no {mode} mode known for a {flavour} vehicle")
