"""PX4's events as its metadata names them: ids, groups, argument types and our short
wording, for the few a bring-up meets. Facts both ends share: the ground station decodes them,
the emulated PX4 sends them."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

#: an event id is its component's id in the top byte and the event's sub id below
PX4_COMPONENT = 1
ARMING_SUMMARY = "commander_arming_check_summary"
HEALTH_SUMMARY = "commander_health_summary"
ARMING_GROUP = "arming_check"
#: log level "protocol": an event for machines (the summaries), not for people
LEVEL_PROTOCOL = 8
#: levels as MAV_SEVERITY numbers them: 0 emergency ... 3 error, 4 warning ... 7 debug
LEVEL_ERROR = 3


@dataclass(frozen=True)
class EventSpec:
    """One event of the metadata: its name, group, message template and argument types."""

    name: str
    group: str
    message: str
    arg_types: tuple[str, ...] = ()


@dataclass(frozen=True)
class EventEnum:
    """An enum or bitfield argument type: value (or bit) -> words."""

    base: str
    entries: Mapping[int, str]
    bitfield: bool = False


#: the events a bring-up meets, in our words (ids as PX4 1.15 sends them; names as in its
#: metadata, so a report decodes the same with or without the file)
BUILTIN_EVENTS: dict[int, EventSpec] = {
    16910493: EventSpec(
        "commander_arm_denied_resolve_failures", "default",
        "Arming denied: Resolve system health failures first",
    ),
    27825120: EventSpec(
        ARMING_SUMMARY, ARMING_GROUP, "arming checks (summary)",
        ("uint8_t", "uint32_t", "uint32_t", "uint32_t", "uint32_t"),
    ),
    18691879: EventSpec(
        HEALTH_SUMMARY, "health", "health (summary)",
        ("uint8_t", "uint32_t", "uint32_t", "uint32_t"),
    ),
    27227279: EventSpec(
        "check_modes_attitude", ARMING_GROUP, "no attitude estimate yet", ("uint32_t", "uint8_t")
    ),
    30612409: EventSpec(
        "check_modes_local_pos", ARMING_GROUP, "no local position estimate yet",
        ("uint32_t", "uint8_t"),
    ),
    26788467: EventSpec(
        "check_modes_global_pos", ARMING_GROUP, "no global position estimate yet",
        ("uint32_t", "uint8_t"),
    ),
    17154777: EventSpec(
        "check_modes_mission", ARMING_GROUP, "no valid mission", ("uint32_t", "uint8_t")
    ),
    19865031: EventSpec(
        "check_modes_offboard_signal", ARMING_GROUP, "no offboard setpoints streaming",
        ("uint32_t", "uint8_t"),
    ),
    17231145: EventSpec(
        "check_modes_manual_control", ARMING_GROUP, "no manual control input",
        ("uint32_t", "uint8_t"),
    ),
    23579003: EventSpec(
        "check_rc_dl_no_dllink", ARMING_GROUP, "no ground station link",
        ("uint32_t", "uint8_t"),
    ),
    26266355: EventSpec("commander_armed_by", "default", "armed ({1})", ("arm_disarm_reason_t",)),
    32794487: EventSpec(
        "commander_disarmed_by", "default", "disarmed ({1})", ("arm_disarm_reason_t",)
    ),
    26622124: EventSpec("commander_landing_detected", "default", "landing detected"),
}  # fmt: skip
BUILTIN_ENUMS = {
    "arm_disarm_reason_t": EventEnum(
        "uint8_t",
        {3: "internal command", 4: "external command", 5: "mission start", 6: "landing",
         7: "auto preflight disarming", 8: "kill switch", 14: "failsafe"},
    ),
}  # fmt: skip

#: name -> id of the built-in events (what an emulated PX4 sends)
EVENT_IDS = {spec.name: event_id for event_id, spec in BUILTIN_EVENTS.items()}

