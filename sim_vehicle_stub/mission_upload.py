"""Mission uploads, vehicle side: a client's MISSION_COUNT, each item requested in turn
(re-requested on a timer, given up after the flavour's timeout), checked as the autopilot
checks it, and the plan stored only once the last item arrived.

The half of ``sim_vehicle_stub.mission_server.MissionServer`` that receives a plan; the
protocol choices it follows are listed there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.mission_items import (
    ARDUPILOT,
    MISSION,
    MISSION_TYPES,
    PX4,
    MissionItem,
    ardupilot_nan_result,
    ardupilot_stored,
    item_from_message,
    mission_ack,
    mission_type_of,
    partner_of,
    statustext,
    validate_item,
)

if TYPE_CHECKING:
    from sim_vehicle_stub.mission_server import MissionTimeouts


@dataclass
class _Upload:
    """An upload in progress: who sends it, what has arrived, when we last heard/asked."""

    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    use_int: bool = True
    last_received: float = 0.0
    last_requested: float = 0.0
    requests_sent: int = 0

    @property
    def expected(self) -> int:
        return len(self.items)


@dataclass
class _Finished:
    """The last completed upload, to re-ACK a repeated last item when our ACK was lost."""

    partner: tuple[int, int]
    mission_type: int
    count: int
    at: float


class MissionUploads:
    """Receiving a plan (``MissionServer`` holds the store and the state below)."""

    flavour: str
    timeouts: MissionTimeouts
    max_items: int
    storage_ready_at_s: float
    counters: dict[str, int]
    current_seq: int
    mission_version: int
    mission_running: bool
    mission_complete: bool
    last_reached: int
    _store: dict[int, list[MissionItem]]
    _upload: _Upload | None
    _finished: _Finished | None

    def _poll_upload(self, now: float) -> list[mav.MAVLink_message]:
        """The upload's timers: re-request the missing item, or give the upload up."""
        up = self._upload
        out: list[mav.MAVLink_message] = []
        if up is None:
            return out
        if now - up.last_received > self.timeouts.transfer_timeout_s:
            self._upload = None
            self.counters["uploads_failed"] += 1
            out.append(
                mission_ack(up.partner, mav.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            )
            out.append(statustext(mav.MAV_SEVERITY_WARNING, "Mission upload timed out"))
            return out
        if now - up.last_requested >= self.timeouts.item_retry_s:
            self.counters["requests_resent"] += 1
            out.append(self._request(up, now))
        return out

    def _request(self, up: _Upload, now: float) -> mav.MAVLink_message:
        up.last_requested = now
        up.requests_sent += 1
        cls = (
            mav.MAVLink_mission_request_int_message
            if up.use_int
            else mav.MAVLink_mission_request_message
        )
        return cls(up.partner[0], up.partner[1], up.expected, up.mission_type)

    def _on_mission_count(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        mtype = mission_type_of(msg)
        if mtype not in MISSION_TYPES:
            return [mission_ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None and self._upload.partner != partner:
            return [mission_ack(partner, mav.MAV_MISSION_DENIED, mtype)]
        self._upload = None  # the same client may restart its upload
        count = int(msg.count)
        # ArduPilot's mission storage has room for nothing until it has initialised
        capacity = self.max_items if now >= self.storage_ready_at_s else 0
        if count > capacity:
            self.counters["uploads_failed"] += 1
            return [
                mission_ack(partner, mav.MAV_MISSION_NO_SPACE, mtype),
                statustext(mav.MAV_SEVERITY_WARNING, f"Only {capacity} items are supported"),
            ]
        if count == 0:
            self._commit(mtype, [], partner, now)
            return [mission_ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)]
        up = _Upload(partner, mtype, count, last_received=now)
        self._upload = up
        return [self._request(up, now)]

    def _on_mission_item_int(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        return self._on_item(msg, now)

    def _on_mission_item(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        return self._on_item(msg, now)

    def _on_item(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        up = self._upload
        item, malformed = item_from_message(msg)
        if up is None or up.partner != partner:
            fin = self._finished
            if (
                up is None
                and fin is not None
                and fin.partner == partner
                and fin.mission_type == item.mission_type
                and item.seq == fin.count - 1
                and now - fin.at <= self.timeouts.transfer_timeout_s
            ):
                return [mission_ack(partner, mav.MAV_MISSION_ACCEPTED, fin.mission_type)]
            self.counters["ignored"] += 1
            return []
        if item.mission_type != up.mission_type or item.seq != up.expected:
            self.counters["items_out_of_sequence"] += 1
            if item.mission_type == up.mission_type and item.seq > up.expected:
                return [self._request(up, now)]
            return []  # stale duplicate: the retry timer handles a real loss
        up.last_received = now
        if msg.get_type() == "MISSION_ITEM":
            up.use_int = False
        result = malformed if malformed is not None else validate_item(item, up.mission_type)
        if result == mav.MAV_MISSION_ACCEPTED and self.flavour == ARDUPILOT:
            result = ardupilot_nan_result(item)
        if result != mav.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.counters["uploads_failed"] += 1
            return [mission_ack(partner, result, up.mission_type)]
        if self.flavour == ARDUPILOT:
            item = ardupilot_stored(item)
        elif up.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            item = replace(item, autocontinue=0)  # PX4 1.15 SITL reads fence items back so
        up.items.append(item)
        if up.expected < up.count:
            return [self._request(up, now)]
        self._upload = None
        self._commit(up.mission_type, up.items, partner, now)
        return [mission_ack(partner, mav.MAV_MISSION_ACCEPTED, up.mission_type)]

    def _commit(
        self, mtype: int, items: list[MissionItem], partner: tuple[int, int], now: float
    ) -> None:
        self._store[mtype] = list(items)
        self._finished = _Finished(partner, mtype, len(items), now)
        self.counters["uploads_accepted"] += 1
        if mtype == MISSION:
            self.mission_version += 1
            self.mission_complete = False
            self.last_reached = -1
            if self.flavour == PX4:  # PX4 honours the item flagged ``current``
                flagged = [it.seq for it in items if it.current]
                self.current_seq = flagged[0] if flagged else 0
            elif not (self.mission_running and self.current_seq < len(items)):
                self.current_seq = 0  # ArduPilot ignores the flag; a running mission keeps its item
