"""Live vehicle state from telemetry: each message (or a whole UDP read) written into the
arrays of ``gcs.link.session.vehicle_state``, which the control loop snapshots cheaply.

A vehicle is identified by ``(link_id, sysid)``: every link is its own sysid space, so swarms
larger than 255 work across several links. It is discovered by a HEARTBEAT from an autopilot
(a MAV_TYPE that flies, not a GCS, companion computer, gimbal, ...).

Position in the shared swarm frame comes from GLOBAL_POSITION_INT: each vehicle's
LOCAL_POSITION_NED is relative to its own EKF origin, which differs between vehicles, so it is
kept as reported, with HOME_POSITION beside it, for a user that places it through that home.
An all-zero GLOBAL_POSITION_INT, sent before the GPS fix, is no position. Handlers store the
raw integers per message, so a message costs a few array stores.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.modes import flavour_of, mode_name
from gcs.link.session.px4_events import EventCatalog
from gcs.link.session.runner import ROUTED_TYPES
from gcs.link.session.vehicle_state import Snapshot, Vehicle, VehicleArrays, VehicleKey
from gcs.link.wire.frame_batch import (
    POSITION_LAYOUTS,
    POSITION_STRUCTS,
    STATUS_LAYOUTS,
    VECTOR_MIN_FRAMES,
    FrameBatch,
)
from swarm_base.px4_event_table import LEVEL_PROTOCOL

# the registry's types, importable with it (``Snapshot`` is what its ``snapshot`` returns)
__all__ = ["Snapshot", "Vehicle", "VehicleKey", "VehicleRegistry"]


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


class VehicleRegistry(VehicleArrays):
    """All vehicles seen on all links; ``handle`` updates it, ``snapshot`` reads it."""

    def __init__(
        self,
        origin: Origin,
        capacity: int = 64,
        heartbeat_timeout_s: float = 3.0,
        altitude_ref: str = "ground",
        event_catalog: EventCatalog | None = None,
    ) -> None:
        super().__init__(origin, capacity, heartbeat_timeout_s, altitude_ref, event_catalog)
        self.ignored_heartbeats = 0  # GCSs, companions, gimbals, ... (not vehicles)
        self.ignored_messages = 0  # telemetry from senders that are not discovered vehicles
        self._link_rows: dict[int, NDArray[np.int64]] = {}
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

    @property
    def handled_types(self) -> frozenset[str]:
        """The message types ``handle`` reads (the others only count as packets heard)."""
        return frozenset(self._handlers)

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
                    self._set_global_position(veh, *fields[:8], now=t)
                else:
                    self._set_local_position(veh, *fields[1:7], now=t)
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

    def _on_global_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_global_position(
            veh, m.time_boot_ms, m.lat, m.lon, m.alt, m.relative_alt, m.vx, m.vy, m.vz, now=now
        )

    def _on_local_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_local_position(veh, m.x, m.y, m.z, m.vx, m.vy, m.vz, now=now)

    def _on_sys_status(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_battery(veh, m.battery_remaining)

    def _on_battery_status(self, veh: Vehicle, m: Any, now: float) -> None:
        if m.id == 0:
            self._set_battery(veh, m.battery_remaining)

    def _on_extended_sys_state(self, veh: Vehicle, m: Any, now: float) -> None:
        self._landed[veh.index] = m.landed_state

    def _on_home_position(self, veh: Vehicle, m: Any, now: float) -> None:
        self._set_home(veh, m.latitude, m.longitude, m.altitude, m.x, m.y, m.z)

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


def undecoded_types(registry: VehicleRegistry) -> frozenset[int]:
    """Message ids a ground station never reads: neither the registry nor a protocol machine
    (an autopilot's default ATTITUDE, VFR_HUD, GPS_RAW_INT, ...); its links count them and
    track their sequence numbers without decoding them."""
    read = registry.handled_types | ROUTED_TYPES
    return frozenset(mid for mid, cls in mavlink.mavlink_map.items() if cls.msgname not in read)
