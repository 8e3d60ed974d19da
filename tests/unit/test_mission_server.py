"""Mission protocol state machine (server side), driven without sockets.

Every message goes through real MAVLink 2 bytes both ways (pymavlink encoders on each side),
so what is asserted is what a client on a link would see.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.mission_items import FENCE, MISSION
from sim_vehicle_stub.mission_server import MissionServer

GCS = (255, 190)
VEHICLE = (1, 1)
HOME = (47.397742, 8.545594, 488.0)


class Client:
    """A GCS-side encoder/decoder around one MissionServer; records what the vehicle sent."""

    def __init__(self, server: MissionServer, src: tuple[int, int] = GCS) -> None:
        self.server = server
        self.tx = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        self.vehicle_tx = mav.MAVLink(None, srcSystem=server.sysid, srcComponent=server.compid)
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True
        self.received: list[mav.MAVLink_message] = []

    def _decode(self, msgs: list[mav.MAVLink_message]) -> list[mav.MAVLink_message]:
        out = []
        for m in msgs:
            parsed = self.rx.parse_buffer(m.pack(self.vehicle_tx)) or []
            out.extend(parsed)
        self.received.extend(out)
        return out

    def send(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        decoded = self.rx.parse_buffer(msg.pack(self.tx))
        assert decoded and len(decoded) == 1
        return self._decode(self.server.handle(decoded[0], now))

    def poll(self, now: float) -> list[mav.MAVLink_message]:
        return self._decode(self.server.poll(now))


def waypoint(seq: int, lat: float, lon: float, alt: float, cmd: int = 16, **kw) -> dict:
    item = dict(
        seq=seq,
        frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=cmd,
        current=int(seq == 0),
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=float("nan"),
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=float(alt),
        mission_type=MISSION,
    )
    item.update(kw)
    return item


def four_items() -> list[dict]:
    lat, lon, _ = HOME
    return [
        waypoint(0, lat, lon, 5.0, cmd=mav.MAV_CMD_NAV_TAKEOFF),
        waypoint(1, lat + 0.0001, lon, 5.0),
        waypoint(2, lat + 0.0001, lon + 0.0001, 8.0, param1=2.0),
        waypoint(3, lat, lon + 0.0001, 0.0, cmd=mav.MAV_CMD_NAV_LAND),
    ]


def item_int(d: dict, target=VEHICLE) -> mav.MAVLink_mission_item_int_message:
    return mav.MAVLink_mission_item_int_message(
        target[0], target[1], d["seq"], d["frame"], d["command"], d["current"],
        d["autocontinue"], d["param1"], d["param2"], d["param3"], d["param4"],
        d["x"], d["y"], d["z"], d["mission_type"],
    )  # fmt: skip


def item_legacy(d: dict) -> mav.MAVLink_mission_item_message:
    return mav.MAVLink_mission_item_message(
        VEHICLE[0], VEHICLE[1], d["seq"], d["frame"], d["command"], d["current"],
        d["autocontinue"], d["param1"], d["param2"], d["param3"], d["param4"],
        d["x"] * 1e-7, d["y"] * 1e-7, d["z"], d["mission_type"],
    )  # fmt: skip


def count_msg(n: int, mtype: int = MISSION) -> mav.MAVLink_mission_count_message:
    return mav.MAVLink_mission_count_message(VEHICLE[0], VEHICLE[1], n, mtype)


def upload(client: Client, items: list[dict], now: float = 0.0, legacy: bool = False) -> list:
    """Answer every request the way a well-behaved client does; returns the final replies."""
    replies = client.send(count_msg(len(items), items[0]["mission_type"] if items else 0), now)
    for _ in range(len(items) + 1):
        req = [m for m in replies if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
        if not req:
            return replies
        d = items[req[0].seq]
        replies = client.send(item_legacy(d) if legacy else item_int(d), now)
    return replies


def download(client: Client, mtype: int = MISSION, use_int: bool = True) -> list:
    got = client.send(mav.MAVLink_mission_request_list_message(1, 1, mtype), 0.0)
    assert got[0].get_type() == "MISSION_COUNT"
    items = []
    for seq in range(got[0].count):
        cls = (
            mav.MAVLink_mission_request_int_message
            if use_int
            else mav.MAVLink_mission_request_message
        )
        reply = client.send(cls(1, 1, seq, mtype), 0.0)
        assert len(reply) == 1
        items.append(reply[0])
    client.send(mav.MAVLink_mission_ack_message(1, 1, mav.MAV_MISSION_ACCEPTED, mtype), 0.0)
    return items


FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "z", "mission_type")


def same_item(got: mav.MAVLink_message, want: dict) -> bool:
    for name in FIELDS:
        if getattr(got, name) != want[name]:
            return False
    for name in ("param1", "param2", "param3", "param4"):
        a, b = getattr(got, name), want[name]
        if not (a == b or (math.isnan(a) and math.isnan(b))):
            return False
    return True


def kinds(msgs: list) -> list[str]:
    return [m.get_type() for m in msgs]


# ---------------------------------------------------------------------------- upload/download


def test_px4_upload_requests_each_item_in_turn_and_download_reads_it_back_equal() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    items = four_items()
    replies = client.send(count_msg(4), 0.0)
    for seq in range(4):
        assert kinds(replies) == ["MISSION_REQUEST_INT"]
        assert replies[0].seq == seq
        assert (replies[0].target_system, replies[0].target_component) == GCS
        replies = client.send(item_int(items[seq]), 0.01 * seq)
    assert kinds(replies) == ["MISSION_ACK"]
    assert replies[0].type == mav.MAV_MISSION_ACCEPTED
    back = download(client)
    assert len(back) == 4
    assert all(same_item(b, w) for b, w in zip(back, items, strict=True))
    assert [b.get_type() for b in back] == ["MISSION_ITEM_INT"] * 4


def test_legacy_client_is_asked_with_mission_request_and_served_mission_item() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    items = four_items()
    final = upload(client, items, legacy=True)
    assert final[-1].type == mav.MAV_MISSION_ACCEPTED
    requests = [m for m in client.received if m.get_type().startswith("MISSION_REQUEST")]
    # the first request is the INT kind; after a legacy answer the server switches
    assert kinds(requests) == ["MISSION_REQUEST_INT"] + ["MISSION_REQUEST"] * 3
    back = download(client, use_int=False)
    assert kinds(back) == ["MISSION_ITEM"] * 4
    for b, w in zip(back, items, strict=True):
        # legacy items carry degrees as float32: about 0.4 m of resolution at this latitude
        assert b.x == pytest.approx(w["x"] * 1e-7, abs=1e-5)
        assert b.y == pytest.approx(w["y"] * 1e-7, abs=1e-5)
        assert b.command == w["command"]
    stored = server.items()
    assert all(abs(it.x - w["x"]) < 100 for it, w in zip(stored, items, strict=True))


def test_lost_item_is_re_requested_on_the_flavours_retry_period() -> None:
    for flavour, period in (("px4", 0.25), ("ardupilot", 1.0)):
        server = MissionServer(1, 1, flavour, home=HOME)
        client = Client(server)
        items = four_items()
        client.send(count_msg(4), 0.0)
        client.send(item_int(items[0]), 0.0)  # request for seq 1 goes out at t=0
        # the item answering it is "lost": nothing arrives
        assert client.poll(period * 0.8) == []
        again = client.poll(period + 0.01)
        assert kinds(again) == ["MISSION_REQUEST_INT"] and again[0].seq == 1
        # the client answers the repeated request and the upload completes
        t = period + 0.02
        replies = client.send(item_int(items[1]), t)
        for seq in (2, 3):
            assert replies[0].seq == seq
            replies = client.send(item_int(items[seq]), t)
        assert replies[0].type == mav.MAV_MISSION_ACCEPTED, flavour
        assert server.counters["requests_resent"] == 1


@pytest.mark.parametrize(
    ("flavour", "timeout_s", "retries"), [("px4", 5.0, 20), ("ardupilot", 8.0, 8)]
)
def test_silent_client_gets_operation_cancelled_after_timeout(
    flavour: str, timeout_s: float, retries: int
) -> None:
    server = MissionServer(1, 1, flavour, home=HOME)
    client = Client(server)
    upload(client, four_items())  # an older mission that must survive
    old = server.items()
    client.send(count_msg(3), 10.0)
    t, resent, cancelled = 10.0, 0, None
    while t < 10.0 + timeout_s + 2.0 and cancelled is None:
        t += 0.05
        for m in client.poll(t):
            if m.get_type().startswith("MISSION_REQUEST"):
                assert m.seq == 0
                resent += 1
            elif m.get_type() == "MISSION_ACK":
                cancelled = (t, m)
    assert cancelled is not None
    assert cancelled[1].type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert timeout_s <= cancelled[0] - 10.0 <= timeout_s + 0.1
    assert abs(resent - retries) <= 1
    assert any(m.get_type() == "STATUSTEXT" for m in client.received)
    assert server.items() == old
    assert not server.upload_in_progress
    # after giving up, nothing more is sent
    assert client.poll(t + 10.0) == []


def test_out_of_sequence_item_is_re_requested_and_stale_duplicate_ignored() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    items = four_items()
    client.send(count_msg(4), 0.0)
    client.send(item_int(items[0]), 0.0)
    ahead = client.send(item_int(items[2]), 0.0)  # seq 1 was expected
    assert kinds(ahead) == ["MISSION_REQUEST_INT"] and ahead[0].seq == 1
    assert client.send(item_int(items[0]), 0.0) == []  # stale duplicate
    replies = client.send(item_int(items[1]), 0.0)
    assert replies[0].seq == 2
    replies = client.send(item_int(items[2]), 0.0)
    replies = client.send(item_int(items[3]), 0.0)
    assert replies[0].type == mav.MAV_MISSION_ACCEPTED
    assert len(server.items()) == 4
    assert server.counters["items_out_of_sequence"] == 2


def test_repeated_last_item_after_lost_ack_is_acknowledged_again() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    items = four_items()
    assert upload(client, items)[0].type == mav.MAV_MISSION_ACCEPTED
    again = client.send(item_int(items[3]), 0.5)
    assert kinds(again) == ["MISSION_ACK"] and again[0].type == mav.MAV_MISSION_ACCEPTED
    assert client.send(item_int(items[1]), 0.6) == []  # not the last one: ignored


def test_second_client_is_denied_while_an_upload_runs_and_same_client_may_restart() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    first, other = Client(server), Client(server, src=(254, 190))
    first.send(count_msg(4), 0.0)
    denied = other.send(count_msg(2), 0.1)
    assert kinds(denied) == ["MISSION_ACK"] and denied[0].type == mav.MAV_MISSION_DENIED
    denied = other.send(mav.MAVLink_mission_request_list_message(1, 1, MISSION), 0.1)
    assert denied[0].type == mav.MAV_MISSION_DENIED
    restart = first.send(count_msg(4), 0.2)
    assert restart[0].get_type() == "MISSION_REQUEST_INT" and restart[0].seq == 0
    assert upload(first, four_items(), now=0.3)[0].type == mav.MAV_MISSION_ACCEPTED


def test_messages_for_another_vehicle_are_ignored() -> None:
    server = MissionServer(7, 1, "px4", home=HOME)
    client = Client(server)
    assert client.send(mav.MAVLink_mission_count_message(3, 1, 4, MISSION), 0.0) == []
    assert not server.upload_in_progress
    got = client.send(mav.MAVLink_mission_count_message(7, 0, 1, MISSION), 0.0)
    assert got[0].get_type() == "MISSION_REQUEST_INT"


def test_plan_types_are_stored_separately() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    lat, lon, _ = HOME
    fence = [
        waypoint(
            i,
            lat + dy,
            lon + dx,
            0.0,
            cmd=mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            param1=4.0,
            current=0,
            mission_type=FENCE,
        )
        for i, (dy, dx) in enumerate([(0, 0), (0.001, 0), (0.001, 0.001), (0, 0.001)])
    ]
    final = upload(client, fence)
    assert final[0].type == mav.MAV_MISSION_ACCEPTED and final[0].mission_type == FENCE
    assert len(server.items(FENCE)) == 4 and len(server.items(MISSION)) == 4
    back = download(client, FENCE)
    # as PX4 1.15 SITL does, fence items come back with autocontinue 0
    assert all(b.autocontinue == 0 for b in back)
    kept = [dict(w, autocontinue=0) for w in fence]
    assert all(same_item(b, w) for b, w in zip(back, kept, strict=True))
    # a waypoint is not a fence item
    bad = upload(client, [dict(fence[0], command=16)])
    assert bad[0].type == mav.MAV_MISSION_UNSUPPORTED


# ---------------------------------------------------------------------------- invalid input

INVALID_CASES = [
    ("unsupported command", {"command": mav.MAV_CMD_DO_SET_SERVO}, mav.MAV_MISSION_UNSUPPORTED),
    ("local frame", {"frame": mav.MAV_FRAME_LOCAL_NED}, mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (
        "terrain frame",
        {"frame": mav.MAV_FRAME_GLOBAL_TERRAIN_ALT},
        mav.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    ("altitude NaN", {"z": float("nan")}, mav.MAV_MISSION_INVALID_PARAM7),
    ("param1 infinite", {"param1": float("inf")}, mav.MAV_MISSION_INVALID_PARAM1),
    ("negative hold", {"param1": -1.0}, mav.MAV_MISSION_INVALID_PARAM1),
    ("latitude 95", {"x": 950_000_000}, mav.MAV_MISSION_INVALID_PARAM5_X),
    ("longitude 190", {"y": 1_900_000_000}, mav.MAV_MISSION_INVALID_PARAM6_Y),
]


@pytest.mark.parametrize(
    ("label", "change", "result"), INVALID_CASES, ids=[c[0] for c in INVALID_CASES]
)
def test_invalid_item_ends_upload_with_its_result_and_keeps_old_mission(
    label: str, change: dict, result: int
) -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    old = server.items()
    items = four_items()
    items[2] = dict(items[2], **change)
    final = upload(client, items, now=1.0)
    assert kinds(final) == ["MISSION_ACK"]
    assert final[0].type == result, label
    assert server.items() == old
    assert not server.upload_in_progress


def test_legacy_item_with_nan_position_is_rejected_but_nan_yaw_is_fine() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    items = four_items()
    assert upload(client, items, legacy=True)[0].type == mav.MAV_MISSION_ACCEPTED  # yaw NaN
    client.send(count_msg(1), 1.0)
    bad = mav.MAVLink_mission_item_message(
        1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 1, 1, 0, 0, 0, 0, float("nan"), 8.5, 10.0, 0
    )
    reply = client.send(bad, 1.0)
    assert reply[0].type == mav.MAV_MISSION_INVALID_PARAM5_X


def test_too_many_items_is_no_space() -> None:
    server = MissionServer(1, 1, "px4", home=HOME, max_items=10)
    client = Client(server)
    got = client.send(count_msg(11), 0.0)
    assert got[0].get_type() == "MISSION_ACK" and got[0].type == mav.MAV_MISSION_NO_SPACE


def test_download_of_missing_item_is_an_error() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    got = client.send(mav.MAVLink_mission_request_int_message(1, 1, 9, MISSION), 0.0)
    assert kinds(got) == ["MISSION_ACK"] and got[0].type == mav.MAV_MISSION_ERROR


# ---------------------------------------------------------------------------- clear / current


def test_clear_all_empties_the_plan_px4_and_leaves_home_on_ardupilot() -> None:
    for flavour, left in (("px4", 0), ("ardupilot", 1)):
        server = MissionServer(1, 1, flavour, home=HOME)
        client = Client(server)
        upload(client, four_items())
        got = client.send(mav.MAVLink_mission_clear_all_message(1, 1, MISSION), 1.0)
        assert got[0].get_type() == "MISSION_ACK" and got[0].type == mav.MAV_MISSION_ACCEPTED
        assert server.items() == []
        listing = client.send(mav.MAVLink_mission_request_list_message(1, 1, MISSION), 1.0)
        assert listing[0].count == left, flavour


def test_count_zero_upload_clears_too() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    got = client.send(count_msg(0), 1.0)
    assert got[0].type == mav.MAV_MISSION_ACCEPTED
    assert server.items() == []


def test_set_current_by_message_and_by_command() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    got = client.send(mav.MAVLink_mission_set_current_message(1, 1, 2), 1.0)
    assert kinds(got) == ["MISSION_CURRENT"] and got[0].seq == 2 and got[0].total == 4
    bad = client.send(mav.MAVLink_mission_set_current_message(1, 1, 9), 1.0)
    assert bad[-1].get_type() == "MISSION_CURRENT" and bad[-1].seq == 2
    cmd = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 3, 0, 0, 0, 0, 0, 0
    )
    got = client.send(cmd, 1.0)
    assert kinds(got) == ["COMMAND_ACK", "MISSION_CURRENT"]
    assert got[0].result == mav.MAV_RESULT_ACCEPTED and got[1].seq == 3
    assert (got[0].target_system, got[0].target_component) == GCS
    cmd_bad = mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 4, 0, 0, 0, 0, 0, 0
    )
    got = client.send(cmd_bad, 1.0)
    assert kinds(got) == ["COMMAND_ACK"] and got[0].result == mav.MAV_RESULT_FAILED
    assert server.current_seq == 3
    # download marks the current item
    back = download(client)
    assert [b.current for b in back] == [0, 0, 0, 1]


def test_mission_current_message_reports_state() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    assert server.mission_current_message().mission_state == mav.MISSION_STATE_NO_MISSION
    upload(Client(server), four_items())
    msg = server.mission_current_message()
    assert (msg.seq, msg.total, msg.mission_state) == (0, 4, mav.MISSION_STATE_NOT_STARTED)


# ---------------------------------------------------------------------------- ArduPilot flavour


def test_ardupilot_item_zero_is_home_and_int_frames_come_back_plain() -> None:
    server = MissionServer(1, 1, "ardupilot", home=HOME)
    client = Client(server)
    lat, lon, alt = HOME
    items = [
        waypoint(0, 0.0, 0.0, 0.0, frame=mav.MAV_FRAME_GLOBAL),  # placeholder home
        waypoint(1, lat, lon, 10.0, cmd=mav.MAV_CMD_NAV_TAKEOFF, current=0),
        waypoint(2, lat + 0.0002, lon, 10.0, current=0),
        waypoint(3, lat, lon, 0.0, cmd=mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, current=0, param4=0.0),
    ]
    assert upload(client, items)[0].type == mav.MAV_MISSION_ACCEPTED
    back = download(client)
    assert len(back) == 4
    home = back[0]
    assert (home.x, home.y) == (round(lat * 1e7), round(lon * 1e7))
    assert home.z == pytest.approx(alt) and home.frame == mav.MAV_FRAME_GLOBAL
    # RTL has no position in ArduPilot's storage: frame 0, x = y = 0 (as SITL reports it)
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert [b.frame for b in back[1:]] == [rel, rel, mav.MAV_FRAME_GLOBAL]
    assert (back[3].x, back[3].y) == (0, 0)
    assert [b.command for b in back[1:]] == [22, 16, 20]
    # MISSION_CURRENT total excludes home; setting current to 0 restarts at 1
    assert server.mission_current_message().total == 3
    client.send(mav.MAVLink_mission_set_current_message(1, 1, 0), 1.0)
    assert server.current_seq == 1


def test_ardupilot_refuses_to_clear_the_mission_it_is_flying() -> None:
    server = MissionServer(1, 1, "ardupilot", home=HOME)
    client = Client(server)
    upload(client, four_items())
    server.mission_running = True
    got = client.send(mav.MAVLink_mission_clear_all_message(1, 1, MISSION), 1.0)
    assert got[0].type == mav.MAV_MISSION_ERROR
    assert len(server.items()) == 4


def test_vehicle_mission_start_command_needs_a_mission_and_can_pick_the_first_item() -> None:
    from sim_vehicle_stub.mission_executor import VehicleMission

    vm = VehicleMission(1, 1, "px4", HOME)
    result, msgs = vm.command(mav.MAV_CMD_MISSION_START, (0.0, 0.0), 0.0)
    assert result == mav.MAV_RESULT_DENIED and kinds(msgs) == ["STATUSTEXT"]
    upload(Client(vm.server), four_items())
    assert vm.command(mav.MAV_CMD_MISSION_START, (2.0, 3.0), 1.0)[0] == mav.MAV_RESULT_ACCEPTED
    assert vm.server.current_seq == 2
    assert vm.command(mav.MAV_CMD_MISSION_START, (7.0, 0.0), 1.0)[0] == mav.MAV_RESULT_DENIED
    result, msgs = vm.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, (1.0, 0.0), 1.0)
    assert result == mav.MAV_RESULT_ACCEPTED and msgs[0].seq == 1


def test_px4_repeats_the_last_item_reached_ten_times_with_mission_current() -> None:
    for flavour, repeats in (("px4", 10), ("ardupilot", 0)):
        server = MissionServer(1, 1, flavour, home=HOME)
        upload(Client(server), four_items())
        server.note_reached(3)
        sent = [kinds(server.periodic_messages()) for _ in range(15)]
        assert all(k[0] == "MISSION_CURRENT" for k in sent)
        reached = sum(k.count("MISSION_ITEM_REACHED") for k in sent)
        assert reached == repeats, flavour


def test_item_requests_are_denied_while_an_upload_runs() -> None:
    server = MissionServer(1, 1, "px4", home=HOME)
    client = Client(server)
    upload(client, four_items())
    client.send(count_msg(4), 1.0)
    got = client.send(mav.MAVLink_mission_request_int_message(1, 1, 0, MISSION), 1.1)
    assert kinds(got) == ["MISSION_ACK"] and got[0].type == mav.MAV_MISSION_DENIED
    assert server.upload_in_progress  # the upload itself goes on
