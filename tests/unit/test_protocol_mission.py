"""Mission client (sans-IO): upload/download with lost, duplicated and reordered messages."""

from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.mission import (
    MissionDownload,
    MissionUpload,
    compare_missions,
    item_message,
)
from gcs.link.protocol.modes import Flavour
from gcs.link.session.mission_upload import items_for_vehicle
from gcs.scenario.mission_files import load_mission
from gcs.scenario.mission_items import MissionItem
from tests.support.linkutil import VehicleSide

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "missions" / "examples" / "survey-square.plan"
WAYPOINTS = ROOT / "missions" / "examples" / "survey-square.waypoints"


def items(n: int = 4) -> list[MissionItem]:
    return [
        MissionItem(
            seq=i,
            frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            command=mavlink.MAV_CMD_NAV_WAYPOINT,
            param1=0.5 * i,
            param4=float("nan"),
            x=473977420 + 1000 * i,
            y=85455940 - 700 * i,
            z=10.0 + i,
        )
        for i in range(n)
    ]


def request(seq: int) -> mavlink.MAVLink_mission_request_int_message:
    return mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0)


def mission_ack(result: int = mavlink.MAV_MISSION_ACCEPTED) -> mavlink.MAVLink_mission_ack_message:
    return mavlink.MAVLink_mission_ack_message(255, 190, result, 0)


def test_upload_answers_out_of_order_and_duplicate_requests() -> None:
    v = VehicleSide(sysid=7)
    mission = items(4)
    up = MissionUpload(mission, 7, 1, own_system=255)
    (count,) = up.start(0.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 4
    sent = []
    for t, seq in enumerate([0, 2, 1, 1, 3], start=1):  # reordered, seq 1 asked twice
        sent += up.receive(v.recv(request(seq)), 0.1 * t)
    assert [m.seq for m in sent] == [0, 2, 1, 1, 3]
    assert all(m.get_type() == "MISSION_ITEM_INT" for m in sent)
    assert up.duplicate_requests == 1
    up.receive(v.recv(mission_ack()), 1.0)
    assert up.ok and up.error is None
    # the items on the wire carry exactly the mission's fields
    from_wire = {m.seq: m for m in sent}
    assert from_wire[2].x == mission[2].x and from_wire[2].z == mission[2].z


def test_upload_resends_when_a_request_is_lost_and_accepts_legacy_requests() -> None:
    v = VehicleSide(sysid=1)
    up = MissionUpload(items(2), 1, 1, timeout_s=1.0, retries=3)
    up.start(0.0)
    # the COUNT was lost: nothing comes back, the GCS sends it again
    (again,) = up.poll(1.0)
    assert again.get_type() == "MISSION_COUNT"
    up.receive(v.recv(request(0)), 1.2)
    legacy = mavlink.MAVLink_mission_request_message(255, 190, 1, 0)
    (item1,) = up.receive(v.recv(legacy), 1.3)
    assert item1.seq == 1
    up.receive(v.recv(mission_ack()), 1.4)
    assert up.ok and up.resends == 1


def test_upload_gives_up_after_retries_with_a_clear_error() -> None:
    up = MissionUpload(items(3), 4, 1, timeout_s=1.0, retries=2)
    up.start(0.0)
    sent = [m for t in range(1, 6) for m in up.poll(float(t))]
    assert [m.get_type() for m in sent] == ["MISSION_COUNT"] * 2
    assert up.done and not up.ok
    assert up.error is not None and "timed out" in up.error and "vehicle 4" in up.error


def test_upload_rejection_names_the_result() -> None:
    v = VehicleSide(sysid=1)
    up = MissionUpload(items(2), 1)
    up.start(0.0)
    up.receive(v.recv(request(0)), 0.1)
    up.receive(v.recv(mission_ack(mavlink.MAV_MISSION_NO_SPACE)), 0.2)
    assert not up.ok and up.error is not None and "MAV_MISSION_NO_SPACE" in up.error


def test_requests_from_another_vehicle_are_not_answered() -> None:
    up = MissionUpload(items(2), 1)
    up.start(0.0)
    assert up.receive(VehicleSide(sysid=2).recv(request(0)), 0.1) == []


def test_download_recovers_from_lost_item_and_ignores_duplicates() -> None:
    v = VehicleSide(sysid=3)
    mission = items(3)
    down = MissionDownload(3, 1, timeout_s=1.0, retries=3, own_system=255)
    (req_list,) = down.start(0.0)
    assert req_list.get_type() == "MISSION_REQUEST_LIST"
    count = mavlink.MAVLink_mission_count_message(255, 190, 3, 0)
    (r0,) = down.receive(v.recv(count), 0.1)
    assert (r0.get_type(), r0.seq) == ("MISSION_REQUEST_INT", 0)
    (r1,) = down.receive(v.recv(item_message(mission[0], 255, 190)), 0.2)
    assert r1.seq == 1
    # item 1 is lost on the way: the GCS asks again after its timeout
    (r1_again,) = down.poll(1.3)
    assert r1_again.seq == 1
    down.receive(v.recv(item_message(mission[1], 255, 190)), 1.4)
    # a late duplicate of item 1 is ignored
    assert down.receive(v.recv(item_message(mission[1], 255, 190)), 1.5) == []
    (final_ack,) = down.receive(v.recv(item_message(mission[2], 255, 190)), 1.6)
    assert final_ack.get_type() == "MISSION_ACK" and final_ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert down.ok and down.duplicates == 1
    assert compare_missions(mission, down.items) == []


def test_download_out_of_order_item_re_requests_the_expected_one() -> None:
    v = VehicleSide(sysid=3)
    mission = items(3)
    down = MissionDownload(3, 1)
    down.start(0.0)
    down.receive(v.recv(mavlink.MAVLink_mission_count_message(255, 190, 3, 0)), 0.1)
    (again,) = down.receive(v.recv(item_message(mission[2], 255, 190)), 0.2)
    assert again.seq == 0
    assert not down.done


def test_download_of_empty_mission_acks_at_once() -> None:
    v = VehicleSide(sysid=1)
    down = MissionDownload(1, 1)
    down.start(0.0)
    (final,) = down.receive(v.recv(mavlink.MAVLink_mission_count_message(255, 190, 0, 0)), 0.1)
    assert final.get_type() == "MISSION_ACK" and down.ok and down.items == []


def test_read_back_mismatch_is_detected_field_by_field() -> None:
    mission = items(3)
    changed = list(mission)
    changed[1] = MissionItem(**{**mission[1].__dict__, "param1": 9.0})
    diffs = compare_missions(mission, changed)
    assert len(diffs) == 1 and "item 1 param1" in diffs[0]
    assert compare_missions(mission, mission[:2]) != []
    # INT and float frame variants of the same frame are the same mission
    refr = [
        MissionItem(**{**it.__dict__, "frame": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT})
        for it in mission
    ]
    assert compare_missions(mission, refr) == []


def test_ardupilot_home_item_is_not_compared() -> None:
    mission = items(3)
    home_moved = [MissionItem(**{**mission[0].__dict__, "x": 1, "y": 2}), *mission[1:]]
    assert compare_missions(mission, home_moved) != []
    assert compare_missions(mission, home_moved, skip_home=True) == []


def test_items_for_each_flavour_are_numbered_from_zero() -> None:
    for path in (PLAN, WAYPOINTS):
        plan = load_mission(path)
        nav = plan.nav_items
        px4 = items_for_vehicle(plan, Flavour.PX4)
        apm = items_for_vehicle(plan, Flavour.ARDUPILOT)
        assert [it.seq for it in px4] == list(range(len(nav)))
        assert [it.seq for it in apm] == list(range(len(nav) + 1))
        assert [it.command for it in px4] == [it.command for it in nav]
        assert [it.command for it in apm[1:]] == [it.command for it in nav]
        assert apm[0].command == mavlink.MAV_CMD_NAV_WAYPOINT  # the home slot


def test_upload_starts_over_when_the_vehicle_waits_for_an_item_we_never_heard_of() -> None:
    v = VehicleSide(sysid=1)
    mission = items(3)
    up = MissionUpload(mission, 1, 1, timeout_s=1.0, retries=2, restarts=1)
    up.start(0.0)
    up.receive(v.recv(request(0)), 0.1)
    up.receive(v.recv(request(1)), 0.2)
    # the vehicle's request for item 2 is lost and it never asks again (it is busy booting):
    # resending item 1 does not help, so the GCS sends a fresh MISSION_COUNT
    sent = [m for t in (1.2, 2.2, 3.2) for m in up.poll(t)]
    assert [(m.get_type(), getattr(m, "seq", None)) for m in sent] == [
        ("MISSION_ITEM_INT", 1),
        ("MISSION_ITEM_INT", 1),
        ("MISSION_COUNT", None),
    ]
    assert up.restarts == 1 and not up.done
    for seq in range(3):
        up.receive(v.recv(request(seq)), 3.3 + 0.1 * seq)
    up.receive(v.recv(mission_ack()), 3.7)
    assert up.ok
