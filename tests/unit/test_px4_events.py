"""PX4's events: the four messages on the wire, their texts from metadata, the arming report."""

from __future__ import annotations

import json
import lzma
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.session.px4_events import ArmingReport, EventCatalog, EventsMetadataError
from swarm_base.px4_event_table import EVENT_IDS
from swarm_base.wire.decode import frame_message
from swarm_base.wire.event_messages import (
    EVENT_CLASSES,
    MAVLink_current_event_sequence_message,
    MAVLink_event_message,
)

#: common.xml's generated C headers: (CRC_EXTRA, payload length) of messages 410-413
COMMON_XML = {410: (160, 53), 411: (106, 3), 412: (33, 6), 413: (77, 7)}
OFFBOARD = 6 << 16  # PX4 custom_mode of OFFBOARD
POSCTL = 3 << 16


def _event(name: str, levels: int, args: bytes = b"", seq: int = 1) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    msg = MAVLink_event_message(
        0, 0, EVENT_IDS[name], 1000, seq, levels, list(args.ljust(40, b"\0"))
    )
    return msg.pack(mav)


def test_the_events_messages_have_common_xmls_layout_and_crc_extra() -> None:
    assert {c.id: (c.crc_extra, c.unpacker.size) for c in EVENT_CLASSES} == COMMON_XML
    for c in EVENT_CLASSES:
        assert mavlink.mavlink_map[c.id] is c


def test_an_event_packs_and_parses_back_equal_through_both_parsers() -> None:
    buf = _event("check_modes_attitude", 0x22, (0x7ED07E).to_bytes(4, "little") + b"\x14", 7)
    full = mavlink.MAVLink(None).parse_char(buf)
    fast = frame_message(buf, 0, len(buf))
    for m in (full, fast):
        assert m is not None and m.get_type() == "EVENT"
        assert (m.id, m.sequence, m.log_levels) == (EVENT_IDS["check_modes_attitude"], 7, 0x22)
        assert m.arguments[:5] == [0x7E, 0xD0, 0x7E, 0x00, 0x14] and len(m.arguments) == 40
    seq = MAVLink_current_event_sequence_message(513, 1).pack(mavlink.MAVLink(None))
    back = mavlink.MAVLink(None).parse_char(seq)
    assert (back.sequence, back.flags) == (513, 1)


def _report(catalog: EventCatalog, checks: list[tuple[str, int, int]]) -> ArmingReport:
    report = ArmingReport()
    feed = [("commander_arming_check_summary", 0x88, 0)]
    feed += checks
    feed += [("commander_health_summary", 0x88, 0)]
    for name, levels, modes in feed:
        report.add(catalog.decode(EVENT_IDS[name], levels, modes.to_bytes(4, "little") + bytes(36)))
    return report


def test_the_report_names_the_errors_that_block_the_mode_asked_for() -> None:
    cat = EventCatalog.builtin()
    report = _report(
        cat,
        [
            ("check_modes_attitude", 0x22, 0x7ED07E),  # critical, blocks OFFBOARD (bit 14)
            ("check_modes_local_pos", 0x33, 0x7E007C),  # error, not OFFBOARD, blocks POSCTL
            ("check_modes_manual_control", 0x44, 0xFFFFFFFF),  # a warning blocks nothing
        ],
    )
    assert report.complete
    assert report.blocking(cat.mode_group(OFFBOARD)) == ["no attitude estimate yet"]
    assert report.blocking(cat.mode_group(POSCTL)) == [
        "no attitude estimate yet",
        "no local position estimate yet",
    ]
    assert report.blocking(None) == ["no attitude estimate yet", "no local position estimate yet"]


def test_a_report_cut_short_keeps_the_last_complete_one() -> None:
    cat = EventCatalog.builtin()
    report = _report(cat, [("check_modes_attitude", 0x22, 0x7ED07E)])
    report.add(cat.decode(EVENT_IDS["commander_arming_check_summary"], 0x88, bytes(40)))
    report.add(cat.decode(EVENT_IDS["check_modes_offboard_signal"], 0x33, bytes(40)))
    # (its health summary lost on the radio)
    assert report.blocking(None) == ["no attitude estimate yet"]


def _metadata(tmp_path: Path, compress: bool) -> Path:
    doc = {
        "version": 2,
        "components": {
            "1": {
                "namespace": "px4",
                "enums": {
                    "arm_disarm_reason_t": {
                        "type": "uint8_t",
                        "entries": {"4": {"name": "command_external", "description": "radio"}},
                    }
                },
                "event_groups": {
                    "default": {
                        "events": {
                            "123": {
                                "name": "climb_limited",
                                "message": "Climb held at {1:.1m} by <param>X</param> ({2})",
                                "arguments": [
                                    {"name": "a", "type": "float"},
                                    {"name": "b", "type": "px4::arm_disarm_reason_t"},
                                ],
                            }
                        }
                    }
                },
                "navigation_mode_groups": {"groups": {"14": [393216]}},
            }
        },
    }
    raw = json.dumps(doc).encode()
    path = tmp_path / ("events.json.xz" if compress else "events.json")
    path.write_bytes(lzma.compress(raw) if compress else raw)
    return path


@pytest.mark.parametrize("compress", [False, True])
def test_metadata_texts_take_arguments_units_and_enums(tmp_path: Path, compress: bool) -> None:
    cat = EventCatalog.load(_metadata(tmp_path, compress))
    ev = cat.decode(1 << 24 | 123, 0x44, struct.pack("<fB", 12.345, 4))
    assert ev.text == "Climb held at 12.3m by X (radio)"
    assert ev.level == 4 and ev.name == "climb_limited"
    assert cat.mode_group(OFFBOARD) == 14
    # the built-in table stays underneath
    assert cat.decode(EVENT_IDS["check_modes_attitude"], 0x22, bytes(40)).name == (
        "check_modes_attitude"
    )


def test_an_event_nobody_knows_is_shown_by_its_id_not_dropped() -> None:
    ev = EventCatalog.builtin().decode(1 << 24 | 4242, 0x66, bytes(40))
    assert "1:4242" in ev.text and ev.level == 6


@pytest.mark.parametrize(
    "content", [b"", b"{not json", b'{"components": 3}', lzma.compress(b"[]")[:-4]]
)
def test_a_malformed_metadata_file_is_one_error_naming_it(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.json"
    bad.write_bytes(content)
    with pytest.raises(EventsMetadataError, match=r"bad\.json"):
        EventCatalog.load(bad)
    with pytest.raises(EventsMetadataError, match=r"missing\.json"):
        EventCatalog.load(tmp_path / "missing.json")
