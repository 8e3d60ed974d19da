"""A bare pymavlink mission client for tests: upload items as given (no GCS logic in between)
and download what the vehicle holds, so tests see exactly what an autopilot stores."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from gcs.link.protocol.mission import item_from_message
from gcs.scenario.mission_items import MissionItem

REQUESTS = ("MISSION_REQUEST", "MISSION_REQUEST_INT")


def wait_booted(conn: Any, sysid: int, timeout_s: float = 30.0) -> None:
    """Until the vehicle's heartbeat leaves MAV_STATE_BOOT (ArduPilot refuses uploads before)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
        if hb is not None and hb.get_srcSystem() == sysid and hb.system_status != 1:
            return
    raise AssertionError(f"vehicle {sysid} still booting after {timeout_s:g} s")


def upload(
    conn: Any, items: Sequence[MissionItem], sysid: int = 1, timeout_s: float = 5.0
) -> tuple[int, list[str]]:
    """Send ``items`` (their mission_type) as asked for; (MISSION_ACK type, STATUSTEXTs seen)."""
    mtype = items[0].mission_type
    texts: list[str] = []
    conn.mav.mission_count_send(sysid, 1, len(items), mtype)
    while True:
        msg = conn.recv_match(type=[*REQUESTS, "MISSION_ACK", "STATUSTEXT"], timeout=timeout_s,
                              blocking=True)  # fmt: skip
        if msg is None:
            raise AssertionError(f"no answer to the upload of {len(items)} items (type {mtype})")
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
            continue
        if (getattr(msg, "mission_type", 0) or 0) != mtype:
            continue
        if msg.get_type() == "MISSION_ACK":
            return int(msg.type), texts
        it = items[msg.seq]
        conn.mav.mission_item_int_send(
            sysid, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mtype,
        )  # fmt: skip


def download(conn: Any, mission_type: int, sysid: int = 1) -> list[MissionItem]:
    """The vehicle's items of one type, through MISSION_REQUEST_INT."""
    conn.mav.mission_request_list_send(sysid, 1, mission_type)
    count = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=5.0)
    assert count is not None, "no MISSION_COUNT"
    out = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(sysid, 1, seq, mission_type)
        msg = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=5.0)
        assert msg is not None and msg.seq == seq, f"no item {seq}"
        out.append(item_from_message(msg))
    conn.mav.mission_ack_send(sysid, 1, 0, mission_type)
    return out


# --- items that exercise ArduPilot's storage rules (every kind the emulator flies) ----------

NAN = float("nan")
LAT, LON = 473977420, 85455940  # degE7, the default SITL home


def items(rows: Sequence[tuple], mission_type: int = 0) -> list[MissionItem]:
    """(frame, command, (p1..p4), x, y, z) rows -> items numbered from 0."""
    return [
        MissionItem(seq=i, frame=f, command=c, current=0, autocontinue=1, param1=p[0],
                    param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=z,
                    mission_type=mission_type)
        for i, (f, c, p, x, y, z) in enumerate(rows)
    ]  # fmt: skip


#: (sent row, row as ArduCopter 4.7 SITL reported it) for mission items; item 0 is home.
ODD_MISSION = [
    ((0, 16, (0, 0, 0, 0), LAT, LON, 488.0), None),  # home: the vehicle reports its own
    ((3, 22, (1.7, 2, 3, NAN), LAT, LON, 10.456), (3, 22, (1, 0, 0, 0), LAT, LON, 10.45)),
    ((6, 16, (2.7, 3, 4, NAN), LAT + 1000, LON, 12.345),
     (3, 16, (2, 0, 0, 0), LAT + 1000, LON, 12.34)),
    ((5, 16, (70000, 0, 0, 45), LAT + 2000, LON, -5.237),
     (0, 16, (4464, 0, 0, 0), LAT + 2000, LON, -5.23)),
    ((2, 178, (1, 3.3, -1, 0), 5, 6, 7), (0, 178, (1, 3.3, -1, 0), 0, 0, 0)),
    ((3, 19, (5.5, 0, 0, 0), LAT + 3000, LON, 10), (3, 19, (5, 0, 1, 0), LAT + 3000, LON, 10)),
    ((3, 19, (5.5, 0, -3, 1), LAT + 3000, LON, 10), (3, 19, (5, 0, -1, 1), LAT + 3000, LON, 10)),
    ((3, 17, (0, 0, 25.7, 0), LAT, LON, 10), (3, 17, (0, 0, 25, 0), LAT, LON, 10)),
    ((2, 20, (0, 0, 0, 0), 0, 0, 0), (0, 20, (0, 0, 0, 0), 0, 0, 0)),
    ((3, 21, (0, 0, 0, NAN), 0, 0, 0), (3, 21, (0, 0, 0, 1), 0, 0, 0)),
    ((3, 21, (2, 0, 0, -1), LAT, LON, 0), (3, 21, (2, 0, 0, -1), LAT, LON, 0)),
]  # fmt: skip
ODD_FENCE = [
    ((0, 5001, (4, 0, 0, 0), LAT, LON, 0), (0, 5001, (4, 0, 0, 0), LAT, LON, 0)),
    ((5, 5001, (4, 1, 2, NAN), LAT, LON + 8000, 3), (0, 5001, (4, 0, 0, 0), LAT, LON + 8000, 0)),
    ((0, 5001, (4, 0, 0, 0), LAT + 5000, LON + 8000, 0),
     (0, 5001, (4, 0, 0, 0), LAT + 5000, LON + 8000, 0)),
    ((3, 5001, (4, 0, 0, 0), LAT + 5000, LON, 0), (0, 5001, (4, 0, 0, 0), LAT + 5000, LON, 0)),
    ((5, 5003, (50.7, 0, 0, 0), LAT, LON, 3), (0, 5003, (50.7, 0, 0, 0), LAT, LON, 0)),
]  # fmt: skip
ODD_RALLY = [
    ((3, 5100, (0, 0, 0, 0), LAT, LON, 10.6), (3, 5100, (0, 0, 0, 0), LAT, LON, 10)),
    ((0, 5100, (1, 2, 3, NAN), LAT + 100, LON, 500.7),
     (0, 5100, (0, 0, 0, 0), LAT + 100, LON, 500)),
    ((6, 5100, (0, 0, 0, 0), LAT, LON + 100, -15.5), (3, 5100, (0, 0, 0, 0), LAT, LON + 100, -15)),
]  # fmt: skip

#: Items ArduPilot refuses because of a NaN param: (row, MAV_MISSION_RESULT seen on SITL).
NAN_REFUSED = [
    ((3, 19, (5.5, 0, 0, NAN), LAT, LON, 10), 9),  # LOITER_TIME param4: INVALID_PARAM4
    ((2, 178, (1, NAN, -1, 0), 0, 0, 0), 7),  # DO_CHANGE_SPEED param2: INVALID_PARAM2
    ((2, 20, (0, 0, 0, NAN), 0, 0, 0), 9),  # RETURN_TO_LAUNCH param4
]


def as_rows(got: Sequence[MissionItem]) -> list[tuple]:
    """Read-back items as (frame, command, (p1..p4), x, y, z) rows, params rounded to float32
    text so 3.3 read back as float32 compares equal to the literal 3.3."""
    return [
        (it.frame, it.command, tuple(_r(v) for v in (it.param1, it.param2, it.param3, it.param4)),
         it.x, it.y, _r(it.z))
        for it in got
    ]  # fmt: skip


def _r(v: float) -> float:
    return float(f"{v:.6g}")


def expected_rows(pairs: Sequence[tuple]) -> list[tuple | None]:
    return [
        None if want is None else (want[0], want[1], tuple(_r(v) for v in want[2]), want[3],
                                   want[4], _r(want[5]))
        for _, want in pairs
    ]  # fmt: skip
