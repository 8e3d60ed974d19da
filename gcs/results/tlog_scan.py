"""Scanning a MAVLink telemetry log (.tlog) into the few messages a run's metrics need.

Each record of a .tlog is an 8-byte big-endian microsecond UNIX timestamp followed by one raw
MAVLink packet (the format pymavlink and MAVExplorer read). ``scan_tlog`` walks a log from this
GCS or any other one, resynchronises over damaged records and keeps HEARTBEAT, SYS_STATUS,
BATTERY_STATUS, GLOBAL_POSITION_INT and the mission items; ``gcs.results.tlog`` turns that
into a ``RunRecord``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

STAMP = struct.Struct(">Q")


_MSG_HEARTBEAT = 0
_MSG_SYS_STATUS = 1
_MSG_GLOBAL_POSITION_INT = 33
_MSG_MISSION_ITEM = 39
_MSG_MISSION_COUNT = 44
_MSG_MISSION_ITEM_INT = 73
_MSG_BATTERY_STATUS = 147
_WANTED = {
    _MSG_HEARTBEAT,
    _MSG_SYS_STATUS,
    _MSG_GLOBAL_POSITION_INT,
    _MSG_MISSION_ITEM,
    _MSG_MISSION_COUNT,
    _MSG_MISSION_ITEM_INT,
    _MSG_BATTERY_STATUS,
}
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
# MAV_FRAME values whose altitude is AMSL / relative to home; other frames are not geodetic.
FRAMES_AMSL = {0, 5}  # GLOBAL, GLOBAL_INT
FRAMES_RELATIVE = {3, 6}  # GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT
FRAMES_TERRAIN = {10, 11}  # treated as relative to home (no terrain model here)


class TlogError(ValueError):
    """The file is missing or is not a MAVLink telemetry log (one-line message; exit code 2)."""


@dataclass
class TlogContents:
    """What a pass over a .tlog found, before any resampling (times in log seconds)."""

    path: Path
    records: int = 0  # well-framed records
    decoded: int = 0  # packets decoded and CRC-checked (the message types we read)
    bad: int = 0  # records that failed to decode or broke framing (skipped)
    truncated_tail_bytes: int = 0  # bytes of a cut-off last record (a killed run)
    # sysid -> list of (t_log_s, time_boot_ms, lat_e7, lon_e7, alt_mm, rel_alt_mm, vx, vy, vz)
    positions: dict[int, list[tuple]] = field(default_factory=dict)
    position_comp: dict[int, dict[int, int]] = field(default_factory=dict)  # sysid->compid->n
    heartbeat: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    battery: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    # (src_sysid, target_system, seq, frame, command, lat_deg, lon_deg, alt_m)
    mission_items: list[tuple] = field(default_factory=list)


def _record_length(buf: bytes | memoryview, i: int) -> int:
    """Length of the record (stamp + packet) starting at ``i``; 0 if the magic is wrong,
    -1 if the header itself is cut off."""
    n = len(buf)
    if i + 9 > n:
        return -1
    magic = buf[i + 8]
    if magic == _MAGIC_V2:
        if i + 11 > n:
            return -1
        plen = buf[i + 9]
        signed = buf[i + 10] & 0x01
        return 8 + 12 + plen + (13 if signed else 0)
    if magic == _MAGIC_V1:
        if i + 10 > n:
            return -1
        return 8 + 8 + buf[i + 9]
    return 0


def _msg_id(buf: bytes | memoryview, i: int) -> int:
    if buf[i + 8] == _MAGIC_V2:
        return buf[i + 15] | (buf[i + 16] << 8) | (buf[i + 17] << 16)
    return buf[i + 13]


def _plausible_next(buf: bytes | memoryview, j: int) -> bool:
    """Whether the record after a skipped one starts where it should (end of file counts)."""
    return j + 8 >= len(buf) or buf[j + 8] in (_MAGIC_V1, _MAGIC_V2)


def scan_tlog(path: str | Path) -> TlogContents:
    """One pass over a .tlog: frame records, decode the messages the metrics need.

    Robust to what real logs contain: corrupt or unknown packets are counted and skipped (the
    reader resynchronises on the next well-formed record), and a record cut off at the end of
    the file (a run killed mid-write) is ignored.
    """
    p = Path(path)
    if not p.exists():
        raise TlogError(f"{p}: no such file")
    if not p.is_file():
        raise TlogError(f"{p}: not a file")
    data = p.read_bytes()
    out = TlogContents(path=p)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    n = len(data)
    i = 0
    while i + 8 < n:
        length = _record_length(data, i)
        if length < 0 or (length > 0 and i + length > n):
            out.truncated_tail_bytes = n - i
            break
        msg_id = _msg_id(data, i) if length > 0 else -1
        ok = length > 0
        if ok and msg_id in _WANTED:
            try:
                msg = mav.decode(bytearray(data[i + 8 : i + length]))
            except Exception:  # pymavlink raises MAVError and struct/index errors alike
                ok = False
            else:
                out.decoded += 1
                t_s = STAMP.unpack_from(data, i)[0] * 1e-6
                _collect(out, msg, t_s)
        elif ok:
            ok = _plausible_next(data, i + length)
        if ok:
            out.records += 1
            i += length
        else:
            out.bad += 1
            i = _resync(data, i + 1)
    else:
        if i < n:
            out.truncated_tail_bytes = n - i
    if out.decoded == 0:
        raise TlogError(f"{p}: not a MAVLink telemetry log (no valid MAVLink packet found)")
    return out


def _resync(data: bytes, start: int) -> int:
    """Next offset (>= start) whose byte 8 is a MAVLink magic and whose record is followed by
    another plausible record; the end of the data if there is none."""
    n = len(data)
    j = start
    while j + 8 < n:
        k1 = data.find(bytes([_MAGIC_V2]), j + 8)
        k2 = data.find(bytes([_MAGIC_V1]), j + 8)
        ks = [k for k in (k1, k2) if k >= 0]
        if not ks:
            return n
        j = min(ks) - 8
        length = _record_length(data, j)
        if length > 0 and j + length <= n and _plausible_next(data, j + length):
            return j
        j += 1
    return n


def _collect(out: TlogContents, msg: object, t_s: float) -> None:
    """File one decoded message into the contents."""
    src = msg.get_srcSystem()
    comp = msg.get_srcComponent()
    mid = msg.get_msgId()
    if mid == _MSG_GLOBAL_POSITION_INT:
        out.positions.setdefault(src, []).append(
            (
                t_s,
                msg.time_boot_ms,
                msg.lat,
                msg.lon,
                msg.alt,
                msg.relative_alt,
                msg.vx,
                msg.vy,
                msg.vz,
                comp,
            )
        )
        counts = out.position_comp.setdefault(src, {})
        counts[comp] = counts.get(comp, 0) + 1
    elif mid == _MSG_HEARTBEAT:
        out.heartbeat[(src, comp)] = (msg.type, msg.autopilot)
    elif mid == _MSG_SYS_STATUS:
        if 0 <= msg.battery_remaining <= 100:
            out.battery.setdefault(src, []).append((t_s, float(msg.battery_remaining)))
    elif mid == _MSG_BATTERY_STATUS:
        if msg.id == 0 and 0 <= msg.battery_remaining <= 100:
            out.battery.setdefault(src, []).append((t_s, float(msg.battery_remaining)))
    elif mid in (_MSG_MISSION_ITEM_INT, _MSG_MISSION_ITEM):
        if getattr(msg, "mission_type", 0) != 0:
            return  # fence / rally items are not routes
        scale = 1e-7 if mid == _MSG_MISSION_ITEM_INT else 1.0
        out.mission_items.append(
            (
                src,
                msg.target_system,
                msg.seq,
                msg.frame,
                msg.command,
                msg.x * scale,
                msg.y * scale,
                float(msg.z),
                t_s,
            )
        )
    elif mid == _MSG_MISSION_COUNT and getattr(msg, "mission_type", 0) == 0:
        # a new upload or download starts: items seen before it for this vehicle are stale
        out.mission_items.append((src, msg.target_system, -1, 0, 0, 0.0, 0.0, 0.0, t_s))
