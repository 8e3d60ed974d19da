"""Every vehicle's live state, in arrays the control loop snapshots cheaply, and its reads.

``VehicleRegistry`` (``gcs.link.session.registry``) writes these arrays from telemetry; this
is what they hold and how they are read: the per-vehicle bookkeeping (``Vehicle``), one row
per vehicle in arrays that grow, and ``Snapshot``, every vehicle at one instant.

Heights: with ``altitude_ref="ground"`` (the default) a vehicle's height is taken above its own
home (GLOBAL_POSITION_INT.relative_alt), its home standing on the scenario's ground (z = 0):
GPS/baro altitudes of real vehicles are off by metres to tens of metres from any surveyed
origin altitude, while the height above home is what the autopilot itself flies by. With
``"amsl"`` heights are AMSL altitude minus the origin's altitude (for homes on a roof, say).
A vehicle has a position only after a real fix and once its home is known. The arrays hold
the raw values per message; conversion to ENU happens once per snapshot for all vehicles
together (vectorised).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.modes import Flavour
from gcs.link.session.px4_events import ArmingReport, EventCatalog

VehicleKey = tuple[int, int]  # (link_id, sysid)


@dataclass
class Vehicle:
    """Per-vehicle bookkeeping that is not needed in the control loop's arrays."""

    key: VehicleKey
    index: int  # row in the registry arrays
    component: int  # the autopilot component that sent the heartbeat
    flavour: Flavour
    mav_type: int
    first_seen: float
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    mode: str = ""
    home_lat_lon_alt: tuple[float, float, float] | None = None
    no_fix_positions: int = 0  # GLOBAL_POSITION_INT with lat = lon = 0 (before the GPS fix)
    heartbeats: int = 0
    pending: tuple[int, int] | None = None  # (base_mode, custom_mode) seen once, unconfirmed
    statustext: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=100))
    statustext_id: int = 0  # MAVLink 2 id of the last text (its chunks share it; 0: none)
    #: (time, level, text) of each EVENT for people (PX4 says most things only so)
    events: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=100))
    #: PX4's last complete arming-check report (its EVENTs)
    arming_report: ArmingReport = field(default_factory=ArmingReport)
    #: the registry whose arrays hold this vehicle's link counters and local position
    _registry: VehicleArrays | None = field(default=None, repr=False, compare=False)

    def said_since(self, since: float, severity: int = mavlink.MAV_SEVERITY_WARNING) -> str:
        """What the vehicle said at ``severity`` or worse since ``since``, quoted for an error
        line ('; vehicle says "Failsafe activated"'), or "" when nothing: the autopilot's
        own reason, where it gave one, belongs beside ours."""
        # (stripped: PX4 ends its texts with a tab; its events say much the same again)
        said = [
            text.strip()
            for t, sev, text in sorted([*self.statustext, *self.events])
            if t >= since and sev <= severity
        ]
        if not said:
            return ""
        return "; vehicle says " + "; ".join(f'"{text}"' for text in dict.fromkeys(said))

    def failing_checks(self, custom_mode: int | None = None) -> str:
        """What PX4's last arming-check report says blocks arming in ``custom_mode`` (its
        present mode when None), quoted for an error line ('; its failing checks: "No valid
        attitude estimate"'), or "" (none, or not a PX4): the reason a refused arm or mode
        switch leaves out of its STATUSTEXT."""
        reg = self._registry
        catalog = reg.event_catalog if reg is not None else EventCatalog.builtin()
        mode = self.custom_mode if custom_mode is None else custom_mode
        checks = self.arming_report.blocking(catalog.mode_group(mode))
        if not checks:
            return ""
        return "; its failing checks: " + "; ".join(f'"{c}"' for c in checks)

    @property
    def packets(self) -> int:
        return int(self._reg._packets[self.index])

    @property
    def lost(self) -> int:
        """Sequence-number gaps."""
        return int(self._reg._lost[self.index])

    @property
    def out_of_order(self) -> int:
        """Packets that came with an older sequence number than the last (counted, kept)."""
        return int(self._reg._out_of_order[self.index])

    @property
    def local_ned(self) -> tuple[float, float, float] | None:
        """LOCAL_POSITION_NED as reported (None before one); NOT the shared frame."""
        x, y, z = self._reg._local_p[self.index].tolist()
        return None if math.isnan(x) else (x, y, z)

    @property
    def _reg(self) -> VehicleArrays:
        assert self._registry is not None, "a Vehicle belongs to a VehicleRegistry"
        return self._registry

    @property
    def link_id(self) -> int:
        return self.key[0]

    @property
    def sysid(self) -> int:
        return self.key[1]

    @property
    def link_quality(self) -> float:
        """Fraction of the vehicle's packets that arrived (1.0 before any loss)."""
        total = self.packets + self.lost
        return self.packets / total if total else 1.0

    def __str__(self) -> str:
        return f"vehicle {self.sysid} (link {self.link_id}, {self.flavour})"


@dataclass(frozen=True)
class Snapshot:
    """Every known vehicle's state at one instant (copies; safe to keep)."""

    t: float
    keys: list[VehicleKey]
    sysid: NDArray[np.int64]  # (N,)
    p: NDArray[np.float64]  # (N, 3) shared ENU metres; NaN until a position arrived
    v: NDArray[np.float64]  # (N, 3) ENU m/s
    battery: NDArray[np.float64]  # (N,) percent; NaN unknown
    armed: NDArray[np.bool_]  # (N,)
    landed_state: NDArray[np.int8]  # (N,) MAV_LANDED_STATE (0 = unknown)
    last_seen: NDArray[np.float64]  # (N,) clock seconds of the last packet
    last_heartbeat: NDArray[np.float64]  # (N,)
    position_time: NDArray[np.float64]  # (N,) clock seconds of the last GLOBAL_POSITION_INT
    # (N,) the vehicle's own clock (time_boot_ms, s) in that message; NaN until one arrived.
    # A SITL that falls behind real time shows here: its clock runs slower than ours
    position_boot_s: NDArray[np.float64]
    lost: NDArray[np.bool_]  # (N,) heartbeat timed out
    # LOCAL_POSITION_NED as reported, relative to each vehicle's own home (NOT the shared
    # frame); with HOME_POSITION it places a vehicle more finely than GLOBAL_POSITION_INT
    local_p: NDArray[np.float64]  # (N, 3) NED metres; NaN until reported
    local_v: NDArray[np.float64]  # (N, 3) NED m/s; 0 until reported
    local_time: NDArray[np.float64]  # (N,) clock seconds of the last LOCAL_POSITION_NED
    home_local: NDArray[np.float64]  # (N, 3) HOME_POSITION x/y/z (local NED); 0 until reported
    home_enu: NDArray[np.float64]  # (N, 3) HOME_POSITION in the shared frame; NaN until known

    @property
    def n(self) -> int:
        return len(self.keys)


ALTITUDE_REFS = ("ground", "amsl")


class VehicleArrays:
    """Every vehicle's state, one row each; ``VehicleRegistry`` fills it, ``snapshot`` reads it."""

    def __init__(
        self,
        origin: Origin,
        capacity: int,
        heartbeat_timeout_s: float,
        altitude_ref: str,
        event_catalog: EventCatalog | None,
    ) -> None:
        if altitude_ref not in ALTITUDE_REFS:
            raise ValueError(f"altitude_ref must be one of {ALTITUDE_REFS}")
        self.origin = origin
        self.altitude_ref = altitude_ref
        self.heartbeat_timeout_s = heartbeat_timeout_s
        #: PX4's events metadata (built-in table unless a file was given)
        self.event_catalog = event_catalog or EventCatalog.builtin()
        self.vehicles: list[Vehicle] = []
        self.by_key: dict[VehicleKey, Vehicle] = {}
        self._alloc(capacity)

    # ------------------------------------------------------------------ arrays
    def _alloc(self, cap: int) -> None:
        n = len(self.vehicles)
        old = getattr(self, "_raw_pos", None)

        def grow(
            a: NDArray[Any] | None, shape: tuple[int, ...], fill: Any, dtype: Any
        ) -> NDArray[Any]:
            new = np.full(shape, fill, dtype=dtype)
            if a is not None:
                new[:n] = a[:n]
            return new

        self._raw_pos = grow(old, (cap, 3), np.nan, np.float64)  # lat deg, lon deg, alt m
        self._vel = grow(getattr(self, "_vel", None), (cap, 3), np.nan, np.float64)  # ENU
        self._battery = grow(getattr(self, "_battery", None), (cap,), np.nan, np.float64)
        self._armed = grow(getattr(self, "_armed", None), (cap,), False, np.bool_)
        self._landed = grow(getattr(self, "_landed", None), (cap,), 0, np.int8)
        self._last_seen = grow(getattr(self, "_last_seen", None), (cap,), -np.inf, np.float64)
        self._last_hb = grow(getattr(self, "_last_hb", None), (cap,), -np.inf, np.float64)
        self._pos_t = grow(getattr(self, "_pos_t", None), (cap,), -np.inf, np.float64)
        self._boot_s = grow(getattr(self, "_boot_s", None), (cap,), np.nan, np.float64)
        self._sysid = grow(getattr(self, "_sysid", None), (cap,), 0, np.int64)
        self._rel_alt = grow(getattr(self, "_rel_alt", None), (cap,), np.nan, np.float64)
        self._sp_last = grow(getattr(self, "_sp_last", None), (cap,), -np.inf, np.float64)
        self._sp_since = grow(getattr(self, "_sp_since", None), (cap,), np.inf, np.float64)
        self._local_p = grow(getattr(self, "_local_p", None), (cap, 3), np.nan, np.float64)
        self._local_v = grow(getattr(self, "_local_v", None), (cap, 3), 0.0, np.float64)
        self._local_t = grow(getattr(self, "_local_t", None), (cap,), -np.inf, np.float64)
        self._home_local = grow(getattr(self, "_home_local", None), (cap, 3), 0.0, np.float64)
        self._home_enu = grow(getattr(self, "_home_enu", None), (cap, 3), np.nan, np.float64)
        # link counters per vehicle: packets heard, sequence gaps, late/duplicate packets, and
        # the last sequence number taken (-1 before any), plus the autopilot's component id
        self._packets = grow(getattr(self, "_packets", None), (cap,), 0, np.int64)
        self._lost = grow(getattr(self, "_lost", None), (cap,), 0, np.int64)
        self._out_of_order = grow(getattr(self, "_out_of_order", None), (cap,), 0, np.int64)
        self._last_seq = grow(getattr(self, "_last_seq", None), (cap,), -1, np.int64)
        self._component = grow(getattr(self, "_component", None), (cap,), -1, np.int64)
        # confirmed mode changes per vehicle: a reader skips vehicles whose count stood still
        self._mode_changes = grow(getattr(self, "_mode_changes", None), (cap,), 0, np.int64)
        self._cap = cap

    def __len__(self) -> int:
        return len(self.vehicles)

    def get(self, key: VehicleKey) -> Vehicle | None:
        return self.by_key.get(key)

    # ------------------------------------------------------------------ write
    def _store_positions(
        self,
        msgid: int,
        rows: NDArray[np.int64],
        rec: NDArray[Any],
        now: float | NDArray[np.float64],
    ) -> None:
        """``_set_global_position`` / ``_set_local_position`` for many messages: the last one
        of each vehicle wins, as it would one by one. ``now``: when they arrived (one time
        for all, or one each)."""
        each = isinstance(now, np.ndarray)
        if msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            no_fix = (rec["lat"] == 0) & (rec["lon"] == 0)
            for i in rows[no_fix].tolist():
                self.vehicles[i].no_fix_positions += 1
            rows, rec = rows[~no_fix], rec[~no_fix]
            if each:
                now = now[~no_fix]  # type: ignore[index]
        if not rows.size:
            return
        rows, first_from_end = np.unique(rows[::-1], return_index=True)
        last = len(rec) - 1 - first_from_end
        rec = rec[last]
        if each:
            now = now[last]  # type: ignore[index]
        f8 = np.float64
        if msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self._raw_pos[rows, 0] = rec["lat"].astype(f8) * 1e-7
            self._raw_pos[rows, 1] = rec["lon"].astype(f8) * 1e-7
            self._raw_pos[rows, 2] = rec["alt"].astype(f8) * 1e-3
            self._rel_alt[rows] = rec["relative_alt"].astype(f8) * 1e-3
            self._vel[rows, 0] = rec["vy"].astype(f8) * 0.01  # east
            self._vel[rows, 1] = rec["vx"].astype(f8) * 0.01  # north
            self._vel[rows, 2] = -rec["vz"].astype(f8) * 0.01  # up
            self._pos_t[rows] = now
            self._boot_s[rows] = rec["time_boot_ms"].astype(f8) * 1e-3
        else:
            for k, name in enumerate(("x", "y", "z")):
                self._local_p[rows, k] = rec[name]
            for k, name in enumerate(("vx", "vy", "vz")):
                self._local_v[rows, k] = rec[name]
            self._local_t[rows] = now

    def _set_global_position(
        self,
        veh: Vehicle,
        time_boot_ms: int,
        lat: int,
        lon: int,
        alt: int,
        relative_alt: int,
        vx: int,
        vy: int,
        vz: int,
        *,  # the fields come spread from a payload's unpacked tuple: the time by name after them
        now: float,
    ) -> None:
        if lat == 0 and lon == 0:
            veh.no_fix_positions += 1  # sent before the GPS fix: no position at all
            return
        i = veh.index
        raw = self._raw_pos[i]
        raw[0] = lat * 1e-7
        raw[1] = lon * 1e-7
        raw[2] = alt * 1e-3
        self._rel_alt[i] = relative_alt * 1e-3
        vel = self._vel[i]
        vel[0] = vy * 0.01  # east
        vel[1] = vx * 0.01  # north
        vel[2] = -vz * 0.01  # up
        self._pos_t[i] = now
        self._boot_s[i] = time_boot_ms * 1e-3

    def _set_local_position(
        self,
        veh: Vehicle,
        x: float,
        y: float,
        z: float,
        vx: float,
        vy: float,
        vz: float,
        *,  # as in _set_global_position
        now: float,
    ) -> None:
        i = veh.index
        self._local_p[i] = (x, y, z)
        self._local_v[i] = (vx, vy, vz)
        self._local_t[i] = now

    def _set_battery(self, veh: Vehicle, remaining: int) -> None:
        if remaining >= 0:  # -1: the autopilot does not know
            self._battery[veh.index] = float(remaining)

    def _set_home(
        self, veh: Vehicle, lat: int, lon: int, alt: int, x: float, y: float, z: float
    ) -> None:
        if lat == 0 and lon == 0:
            return  # no home yet
        home = (lat * 1e-7, lon * 1e-7, alt * 1e-3)
        self._home_local[veh.index] = (x, y, z)
        if home != veh.home_lat_lon_alt:  # PX4 repeats it at 0.5 Hz: convert only a new one
            veh.home_lat_lon_alt = home
            self._home_enu[veh.index] = self._home_in_frame(home)

    # ------------------------------------------------------------------- read
    def _home_in_frame(self, lat_lon_alt: tuple[float, float, float]) -> NDArray[np.float64]:
        enu = np.asarray(self.origin.to_enu(*lat_lon_alt), dtype=np.float64)
        if self.altitude_ref == "ground":
            enu[2] = 0.0  # a home stands on the scenario's ground
        return enu

    def home_offset_m(self, veh: Vehicle) -> float | None:
        """How far a vehicle's home AMSL altitude is above the origin's (None before home):
        what ground-relative heights set aside."""
        if veh.home_lat_lon_alt is None:
            return None
        return veh.home_lat_lon_alt[2] - self.origin.alt_m

    def position(self, veh: Vehicle) -> NDArray[np.float64]:
        """One vehicle's shared-frame ENU position (NaN until known)."""
        i = veh.index
        lat, lon, alt = self._raw_pos[i]
        if math.isnan(lat) or not self._positioned(i):
            return np.full(3, np.nan)
        p = np.asarray(self.origin.to_enu(lat, lon, alt), dtype=np.float64)
        if self.altitude_ref == "ground":
            p[2] = self._rel_alt[i]
        return p

    def _positioned(self, i: int | slice) -> Any:
        """A real fix arrived, and (heights above home) the home is known."""
        fixed = np.isfinite(self._pos_t[i])
        if self.altitude_ref == "ground":
            fixed = fixed & np.isfinite(self._home_enu[i, 0])
        return fixed

    def mode_changes(self, rows: NDArray[np.intp] | list[int]) -> NDArray[np.int64]:
        """How often each of these rows' confirmed mode changed so far (``Vehicle.mode``)."""
        return self._mode_changes[np.asarray(rows, dtype=np.intp)]

    def velocity(self, veh: Vehicle) -> NDArray[np.float64]:
        v: NDArray[np.float64] = self._vel[veh.index].copy()
        return v

    def battery(self, veh: Vehicle) -> float:
        return float(self._battery[veh.index])

    def armed(self, veh: Vehicle) -> bool:
        return bool(self._armed[veh.index])

    def landed_state(self, veh: Vehicle) -> int:
        return int(self._landed[veh.index])

    def last_seen(self, veh: Vehicle) -> float:
        return float(self._last_seen[veh.index])

    def has_position(self, veh: Vehicle) -> bool:
        return bool(self._positioned(veh.index))

    def home_enu(self, veh: Vehicle) -> NDArray[np.float64] | None:
        if veh.home_lat_lon_alt is None:
            return None
        return self._home_in_frame(veh.home_lat_lon_alt)

    def altitude_above_home(self, veh: Vehicle) -> float:
        """GLOBAL_POSITION_INT.relative_alt in metres (NaN until known)."""
        return float(self._rel_alt[veh.index])

    #: a gap longer than this between setpoints breaks the stream (PX4 wants > 2 Hz)
    SETPOINT_GAP_S = 0.5

    def note_setpoints(self, indices: NDArray[np.intp] | list[int], now: float) -> None:
        """Record that setpoints went to these rows now (tracks how long each stream runs)."""
        idx = np.asarray(indices, dtype=np.intp)
        broken = (now - self._sp_last[idx]) > self.SETPOINT_GAP_S
        self._sp_since[idx] = np.where(broken, now, self._sp_since[idx])
        self._sp_last[idx] = now

    def setpoint_stream_s(self, veh: Vehicle, now: float) -> float:
        """Seconds the setpoint stream to ``veh`` has run without a gap (0 if it is not)."""
        i = veh.index
        if now - self._sp_last[i] > self.SETPOINT_GAP_S:
            return 0.0
        return float(now - self._sp_since[i])

    def is_lost(self, veh: Vehicle, now: float) -> bool:
        return now - float(self._last_hb[veh.index]) > self.heartbeat_timeout_s

    def snapshot(self, now: float) -> Snapshot:
        """All vehicles at once, positions converted to the shared ENU frame in one call."""
        n = len(self.vehicles)
        raw = self._raw_pos[:n]
        p = self.origin.to_enu(raw[:, 0], raw[:, 1], raw[:, 2]) if n else np.zeros((0, 3))
        p = np.array(p, dtype=np.float64).reshape(n, 3)
        if self.altitude_ref == "ground":
            p[:, 2] = self._rel_alt[:n]
        p[~self._positioned(slice(0, n))] = np.nan
        last_hb = self._last_hb[:n].copy()
        return Snapshot(
            t=now,
            keys=[v.key for v in self.vehicles],
            sysid=self._sysid[:n].copy(),
            p=p,
            v=self._vel[:n].copy(),
            battery=self._battery[:n].copy(),
            armed=self._armed[:n].copy(),
            landed_state=self._landed[:n].copy(),
            last_seen=self._last_seen[:n].copy(),
            last_heartbeat=last_hb,
            position_time=self._pos_t[:n].copy(),
            position_boot_s=self._boot_s[:n].copy(),
            lost=(now - last_hb) > self.heartbeat_timeout_s,
            local_p=self._local_p[:n].copy(),
            local_v=self._local_v[:n].copy(),
            local_time=self._local_t[:n].copy(),
            home_local=self._home_local[:n].copy(),
            home_enu=self._home_enu[:n].copy(),
        )
