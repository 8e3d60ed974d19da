"""Mission protocol, server side, and AUTO mission execution for one emulated vehicle.

Sans-IO: nothing here touches a socket, a clock or an event loop. The endpoint hands decoded
pymavlink messages and the simulated time in; it gets back pymavlink message objects
(``pymavlink.dialects.v20.ardupilotmega``) to encode with the vehicle's own encoder, which
fills in sysid/compid, sequence numbers and the signature.

Interface for the endpoint / autopilot (the only calls they need)::

    server = MissionServer(sysid, compid, flavor="px4" | "ardupilot")
    server.set_home(lat_deg, lon_deg, alt_amsl_m)            # whenever home is (re)set
    out = server.handle(msg, now)      # for every MISSION_* message (see HANDLED_MESSAGES)
                                       # and COMMAND_LONG/INT MAV_CMD_DO_SET_MISSION_CURRENT
    out += server.poll(now)            # every tick: per-item re-requests and timeouts
    server.periodic_messages()         # MISSION_CURRENT (+ PX4's repeated last ITEM_REACHED),
                                       # streamed at the endpoint's MISSION_CURRENT rate

    executor = MissionExecutor(server, limits=FlightLimits.for_flavor(flavor))
    executor.start(now, position_ned_m, landed)     # on entering AUTO / MISSION mode
    step = executor.update(now, position_ned_m, landed)  # every physics tick while in AUTO
    fleet.set_velocity(ENU of step.velocity_ned) ; send step.messages
    executor.stop()                                 # on leaving AUTO

``VehicleMission(sysid, compid, flavor, home)`` bundles the two for an autopilot's hooks:
``handle``, ``poll``, ``command`` (MAV_CMD_MISSION_START / DO_SET_MISSION_CURRENT -> MAV_RESULT),
``start``, ``update``, ``stop``, ``mission_current_message``; ``sim_vehicle_stub.autopilot``
holds one per vehicle.

``position_ned_m`` is the vehicle's position in metres north/east/down from its own home (the
same frame as its LOCAL_POSITION_NED). ``step.landed_final`` tells the autopilot that a LAND /
RTL item has touched down (it disarms as its flavour does); ``step.complete`` that the mission
is finished (PX4 and ArduPilot both hold at the last position if it did not land).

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
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.geo import geodetic_to_enu

PX4 = "px4"
ARDUPILOT = "ardupilot"

MISSION = mav.MAV_MISSION_TYPE_MISSION
FENCE = mav.MAV_MISSION_TYPE_FENCE
RALLY = mav.MAV_MISSION_TYPE_RALLY
MISSION_TYPES = (MISSION, FENCE, RALLY)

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

# Frames
_GLOBAL_ABS = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
_GLOBAL_REL = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_GLOBAL = _GLOBAL_ABS | _GLOBAL_REL
_NO_POSITION_FRAMES = _GLOBAL | {mav.MAV_FRAME_MISSION}

# Commands
CMD_WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT
CMD_LOITER_UNLIM = mav.MAV_CMD_NAV_LOITER_UNLIM
CMD_LOITER_TIME = mav.MAV_CMD_NAV_LOITER_TIME
CMD_RTL = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_LAND = mav.MAV_CMD_NAV_LAND
CMD_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
CMD_CHANGE_SPEED = mav.MAV_CMD_DO_CHANGE_SPEED
CMD_SET_MISSION_CURRENT = mav.MAV_CMD_DO_SET_MISSION_CURRENT

_POSITION_COMMANDS = frozenset(
    {CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_LAND, CMD_TAKEOFF}
)
_POSITIONLESS_COMMANDS = frozenset({CMD_RTL, CMD_CHANGE_SPEED})
# Commands whose lat/lon may be 0 (or NaN in a legacy item) meaning "where the vehicle is".
_CURRENT_POSITION_OK = frozenset({CMD_LAND, CMD_TAKEOFF, CMD_LOITER_UNLIM, CMD_LOITER_TIME})
_FENCE_COMMANDS = frozenset(
    {
        mav.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
_RALLY_COMMANDS = frozenset({mav.MAV_CMD_NAV_RALLY_POINT})
SUPPORTED_COMMANDS = {
    MISSION: _POSITION_COMMANDS | _POSITIONLESS_COMMANDS,
    FENCE: _FENCE_COMMANDS,
    RALLY: _RALLY_COMMANDS,
}

_INVALID_PARAM = (
    mav.MAV_MISSION_INVALID_PARAM1,
    mav.MAV_MISSION_INVALID_PARAM2,
    mav.MAV_MISSION_INVALID_PARAM3,
    mav.MAV_MISSION_INVALID_PARAM4,
    mav.MAV_MISSION_INVALID_PARAM5_X,
    mav.MAV_MISSION_INVALID_PARAM6_Y,
    mav.MAV_MISSION_INVALID_PARAM7,
)


@dataclass(frozen=True)
class MissionTimeouts:
    """Upload timing: re-request period for a missing item, and when to give up the transfer."""

    item_retry_s: float
    transfer_timeout_s: float

    @classmethod
    def for_flavor(cls, flavor: str) -> MissionTimeouts:
        """PX4: 250 ms / 5 s; ArduPilot: 1 s / 8 s (their mission managers' constants)."""
        return cls(0.25, 5.0) if flavor == PX4 else cls(1.0, 8.0)


@dataclass(frozen=True)
class MissionItem:
    """One stored item, in MISSION_ITEM_INT terms (x/y are degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


def _is_global_frame(frame: int) -> bool:
    return frame in _GLOBAL


def _int_xy_from_legacy(frame: int, v: float) -> int:
    """Legacy MISSION_ITEM carries degrees (global) or metres (local) as float."""
    if not math.isfinite(v):
        return 0
    return round(v * 1e7) if _is_global_frame(frame) else round(v * 1e4)


def _legacy_xy_from_int(frame: int, v: int) -> float:
    return v * 1e-7 if _is_global_frame(frame) else v * 1e-4


def item_from_message(msg: mav.MAVLink_message) -> tuple[MissionItem, int | None]:
    """Normalise MISSION_ITEM / MISSION_ITEM_INT into a MissionItem.

    Returns the item and, when a field is malformed, the MAV_MISSION_RESULT that rejects it.
    """
    legacy = msg.get_type() == "MISSION_ITEM"
    bad: int | None = None
    if legacy:
        if _is_global_frame(msg.frame) or msg.frame == mav.MAV_FRAME_MISSION:
            nan_ok = msg.command not in _POSITION_COMMANDS - _CURRENT_POSITION_OK
            for index, value in ((4, msg.x), (5, msg.y)):
                if math.isinf(value) or (math.isnan(value) and not nan_ok):
                    bad = bad or _INVALID_PARAM[index]
        x = _int_xy_from_legacy(msg.frame, msg.x)
        y = _int_xy_from_legacy(msg.frame, msg.y)
    else:
        x, y = int(msg.x), int(msg.y)
    item = MissionItem(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        current=int(msg.current),
        autocontinue=int(msg.autocontinue),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=x,
        y=y,
        z=float(msg.z),
        mission_type=int(getattr(msg, "mission_type", MISSION) or 0),
    )
    return item, bad


def validate_item(item: MissionItem, mission_type: int) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED, or the reason a real autopilot would give."""
    if item.command not in SUPPORTED_COMMANDS.get(mission_type, frozenset()):
        return mav.MAV_MISSION_UNSUPPORTED
    positional = item.command not in _POSITIONLESS_COMMANDS
    allowed_frames = _GLOBAL if positional else _NO_POSITION_FRAMES
    if item.frame not in allowed_frames:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    # NaN in param1..4 means "use the default" in MAVLink; infinities are never valid.
    for index, value in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(value):
            return _INVALID_PARAM[index]
    if positional:
        if not math.isfinite(item.z):
            return mav.MAV_MISSION_INVALID_PARAM7
        zero_position = item.x == 0 and item.y == 0
        if not (zero_position and item.command in _CURRENT_POSITION_OK):
            if abs(item.x) > 900_000_000:
                return mav.MAV_MISSION_INVALID_PARAM5_X
            if abs(item.y) > 1_800_000_000:
                return mav.MAV_MISSION_INVALID_PARAM6_Y
    if item.command in (CMD_WAYPOINT, CMD_LOITER_TIME) and item.param1 < 0:
        return mav.MAV_MISSION_INVALID_PARAM1
    if item.command == CMD_WAYPOINT and item.param2 < 0:
        return mav.MAV_MISSION_INVALID_PARAM2
    if item.command == CMD_CHANGE_SPEED and not (
        math.isnan(item.param1) or int(item.param1) in (0, 1, 2, 3)
    ):
        return mav.MAV_MISSION_INVALID_PARAM1
    return mav.MAV_MISSION_ACCEPTED


# --- ArduPilot's storage -------------------------------------------------------------------
# ArduCopter packs every item into its own storage format (AP_Mission) and rebuilds the item
# from that on download; what a client reads back is that, not what it sent. Seen on a real
# ArduCopter 4.7 SITL: only the params a command uses are kept, in ArduPilot's types (hold
# times as uint16: 2.7 -> 2), all others read 0; NaN is refused except in param4 of
# WAYPOINT / LAND / TAKEOFF; altitudes are whole centimetres (truncated); commands without a
# position come back in frame 0 with x = y = z = 0; autocontinue is 1 for mission items and 0
# for fence and rally items; fence items keep only x/y and param1; rally points keep x/y and
# whole metres of altitude.

_AP_NAN_PARAM4_OK = frozenset({CMD_WAYPOINT, CMD_LAND, CMD_TAKEOFF})
_AP_PLAIN_FRAME = {
    mav.MAV_FRAME_MISSION: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
}


def _c_int(v: float) -> int:
    """A C float -> integer conversion (toward zero); NaN as 0."""
    return int(v) if math.isfinite(v) else 0


def _uint16(v: float) -> float:
    return float(_c_int(v) & 0xFFFF)


def _ap_centimetres(z: float) -> float:
    return float(np.float32(_c_int(float(np.float32(z) * np.float32(100.0)))) / np.float32(100.0))


def ardupilot_nan_result(item: MissionItem) -> int:
    """ArduPilot's check of a mission item's params: NaN only where it means "unset"."""
    if item.mission_type != MISSION:
        return mav.MAV_MISSION_ACCEPTED
    params = (item.param1, item.param2, item.param3, item.param4)
    for index, value in enumerate(params):
        if math.isnan(value) and not (index == 3 and item.command in _AP_NAN_PARAM4_OK):
            return _INVALID_PARAM[index]
    return mav.MAV_MISSION_ACCEPTED


def ardupilot_stored(item: MissionItem) -> MissionItem:
    """The item as ArduCopter reports it after storing it (see the comment above)."""
    if item.mission_type == FENCE:
        circle = item.command in (
            mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        )
        p1 = float(np.float32(item.param1)) if circle else float(_c_int(item.param1) & 0xFF)
        return replace(
            item, frame=mav.MAV_FRAME_GLOBAL, autocontinue=0, z=0.0,
            param1=p1, param2=0.0, param3=0.0, param4=0.0,
        )  # fmt: skip
    if item.mission_type == RALLY:
        return replace(
            item, frame=_AP_PLAIN_FRAME.get(item.frame, item.frame), autocontinue=0,
            z=float(_c_int(item.z)), param1=0.0, param2=0.0, param3=0.0, param4=0.0,
        )  # fmt: skip
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    cmd = item.command
    if cmd in (CMD_WAYPOINT, CMD_TAKEOFF):
        params = (_uint16(p1), 0.0, 0.0, 0.0)
    elif cmd == CMD_LOITER_UNLIM:
        radius = _uint16(abs(p3)) if math.isfinite(p3) else 0.0
        params = (0.0, 0.0, -radius if p3 < 0 else radius, 0.0)
    elif cmd == CMD_LOITER_TIME:
        params = (_uint16(p1), 0.0, -1.0 if p3 < 0 else 1.0, 1.0 if p4 > 0 else 0.0)
    elif cmd == CMD_LAND:
        params = (_uint16(p1), 0.0, 0.0, -1.0 if p4 < 0 else 1.0)
    elif cmd == CMD_CHANGE_SPEED:
        params = (float(_c_int(p1) & 0xFF), float(np.float32(p2)), float(np.float32(p3)), 0.0)
    else:  # RTL and anything else without stored params
        params = (0.0, 0.0, 0.0, 0.0)
    out = replace(item, autocontinue=1, param1=params[0], param2=params[1],
                  param3=params[2], param4=params[3])  # fmt: skip
    if cmd in _POSITION_COMMANDS:
        return replace(
            out, frame=_AP_PLAIN_FRAME.get(item.frame, item.frame), z=_ap_centimetres(item.z)
        )
    return replace(out, frame=mav.MAV_FRAME_GLOBAL, x=0, y=0, z=0.0)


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


class MissionServer:
    """Per-vehicle mission store and the server half of the MAVLink mission protocol."""

    def __init__(
        self,
        sysid: int,
        compid: int = mav.MAV_COMP_ID_AUTOPILOT1,
        flavor: str = PX4,
        timeouts: MissionTimeouts | None = None,
        max_items: int | None = None,
        home: tuple[float, float, float] | None = None,
    ) -> None:
        if flavor not in (PX4, ARDUPILOT):
            raise ValueError(f"flavor must be 'px4' or 'ardupilot', got {flavor!r}")
        self.sysid = sysid
        self.compid = compid
        self.flavor = flavor
        self.timeouts = timeouts or MissionTimeouts.for_flavor(flavor)
        self.max_items = max_items or (2000 if flavor == PX4 else 700)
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
        self._upload: _Upload | None = None
        self._finished: _Finished | None = None
        self._download: tuple[tuple[int, int], int, float] | None = None

    # ------------------------------------------------------------------ public state

    def items(self, mission_type: int = MISSION) -> list[MissionItem]:
        """The stored items of one plan type (a copy of the list)."""
        return list(self._store[mission_type])

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """Home the executor flies relative to, and ArduPilot's item 0 on download."""
        self.home = (float(lat_deg), float(lon_deg), float(alt_m))

    @property
    def first_flyable_seq(self) -> int:
        """Where AUTO starts: ArduPilot skips item 0 (home)."""
        return 1 if self.flavor == ARDUPILOT else 0

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    def mission_count_reported(self, mission_type: int = MISSION) -> int:
        """The count a MISSION_COUNT reply carries (ArduPilot always includes home)."""
        n = len(self._store[mission_type])
        if self.flavor == ARDUPILOT and mission_type == MISSION:
            return max(n, 1)
        return n

    def mission_current_message(self) -> mav.MAVLink_mission_current_message:
        """MISSION_CURRENT for the endpoint to stream (seq, total, mission_state, mode)."""
        n = len(self._store[MISSION])
        total = max(n - 1, 0) if self.flavor == ARDUPILOT else n
        if n == 0 or (self.flavor == ARDUPILOT and n <= 1):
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
        if self.flavor == PX4 and self.last_reached >= 0 and self._reached_repeats < 10:
            self._reached_repeats += 1
            out.append(mav.MAVLink_mission_item_reached_message(self.last_reached))
        return out

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item (False if it is out of range)."""
        n = len(self._store[MISSION])
        if self.flavor == ARDUPILOT and seq == 0 and n > 1:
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
        up = self._upload
        out: list[mav.MAVLink_message] = []
        if (
            self._download is not None
            and now - self._download[2] > self.timeouts.transfer_timeout_s
        ):
            self._download = None
        if up is None:
            return out
        if now - up.last_received > self.timeouts.transfer_timeout_s:
            self._upload = None
            self.counters["uploads_failed"] += 1
            out.append(self._ack(up.partner, mav.MAV_MISSION_OPERATION_CANCELLED, up.mission_type))
            out.append(_statustext(mav.MAV_SEVERITY_WARNING, "Mission upload timed out"))
            return out
        if now - up.last_requested >= self.timeouts.item_retry_s:
            self.counters["requests_resent"] += 1
            out.append(self._request(up, now))
        return out

    # -- helpers

    def _for_me(self, msg: mav.MAVLink_message) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid, mav.MAV_COMP_ID_MISSIONPLANNER)

    @staticmethod
    def _partner(msg: mav.MAVLink_message) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    @staticmethod
    def _mission_type(msg: mav.MAVLink_message) -> int:
        return int(getattr(msg, "mission_type", MISSION) or 0)

    @staticmethod
    def _ack(partner: tuple[int, int], result: int, mission_type: int) -> mav.MAVLink_message:
        return mav.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)

    def _request(self, up: _Upload, now: float) -> mav.MAVLink_message:
        up.last_requested = now
        up.requests_sent += 1
        cls = (
            mav.MAVLink_mission_request_int_message
            if up.use_int
            else mav.MAVLink_mission_request_message
        )
        return cls(up.partner[0], up.partner[1], up.expected, up.mission_type)

    # -- upload

    def _on_mission_count(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        partner = self._partner(msg)
        mtype = self._mission_type(msg)
        if mtype not in MISSION_TYPES:
            return [self._ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None and self._upload.partner != partner:
            return [self._ack(partner, mav.MAV_MISSION_DENIED, mtype)]
        self._upload = None  # the same client may restart its upload
        count = int(msg.count)
        # ArduPilot's mission storage has room for nothing until it has initialised
        capacity = self.max_items if now >= self.storage_ready_at_s else 0
        if count > capacity:
            self.counters["uploads_failed"] += 1
            return [
                self._ack(partner, mav.MAV_MISSION_NO_SPACE, mtype),
                _statustext(mav.MAV_SEVERITY_WARNING, f"Only {capacity} items are supported"),
            ]
        if count == 0:
            self._commit(mtype, [], partner, now)
            return [self._ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)]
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
        partner = self._partner(msg)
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
                return [self._ack(partner, mav.MAV_MISSION_ACCEPTED, fin.mission_type)]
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
        if result == mav.MAV_MISSION_ACCEPTED and self.flavor == ARDUPILOT:
            result = ardupilot_nan_result(item)
        if result != mav.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.counters["uploads_failed"] += 1
            return [self._ack(partner, result, up.mission_type)]
        if self.flavor == ARDUPILOT:
            item = ardupilot_stored(item)
        elif up.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            item = replace(item, autocontinue=0)  # PX4 1.15 SITL reads fence items back so
        up.items.append(item)
        if up.expected < up.count:
            return [self._request(up, now)]
        self._upload = None
        self._commit(up.mission_type, up.items, partner, now)
        return [self._ack(partner, mav.MAV_MISSION_ACCEPTED, up.mission_type)]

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
            if self.flavor == PX4:  # PX4 honours the item flagged ``current``
                flagged = [it.seq for it in items if it.current]
                self.current_seq = flagged[0] if flagged else 0
            elif not (self.mission_running and self.current_seq < len(items)):
                self.current_seq = 0  # ArduPilot ignores the flag; a running mission keeps its item

    def _on_mission_ack(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        partner = self._partner(msg)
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
        partner = self._partner(msg)
        mtype = self._mission_type(msg)
        if mtype not in MISSION_TYPES:
            return [self._ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None:
            return [self._ack(partner, mav.MAV_MISSION_DENIED, mtype)]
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
        partner = self._partner(msg)
        mtype = self._mission_type(msg)
        if mtype not in MISSION_TYPES:
            return [self._ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None:  # no reading while a plan is being written
            return [self._ack(partner, mav.MAV_MISSION_DENIED, mtype)]
        item = self._item_for_download(mtype, int(msg.seq))
        if item is None:
            return [self._ack(partner, mav.MAV_MISSION_ERROR, mtype)]
        if self._download is not None and self._download[0] == partner:
            self._download = (partner, mtype, now)
        return [_item_message(item, partner, use_int)]

    def _item_for_download(self, mtype: int, seq: int) -> MissionItem | None:
        items = self._store[mtype]
        if self.flavor == ARDUPILOT and mtype == MISSION and seq == 0 and self.home is not None:
            lat, lon, alt = self.home
            return MissionItem(
                0, mav.MAV_FRAME_GLOBAL, CMD_WAYPOINT, 0, 1,
                0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt, MISSION,
            )  # fmt: skip
        if not 0 <= seq < len(items):
            return None
        item = items[seq]
        if mtype == MISSION:
            if self.flavor == PX4:
                item = replace(item, current=int(seq == self.current_seq))
            else:  # only the item being flown is marked, and autocontinue is always set
                current = int(self.mission_running and seq == self.current_seq)
                item = replace(item, current=current, autocontinue=1)
        return item

    # -- clear / set current

    def _on_mission_clear_all(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        partner = self._partner(msg)
        mtype = self._mission_type(msg)
        if mtype == mav.MAV_MISSION_TYPE_ALL:
            types: tuple[int, ...] = MISSION_TYPES
        elif mtype in MISSION_TYPES:
            types = (mtype,)
        else:
            return [self._ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)]
        busy = self._upload is not None
        # ArduPilot refuses to clear the mission it is flying; PX4 clears and then holds.
        running_ap = self.flavor == ARDUPILOT and self.mission_running and MISSION in types
        if busy or running_ap:
            return [self._ack(partner, mav.MAV_MISSION_ERROR, mtype)]
        for t in types:
            self._store[t] = []
            if t == MISSION:
                self.mission_version += 1
                self.current_seq = 0
                self.mission_complete = False
                self.last_reached = -1
        return [self._ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)]

    def _on_mission_set_current(
        self, msg: mav.MAVLink_message, now: float
    ) -> list[mav.MAVLink_message]:
        if not self.set_current(int(msg.seq)):
            text = f"Mission item {int(msg.seq)} does not exist"
            return [_statustext(mav.MAV_SEVERITY_WARNING, text), self.mission_current_message()]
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


def _item_message(
    item: MissionItem, partner: tuple[int, int], use_int: bool
) -> mav.MAVLink_message:
    if use_int:
        return mav.MAVLink_mission_item_int_message(
            partner[0], partner[1], item.seq, item.frame, item.command, item.current,
            item.autocontinue, item.param1, item.param2, item.param3, item.param4,
            item.x, item.y, item.z, item.mission_type,
        )  # fmt: skip
    return mav.MAVLink_mission_item_message(
        partner[0], partner[1], item.seq, item.frame, item.command, item.current,
        item.autocontinue, item.param1, item.param2, item.param3, item.param4,
        _legacy_xy_from_int(item.frame, item.x), _legacy_xy_from_int(item.frame, item.y),
        item.z, item.mission_type,
    )  # fmt: skip


def _statustext(severity: int, text: str) -> mav.MAVLink_statustext_message:
    return mav.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0)


# ====================================================================== execution


@dataclass(frozen=True)
class FlightLimits:
    """Speeds and radii of AUTO flight; defaults are the flavours' parameter defaults."""

    cruise_mps: float  # PX4 MPC_XY_CRUISE, ArduPilot WPNAV_SPEED
    climb_mps: float  # PX4 MPC_TKO_SPEED / MPC_Z_VEL_MAX_UP, ArduPilot WPNAV_SPEED_UP
    descent_mps: float  # PX4 MPC_Z_VEL_MAX_DN, ArduPilot WPNAV_SPEED_DN
    land_mps: float  # final descent: PX4 MPC_LAND_SPEED, ArduPilot LAND_SPEED
    land_slow_alt_m: float  # below this height the final land speed applies
    acceptance_radius_m: float  # PX4 NAV_ACC_RAD, ArduPilot WPNAV_RADIUS
    altitude_acceptance_m: float  # PX4 NAV_MC_ALT_RAD
    rtl_alt_m: float  # PX4 RTL_RETURN_ALT, ArduPilot RTL_ALT
    takeoff_mps: float = 0.0  # NAV_TAKEOFF climb (PX4 MPC_TKO_SPEED); 0: climb_mps
    position_gain_per_s: float = 1.0  # P gain from position error to velocity

    @classmethod
    def for_flavor(cls, flavor: str) -> FlightLimits:
        if flavor == PX4:
            return cls(5.0, 3.0, 1.5, 0.7, 5.0, 2.0, 0.8, 30.0, takeoff_mps=1.5)
        return cls(10.0, 2.5, 1.5, 0.5, 10.0, 2.0, 0.8, 15.0)

    @classmethod
    def from_params(cls, flavor: str, params: Any) -> FlightLimits:
        """Flavour defaults overridden by whichever of the named parameters ``params`` has.

        ``params`` maps parameter names to values (``in`` and ``[]``); ArduPilot's are in cm.
        """
        base = cls.for_flavor(flavor)
        names = (
            {
                "cruise_mps": ("MPC_XY_CRUISE", 1.0),
                "climb_mps": ("MPC_Z_VEL_MAX_UP", 1.0),
                "descent_mps": ("MPC_Z_VEL_MAX_DN", 1.0),
                "land_mps": ("MPC_LAND_SPEED", 1.0),
                "acceptance_radius_m": ("NAV_ACC_RAD", 1.0),
                "altitude_acceptance_m": ("NAV_MC_ALT_RAD", 1.0),
                "rtl_alt_m": ("RTL_RETURN_ALT", 1.0),
                "takeoff_mps": ("MPC_TKO_SPEED", 1.0),
            }
            if flavor == PX4
            else {
                "cruise_mps": ("WPNAV_SPEED", 0.01),
                "climb_mps": ("WPNAV_SPEED_UP", 0.01),
                "descent_mps": ("WPNAV_SPEED_DN", 0.01),
                "land_mps": ("LAND_SPEED", 0.01),
                "acceptance_radius_m": ("WPNAV_RADIUS", 0.01),
                "rtl_alt_m": ("RTL_ALT", 0.01),
            }
        )
        values = {
            key: float(params[name]) * scale
            for key, (name, scale) in names.items()
            if name in params and float(params[name]) > 0
        }
        return replace(base, **values)


@dataclass
class MissionStep:
    """What the autopilot should do this tick."""

    velocity_ned: np.ndarray  # m/s setpoint for the dynamics (north, east, down)
    messages: list[mav.MAVLink_message]  # MISSION_ITEM_REACHED, MISSION_CURRENT, STATUSTEXT
    phase: str  # idle, takeoff, waypoint, do, land, rtl_climb, rtl_return, paused, complete
    target_ned: np.ndarray | None = None  # where the vehicle is heading (home-relative)
    landed_final: bool = False  # a LAND/RTL item touched down: disarm per flavour
    complete: bool = False


class MissionExecutor:
    """Flies the stored MISSION items in AUTO: one state machine, velocity setpoints out."""

    def __init__(self, server: MissionServer, limits: FlightLimits | None = None) -> None:
        self.server = server
        self.defaults = limits or FlightLimits.for_flavor(server.flavor)
        self.limits = self.defaults
        self.active = False
        self._version = -1
        self._seq = -1
        self._phase = "idle"
        self._target: np.ndarray | None = None
        self._hold_until: float | None = None
        self._hold_point: np.ndarray | None = None
        self._rtl_alt_up = 0.0

    # ------------------------------------------------------------------ lifecycle

    def start(self, now: float, position_ned_m: Sequence[float], landed: bool) -> bool:
        """Enter AUTO: fly from the server's current item. False if there is nothing to fly."""
        items = self.server.items(MISSION)
        first = self.server.first_flyable_seq
        if len(items) <= first:
            return False
        if self.server.current_seq < first:
            self.server.current_seq = first
        self.active = True
        self.server.mission_running = True
        self._version = self.server.mission_version
        pos = np.asarray(position_ned_m, float)
        if self.server.mission_complete:  # finished before: hold until a client resets it
            self._phase, self._hold_point = "complete", pos.copy()
            self._seq = self.server.current_seq
            return True
        self._activate(self.server.current_seq, pos, now)
        return True

    def stop(self) -> None:
        """Leave AUTO (mode change): the mission keeps its current item for a later resume."""
        self.active = False
        self.server.mission_running = False
        self._phase = "idle"

    def set_speed(self, cruise_mps: float) -> None:
        """Cruise speed from outside (e.g. a parameter or MAV_CMD_DO_CHANGE_SPEED command)."""
        if cruise_mps > 0:
            self.limits = replace(self.limits, cruise_mps=float(cruise_mps))

    # ------------------------------------------------------------------ tick

    def update(self, now: float, position_ned_m: Sequence[float], landed: bool) -> MissionStep:
        """One control tick: advance through reached items, return the velocity setpoint."""
        pos = np.asarray(position_ned_m, dtype=float)
        messages: list[mav.MAVLink_message] = []
        if not self.active:
            return MissionStep(np.zeros(3), messages, "idle")
        server = self.server
        items = server.items(MISSION)
        if self._version != server.mission_version:  # re-uploaded or cleared in flight
            self._version = server.mission_version
            self._activate(server.current_seq, pos, now)
        elif server.current_seq != self._seq or (
            self._phase == "complete" and not server.mission_complete
        ):  # a client set the current item (also restarts a finished mission)
            self._activate(server.current_seq, pos, now)

        for _ in range(len(items) + 1):  # positionless items complete within the same tick
            if self._phase in ("complete", "idle", "paused"):
                break
            item = items[self._seq]
            reached, landed_final = self._progress(item, pos, landed, now)
            if not reached:
                break
            messages.append(server.note_reached(item.seq))
            if landed_final and self._seq == len(items) - 1:
                self._finish(messages, pos, "Mission complete: landed")
                return MissionStep(np.zeros(3), messages, "complete", None, True, True)
            if landed_final:
                self._advance(items, pos, now, messages)
                return MissionStep(np.zeros(3), messages, self._phase, None, True, False)
            if not item.autocontinue and server.flavor == PX4 and self._seq < len(items) - 1:
                # PX4 waits at an item without autocontinue until a client sets the next one
                self._phase = "paused"
                self._hold_point = self._target.copy() if self._target is not None else pos
                break
            self._advance(items, pos, now, messages)

        if self._phase in ("complete", "paused"):
            hold = self._hold_point if self._hold_point is not None else pos
            vel = np.zeros(3) if landed else self._toward(pos, hold)
            done = self._phase == "complete"
            return MissionStep(vel, messages, self._phase, hold, landed and done, done)
        vel = self._command(pos, landed)
        return MissionStep(vel, messages, self._phase, self._target)

    # ------------------------------------------------------------------ internals

    def _advance(
        self, items: list[MissionItem], pos: np.ndarray, now: float, messages: list
    ) -> None:
        if self._seq + 1 >= len(items):
            final = self._target if self._target is not None else pos
            self._finish(messages, final, "Mission complete")
            return
        self._activate(self._seq + 1, pos, now)
        messages.append(self.server.mission_current_message())

    def _finish(self, messages: list, hold: np.ndarray, text: str) -> None:
        self._phase = "complete"
        self._hold_point = np.array(hold, dtype=float)
        self.server.mission_complete = True
        messages.append(self.server.mission_current_message())
        messages.append(_statustext(mav.MAV_SEVERITY_INFO, text))

    def _activate(self, seq: int, pos: np.ndarray, now: float) -> None:
        """Make ``seq`` the item being flown and work out its target."""
        items = self.server.items(MISSION)
        seq = max(seq, self.server.first_flyable_seq)
        self._hold_until = None
        if seq >= len(items):  # nothing (left) to fly: hold where we are
            self._phase, self._hold_point = "complete", pos.copy()
            self._seq = self.server.current_seq
            return
        self._seq = seq
        self.server.current_seq = seq
        self.server.mission_complete = False
        item = items[seq]
        cmd = item.command
        if cmd == CMD_TAKEOFF:
            self._phase = "takeoff"
            self._target = np.array([pos[0], pos[1], -self._altitude_up(item)])
        elif cmd in (CMD_WAYPOINT, CMD_LOITER_TIME, CMD_LOITER_UNLIM):
            self._phase = "waypoint"
            self._target = self._item_ned(item, pos)
        elif cmd == CMD_LAND:
            self._phase = "land"
            tgt = self._item_ned(item, pos)
            self._target = np.array([tgt[0], tgt[1], pos[2]])  # fly there at this height
        elif cmd == CMD_RTL:
            self._phase = "rtl_climb"
            self._rtl_alt_up = max(-pos[2], self.limits.rtl_alt_m)
            self._target = np.array([pos[0], pos[1], -self._rtl_alt_up])
        else:  # DO_ items have no position: keep flying towards the previous target
            self._phase = "do"
            if self._target is None:
                self._target = pos.copy()

    def _altitude_up(self, item: MissionItem) -> float:
        """Item altitude as metres above home."""
        if item.frame in _GLOBAL_ABS:
            home_alt = self.server.home[2] if self.server.home else 0.0
            return item.z - home_alt
        return item.z

    def _item_ned(self, item: MissionItem, pos: np.ndarray) -> np.ndarray:
        """Item position as NED metres from home; lat/lon 0 means the current position."""
        up = self._altitude_up(item)
        if item.x == 0 and item.y == 0 and item.command in _CURRENT_POSITION_OK:
            return np.array([pos[0], pos[1], -up])
        home = self.server.home
        if home is None:
            raise RuntimeError("MissionServer.set_home() must be called before AUTO")
        enu = geodetic_to_enu(home[0], home[1], home[2], item.lat_deg, item.lon_deg, home[2])
        return np.array([float(enu[1]), float(enu[0]), -up])

    def _progress(
        self, item: MissionItem, pos: np.ndarray, landed: bool, now: float
    ) -> tuple[bool, bool]:
        """(item reached, touched down) for the item being flown; moves RTL through its legs."""
        lim = self.limits
        tgt = self._target
        phase = self._phase
        if phase == "do":
            self._apply_do(item)
            return True, False
        if phase == "takeoff":
            return (-pos[2] >= -tgt[2] - lim.altitude_acceptance_m), False
        if phase == "waypoint":
            if item.command == CMD_LOITER_UNLIM:
                return False, False
            radius = item.param2 if item.command == CMD_WAYPOINT and item.param2 > 0 else 0.0
            radius = radius or lim.acceptance_radius_m
            if self._hold_until is None:
                inside = (
                    math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= radius
                    and abs(pos[2] - tgt[2]) <= lim.altitude_acceptance_m
                )
                if not inside:
                    return False, False
                hold = item.param1 if math.isfinite(item.param1) else 0.0
                self._hold_until = now + max(0.0, hold)
            return now >= self._hold_until, False
        if phase == "rtl_climb":
            if -pos[2] >= self._rtl_alt_up - lim.altitude_acceptance_m:
                self._phase = "rtl_return"
                self._target = np.array([0.0, 0.0, -self._rtl_alt_up])
            return False, False
        if phase == "rtl_return":
            if math.hypot(pos[0], pos[1]) <= 0.5:
                self._phase = "land"
                self._target = np.array([0.0, 0.0, pos[2]])
            return False, False
        if phase == "land":
            at_point = math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= 1.0
            return (landed and at_point), (landed and at_point)
        return False, False

    def _apply_do(self, item: MissionItem) -> None:
        if item.command == CMD_CHANGE_SPEED:
            kind = 1 if math.isnan(item.param1) else int(item.param1)
            speed = item.param2
            if speed == -2 or not math.isfinite(speed):  # -2: back to the default
                field_default = {2: "climb_mps", 3: "descent_mps"}.get(kind, "cruise_mps")
                self.limits = replace(
                    self.limits, **{field_default: getattr(self.defaults, field_default)}
                )
            elif speed > 0:
                name = {2: "climb_mps", 3: "descent_mps"}.get(kind, "cruise_mps")
                self.limits = replace(self.limits, **{name: float(speed)})

    def _command(self, pos: np.ndarray, landed: bool) -> np.ndarray:
        """Velocity setpoint for the active phase."""
        tgt = self._target if self._target is not None else pos
        lim = self.limits
        if self._phase == "land":
            vel = self._toward(pos, np.array([tgt[0], tgt[1], pos[2]]))
            if math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= 0.5:  # over the point: descend
                vel[2] = lim.land_mps if -pos[2] <= lim.land_slow_alt_m else lim.descent_mps
            return vel
        vel = self._toward(pos, tgt)
        if self._phase == "takeoff" and lim.takeoff_mps > 0:
            vel[2] = max(vel[2], -lim.takeoff_mps)
        if tgt[2] < pos[2] - 0.05 and (landed or -pos[2] < 1.0):
            vel[:2] = 0.0  # climb clear of the ground before moving sideways
            vel[2] = min(vel[2], -0.5)
        return vel

    def _toward(self, pos: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """P control toward ``tgt``, saturated by the cruise / climb / descent speeds."""
        lim = self.limits
        k = lim.position_gain_per_s
        err = tgt - pos
        vel = k * err
        h = math.hypot(vel[0], vel[1])
        if h > lim.cruise_mps:
            vel[:2] *= lim.cruise_mps / h
        vel[2] = float(np.clip(vel[2], -lim.climb_mps, lim.descent_mps))
        return vel


# ====================================================================== one vehicle's facade


class VehicleMission:
    """Server and executor of one vehicle behind the few calls an autopilot's hooks make.

    ``handle``/``poll`` for the protocol, ``command`` for MAV_CMD_MISSION_START and
    MAV_CMD_DO_SET_MISSION_CURRENT (the caller sends the COMMAND_ACK with the result), and
    ``start``/``update``/``stop`` around the time the vehicle is in its AUTO mission mode.
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        flavor: str,
        home: tuple[float, float, float],
        limits: FlightLimits | None = None,
    ) -> None:
        self.server = MissionServer(sysid, compid, flavor, home=home)
        self.executor = MissionExecutor(self.server, limits)

    def handle(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        return self.server.handle(msg, now)

    def poll(self, now: float) -> list[mav.MAVLink_message]:
        return self.server.poll(now)

    def mission_current_message(self) -> mav.MAVLink_mission_current_message:
        return self.server.mission_current_message()

    def has_mission(self) -> bool:
        """True when there is at least one item AUTO could fly."""
        return len(self.server.items(MISSION)) > self.server.first_flyable_seq

    def command(
        self, command: int, params: Sequence[float], now: float
    ) -> tuple[int, list[mav.MAVLink_message]]:
        """MAV_RESULT and extra messages for a mission command.

        MAV_CMD_MISSION_START (param1 = first item, 0 keeps the current one) only checks
        that there is a mission and picks the item; switching to the AUTO mission mode and
        calling :meth:`start` stay with the autopilot, which owns the modes.
        """
        p1 = params[0] if params else 0.0
        p2 = params[1] if len(params) > 1 else 0.0
        if command == CMD_SET_MISSION_CURRENT:
            return self.server.set_current_command(p1, p2)
        if command == mav.MAV_CMD_MISSION_START:
            if not self.has_mission():
                return mav.MAV_RESULT_DENIED, [
                    _statustext(mav.MAV_SEVERITY_CRITICAL, "Mission start denied: no mission")
                ]
            if math.isfinite(p1) and int(p1) > 0 and not self.server.set_current(int(p1)):
                return mav.MAV_RESULT_DENIED, []
            return mav.MAV_RESULT_ACCEPTED, []
        return mav.MAV_RESULT_UNSUPPORTED, []

    def start(self, now: float, position_ned_m: Sequence[float], landed: bool) -> bool:
        return self.executor.start(now, position_ned_m, landed)

    def update(self, now: float, position_ned_m: Sequence[float], landed: bool) -> MissionStep:
        return self.executor.update(now, position_ned_m, landed)

    def stop(self) -> None:
        self.executor.stop()
