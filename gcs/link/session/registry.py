"""Live vehicle state from telemetry, kept in arrays so the control loop can snapshot it cheaply.

A vehicle is identified by ``(link_id, sysid)``: every link is its own sysid space, so swarms
larger than 255 work across several links. It is discovered by a HEARTBEAT from an autopilot
(a MAV_TYPE that flies, not a GCS, companion computer, gimbal, ...).

Position in the shared swarm frame comes from GLOBAL_POSITION_INT: each vehicle's
LOCAL_POSITION_NED is relative to its own EKF origin, which differs between vehicles, so it is
kept as reported, with HOME_POSITION beside it, for a user that places it through that home.

Heights: with ``altitude_ref="ground"`` (the default) a vehicle's height is taken above its own
home (GLOBAL_POSITION_INT.relative_alt), its home standing on the scenario's ground (z = 0):
GPS/baro altitudes of real vehicles are off by metres to tens of metres from any surveyed
origin altitude, while the height above home is what the autopilot itself flies by. With
``"amsl"`` heights are AMSL altitude minus the origin's altitude (for homes on a roof, say).
A vehicle has a position only after a real fix (an all-zero GLOBAL_POSITION_INT, sent before
the GPS fix, is no position) and once its home is known.
Handlers store the raw integers per message; conversion to ENU happens once per snapshot for
all vehicles together (vectorised), so a message costs a few array stores.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.modes import Flavour, flavour_of, mode_name
from gcs.link.session.px4_events import ArmingReport, EventCatalog
from gcs.link.wire.frame_batch import (
    POSITION_LAYOUTS,
    POSITION_STRUCTS,
    STATUS_LAYOUTS,
    VECTOR_MIN_FRAMES,
    FrameBatch,
)
from swarm_base.px4_event_table import LEVEL_PROTOCOL

VehicleKey = tuple[int, int]  # (link_id, sysid)


def _wire_index(cls: Any, name: str) -> int:
    """Where field ``name`` of message class ``cls`` sits in its unpacked payload tuple."""
    k = cls.ordered_fieldnames.index(name)
    return sum(cls.lengths[:k])


_SYS_BATTERY = _wire_index(mavlink.MAVLink_sys_status_message, "battery_remaining")
_BAT_ID = _wire_index(mavlink.MAVLink_battery_status_message, "id")
_BAT_REMAINING = _wire_index(mavlink.MAVLink_battery_status_message, "battery_remaining")
_LANDED = _wire_index(mavlink.MAVLink_extended_sys_state_message, "landed_state")

#: below this many frames a read is applied frame by frame (numpy's fixed cost is the larger
#: there; the same threshold as the batch's own, see ``VECTOR_MIN_FRAMES``)
BATCH_MIN_FRAMES = VECTOR_MIN_FRAMES


#: MAV_TYPEs that are not vehicles: heartbeats from these are counted and ignored.
NON_VEHICLE_TYPES = frozenset(
    {
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_ADSB,
        mavlink.MAV_TYPE_ANTENNA_TRACKER,
        mavlink.MAV_TYPE_CAMERA,
        mavlink.MAV_TYPE_CHARGING_STATION,
        mavlink.MAV_TYPE_FLARM,
        mavlink.MAV_TYPE_SERVO,
        mavlink.MAV_TYPE_ODID,
        mavlink.MAV_TYPE_BATTERY,
        mavlink.MAV_TYPE_PARACHUTE,
        mavlink.MAV_TYPE_LOG,
        mavlink.MAV_TYPE_OSD,
        mavlink.MAV_TYPE_IMU,
        mavlink.MAV_TYPE_GPS,
        mavlink.MAV_TYPE_WINCH,
    }
)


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
    _registry: VehicleRegistry | None = field(default=None, repr=False, compare=False)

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
    def _reg(self) -> VehicleRegistry:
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


class VehicleRegistry:
    """All vehicles seen on all links; ``handle`` updates it, ``snapshot`` reads it."""

    def __init__(
        self,
        origin: Origin,
        capacity: int = 64,
        heartbeat_timeout_s: float = 3.0,
        altitude_ref: str = "ground",
        event_catalog: EventCatalog | None = None,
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
        self.ignored_heartbeats = 0  # GCSs, companions, gimbals, ... (not vehicles)
        self.ignored_messages = 0  # telemetry from senders that are not discovered vehicles
        self._link_rows: dict[int, NDArray[np.int64]] = {}
        self._alloc(capacity)
        self._handlers: dict[str, Callable[[Vehicle, Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "LOCAL_POSITION_NED": self._on_local_position,
            "SYS_STATUS": self._on_sys_status,
            "BATTERY_STATUS": self._on_battery_status,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "HOME_POSITION": self._on_home_position,
            "STATUSTEXT": self._on_statustext,
            "EVENT": self._on_event,
        }

    # ------------------------------------------------------------------ arrays
    def _alloc(self, cap: int) -> None:
        n = len(self.vehicles)
        old = getattr(self, "_raw_pos", None)

        def grow(a: NDArray | None, shape: tuple[int, ...], fill: Any, dtype: Any) -> NDArray:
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

    @property
    def handled_types(self) -> frozenset[str]:
        """The message types ``handle`` reads (the others only count as packets heard)."""
        return frozenset(self._handlers)

    def get(self, key: VehicleKey) -> Vehicle | None:
        return self.by_key.get(key)

    # ------------------------------------------------------------------ update
    def handle(self, link_id: int, msg: Any, now: float, counted: bool = False) -> Vehicle | None:
        """Update state from one message; returns the vehicle it belongs to (None if none).
        ``counted``: its packet was already taken into the link counters by ``handle_batch``."""
        mtype = msg.get_type()
        key = (link_id, msg.get_srcSystem())
        veh = self.by_key.get(key)
        if veh is None:
            if mtype != "HEARTBEAT":
                self.ignored_messages += 1
                return None
            veh = self._discover(key, msg, now)
            if veh is None:
                return None
        elif msg.get_srcComponent() != veh.component:
            return None  # a camera or companion on the vehicle: not autopilot telemetry
        elif counted:
            handler = self._handlers.get(mtype)
            if handler is not None:
                handler(veh, msg, now)
            return veh
        self._heard(veh, msg.get_seq(), now)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(veh, msg, now)
        return veh

    @staticmethod
    def _is_vehicle(hb: Any) -> bool:
        return hb.type not in NON_VEHICLE_TYPES and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID

    def _discover(self, key: VehicleKey, hb: Any, now: float) -> Vehicle | None:
        if not self._is_vehicle(hb):
            self.ignored_heartbeats += 1
            return None
        index = len(self.vehicles)
        if index >= self._cap:
            self._alloc(self._cap * 2)
        veh = Vehicle(
            key=key,
            index=index,
            component=hb.get_srcComponent(),
            flavour=flavour_of(hb.autopilot),
            mav_type=hb.type,
            first_seen=now,
            _registry=self,
        )
        self.vehicles.append(veh)
        self.by_key[key] = veh
        self._sysid[index] = key[1]
        self._component[index] = veh.component
        self._rows_of(key[0])[key[1]] = index
        return veh

    def _rows_of(self, link_id: int) -> NDArray[np.int64]:
        """sysid -> registry row (-1: none) of one link, for batches."""
        rows = self._link_rows.get(link_id)
        if rows is None:
            rows = self._link_rows[link_id] = np.full(256, -1, dtype=np.int64)
        return rows

    def _heard(self, veh: Vehicle, seq: int, now: float) -> None:
        """Any packet of the vehicle's autopilot: link quality and last-seen time."""
        i = veh.index
        self._packets[i] += 1
        last = int(self._last_seq[i])
        self._last_seen[i] = now
        if last >= 0:
            gap = (seq - last - 1) & 0xFF
            if gap >= 128:  # a duplicate or a late packet, not a loss
                self._out_of_order[i] += 1
                return
            self._lost[i] += gap
        self._last_seq[i] = seq

    def _on_heartbeat(self, veh: Vehicle, hb: Any, now: float) -> None:
        """Armed state and mode change only when two heartbeats in a row say so: one odd
        packet (a stray sender, a corrupted frame that passed the CRC) changes nothing."""
        i = veh.index
        self._last_hb[i] = now
        veh.system_status = hb.system_status
        state = (hb.base_mode, hb.custom_mode)
        first = veh.heartbeats == 0
        veh.heartbeats += 1
        if not first and state != (veh.base_mode, veh.custom_mode) and state != veh.pending:
            veh.pending = state  # seen once: wait for the next heartbeat to confirm it
            return
        veh.pending = None
        self._armed[i] = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        veh.base_mode = hb.base_mode
        veh.custom_mode = hb.custom_mode
        mode = mode_name(veh.flavour, hb.base_mode, hb.custom_mode)
        if mode != veh.mode:
            veh.mode = mode
            self._mode_changes[i] += 1

    def handle_batch(
        self, link_id: int, batch: FrameBatch, now: float, clock_per_wall: float = 1.0
    ) -> None:
        """``handle`` for every frame of one link read at once (``gcs.link.wire.frame_batch``):
        sequence numbers and last-seen times of all frames, in arrival order, and the
        positions decoded from their bytes, with a few numpy operations; the same state as
        ``handle`` leaves message by message. Its ``messages`` are then to be handled with
        ``counted=True``. A HEARTBEAT that discovers a vehicle does so before the pass: it
        counts for the whole read it came in, so that vehicle's frames before it in the same
        read are taken too (one by one they would be ignored, a few ms earlier).

        A position that waited in the socket (``batch.waited``, wall seconds) is dated when
        it arrived: ``now`` less its wait times ``clock_per_wall``."""
        if not len(batch):
            return
        table = self._rows_of(link_id)
        for msg in batch.messages:  # discovery first (the handlers run later, with the rest)
            sysid = msg.get_srcSystem()
            if table[sysid] < 0 and msg.get_type() == "HEARTBEAT" and self._is_vehicle(msg):
                self._discover((link_id, sysid), msg, now)
        if len(batch) < BATCH_MIN_FRAMES and isinstance(batch.seq, list):
            self._handle_frames(table, batch, now, clock_per_wall)
            return
        rows = table[np.asarray(batch.sysid, dtype=np.int64)]
        known = rows >= 0
        ok = known.copy()
        ok[known] = self._component[rows[known]] == np.asarray(batch.compid)[known]
        # frames of senders that are no vehicle: the others are counted by ``handle``
        slow = np.zeros(len(rows), dtype=bool)
        slow[batch.message_frames] = True
        self.ignored_messages += int(np.count_nonzero(~known & ~slow))
        taken = np.flatnonzero(ok)
        if taken.size:
            self._count_sequences(rows[taken], np.asarray(batch.seq, dtype=np.int64)[taken])
            self._last_seen[rows[taken]] = now
        for msgid, (frames, payloads) in batch.payloads.items():
            at = np.asarray(frames, dtype=np.intp)
            use = ok[at]
            if use.any():
                if isinstance(payloads, np.ndarray):
                    rec = payloads[use]
                else:
                    rec = np.frombuffer(b"".join(payloads), dtype=POSITION_LAYOUTS[msgid])[use]
                waited = batch.waited.get(msgid)
                t: float | NDArray[np.float64] = now
                if waited is not None:
                    t = now - np.asarray(waited, dtype=np.float64)[use] * clock_per_wall
                self._store_positions(msgid, rows[at][use], rec, t)
        vehicles = self.vehicles
        for k, msgid, payload in batch.status:
            if ok[k]:
                self._set_status(vehicles[rows[k]], msgid, payload)

    def _handle_frames(
        self, table: NDArray[np.int64], batch: FrameBatch, now: float, clock_per_wall: float
    ) -> None:
        """``handle_batch`` frame by frame: what numpy's fixed cost per call makes cheaper
        for a small read (a few vehicles, or a link that is not busy)."""
        vehicles = self.vehicles
        messages = batch.message_frames
        taken: list[Vehicle | None] = []
        for k, sysid in enumerate(batch.sysid):
            i = table[sysid]
            if i < 0:
                if k not in messages:
                    self.ignored_messages += 1
                taken.append(None)
                continue
            veh = vehicles[i]
            if batch.compid[k] != veh.component:
                taken.append(None)
                continue
            self._heard(veh, batch.seq[k], now)
            taken.append(veh)
        for msgid, (frames, payloads) in batch.payloads.items():
            unpack = POSITION_STRUCTS[msgid].unpack
            gpi = msgid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
            waited = batch.waited.get(msgid)
            for j, (k, payload) in enumerate(zip(frames, payloads, strict=True)):
                veh = taken[k]
                if veh is None:
                    continue
                fields = unpack(payload)
                t = now if waited is None else now - float(waited[j]) * clock_per_wall
                if gpi:
                    self._set_global_position(veh, *fields[:8], t)
                else:
                    self._set_local_position(veh, *fields[1:7], t)
        for k, msgid, payload in batch.status:
            veh = taken[k]
            if veh is not None:
                self._set_status(veh, msgid, payload)

    def _set_status(self, veh: Vehicle, msgid: int, payload: bytes) -> None:
        """What the status message handlers set, read from a batch's payload bytes."""
        f = STATUS_LAYOUTS[msgid].unpack(payload)
        if msgid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            self._set_battery(veh, f[_SYS_BATTERY])
        elif msgid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            if f[_BAT_ID] == 0:
                self._set_battery(veh, f[_BAT_REMAINING])
        elif msgid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._landed[veh.index] = f[_LANDED]
        else:  # HOME_POSITION: latitude, longitude, altitude, x, y, z lead its payload
            self._set_home(veh, *f[:6])

    def _count_sequences(self, rows: NDArray[np.int64], seq: NDArray[np.int64]) -> None:
        """``_heard``'s counters for many packets (arrival order) at once. A vehicle with a
        late or duplicate packet among them is counted one packet at a time, as the rule
        for those depends on what came before."""
        order = np.argsort(rows, kind="stable")
        r, s = rows[order], seq[order]
        first = np.ones(r.size, dtype=bool)
        first[1:] = r[1:] != r[:-1]
        prev = np.empty_like(s)
        prev[1:] = s[:-1]
        prev[first] = self._last_seq[r[first]]
        gap = np.where(prev >= 0, (s - prev - 1) & 0xFF, 0)
        late = gap >= 128
        if late.any():
            odd = np.isin(r, r[late])
            for i, q in zip(r[odd].tolist(), s[odd].tolist(), strict=True):
                self._heard(self.vehicles[i], q, float(self._last_seen[i]))
            keep = ~odd
            r, s, gap, first = r[keep], s[keep], gap[keep], first[keep]
            if not r.size:
                return
        starts = np.flatnonzero(first)
        ends = np.append(starts[1:], r.size) - 1
        group = r[starts]
        self._packets[group] += np.diff(np.append(starts, r.size))
        self._lost[group] += np.add.reduceat(gap, starts)
        self._last_seq[group] = s[ends]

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

    def _on_global_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_global_position(
            veh, m.time_boot_ms, m.lat, m.lon, m.alt, m.relative_alt, m.vx, m.vy, m.vz, now
        )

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

    def _on_local_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_local_position(veh, m.x, m.y, m.z, m.vx, m.vy, m.vz, now)

    def _set_local_position(
        self,
        veh: Vehicle,
        x: float,
        y: float,
        z: float,
        vx: float,
        vy: float,
        vz: float,
        now: float,
    ) -> None:
        i = veh.index
        self._local_p[i] = (x, y, z)
        self._local_v[i] = (vx, vy, vz)
        self._local_t[i] = now

    def _on_sys_status(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_battery(veh, m.battery_remaining)

    def _on_battery_status(self, veh: Vehicle, m: Any, now: float) -> None:
        if m.id == 0:
            self._set_battery(veh, m.battery_remaining)

    def _set_battery(self, veh: Vehicle, remaining: int) -> None:
        if remaining >= 0:  # -1: the autopilot does not know
            self._battery[veh.index] = float(remaining)

    def _on_extended_sys_state(self, veh: Vehicle, m: Any, now: float) -> None:
        self._landed[veh.index] = m.landed_state

    def _on_home_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_home(veh, m.latitude, m.longitude, m.altitude, m.x, m.y, m.z)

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

    def _on_statustext(self, veh: Vehicle, m: Any, now: float) -> None:
        text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else str(m.text)
        text = text.rstrip("\x00")
        chunk_id = int(getattr(m, "id", 0) or 0)
        if chunk_id and chunk_id == veh.statustext_id and veh.statustext:
            # a long text comes in 50-character chunks that share an id (PX4 splits so)
            t, severity, head = veh.statustext.pop()
            veh.statustext.append((t, severity, head + text))
        else:
            veh.statustext.append((now, int(m.severity), text))
        veh.statustext_id = chunk_id

    def _on_event(self, veh: Vehicle, m: Any, now: float) -> None:
        """PX4's events: the arming-check report kept, the rest kept as the vehicle's words.
        (Events it resends on request, or one missed, are not asked for: the next report
        replaces the whole picture, and texts only explain.)"""
        event = self.event_catalog.decode(int(m.id), int(m.log_levels), m.arguments)
        veh.arming_report.add(event)
        if event.level < LEVEL_PROTOCOL and event.group != "arming_check":
            veh.events.append((now, event.level, event.text))

    # ------------------------------------------------------------------- read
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
        return self._vel[veh.index].copy()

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
