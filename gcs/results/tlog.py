"""A MAVLink telemetry log (.tlog) as a ``RunRecord``, for this GCS's logs and any other's.

``read_tlog`` builds the record from GLOBAL_POSITION_INT alone (plus HEARTBEAT for which
sysids are vehicles, battery reports and mission items for planned routes), so a flight's
metrics and figures never depend on the controller's own bookkeeping. The scan of the file is
``gcs.results.tlog_scan``; ``gcs.results.tlog_writer`` writes logs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.signal import savgol_filter

from gcs.frames import Origin
from gcs.results.metrics import RunRecord
from gcs.results.tlog_scan import (
    FRAMES_AMSL,
    FRAMES_RELATIVE,
    FRAMES_TERRAIN,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_TYPE_GCS,
    TlogContents,
    TlogError,
    scan_tlog,
)

if TYPE_CHECKING:
    from gcs.scenario.model import Scenario, VehicleSpec

__all__ = ["TlogError", "read_tlog", "scan_tlog"]

# Convention for run directories (shared with ``gcs demo`` / ``gcs fly``): one ``<method>.tlog``
# per flown method (``classic.tlog``, ``priority.tlog``); any other name is analysed as a method
# labelled with the file's stem.

_NAV_COMMANDS = {16, 17, 18, 19, 21, 22, 82}  # waypoint, loiters, land, takeoff, spline
TimeBase = Literal["auto", "log", "boot"]


def _vehicle_sysids(c: TlogContents) -> list[int]:
    """Sysids that report GLOBAL_POSITION_INT and never call themselves a GCS."""
    gcs_only = {
        sysid
        for (sysid, _), (mav_type, _) in c.heartbeat.items()
        if mav_type == MAV_TYPE_GCS
        and not any(s == sysid and t != MAV_TYPE_GCS for (s, _), (t, _) in c.heartbeat.items())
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
            s == vehicle and ap == MAV_AUTOPILOT_ARDUPILOTMEGA
            for (s, _), (_, ap) in c.heartbeat.items()
        )
        pts = []
        for seq in sorted(by_seq):
            frame, cmd, lat, lon, alt = by_seq[seq]
            if (ardupilot and seq == 0) or cmd not in _NAV_COMMANDS or (lat == 0 and lon == 0):
                continue
            if frame in FRAMES_AMSL:
                amsl = alt
            elif frame in FRAMES_RELATIVE or frame in FRAMES_TERRAIN:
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
    origin = _origin(origin, scenario, sysids, samples)

    grid, pos, vel, batt, home_amsl, step = _resample(
        c, sysids, samples, times, origin, resample_hz, smooth_s, rate, log0
    )
    speed_h = np.hypot(vel[:, :, 0], vel[:, :, 1])
    spec = {v.sysid: v for v in scenario.vehicles} if scenario is not None else {}
    cruise = _cruise(vel, sysids, spec)
    k0 = _departure_index(speed_h, cruise) if trim_start else 0
    grid, pos, vel, batt = grid[k0:] - grid[k0], pos[k0:], vel[k0:], batt[k0:]
    routes = _routes(c, sysids, origin, home_amsl, pos, spec)
    missions = [spec[s].mission if s in spec else "" for s in sysids]
    ranks = [scenario.ranks.get(m, 0) if scenario is not None else 0 for m in missions]
    extra_sep = _scenario_separation(scenario, spec, sysids, routes)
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
            "tlog_stats": _stats(c),
        },
    )


def _origin(
    origin: Origin | None,
    scenario: Scenario | None,
    sysids: list[int],
    samples: dict[int, np.ndarray],
) -> Origin:
    """The shared frame's origin: the one given, else the scenario's, else the first position
    of the first vehicle seen in the log."""
    if origin is None and scenario is not None:
        origin = scenario.origin
    if origin is None:
        first = min(sysids, key=lambda s: samples[s][0, 0])
        lat, lon, alt = samples[first][0, 2:5]
        origin = Origin(lat * 1e-7, lon * 1e-7, alt * 1e-3)
    return origin


def _cruise(vel: np.ndarray, sysids: list[int], spec: dict[int, VehicleSpec]) -> np.ndarray:
    """Each vehicle's cruise speed: the scenario's, else estimated from the speeds flown."""
    cruise = _estimate_cruise(np.linalg.norm(vel, axis=2))
    for i, sysid in enumerate(sysids):
        if sysid in spec:
            cruise[i] = spec[sysid].cruise_speed_mps
    return cruise


def _scenario_separation(
    scenario: Scenario | None,
    spec: dict[int, VehicleSpec],
    sysids: list[int],
    routes: list[np.ndarray],
) -> dict:
    """Separation and arrival as the scenario's law has them (nothing without a scenario)."""
    if scenario is None:
        return {}
    from gcs.scenario.law import arrival_points_of, law_config

    law = law_config(scenario)
    points = dict(zip(spec, arrival_points_of(scenario, law), strict=True))
    return {
        "collision_distance_m": scenario.collision_distance_m,
        "safe_distance_m": scenario.safe_distance_m,
        "arrival_radius_m": law.arrival_radius,
        "arrival_points": np.array(
            [points[s] if s in points else r[-1] for s, r in zip(sysids, routes, strict=True)]
        ),
    }


def _stats(c: TlogContents) -> dict[str, int]:
    """What the scan met: records, decoded ones, bad ones, and a truncated tail's bytes."""
    return {
        "records": c.records,
        "decoded": c.decoded,
        "bad": c.bad,
        "truncated_tail_bytes": c.truncated_tail_bytes,
    }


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
        if sysid in sysids and mav_type != MAV_TYPE_GCS and ap != MAV_AUTOPILOT_INVALID:
            autopilot[sysid] = {12: "px4", 3: "ardupilot"}.get(ap, f"autopilot-{ap}")
    return autopilot
