"""Mission protocol, client side, sans-IO: upload, download and the read-back check.

Upload: MISSION_COUNT -> (vehicle) MISSION_REQUEST_INT/MISSION_REQUEST(seq) -> MISSION_ITEM_INT
... -> (vehicle) MISSION_ACK. Requests may come in any order, twice, or not at all (lost); every
request is answered, and when the vehicle goes quiet the last message is sent again, up to
``retries`` times in a row; after that the upload starts over with a new MISSION_COUNT (a
vehicle whose request went missing may otherwise wait for an item we never knew it wanted).
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> request each item in turn -> MISSION_ACK.
Items are ``gcs.scenario.mission_files.MissionItem`` both ways.

Both machines take received messages and the time, return messages to send, and end with
``ok`` True or an ``error`` line naming what failed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.storage import FRAME_CANON, GENERIC_RULES, StorageRules, compare_stored
from gcs.scenario.mission_items import MissionItem

DEFAULT_ITEM_TIMEOUT_S = 1.5
DEFAULT_RETRIES = 5

_GLOBAL_FLOAT_FRAMES = frozenset(FRAME_CANON.values())


MISSION_TYPE_NAMES = {
    mavlink.MAV_MISSION_TYPE_MISSION: "mission",
    mavlink.MAV_MISSION_TYPE_FENCE: "fence",
    mavlink.MAV_MISSION_TYPE_RALLY: "rally",
}


def mission_result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT({result})"


def item_message(item: MissionItem, target_system: int, target_component: int) -> Any:
    """MISSION_ITEM_INT carrying ``item``."""
    return mavlink.MAVLink_mission_item_int_message(
        target_system,
        target_component,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        item.mission_type,
    )


def item_from_message(msg: Any) -> MissionItem:
    """MISSION_ITEM_INT (or the legacy float MISSION_ITEM) -> ``MissionItem``."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM" and msg.frame in _GLOBAL_FLOAT_FRAMES:
        x, y = round(x * 1e7), round(y * 1e7)
    return MissionItem(
        seq=msg.seq,
        frame=msg.frame,
        command=msg.command,
        current=msg.current,
        autocontinue=msg.autocontinue,
        param1=msg.param1,
        param2=msg.param2,
        param3=msg.param3,
        param4=msg.param4,
        x=int(x),
        y=int(y),
        z=msg.z,
        mission_type=getattr(msg, "mission_type", 0) or 0,
    )


class _Transfer:
    """Shared bookkeeping: target, timeouts, retries, last message for resending."""

    def __init__(
        self,
        target_system: int,
        target_component: int,
        mission_type: int,
        timeout_s: float,
        retries: int,
        own_system: int | None,
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.mission_type = mission_type
        self.timeout_s = timeout_s
        self.retries = retries
        self.own_system = own_system
        self.deadline: float | None = None
        self.ok = False
        self.error: str | None = None
        self.resends = 0  # total, for diagnostics
        self._quiet_resends = 0  # consecutive, reset by progress
        self._last: list[Any] = []

    @property
    def done(self) -> bool:
        return self.ok or self.error is not None

    def _from_target(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if (getattr(msg, "mission_type", 0) or 0) != self.mission_type:
            return False
        ts = getattr(msg, "target_system", 0)
        return not (ts and self.own_system is not None and ts != self.own_system)

    def _send(self, msgs: list[Any], now: float, progress: bool = True) -> list[Any]:
        self._last = msgs
        self.deadline = now + self.timeout_s
        if progress:
            self._quiet_resends = 0
        return msgs

    def _ack(self, result: int) -> Any:
        return mavlink.MAVLink_mission_ack_message(
            self.target_system, self.target_component, result, self.mission_type
        )

    def _fail(self, error: str) -> None:
        self.error = error
        self.deadline = None

    def poll(self, now: float) -> list[Any]:
        """Time passes: resend the last message when the vehicle went quiet, or give up."""
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self._quiet_resends >= self.retries:
            self._fail(self._timeout_message())
            return []
        self._quiet_resends += 1
        self.resends += 1
        return self._send(self._last, now, progress=False)

    def _timeout_message(self) -> str:
        raise NotImplementedError


class MissionUpload(_Transfer):
    """Upload ``items`` (their ``seq`` must be 0..n-1 in order)."""

    def __init__(
        self,
        items: Sequence[MissionItem],
        target_system: int,
        target_component: int = 1,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        own_system: int | None = None,
        restarts: int = 2,
    ) -> None:
        super().__init__(
            target_system, target_component, mission_type, timeout_s, retries, own_system
        )
        self.restarts_left = restarts
        self.restarts = 0
        for i, it in enumerate(items):
            if it.seq != i:
                raise ValueError(f"mission item {i} has seq {it.seq}; expected {i}")
            if it.mission_type != mission_type:
                raise ValueError(f"mission item {i} has mission_type {it.mission_type}")
        self.items = list(items)
        self.requested: set[int] = set()
        self.duplicate_requests = 0
        self.bad_requests = 0
        self.last_seq: int | None = None  # the item last asked for (a rejection names it)

    def start(self, now: float) -> list[Any]:
        count = mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self.items), self.mission_type
        )
        return self._send([count], now)

    def poll(self, now: float) -> list[Any]:
        """As for any transfer, but when resending the last item stops helping (the vehicle
        may be waiting for a different item, or may have dropped the transfer), start over
        with a fresh MISSION_COUNT, up to ``restarts`` times."""
        stuck = (
            self.deadline is not None
            and now >= self.deadline
            and self._quiet_resends >= self.retries
            and self.requested
            and self.restarts_left > 0
            and not self.done
        )
        if not stuck:
            return super().poll(now)
        self.restarts_left -= 1
        self.restarts += 1
        self.requested.clear()
        return self.start(now)

    def receive(self, msg: Any, now: float) -> list[Any]:
        if self.done or not self._from_target(msg):
            return []
        mtype = msg.get_type()
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.items):
                self.bad_requests += 1
                return []
            if seq in self.requested:
                self.duplicate_requests += 1
            self.requested.add(seq)
            self.last_seq = seq
            item = item_message(self.items[seq], self.target_system, self.target_component)
            return self._send([item], now)
        if mtype == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                if len(self.requested) < len(self.items):
                    missing = len(self.items) - len(self.requested)
                    self._fail(
                        f"vehicle {self.target_system} accepted the upload with "
                        f"{missing} item(s) never requested"
                    )
                    return []
                self.ok = True
                self.deadline = None
            else:
                self._fail(self._rejection(int(msg.type)))
        return []

    def _rejection(self, result: int) -> str:
        """One line naming the plan part, the vehicle's reason and how far the upload got."""
        part = MISSION_TYPE_NAMES.get(self.mission_type, f"mission type {self.mission_type}")
        where = f"(after {len(self.requested)} of {len(self.items)} items)"
        if result == mavlink.MAV_MISSION_NO_SPACE:
            return (
                f"vehicle {self.target_system} has no room for {len(self.items)} {part} "
                f"item(s): {mission_result_name(result)} {where}"
            )
        at = "" if self.last_seq is None else f" at item {self.last_seq}"
        return (
            f"vehicle {self.target_system} rejected the {part} upload{at}: "
            f"{mission_result_name(result)} {where}"
        )

    def _timeout_message(self) -> str:
        what = "MISSION_ACK" if len(self.requested) == len(self.items) else "a MISSION_REQUEST"
        return (
            f"vehicle {self.target_system}: mission upload timed out waiting for {what} "
            f"({len(self.requested)} of {len(self.items)} items requested, "
            f"{self.retries} resends, {self.restarts} restart(s))"
        )


class MissionDownload(_Transfer):
    """Download the vehicle's mission; ``items`` holds it when ``ok``."""

    def __init__(
        self,
        target_system: int,
        target_component: int = 1,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        own_system: int | None = None,
    ) -> None:
        super().__init__(
            target_system, target_component, mission_type, timeout_s, retries, own_system
        )
        self.count: int | None = None
        self.items: list[MissionItem] = []
        self.duplicates = 0

    def start(self, now: float) -> list[Any]:
        req = mavlink.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, self.mission_type
        )
        return self._send([req], now)

    def _request(self, seq: int) -> Any:
        return mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.mission_type
        )

    def receive(self, msg: Any, now: float) -> list[Any]:
        if self.done or not self._from_target(msg):
            return []
        mtype = msg.get_type()
        if mtype == "MISSION_COUNT":
            if self.count is not None:
                self.duplicates += 1
                return []
            self.count = int(msg.count)
            if self.count == 0:
                self.ok = True
                self.deadline = None
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            return self._send([self._request(0)], now)
        if mtype in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.count is not None:
            seq = int(msg.seq)
            expected = len(self.items)
            if seq < expected:
                self.duplicates += 1
                return []
            if seq > expected:  # ours was lost or reordered: ask again for the one we need
                return self._send([self._request(expected)], now, progress=False)
            self.items.append(item_from_message(msg))
            if len(self.items) == self.count:
                self.ok = True
                self.deadline = None
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            return self._send([self._request(len(self.items))], now)
        if mtype == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self._fail(
                f"vehicle {self.target_system} aborted the mission download: "
                f"{mission_result_name(msg.type)}"
            )
        return []

    def _timeout_message(self) -> str:
        what = "MISSION_COUNT" if self.count is None else f"item {len(self.items)} of {self.count}"
        return (
            f"vehicle {self.target_system}: mission download timed out waiting for {what} "
            f"({self.retries} resends)"
        )


def compare_missions(
    uploaded: Sequence[MissionItem],
    downloaded: Sequence[MissionItem],
    *,
    skip_home: bool = False,
    rules: StorageRules | None = None,
) -> list[str]:
    """Differences between what was sent and what was read back ([] = equal).

    ``rules``: the vehicle's storage rules (``gcs.link.protocol.storage``); without them items
    must come back as sent. ``skip_home``: item 0 is the vehicle's home and is not compared
    (ArduPilot's rules imply it). INT/float frame variants count as equal; params and z compare
    as float32 with NaN == NaN; ``current`` (which item is active) is not mission content.
    """
    base = rules or GENERIC_RULES
    if skip_home and not base.home_in_seq0:
        base = replace(base, home_in_seq0=True)
    return compare_stored(uploaded, downloaded, base)
