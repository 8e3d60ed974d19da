"""PX4's EVENT messages in words, and its arming-check report (pure: no sockets).

Why: a PX4 that refuses to arm says only "Arming denied: Resolve system health failures first"
in STATUSTEXT. The reasons ("No valid attitude estimate", ...) come as EVENT messages: an id
and packed arguments, whose texts live in the autopilot's events metadata
(``etc/extras/all_events.json.xz`` in a PX4 build, also served by the vehicle). Whenever its
checks change, PX4 sends a report: an arming-check summary event, one event per failing check
(with the modes it blocks), then a health summary. ``ArmingReport`` keeps the last complete
one, so a refused arm can be explained in PX4's own words.

Without a metadata file a small built-in table (our wording) covers the checks a ground
station meets at bring-up; ``EventCatalog.load`` reads PX4's full metadata (``gcs fly
--px4-events FILE``). An event neither knows is shown by its id, never dropped.
"""

from __future__ import annotations

import json
import lzma
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm_base.px4_event_table import (
    ARMING_GROUP,
    ARMING_SUMMARY,
    BUILTIN_ENUMS,
    BUILTIN_EVENTS,
    HEALTH_SUMMARY,
    LEVEL_ERROR,
    EventEnum,
    EventSpec,
)

#: bytes and struct code of each base argument type
_BASE_TYPES = {
    "uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
    "int32_t": "i", "uint64_t": "Q", "int64_t": "q", "float": "f",
}  # fmt: skip

#: PX4 navigation-mode group (its nav_state number) of each (main, sub) mode in custom_mode;
#: what the metadata's ``navigation_mode_groups`` says, for a catalog without it
_PX4_MODE_GROUPS = {
    (1, 0): 0, (2, 0): 1, (3, 0): 2, (4, 4): 3, (4, 3): 4, (4, 5): 5, (5, 0): 10, (6, 0): 14,
    (7, 0): 15, (4, 2): 17, (4, 6): 18, (4, 8): 19, (4, 9): 20, (4, 10): 22,
}  # fmt: skip


@dataclass(frozen=True)
class DecodedEvent:
    """One EVENT in words."""

    id: int
    name: str
    group: str
    text: str
    level: int  # external log level, MAV_SEVERITY numbering (8: protocol)
    args: tuple[Any, ...]

    @property
    def modes(self) -> int | None:
        """The navigation-mode groups an arming check blocks (its first argument), if any."""
        if self.group == ARMING_GROUP and self.args and isinstance(self.args[0], int):
            return int(self.args[0])
        return None


_PLACEHOLDER = re.compile(r"\{(\d+)(?::\.(\d+))?([a-zA-Z_/]*)\}")
_TAG = re.compile(r"<[^>]+>")


class EventsMetadataError(ValueError):
    """An events metadata file that cannot be read (names the file and what is wrong)."""


@dataclass
class EventCatalog:
    """Event id -> spec, enum types, and the mode groups of custom modes."""

    specs: dict[int, EventSpec]
    enums: dict[str, EventEnum]
    mode_groups: dict[int, int] = field(default_factory=dict)  # custom_mode -> group index
    source: str = "built-in"

    @classmethod
    def builtin(cls) -> EventCatalog:
        """The small table this module carries (no file needed)."""
        groups = {main << 16 | sub << 24: g for (main, sub), g in _PX4_MODE_GROUPS.items()}
        return cls(dict(BUILTIN_EVENTS), dict(BUILTIN_ENUMS), groups)

    @classmethod
    def load(cls, path: str | Path) -> EventCatalog:
        """PX4's events metadata (``all_events.json`` or ``.json.xz``) over the built-in
        table; ``EventsMetadataError`` naming the file when it is not one."""
        path = Path(path)
        try:
            raw = path.read_bytes()
            if raw[:6] == b"\xfd7zXZ\x00":
                raw = lzma.decompress(raw)
            doc = json.loads(raw)
            components = doc["components"]
            if not isinstance(components, dict):
                raise TypeError("components is not a table")
        except (OSError, lzma.LZMAError, ValueError, KeyError, TypeError) as exc:
            raise EventsMetadataError(f"{path}: not PX4 events metadata ({exc})") from None
        catalog = cls.builtin()
        catalog.source = str(path)
        for comp_id, comp in components.items():
            try:
                catalog._add_component(int(comp_id), comp)
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise EventsMetadataError(
                    f"{path}: component {comp_id}: malformed ({exc!r})"
                ) from None
        return catalog

    def _add_component(self, comp_id: int, comp: Mapping[str, Any]) -> None:
        namespace = str(comp.get("namespace", ""))
        for name, enum in comp.get("enums", {}).items():
            entries = {
                int(k): str(v.get("description") or v.get("name", k))
                for k, v in enum.get("entries", {}).items()
            }
            spec = EventEnum(
                str(enum.get("type", "uint8_t")), entries, bool(enum.get("is_bitfield"))
            )
            self.enums[name] = spec
            if namespace:
                self.enums[f"{namespace}::{name}"] = spec
        for group, content in comp.get("event_groups", {}).items():
            for sub_id, ev in content.get("events", {}).items():
                types = tuple(str(a["type"]) for a in ev.get("arguments", []))
                self.specs[comp_id << 24 | int(sub_id)] = EventSpec(
                    str(ev.get("name", sub_id)), str(group), str(ev.get("message", "")), types
                )
        groups = comp.get("navigation_mode_groups", {}).get("groups", {})
        for index, custom_modes in groups.items():
            for custom_mode in custom_modes:
                self.mode_groups[int(custom_mode)] = int(index)

    def mode_group(self, custom_mode: int) -> int | None:
        """The navigation-mode group (bit index in a check's ``modes``) of a PX4 mode."""
        return self.mode_groups.get(custom_mode)

    def decode(self, event_id: int, log_levels: int, arguments: bytes | list[int]) -> DecodedEvent:
        """One EVENT's id, levels and argument bytes in words."""
        level = log_levels & 0x0F
        spec = self.specs.get(event_id)
        if spec is None:
            comp, sub = event_id >> 24, event_id & 0xFFFFFF
            return DecodedEvent(
                event_id, f"{comp}:{sub}", "", f"event {comp}:{sub} (not in the events "
                "metadata; gcs fly --px4-events FILE)", level, ()
            )  # fmt: skip
        args = self._unpack(spec.arg_types, bytes(arguments))
        text = _TAG.sub("", _PLACEHOLDER.sub(lambda m: self._format(m, spec, args), spec.message))
        return DecodedEvent(event_id, spec.name, spec.group, text.strip(), level, args)

    def _base(self, arg_type: str) -> str:
        enum = self.enums.get(arg_type)
        return enum.base if enum is not None else arg_type

    def _unpack(self, types: tuple[str, ...], raw: bytes) -> tuple[Any, ...]:
        codes = []
        for t in types:
            code = _BASE_TYPES.get(self._base(t))
            if code is None:
                return ()  # a type this catalog cannot size: the text without arguments
            codes.append(code)
        fmt = struct.Struct("<" + "".join(codes))
        if fmt.size > len(raw):
            return ()
        return fmt.unpack_from(raw)

    def _format(self, m: re.Match[str], spec: EventSpec, args: tuple[Any, ...]) -> str:
        index = int(m.group(1)) - 1
        if not 0 <= index < len(args):
            return m.group(0)
        value, unit = args[index], m.group(3).replace("_v", "")
        enum = self.enums.get(spec.arg_types[index])
        if enum is not None and not enum.bitfield:
            return enum.entries.get(int(value), str(value))
        if enum is not None:
            names = [w for bit, w in sorted(enum.entries.items()) if bit and int(value) & bit]
            return ", ".join(names) or "none"
        if isinstance(value, float):
            digits = int(m.group(2)) if m.group(2) else 2
            return f"{value:.{digits}f}{unit}"
        return f"{value}{unit}"


@dataclass
class ArmingReport:
    """The arming checks PX4 reported last, complete (summary, checks, health summary)."""

    checks: list[DecodedEvent] = field(default_factory=list)
    complete: bool = False
    _pending: list[DecodedEvent] | None = None

    def add(self, event: DecodedEvent) -> None:
        """Feed every decoded EVENT of the vehicle; report events are kept, others ignored."""
        if event.name == ARMING_SUMMARY:
            self._pending = []
        elif event.name == HEALTH_SUMMARY:
            if self._pending is not None:
                self.checks, self.complete = self._pending, True
            self._pending = None
        elif event.group == ARMING_GROUP and self._pending is not None:
            self._pending.append(event)

    def blocking(self, group: int | None) -> list[str]:
        """The failing checks (error or worse) that block arming in mode group ``group``
        (any mode when unknown), in PX4's words."""
        said = []
        for ev in self.checks:
            if ev.level > LEVEL_ERROR:
                continue
            modes = ev.modes
            if group is not None and modes is not None and not modes >> group & 1:
                continue
            said.append(ev.text)
        return list(dict.fromkeys(said))
