"""MAVLink telemetry log (.tlog): each record is an 8-byte big-endian microsecond UNIX
timestamp followed by one raw MAVLink packet, the format pymavlink and MAVExplorer read.

The writer flushes every record to the OS, so a process killed with SIGKILL leaves a log
that is readable up to the last packet written.

The reader (``read_tlog``) turns a log from this GCS or any other MAVLink GCS into a
``RunRecord`` from GLOBAL_POSITION_INT alone, so a flight's metrics and figures never depend on
the controller's own bookkeeping; ``write_record_tlog`` writes a record back out as the
telemetry a swarm would have sent (for MAVExplorer, and to test the reader on real MAVLink).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from scipy.signal import savgol_filter

from gcs.frames import Origin
from gcs.results.metrics import RunRecord

if TYPE_CHECKING:
    from gcs.scenario.model import Scenario, VehicleSpec

_STAMP = struct.Struct(">Q")


# --------------------------------------------------------------------------------------------
# Reader: a .tlog from this GCS or any other MAVLink GCS -> RunRecord
# --------------------------------------------------------------------------------------------
#
# Convention for run directories (shared with ``gcs demo`` / ``gcs fly``): one ``<method>.tlog``
# per flown method (``classic.tlog``, ``priority.tlog``); any other name is analysed as a method
# labelled with the file's stem. Metrics come from GLOBAL_POSITION_INT alone (positions and
# velocities), HEARTBEAT (which sysids are vehicles), SYS_STATUS / BATTERY_STATUS (battery) and
# MISSION_ITEM(_INT) (planned routes) -- never from a controller's own bookkeeping.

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
_MAV_TYPE_GCS = 6
_MAV_AUTOPILOT_INVALID = 8
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
# MAV_FRAME values whose altitude is AMSL / relative to home; other frames are not geodetic.
_FRAMES_AMSL = {0, 5}  # GLOBAL, GLOBAL_INT
_FRAMES_RELATIVE = {3, 6}  # GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT
_FRAMES_TERRAIN = {10, 11}  # treated as relative to home (no terrain model here)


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
                t_s = _STAMP.unpack_from(data, i)[0] * 1e-6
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


_NAV_COMMANDS = {16, 17, 18, 19, 21, 22, 82}  # waypoint, loiters, land, takeoff, spline
TimeBase = Literal["auto", "log", "boot"]


def _vehicle_sysids(c: TlogContents) -> list[int]:
    """Sysids that report GLOBAL_POSITION_INT and never call themselves a GCS."""
    gcs_only = {
        sysid
        for (sysid, _), (mav_type, _) in c.heartbeat.items()
        if mav_type == _MAV_TYPE_GCS
        and not any(s == sysid and t != _MAV_TYPE_GCS for (s, _), (t, _) in c.heartbeat.items())
    }
    return sorted(s for s in c.positions if s not in gcs_only)


def _samples(c: TlogContents, sysid: int) -> np.ndarray:
    """(K, 9) GLOBAL_POSITION_INT samples of the vehicle's main component, in log order."""
    comps = c.position_comp[sysid]
    main = max(comps, key=lambda k: (comps[k], k == 1))
    rows = [r[:9] for r in c.positions[sysid] if r[9] == main]
    a = np.asarray(rows, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    # a router may echo a packet: drop exact repeats of the same autopilot sample
    keep = np.ones(len(a), dtype=bool)
    keep[1:] = np.any(a[1:, 1:] != a[:-1, 1:], axis=1)
    return a[keep]


def _run_times(
    samples: dict[int, np.ndarray], time_base: TimeBase
) -> tuple[dict[int, np.ndarray], str, float, float]:
    """Per-vehicle sample times in run seconds, the base used, the log->run rate and the
    first log stamp (s).

    ``auto`` prefers the autopilots' own clocks (time_boot_ms): they stamp each sample when it
    was taken, free of the GCS's receive jitter and batching, and they are the simulated time
    when a sped-up emulator is logged with wall-clock stamps. Each vehicle's clock is mapped
    onto the log clock, scaled by the fitted boot/log rate, through its median offset, so one
    late packet does not shift a whole track. A vehicle whose clock jumps (a reboot) falls
    back to the scaled log stamps.
    """
    log0 = min(float(s[0, 0]) for s in samples.values())
    rates = {}
    for sysid, s in samples.items():
        span_log = s[-1, 0] - s[0, 0]
        span_boot = (s[-1, 1] - s[0, 1]) * 1e-3
        if len(s) >= 10 and span_log > 0 and span_boot > 0 and np.all(np.diff(s[:, 1]) >= 0):
            rates[sysid] = float(np.polyfit(s[:, 0] - log0, s[:, 1] * 1e-3, 1)[0])
    rate = float(np.median(list(rates.values()))) if rates else 1.0
    base = time_base
    if base == "auto":
        base = "boot" if rates else "log"
    if base == "boot" and not rates:
        raise TlogError("time_base 'boot' needs increasing time_boot_ms in GLOBAL_POSITION_INT")
    times = {}
    for sysid, s in samples.items():
        scaled_log = (s[:, 0] - log0) * (rate if base == "boot" else 1.0)
        if base == "boot" and sysid in rates:
            boot = s[:, 1] * 1e-3
            times[sysid] = boot - float(np.median(boot - scaled_log))
        else:  # log stamps, or an autopilot clock that jumps: fall back to the log
            times[sysid] = scaled_log
    return times, base, (rate if base == "boot" else 1.0), log0


def _interp(
    grid: np.ndarray, t: np.ndarray, y: np.ndarray, max_gap_s: float, edge_s: float = 0.0
) -> np.ndarray:
    """Linear interpolation of y(t) (K, D) onto grid; NaN across long gaps and outside t
    (widened by ``edge_s``, over which the first / last sample is held: vehicles' clocks
    never line up to the microsecond)."""
    out = np.full((grid.size, y.shape[1]), np.nan)
    if t.size == 0:
        return out
    t, first = np.unique(t, return_index=True)
    y = y[first]
    inside = (grid >= t[0] - edge_s) & (grid <= t[-1] + edge_s)
    if t.size == 1:
        out[np.isclose(grid, t[0])] = y[0]
        return out
    idx = np.clip(np.searchsorted(t, grid, side="right"), 1, t.size - 1)
    gap = np.where((grid < t[0]) | (grid > t[-1]), 0.0, t[idx] - t[idx - 1])
    on_sample = np.minimum(np.abs(grid - t[idx - 1]), np.abs(t[idx] - grid)) <= 1e-4
    ok = inside & ((gap <= max_gap_s) | on_sample)
    for d in range(y.shape[1]):
        out[ok, d] = np.interp(grid[ok], t, y[:, d])
    return out


def _smooth(p: np.ndarray, step_s: float, window_s: float) -> np.ndarray:
    """Savitzky-Golay smoothing (quadratic) of each observed stretch of a (T, 3) track.

    GLOBAL_POSITION_INT carries 1e-7 degree (about 1 cm) positions; sampled at 20 Hz over a
    metre-scale arena, that rounding alone lengthens the measured path by several per cent.
    A quadratic fit over ``window_s`` removes it while keeping the turns of a real detour.
    """
    win = round(window_s / step_s) | 1  # odd
    if window_s <= 0 or win < 5:
        return p
    out = p.copy()
    finite = np.all(np.isfinite(p), axis=1).astype(np.int8)
    edges = np.diff(np.concatenate([[0], finite, [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        w = min(win, (b - a) if (b - a) % 2 else (b - a) - 1)
        if w >= 5:
            out[a:b] = savgol_filter(p[a:b], w, 2, axis=0, mode="interp")
    return out


def _departure_index(speed_h: np.ndarray, cruise: np.ndarray) -> int:
    """Grid index at which the first vehicle starts along its route (0 if none moves)."""
    starts = []
    for i in range(speed_h.shape[1]):
        s = np.nan_to_num(speed_h[:, i], nan=0.0)
        if cruise[i] <= 0:
            continue
        moving = np.flatnonzero(s > 0.5 * cruise[i])
        if moving.size == 0:
            continue
        k = int(moving[0])
        while k > 0 and s[k - 1] > 0.05 * cruise[i]:
            k -= 1
        starts.append(max(k - 1, 0))  # the last sample still at rest
    return min(starts) if starts else 0


def _estimate_cruise(speed: np.ndarray) -> np.ndarray:
    """Typical cruise speed of each vehicle (m/s): the 75th percentile of the samples above
    half its top speed. Only an estimate (avoidance slows drones down); a scenario or the
    run's summary.json gives the planned speed instead."""
    out = np.full(speed.shape[1], np.nan)  # NaN: never moved, speed unknown
    for i in range(speed.shape[1]):
        s = speed[:, i]
        s = s[np.isfinite(s)]
        if s.size and s.max() > 0.01:
            out[i] = float(np.percentile(s[s > 0.5 * s.max()], 75))
    return out


def _mission_routes(
    c: TlogContents, sysids: list[int], origin: Origin, home_amsl: dict[int, float]
) -> dict[int, np.ndarray]:
    """Waypoints (K, 3) per vehicle from the mission items seen in the log (uploads or
    downloads), ENU metres; vehicles with no geodetic nav item are absent."""
    known = set(sysids)
    items: dict[int, dict[int, tuple]] = {}
    for src, target, seq, frame, cmd, lat, lon, alt, _t in c.mission_items:
        vehicle = src if src in known else target if target in known else None
        if vehicle is None:
            continue
        if seq < 0:
            items[vehicle] = {}
            continue
        items.setdefault(vehicle, {})[seq] = (frame, cmd, lat, lon, alt)
    routes = {}
    for vehicle, by_seq in items.items():
        ardupilot = any(
            s == vehicle and ap == _MAV_AUTOPILOT_ARDUPILOTMEGA
            for (s, _), (_, ap) in c.heartbeat.items()
        )
        pts = []
        for seq in sorted(by_seq):
            frame, cmd, lat, lon, alt = by_seq[seq]
            if (ardupilot and seq == 0) or cmd not in _NAV_COMMANDS or (lat == 0 and lon == 0):
                continue
            if frame in _FRAMES_AMSL:
                amsl = alt
            elif frame in _FRAMES_RELATIVE or frame in _FRAMES_TERRAIN:
                amsl = home_amsl[vehicle] + alt
            else:
                continue
            pts.append(origin.to_enu(lat, lon, amsl))
        if pts:
            routes[vehicle] = np.asarray(pts, dtype=float).reshape(-1, 3)
    return routes


def read_tlog(
    path: str | Path,
    origin: Origin | None = None,
    *,
    scenario: Scenario | None = None,
    method: str | None = None,
    resample_hz: float | None = None,
    trim_start: bool = True,
    time_base: TimeBase = "auto",
    smooth_s: float = 1.0,
) -> RunRecord:
    """Turn a .tlog (this GCS or any MAVLink GCS) into a ``RunRecord`` in a shared ENU frame.

    - Positions and velocities come from GLOBAL_POSITION_INT only; vehicles are the sysids
      that send it (a sysid whose HEARTBEAT says MAV_TYPE_GCS is not a vehicle).
    - ``origin``: the shared frame's origin; else the scenario's; else the first position of
      the first vehicle seen in the log.
    - Samples are resampled onto one time base (``resample_hz``; default: the vehicles' median
      GLOBAL_POSITION_INT rate, 1-50 Hz). A vehicle is NaN where it was not observed (before
      its first sample, after its last one, and across gaps longer than 1 s or 5 samples).
      Positions are smoothed over ``smooth_s`` seconds (0 = raw) against the ~1 cm rounding
      of the message (see ``_smooth``).
    - ``trim_start``: the run starts when the first vehicle sets off horizontally along its
      route (takeoff and waiting before it are dropped), as an offline simulation does.
    - Routes: the scenario's, else the mission items seen in the log, else start -> final
      position. Cruise speed: the scenario's, else estimated from the speeds flown.
    - A truncated last record is ignored; corrupt records are counted in ``extra["tlog_stats"]``.
    """
    p = Path(path)
    c = scan_tlog(p)
    sysids = _vehicle_sysids(c)
    if not sysids:
        raise TlogError(f"{p}: no GLOBAL_POSITION_INT from any vehicle; nothing to analyse")
    samples = {s: _samples(c, s) for s in sysids}
    times, base, rate, log0 = _run_times(samples, time_base)

    if origin is None and scenario is not None:
        origin = scenario.origin
    if origin is None:
        first = min(sysids, key=lambda s: samples[s][0, 0])
        lat, lon, alt = samples[first][0, 2:5]
        origin = Origin(lat * 1e-7, lon * 1e-7, alt * 1e-3)

    grid, pos, vel, batt, home_amsl, step = _resample(
        c, sysids, samples, times, origin, resample_hz, smooth_s, rate, log0
    )
    speed_h = np.hypot(vel[:, :, 0], vel[:, :, 1])
    cruise = _estimate_cruise(np.linalg.norm(vel, axis=2))
    spec = {v.sysid: v for v in scenario.vehicles} if scenario is not None else {}
    for i, sysid in enumerate(sysids):
        if sysid in spec:
            cruise[i] = spec[sysid].cruise_speed_mps
    k0 = _departure_index(speed_h, cruise) if trim_start else 0
    grid, pos, vel, batt = grid[k0:] - grid[k0], pos[k0:], vel[k0:], batt[k0:]
    routes = _routes(c, sysids, origin, home_amsl, pos, spec)
    missions = [spec[s].mission if s in spec else "" for s in sysids]
    ranks = [scenario.ranks.get(m, 0) if scenario is not None else 0 for m in missions]
    extra_sep: dict = {}
    if scenario is not None:  # separation and arrival as the scenario's law has them
        from gcs.scenario.law import arrival_points_of, law_config

        law = law_config(scenario)
        points = dict(zip(spec, arrival_points_of(scenario, law), strict=True))
        extra_sep = {
            "collision_distance_m": scenario.collision_distance_m,
            "safe_distance_m": scenario.safe_distance_m,
            "arrival_radius_m": law.arrival_radius,
            "arrival_points": np.array(
                [points[s] if s in points else r[-1] for s, r in zip(sysids, routes, strict=True)]
            ),
        }
    return RunRecord(
        scenario=scenario.name if scenario is not None else p.stem,
        method=method or p.stem,
        sysid=np.asarray(sysids, dtype=np.int64),
        mission=missions,
        priority_rank=np.asarray(ranks, dtype=np.int64),
        route=routes,
        cruise_speed=cruise,
        t=grid,
        p=pos,
        v=vel,
        battery=batt,
        **extra_sep,
        extra={
            "source": str(p),
            "origin": (origin.lat_deg, origin.lon_deg, origin.alt_m),
            "time_base": base,
            "log_start_s": log0,
            "trimmed_s": float(k0 * step),
            "autopilot": _autopilots(c, sysids),
            "tlog_stats": {
                "records": c.records,
                "decoded": c.decoded,
                "bad": c.bad,
                "truncated_tail_bytes": c.truncated_tail_bytes,
            },
        },
    )


def _resample(
    c: TlogContents,
    sysids: list[int],
    samples: dict[int, np.ndarray],
    times: dict[int, np.ndarray],
    origin: Origin,
    resample_hz: float | None,
    smooth_s: float,
    rate: float,
    log0: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, float], float]:
    """Every vehicle on one time grid: (grid, positions, velocities, batteries, home AMSL per
    sysid, grid step); NaN where a vehicle was not observed."""
    dts = [np.median(np.diff(t)) for t in times.values() if t.size > 1]
    if resample_hz is None:
        med = float(np.median(dts)) if dts else 1.0
        resample_hz = float(np.clip(1.0 / med if med > 0 else 50.0, 1.0, 50.0))
    step = 1.0 / resample_hz
    max_gap = max(1.0, 5.0 * (float(np.median(dts)) if dts else 1.0))
    t_first = min(float(t[0]) for t in times.values())
    t_end = max(float(t[-1]) for t in times.values())
    grid = t_first + np.arange(0.0, t_end - t_first + 0.5 * step, step)

    n = len(sysids)
    pos = np.full((grid.size, n, 3), np.nan)
    vel = np.full((grid.size, n, 3), np.nan)
    batt = np.full((grid.size, n), np.nan)
    home_amsl = {}
    for i, sysid in enumerate(sysids):
        s = samples[sysid]
        enu = origin.to_enu(s[:, 2] * 1e-7, s[:, 3] * 1e-7, s[:, 4] * 1e-3)
        v_enu = np.stack([s[:, 7], s[:, 6], -s[:, 8]], axis=1) * 1e-2
        pos[:, i] = _smooth(_interp(grid, times[sysid], enu, max_gap, step / 2), step, smooth_s)
        vel[:, i] = _interp(grid, times[sysid], v_enu, max_gap, step / 2)
        home_amsl[sysid] = float(np.median(s[:, 4] - s[:, 5])) * 1e-3
        if sysid in c.battery:
            b = np.asarray(c.battery[sysid], dtype=float)
            tb = rate * (b[:, 0] - log0)
            k = np.searchsorted(tb, grid, side="right") - 1
            batt[k >= 0, i] = b[k[k >= 0], 1]
    # autopilots that leave velocity at zero: derive it from the positions instead
    for i in range(n):
        moved = np.nanmax(np.abs(np.diff(pos[:, i], axis=0)), initial=0.0) > 1e-6
        if moved and not np.nanmax(np.abs(vel[:, i]), initial=0.0) > 0 and grid.size > 1:
            vel[:, i] = np.gradient(pos[:, i], grid, axis=0)

    return grid, pos, vel, batt, home_amsl, step


def _routes(
    c: TlogContents,
    sysids: list[int],
    origin: Origin,
    home_amsl: dict[int, float],
    pos: np.ndarray,
    spec: dict[int, VehicleSpec],
) -> list[np.ndarray]:
    """Each vehicle's route: the scenario's, else the mission items seen in the log, else
    start -> final position."""
    log_routes = _mission_routes(c, sysids, origin, home_amsl)
    routes = []
    for i, sysid in enumerate(sysids):
        observed = np.flatnonzero(np.all(np.isfinite(pos[:, i]), axis=1))
        start = pos[observed[0], i] if observed.size else np.full(3, np.nan)
        final = pos[observed[-1], i] if observed.size else np.full(3, np.nan)
        if sysid in spec:
            routes.append(spec[sysid].waypoints.astype(float))
        elif sysid in log_routes:
            routes.append(np.vstack([start[None, :], log_routes[sysid]]))
        else:
            routes.append(np.vstack([start, final]))
    return routes


def _autopilots(c: TlogContents, sysids: list[int]) -> dict[int, str]:
    """Which autopilot each vehicle's HEARTBEAT names."""
    autopilot = {}
    for (sysid, _), (mav_type, ap) in c.heartbeat.items():
        if sysid in sysids and mav_type != _MAV_TYPE_GCS and ap != _MAV_AUTOPILOT_INVALID:
            autopilot[sysid] = {12: "px4", 3: "ardupilot"}.get(ap, f"autopilot-{ap}")
    return autopilot
