"""Mission protocol, server side: one emulated vehicle's mission store and transfers.

Sans-IO: nothing here touches a socket, a clock or an event loop. The endpoint hands decoded
pymavlink messages and the simulated time in; it gets back pymavlink message objects
(``pymavlink.dialects.v20.ardupilotmega``) to encode with the vehicle's own encoder, which
fills in sysid/compid, sequence numbers and the signature.

Interface for the endpoint / autopilot (the only calls they need)::

    server = MissionServer(sysid, compid, flavour="px4" | "ardupilot")
    server.set_home(lat_deg, lon_deg, alt_amsl_m)            # whenever home is (re)set
    out = server.handle(msg, now)      # for every MISSION_* message (see HANDLED_MESSAGES)
                                       # and COMMAND_LONG/INT MAV_CMD_DO_SET_MISSION_CURRENT
    out += server.poll(now)            # every tick: per-item re-requests and timeouts
    server.periodic_messages()         # MISSION_CURRENT (+ PX4's repeated last ITEM_REACHED),
                                       # streamed at the endpoint's MISSION_CURRENT rate

Flying the stored mission in AUTO is ``sim_vehicle_stub.mission_executor``; the items
themselves (validation, ArduPilot's storage) are ``sim_vehicle_stub.mission_items``.

Protocol choices, as the real autopilots behave (and where the emulator differs, why):

- PX4 re-requests a missing item every 0.25 s and drops the transfer 5 s after the last
  message from the client (about 20 re-requests); ArduPilot re-requests every 1 s and gives up
  after 8 s. Both flavours then send MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED) and a
  STATUSTEXT (ArduPilot does both; PX4 itself only sends the text, the ACK lets any client stop
  waiting at once).
- PX4 repeats the last MISSION_ITEM_REACHED with MISSION_CURRENT, up to 10 times.
- Items are requested with MISSION_REQUEST_INT; a client that answers with a legacy
  MISSION_ITEM is asked with MISSION_REQUEST from then on. Downloads answer in the kind the
  client asked for (MISSION_REQUEST -> MISSION_ITEM, MISSION_REQUEST_INT -> MISSION_ITEM_INT).
- An item ahead of the expected one makes the server re-request the expected item at once;
  a stale duplicate of an earlier item is ignored (the retry timer covers losses), as PX4 does
  (current ArduPilot answers MAV_MISSION_INVALID_SEQUENCE instead). A repeat of the last item
  after the final ACK (the ACK was lost) gets the ACK again.
- An invalid item ends the upload with the matching MAV_MISSION_RESULT; the stored mission
  is replaced only when an upload completes, so a failed upload leaves the old one intact.
- ArduPilot: item 0 is home. A download of seq 0 returns the current home (MAV_FRAME_GLOBAL,
  altitude AMSL), the count always includes home, AUTO starts at item 1, and items are stored
  the way ArduCopter stores them (``ardupilot_stored``: unused params 0, hold times as whole
  seconds, altitudes in whole centimetres, *_INT frames plain, no position on DO items, NaN
  refused except in param4 of WAYPOINT/LAND/TAKEOFF). PX4: item 0 is the first mission item,
  and items are kept as sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.mission_items import (
    ARDUPILOT,
    CMD_SET_MISSION_CURRENT,
    CMD_WAYPOINT,
    MISSION,
    MISSION_TYPES,
    PX4,
    MissionItem,
    item_message,
    mission_ack,
    mission_type_of,
    partner_of,
    statustext,
)
from sim_vehicle_stub.mission_upload import MissionUploads

HANDLED_MESSAGES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    }
)
"""Message types the endpoint routes to :meth:`MissionServer.handle` (plus command 224)."""


@dataclass(frozen=True)
class MissionTimeouts:
    """Upload timing: re-request period for a missing item, and when to give up the transfer."""

    item_retry_s: float
    transfer_timeout_s: float

    @classmethod
    def for_flavour(cls, flavour: str) -> MissionTimeouts:
        """PX4: 250 ms / 5 s; ArduPilot: 1 s / 8 s (their mission managers' constants)."""
        return cls(0.25, 5.0) if flavour == PX4 else cls(1.0, 8.0)


class MissionServer(MissionUploads):
    """Per-vehicle mission store and the server half of the MAVLink mission protocol."""

    def __init__(
        self,
        sysid: int,
        compid: int = mav.MAV_COMP_ID_AUTOPILOT1,
        flavour: str = PX4,
        timeouts: MissionTimeouts | None = None,
        max_items: int | None = None,
        home: tuple[float, float, float] | None = None,
    ) -> None:
        if flavour not in (PX4, ARDUPILOT):
            raise ValueError(f"flavour must be 'px4' or 'ardupilot', got {flavour!r}")
        self.sysid = sysid
        self.compid = compid
        self.flavour = flavour
        self.timeouts = timeouts or MissionTimeouts.for_flavour(flavour)
        self.max_items = max_items or (2000 if flavour == PX4 else 700)
        #: before this time a MISSION_COUNT finds no room (ArduPilot while it initialises)
        self.storage_ready_at_s = -math.inf
        self.home = home
        self._store: dict[int, list[MissionItem]] = {t: [] for t in MISSION_TYPES}
        self.current_seq = 0
        self.mission_version = 0  # bumped whenever the stored MISSION changes
        self.mission_running = False  # set by the executor while AUTO flies the mission
        self.mission_complete = False
        self.last_reached = -1
        self._reached_repeats = 0
        self.counters: dict[str, int] = {
            "uploads_accepted": 0,
            "uploads_failed": 0,
            "requests_resent": 0,
            "items_out_of_sequence": 0,
            "downloads_served": 0,
            "ignored": 0,
        }
        self._upload = None  # the upload in progress, if any (see MissionUploads)
        self._finished = None  # the last completed upload
        self._download: tuple[tuple[int, int], int, float] | None = None

    # ------------------------------------------------------------------ public state

    def items(self, mission_type: int = MISSION) -> list[MissionItem]:
        """The stored items of one plan type (a copy of the list)."""
        return list(self._store[mission_type])

    @property
    def first_flyable_seq(self) -> int:
        """Where AUTO starts: ArduPilot skips item 0 (home)."""
        return 1 if self.flavour == ARDUPILOT else 0

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    def mission_count_reported(self, mission_type: int = MISSION) -> int:
        """The count a MISSION_COUNT reply carries (ArduPilot always includes home)."""
        n = len(self._store[mission_type])
        if self.flavour == ARDUPILOT and mission_type == MISSION:
            return max(n, 1)
        return n

    def mission_current_message(self) -> mav.MAVLink_mission_current_message:
        """MISSION_CURRENT for the endpoint to stream (seq, total, mission_state, mode)."""
        n = len(self._store[MISSION])
        total = max(n - 1, 0) if self.flavour == ARDUPILOT else n
        if n == 0 or (self.flavour == ARDUPILOT and n <= 1):
            state = mav.MISSION_STATE_NO_MISSION
        elif self.mission_complete:
            state = mav.MISSION_STATE_COMPLETE
        elif self.mission_running:
            state = mav.MISSION_STATE_ACTIVE
        else:
            state = mav.MISSION_STATE_NOT_STARTED
        mode = 1 if self.mission_running else 2
        return mav.MAVLink_mission_current_message(self.current_seq, total, state, mode)

    def note_reached(self, seq: int) -> mav.MAVLink_mission_item_reached_message:
        """Record that ``seq`` was reached and return its MISSION_ITEM_REACHED."""
        self.last_reached = seq
        self._reached_repeats = 0
        return mav.MAVLink_mission_item_reached_message(seq)

    def periodic_messages(self) -> list[mav.MAVLink_message]:
        """What the endpoint streams at the MISSION_CURRENT rate.

        PX4 also repeats the last MISSION_ITEM_REACHED on that tick, up to 10 times, so a
        client on a lossy link still learns that the final item was reached.
        """
        out: list[mav.MAVLink_message] = [self.mission_current_message()]
        if self.flavour == PX4 and self.last_reached >= 0 and self._reached_repeats < 10:
            self._reached_repeats += 1
            out.append(mav.MAVLink_mission_item_reached_message(self.last_reached))
        return out

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item (False if it is out of range)."""
        n = len(self._store[MISSION])
        if self.flavour == ARDUPILOT and seq == 0 and n > 1:
            seq = 1  # ArduPilot restarts at the first item after home
        if not 0 <= seq < n:
            return False
        self.current_seq = seq
        self.mission_complete = False
        return True

    # ------------------------------------------------------------------ protocol

    def handle(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        """Process one received message; return the messages to send back."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command == CMD_SET_MISSION_CURRENT and self._for_me(msg):
                return self._handle_set_current_command(msg)
            return []
        if kind not in HANDLED_MESSAGES or not self._for_me(msg):
            return []
        handler = getattr(self, "_on_" + kind.lower())
        return handler(msg, now)

    def poll(self, now: float) -> list[mav.MAVLink_message]:
        """Timers: re-request a missing item, or give the upload up after the timeout."""
        if (
            self._download is not None
            and now - self._download[2] > self.timeouts.transfer_timeout_s
        ):
            self._download = None
        return self._poll_upload(now)

    # -- helpers

    def _for_me(self, msg: mav.MAVLink_message) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid, mav.MAV_COMP_ID_MISSIONPLANNER)

    def _on_mission_ack(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        if self._download is not None and self._download[0] == partner:
            self._download = None  # the client's final ACK of a download
        elif self._upload is not None and self._upload.partner == partner:
            self._upload = None  # the client cancelled its upload; keep the old plan
            self.counters["uploads_failed"] += 1
        return []

    # -- download

    def _on_mission_request_list(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        mtype = mission_type_of(msg)
        if mtype not in MISSION_TYPES:
            return [mission_ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None:
            return [mission_ack(partner, mav.MAV_MISSION_DENIED, mtype)]
        self._download = (partner, mtype, now)
        self.counters["downloads_served"] += 1
        count = self.mission_count_reported(mtype)
        return [mav.MAVLink_mission_count_message(partner[0], partner[1], count, mtype)]

    def _on_mission_request_int(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        return self._serve_item(msg, now, use_int=True)

    def _on_mission_request(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        return self._serve_item(msg, now, use_int=False)

    def _serve_item(
        self, msg: mav.MAVLink_message, now: float, use_int: bool
    ) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        mtype = mission_type_of(msg)
        if mtype not in MISSION_TYPES:
            return [mission_ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None:  # no reading while a plan is being written
            return [mission_ack(partner, mav.MAV_MISSION_DENIED, mtype)]
        item = self._item_for_download(mtype, int(msg.seq))
        if item is None:
            return [mission_ack(partner, mav.MAV_MISSION_ERROR, mtype)]
        if self._download is not None and self._download[0] == partner:
            self._download = (partner, mtype, now)
        return [item_message(item, partner, use_int)]

    def _item_for_download(self, mtype: int, seq: int) -> MissionItem | None:
        items = self._store[mtype]
        if self.flavour == ARDUPILOT and mtype == MISSION and seq == 0 and self.home is not None:
            lat, lon, alt = self.home
            return MissionItem(
                0, mav.MAV_FRAME_GLOBAL, CMD_WAYPOINT, 0, 1,
                0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt, MISSION,
            )  # fmt: skip
        if not 0 <= seq < len(items):
            return None
        item = items[seq]
        if mtype == MISSION:
            if self.flavour == PX4:
                item = replace(item, current=int(seq == self.current_seq))
            else:  # only the item being flown is marked, and autocontinue is always set
                current = int(self.mission_running and seq == self.current_seq)
                item = replace(item, current=current, autocontinue=1)
        return item

    # -- clear / set current

    def _on_mission_clear_all(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        partner = partner_of(msg)
        mtype = mission_type_of(msg)
        if mtype == mav.MAV_MISSION_TYPE_ALL:
            types: tuple[int, ...] = MISSION_TYPES
        elif mtype in MISSION_TYPES:
            types = (mtype,)
        else:
            return [mission_ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        busy = self._upload is not None
        # ArduPilot refuses to clear the mission it is flying; PX4 clears and then holds.
        running_ap = self.flavour == ARDUPILOT and self.mission_running and MISSION in types
        if busy or running_ap:
            return [mission_ack(partner, mav.MAV_MISSION_ERROR, mtype)]
        for t in types:
            self._store[t] = []
            if t == MISSION:
                self.mission_version += 1
                self.current_seq = 0
                self.mission_complete = False
                self.last_reached = -1
        return [mission_ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)]

    def _on_mission_set_current(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        if not self.set_current(int(msg.seq)):
            text = f"Mission item {int(msg.seq)} does not exist"
            return [statustext(mav.MAV_SEVERITY_WARNING, text), self.mission_current_message()]
        return [self.mission_current_message()]

    def set_current_command(
        self, seq_param: float, reset_param: float = 0.0
    ) -> tuple[int, list[mav.MAVLink_message]]:
        """MAV_CMD_DO_SET_MISSION_CURRENT: (MAV_RESULT, messages besides the COMMAND_ACK).

        param1 is the item (-1: keep it), param2 >= 1 resets a finished mission to active.
        """
        ok = True
        if math.isfinite(seq_param) and int(seq_param) >= 0:
            ok = self.set_current(int(seq_param))
        if ok and reset_param >= 0.5:
            self.mission_complete = False
        if not ok:
            return mav.MAV_RESULT_FAILED, []
        return mav.MAV_RESULT_ACCEPTED, [self.mission_current_message()]

    def _handle_set_current_command(self, msg: mav.MAVLink_message) -> list[mav.MAVLink_message]:
        result, out = self.set_current_command(msg.param1, msg.param2)
        ack = mav.MAVLink_command_ack_message(
            CMD_SET_MISSION_CURRENT, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [ack, *out]
